"""An application's force setpoints, taken asynchronously and turned into the torque
reference of each control period (plain Python, no rclpy).

An application (a gait controller at 200 Hz, a teleoperation master, a tool) sends
setpoints at its own rate; the controller's loop runs at 1 kHz. ``SetpointInput``
holds the newest setpoint and gives, at each period, the spring-torque reference
[N m] the force law tracks:

* before the first setpoint: 0 (nothing moves on a first start until the
  application says so);
* a non-finite setpoint is refused (``refused_setpoints``), the one before kept;
  a setpoint beyond ``safety.setpoint_torque_share`` of the spring-torque envelope
  (``safety.spring_torque_limit_nm``) is limited to it (``limited_setpoints``);
* the reference follows the newest setpoint at most
  ``safety.setpoint_max_slew_nm_per_s`` fast (a step becomes a ramp);
* a setpoint older than ``safety.setpoint_timeout_s`` (judged by when it arrived,
  on the caller's monotonic clock, not by anything the application wrote) is stale:
  the reference ramps to zero over ``safety.setpoint_stale_ramp_s`` from where it
  was (``stale_setpoints`` counts the episodes); a new setpoint ends the episode.

    sp = SetpointInput(cfg.safety)
    sp.offer(now_s, 5.0)              # from the application's callback
    tau_ref = sp.reference_nm(now_s)  # once per control period
"""
from __future__ import annotations

import math
from enum import Enum

from sea_control.params import SafetyParams

__all__ = ["SetpointVerdict", "SetpointInput"]


class SetpointVerdict(Enum):
    ACCEPTED = "accepted"
    LIMITED = "limited"     # taken, its magnitude limited
    REFUSED = "refused"     # non-finite: dropped


class SetpointInput:
    """The newest setpoint and the reference it gives; see the module docstring.

    Parameters
    ----------
    safety : SafetyParams
        ``setpoint_timeout_s``, ``setpoint_stale_ramp_s``, ``setpoint_torque_share`` (of
        ``spring_torque_limit_nm``), ``setpoint_max_slew_nm_per_s``.
    """

    COUNTS = ("setpoints", "refused_setpoints", "limited_setpoints", "stale_setpoints")

    def __init__(self, safety: SafetyParams):
        self.configure(safety)
        self.counts = dict.fromkeys(self.COUNTS, 0)
        self.reset()

    def configure(self, safety: SafetyParams) -> None:
        """New limits (a run-time parameter change); the setpoint held is kept."""
        self.timeout_s = safety.setpoint_timeout_s
        self.stale_ramp_s = safety.setpoint_stale_ramp_s
        self.max_torque_nm = safety.setpoint_torque_share * safety.spring_torque_limit_nm
        self.max_slew_nm_per_s = safety.setpoint_max_slew_nm_per_s

    def reset(self) -> None:
        """Forget the setpoint: zero reference until the next one (a new run, a
        deactivation)."""
        self.target_nm = 0.0
        self.arrived_s: float | None = None
        self.output_nm = 0.0
        self._last_s: float | None = None
        self.stale = False
        self._ramp_rate = 0.0

    def restart(self) -> None:
        """The reference taken up from zero again (a new run of the plant); the
        setpoint held stays."""
        self.output_nm, self._last_s = 0.0, None

    @property
    def received(self) -> bool:
        return self.arrived_s is not None

    def offer(self, now_s: float, spring_torque_nm: float) -> SetpointVerdict:
        """A setpoint [N m] that arrived at ``now_s`` [s, monotonic]."""
        if not math.isfinite(spring_torque_nm):
            self.counts["refused_setpoints"] += 1
            return SetpointVerdict.REFUSED
        verdict = SetpointVerdict.ACCEPTED
        limit = self.max_torque_nm
        if abs(spring_torque_nm) > limit:
            spring_torque_nm = math.copysign(limit, spring_torque_nm)
            self.counts["limited_setpoints"] += 1
            verdict = SetpointVerdict.LIMITED
        self.counts["setpoints"] += 1
        self.target_nm, self.arrived_s = spring_torque_nm, now_s
        self.stale = False
        return verdict

    def reference_nm(self, now_s: float) -> float:
        """The spring-torque reference [N m] for the period starting at ``now_s``."""
        dt = 0.0 if self._last_s is None else min(max(now_s - self._last_s, 0.0), 1.0)
        self._last_s = now_s
        out = self.output_nm
        if self.arrived_s is None:
            target, rate = 0.0, self.max_slew_nm_per_s
        elif now_s - self.arrived_s > self.timeout_s:
            if not self.stale:   # a new episode: ramp from here to zero in stale_ramp_s
                self.stale = True
                self.counts["stale_setpoints"] += 1
                self._ramp_rate = abs(out) / self.stale_ramp_s
            target, rate = 0.0, self._ramp_rate
        else:
            target, rate = self.target_nm, self.max_slew_nm_per_s
        step = rate * dt
        out = min(max(target, out - step), out + step)
        self.output_nm = out
        return out

    def report(self) -> dict:
        """For diagnostics: the counts, the held setpoint and whether it is stale."""
        return {**self.counts, "setpoint_nm": self.target_nm,
                "setpoint_reference_nm": self.output_nm, "setpoint_stale": self.stale,
                "setpoint_received": self.received}
