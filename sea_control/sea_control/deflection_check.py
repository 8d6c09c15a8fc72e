"""Is the measured deflection the spring's? A plausible but wrong deflection (a
sensor offset or scale error: finite, in range, wrong) checked against what the
other measurements of the same sample say. Plain Python, no rclpy; the actuator
guard (``sea_control.actuator_guard``) runs it on every state of the plant node
and the CAN drivers.

Two residuals, each in N m of spring torque and averaged over a sliding window of
``window`` periods (one bad sample is not a fault; an offset is a mean):

* **kinematic** (eq. 4, theta_d = theta_m / N - theta_l):
  r = K (theta_d - theta_m / N + theta_l). Pure kinematics, so neither a
  disturbance, gravity, the link moving nor a model error enters it: a correct
  state leaves only the encoders' own error. It needs three independent angles
  (a spring encoder beside the motor and link encoders); a module that derives
  one of them from the other two (the DBC module sends no motor angle, a CiA 402
  drive has one second encoder) makes it an identity, and its caller passes no
  ``motor_angle``.
* **motor side** (eq. 1, the motor's own equation over a period):
  r = K theta_d - N (tau_m - B_m omega_m - J_m d omega_m / dt), the measured spring
  torque minus the torque the motor side says it transmits, integrated exactly
  over each period (tau_m held, theta_d and omega_m by the trapezoid) so the
  velocity's quantisation does not accumulate. It needs no link encoder. It
  cannot tell an offset from a spring-side torque the sensor does not see (D_s
  enters the motor's equation as K theta_d does, r = K delta - D_s), nor from
  unmodelled motor-side friction times N: its tolerance must exceed both, so
  only offsets above that are found.

A scale error s gives r = (s - 1) K theta_d: it shows only while the spring is
loaded, and is found once |(s - 1) K theta_d| exceeds the tolerance.
"""
from __future__ import annotations

import collections
import math

__all__ = ["DeflectionCheck"]


class _Mean:
    """Mean of the last ``window`` values; None until the window is full."""

    def __init__(self, window: int):
        self.window = max(int(window), 1)
        self._ring: collections.deque = collections.deque(maxlen=self.window)
        self._sum = 0.0
        self._adds = 0

    def clear(self) -> None:
        self._ring.clear()
        self._sum = 0.0

    def add(self, value: float) -> float | None:
        if len(self._ring) == self.window:
            self._sum -= self._ring[0]
        self._ring.append(value)
        self._sum += value
        self._adds += 1
        if self._adds % 4096 == 0:
            self._sum = math.fsum(self._ring)   # bound the running sum's drift
        if len(self._ring) < self.window:
            return None
        return self._sum / self.window


