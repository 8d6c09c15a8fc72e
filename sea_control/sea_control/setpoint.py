"""An application's force setpoints, taken asynchronously and turned into the torque
reference of each control period (plain Python, no rclpy).

An application (a gait controller at 200 Hz, a teleoperation master, a tool) sends
setpoints at its own rate; the controller's loop runs at 1 kHz. ``SetpointInput``
holds the newest setpoint (a spring torque, or an impedance,
sea_control.impedance, evaluated at each period on the link's measured state) and
gives, at each period, the spring-torque reference [N m] the force law tracks:

* before the first setpoint: 0 (nothing moves on a first start until the
  application says so);
* a start (``restart``: an activation, a new run of the plant, so every arming and
  re-arm) is no step: the reference of its first period is the measured spring
  torque (zero if none is given or it is not finite), and from there it reaches its
  target (the setpoint held, else zero) over ``safety.setpoint_start_ramp_s``,
  linearly (an impedance's output, evaluated each period, is blended in the same
  way); so is the first setpoint after a start without one and after a stale
  episode, from where the reference is then;
* a non-finite setpoint, or an impedance outside its limits (``impedance.check``:
  ``safety.setpoint_max_stiffness_share`` of the spring's stiffness,
  ``safety.setpoint_max_damping_nm_s_per_rad``), is refused
  (``refused_setpoints``), the one before kept; a torque beyond
  ``safety.setpoint_torque_share`` of the spring-torque envelope
  (``safety.spring_torque_limit_nm``) is limited to it (``limited_setpoints``; an
  impedance's output, per period: ``limited_periods``);
* between two force setpoints the target is the newest (``safety.setpoint_between:
  hold``) or goes on along the line of the last two, at most one of their intervals
  ahead (``linear``: for smooth streams; after a step it overshoots by up to that
  step for one interval). The line is timed by the setpoints' own stamps when they
  carry one (``SenderTiming``: the time each was meant for, on this clock; it goes
  on for as much longer as the arrivals have spread, at most one more interval), else
  by arrival, where the
  transport's jitter becomes reference error (slope x jitter);
* the reference follows the target at most ``safety.setpoint_max_slew_nm_per_s``
  fast (a step becomes a ramp);
* a setpoint older than ``safety.setpoint_timeout_s`` (judged by when it arrived,
  on the caller's monotonic clock, not by anything the application wrote) is stale:
  the reference ramps to zero over ``safety.setpoint_stale_ramp_s`` from where it
  was (``stale_setpoints`` counts the episodes); a new setpoint ends the episode
  (and is reached over ``safety.setpoint_start_ramp_s``).

    sp = SetpointInput(cfg.safety, cfg.plant.spring_stiffness)
    sp.offer(now_s, 5.0)                                  # from the application's callback
    sp.offer(now_s, 0.0, Impedance(0.2, 0.0, 50.0, 1.0))  # ... or an impedance
    tau_ref = sp.reference_nm(now_s, link_angle_rad, link_velocity_rad_s,
                              measured_spring_torque_nm)            # each period
"""
from __future__ import annotations

import math
from enum import Enum

from sea_control.impedance import Impedance, check
from sea_control.params import SafetyParams

__all__ = ["SetpointVerdict", "SetpointInput", "SenderTiming"]


class SenderTiming:
    """When each stamped setpoint was meant, on the receiver's clock.

    A setpoint's stamp is the sender's clock (``header.stamp``: the time its value is
    for); its arrival is this clock, later by the offset between the two clocks plus
    the transport's delay, whose jitter only ever adds. So the least (arrival - stamp)
    over the last ``window`` setpoints is the clocks' offset plus the fastest delivery,
    and stamp + that least is when the setpoint was meant, free of the jitter. A stamp
    that goes back, or an arrival more than ``jump_s`` later than that estimate says
    (a clock stepped on either side), starts the estimate afresh."""

    def __init__(self, window: int = 32, jump_s: float = 0.25):
        self.window, self.jump_s = int(window), float(jump_s)
        self._delays: list[float] = []
        self._last_stamp: float | None = None

    def reset(self) -> None:
        self._delays.clear()
        self._last_stamp = None

    def meant(self, arrival_s: float, stamp_s: float) -> float:
        """The time [s, the receiver's clock] the setpoint stamped ``stamp_s`` [s, the
        sender's clock] that arrived at ``arrival_s`` was meant for."""
        delay = arrival_s - stamp_s
        if (self._last_stamp is not None and stamp_s < self._last_stamp) or \
                (self._delays and delay - min(self._delays) > self.jump_s):
            self.reset()
        self._last_stamp = stamp_s
        self._delays.append(delay)
        if len(self._delays) > self.window:
            del self._delays[0]
        return stamp_s + min(self._delays)

    @property
    def spread_s(self) -> float:
        """How much later than the fastest the setpoints of the window came [s]: how
        long after its time a setpoint may still be on its way."""
        return max(self._delays) - min(self._delays) if self._delays else 0.0