class DeflectionCheck:
    """Parameters
    ----------
    plant : PlantParams
        The nominal model (K, N, J_m, B_m: ``plant.*``).
    period_s : float
        The control period [s].
    window_s : float
        Each residual is averaged over this long (``safety.deflection_check_window_s``).
    kinematic_tolerance_nm, motor_side_tolerance_nm : float
        |mean residual| above this [N m of spring torque] is an inconsistency; 0: that
        check off (``safety.deflection_kinematic_tolerance_nm``,
        ``safety.deflection_motor_side_tolerance_nm``).
    """

    def __init__(self, plant, period_s: float, window_s: float,
                 kinematic_tolerance_nm: float, motor_side_tolerance_nm: float):
        self.k, self.n = float(plant.spring_stiffness), float(plant.gear_ratio)
        self.jm, self.bm = float(plant.motor_inertia), float(plant.motor_damping)
        self.dt = float(period_s)
        self.window = max(1, round(window_s / self.dt))
        self.kinematic_tolerance_nm = float(kinematic_tolerance_nm)
        self.motor_side_tolerance_nm = float(motor_side_tolerance_nm)
        self._kin, self._motor = _Mean(self.window), _Mean(self.window)
        self._last: tuple | None = None    # (sample, deflection, motor_velocity)
        self.kinematic_nm: float | None = None     # the latest window means [N m]
        self.motor_side_nm: float | None = None
        self.inconsistent: str | None = None       # the latest verdict (None: consistent)
        self.inconsistent_samples = 0
        self._angles = False    # the last state carried independent angles

    @classmethod
    def from_params(cls, plant, safety, period_s: float) -> "DeflectionCheck | None":
        """The check of the ``safety`` section for ``plant``; None when both are off."""
        if not (safety.deflection_kinematic_tolerance_nm or
                safety.deflection_motor_side_tolerance_nm):
            return None
        return cls(plant, period_s, safety.deflection_check_window_s,
                   safety.deflection_kinematic_tolerance_nm,
                   safety.deflection_motor_side_tolerance_nm)

    def reset(self) -> None:
        """Forget the windows (a new run, a gap the caller knows of)."""
        self._kin.clear()
        self._motor.clear()
        self._last = None
        self.kinematic_nm = self.motor_side_nm = None
        self.inconsistent = None
        self._angles = False

    @property
    def settled(self) -> bool:
        """Every check that applies has judged a full window and found it consistent
        (what a reset after a deflection fault waits for: a window being refilled
        after a gap has said nothing yet)."""
        if self.inconsistent is not None:
            return False
        if self.kinematic_tolerance_nm > 0 and self._angles and self.kinematic_nm is None:
            return False
        return not (self.motor_side_tolerance_nm > 0 and self.motor_side_nm is None)

    def update(self, sample: int, deflection: float, motor_velocity: float,
               applied_motor_torque: float, motor_angle: float | None = None,
               link_angle: float | None = None) -> str | None:
        """One state: ``deflection`` [rad], ``motor_velocity`` [rad/s, motor side],
        ``applied_motor_torque`` [N m] applied over the period that ended at this
        ``sample``; ``motor_angle`` and ``link_angle`` [rad] for the kinematic check
        (None: not measured independently). Returns the inconsistency found (one
        line), or None. A sample not following the previous one restarts the
        motor-side window (its integral spans consecutive periods only); a
        non-finite value restarts both and is not judged (the NaN rules reject it)."""
        try:
            finite = math.isfinite(deflection) and math.isfinite(motor_velocity) and \
                math.isfinite(applied_motor_torque)
        except TypeError:   # not a number
            finite = False
        if not finite:
            self.reset()
            return None
        why = None
        self._angles = motor_angle is not None and link_angle is not None
        if self.kinematic_tolerance_nm > 0 and self._angles:
            if math.isfinite(motor_angle) and math.isfinite(link_angle):
                r = self.k * (deflection - motor_angle / self.n + link_angle)
                self.kinematic_nm = self._kin.add(r)
            else:
                self._kin.clear()
                self.kinematic_nm = None
            if self.kinematic_nm is not None and \
                    abs(self.kinematic_nm) > self.kinematic_tolerance_nm:
                why = [f"deflection against the motor and link encoders "
                       f"{self.kinematic_nm:+.2f} N m"]
        if self.motor_side_tolerance_nm > 0:
            last = self._last
            if last is not None and sample == last[0] + 1:
                d0, w0 = last[1], last[2]
                dt, n = self.dt, self.n
                # the motor's equation integrated over the period, times N: spring
                # torque measured minus transmitted, integrated [N m s]
                e = (dt * (self.k * 0.5 * (d0 + deflection) - n * applied_motor_torque
                           + n * self.bm * 0.5 * (w0 + motor_velocity))
                     + n * self.jm * (motor_velocity - w0))
                self.motor_side_nm = self._motor.add(e / dt)
            elif last is None or sample != last[0]:
                self._motor.clear()
                self.motor_side_nm = None
            if self.motor_side_nm is not None and \
                    abs(self.motor_side_nm) > self.motor_side_tolerance_nm:
                why = (why or []) + [f"deflection against the motor side "
                                     f"{self.motor_side_nm:+.2f} N m"]
        if self._last is None or sample != self._last[0]:
            self._last = (sample, deflection, motor_velocity)
        if why:
            self.inconsistent_samples += 1
            self.inconsistent = ("deflection sensor inconsistent: " + ", ".join(why)
                                 + f" (mean over {self.window} periods; tolerance "
                                 + self._tolerances() + ")")
        else:
            self.inconsistent = None
        return self.inconsistent

    def _tolerances(self) -> str:
        out = []
        if self.kinematic_tolerance_nm > 0:
            out.append(f"kinematic {self.kinematic_tolerance_nm:g} N m")
        if self.motor_side_tolerance_nm > 0:
            out.append(f"motor side {self.motor_side_tolerance_nm:g} N m")
        return ", ".join(out)