class SetpointVerdict(Enum):
    ACCEPTED = "accepted"
    LIMITED = "limited"     # taken, its magnitude limited
    REFUSED = "refused"     # non-finite, or an impedance outside its limits: dropped


class SetpointInput:
    """The newest setpoint and the reference it gives; see the module docstring.

    Parameters
    ----------
    safety : SafetyParams
        ``setpoint_timeout_s``, ``setpoint_stale_ramp_s``, ``setpoint_start_ramp_s``,
        ``setpoint_torque_share`` (of ``spring_torque_limit_nm``),
        ``setpoint_max_slew_nm_per_s``,
        ``setpoint_max_stiffness_share``, ``setpoint_max_damping_nm_s_per_rad``.
    spring_stiffness_nm_per_rad : float
        The nominal plant's K (the impedance's stiffness limit is a share of it).
    """

    COUNTS = ("setpoints", "refused_setpoints", "limited_setpoints", "limited_periods",
              "stale_setpoints")

    def __init__(self, safety: SafetyParams, spring_stiffness_nm_per_rad: float):
        self.configure(safety, spring_stiffness_nm_per_rad)
        self.counts = dict.fromkeys(self.COUNTS, 0)
        self.reset()

    def configure(self, safety: SafetyParams, spring_stiffness_nm_per_rad: float) -> None:
        """New limits (a run-time parameter change); the setpoint held is kept."""
        self.max_stiffness = safety.setpoint_max_stiffness_share * spring_stiffness_nm_per_rad
        self.max_damping = safety.setpoint_max_damping_nm_s_per_rad
        self.timeout_s = safety.setpoint_timeout_s
        self.stale_ramp_s = safety.setpoint_stale_ramp_s
        self.start_ramp_s = safety.setpoint_start_ramp_s
        self.max_torque_nm = safety.setpoint_torque_share * safety.spring_torque_limit_nm
        self.max_slew_nm_per_s = safety.setpoint_max_slew_nm_per_s
        self.extrapolate = safety.setpoint_between == "linear"

    def reset(self) -> None:
        """Forget the setpoint: zero reference until the next one (a new run, a
        deactivation)."""
        self.target_nm = 0.0
        self.impedance: Impedance | None = None   # None: the torque target_nm
        self._slope, self._ahead_s = 0.0, 0.0
        self.arrived_s: float | None = None
        self._meant_s: float | None = None   # when the newest was meant (SenderTiming)
        self._timing = SenderTiming(jump_s=self.timeout_s)
        self._ramp_rate = 0.0
        self.restart()

    def restart(self) -> None:
        """The reference taken up again (an activation, a new run of the plant): from
        the measured spring torque at the next period, to the target over
        ``start_ramp_s``; the setpoint held stays, its age judged afresh (one already
        stale begins a new stale episode, from the measured spring torque)."""
        self.output_nm, self._last_s = 0.0, None
        self.stale = False
        self._start: tuple[float, float] | None = None   # (t0 [s], from [N m]) of a start
        self._start_due = False   # the next fresh setpoint is reached over start_ramp_s

    @property
    def starting(self) -> bool:
        """Whether the reference is on its way to the target after a start."""
        return self._start is not None

    @property
    def received(self) -> bool:
        return self.arrived_s is not None

    def offer(self, now_s: float, spring_torque_nm: float,
              impedance: Impedance | None = None,
              stamp_s: float | None = None) -> SetpointVerdict:
        """A setpoint that arrived at ``now_s`` [s, monotonic]: a spring torque [N m],
        or ``impedance`` (its feed-forward the torque); ``stamp_s`` [s, the sender's
        clock], when it carries one, times the line of ``linear`` (its age is judged
        by arrival all the same)."""
        if impedance is not None and check(impedance, self.max_stiffness,
                                           self.max_damping) is not None:
            self.counts["refused_setpoints"] += 1
            return SetpointVerdict.REFUSED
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
        # the slope since the one before (for linear extrapolation of force setpoints),
        # on the times they were meant for
        if stamp_s is not None and math.isfinite(stamp_s):
            meant, spread = self._timing.meant(now_s, stamp_s), self._timing.spread_s
        else:
            self._timing.reset()
            meant, spread = now_s, 0.0
        interval = meant - self._meant_s if self._meant_s is not None else 0.0
        self._slope = ((spring_torque_nm - self.target_nm) / interval
                       if impedance is None and self.impedance is None
                       and 0.0 < interval <= self.timeout_s else 0.0)
        # on along the line for one interval, and while the next may still be on its
        # way, but never beyond a second interval (one delivery held up for long would
        # otherwise let the line run on that long when the stream stops)
        self._ahead_s = interval + min(spread, interval)
        self._meant_s = meant
        if self.arrived_s is None or self.stale:   # the first after a start, or a stale episode
            self._start_due = True
        self.target_nm, self.arrived_s = spring_torque_nm, now_s
        self.impedance = impedance
        self.stale = False
        return verdict

    def why_refused(self, impedance: Impedance) -> str | None:
        """The reason ``offer`` would refuse this impedance, else None."""
        return check(impedance, self.max_stiffness, self.max_damping)

    def _target_nm(self, link_angle_rad: float, link_velocity_rad_s: float,
                   now_s: float) -> float:
        if self.impedance is None:
            if not self.extrapolate or not self._slope:
                return self.target_nm
            # on along the last two setpoints' line, at most one of their intervals
            # (and the spread of their arrivals, when stamped) ahead
            ahead = max(0.0, min(now_s - self._meant_s, self._ahead_s))
            tau = self.target_nm + self._slope * ahead
            return max(-self.max_torque_nm, min(self.max_torque_nm, tau))
        tau = self.impedance.spring_torque_nm(link_angle_rad, link_velocity_rad_s)
        if not math.isfinite(tau):
            return 0.0
        if abs(tau) > self.max_torque_nm:
            self.counts["limited_periods"] += 1
            tau = math.copysign(self.max_torque_nm, tau)
        return tau

    def reference_nm(self, now_s: float, link_angle_rad: float = 0.0,
                     link_velocity_rad_s: float = 0.0,
                     spring_torque_nm: float = 0.0) -> float:
        """The spring-torque reference [N m] for the period starting at ``now_s``, the
        link at ``link_angle_rad`` [rad] and ``link_velocity_rad_s`` [rad/s] (read by
        an impedance only), the spring torque measured at ``spring_torque_nm`` [N m]
        (read by the first period after a start only)."""
        if self._last_s is None:   # a start: from the measured spring torque
            dt = 0.0
            measured = spring_torque_nm if math.isfinite(spring_torque_nm) else 0.0
            self.output_nm = max(-self.max_torque_nm, min(self.max_torque_nm, measured))
            self._start, self._start_due = (now_s, self.output_nm), False
        else:
            dt = min(max(now_s - self._last_s, 0.0), 1.0)
        self._last_s = now_s
        out = self.output_nm
        if self.arrived_s is None:
            target, rate = 0.0, self.max_slew_nm_per_s
        elif now_s - self.arrived_s > self.timeout_s:
            if not self.stale:   # a new episode: ramp from here to zero in stale_ramp_s
                self.stale = True
                self.counts["stale_setpoints"] += 1
                self._ramp_rate = abs(out) / self.stale_ramp_s
                self._start = None
            target, rate = 0.0, self._ramp_rate
        else:
            if self._start_due:
                self._start, self._start_due = (now_s, out), False
            target = self._target_nm(link_angle_rad, link_velocity_rad_s, now_s)
            rate = self.max_slew_nm_per_s
        if self._start is not None and not self.stale:
            target = self._blend(target, now_s)
        step = rate * dt
        out = min(max(target, out - step), out + step)
        self.output_nm = out
        return out

    def _blend(self, target: float, now_s: float) -> float:
        """The target [N m] of a period of a start ramp: from where the start began
        to ``target`` linearly over ``start_ramp_s``; the ramp ends when it is there."""
        t0, begin = self._start
        share = (now_s - t0) / self.start_ramp_s
        if share >= 1.0 - 1e-9:   # there (to the rounding of the clock's sums)
            self._start = None
            return target
        return begin + (target - begin) * max(share, 0.0)

    def report(self) -> dict:
        """For diagnostics: the counts, the held setpoint and whether it is stale."""
        return {**self.counts, "setpoint_nm": self.target_nm,
                "setpoint_mode": "force" if self.impedance is None else "impedance",
                "setpoint_reference_nm": self.output_nm, "setpoint_stale": self.stale,
                "setpoint_received": self.received, "setpoint_starting": self.starting}
