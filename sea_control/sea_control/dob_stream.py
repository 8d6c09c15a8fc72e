"""The disturbance observer fed one state per sample, as the DOB node and the
controller's standby observer both feed it (no rclpy).

A state resent for a sample already seen is answered with the estimate it had
(stepping twice would corrupt the filters); a short gap (samples the feeder
never saw, a busy host) is interpolated; a gap of ``safety.dob_restart_gap_s`` or
more restarts the filters from the current measurement (stepping once over a
long gap kicked d_hat to ~-25 N m) and the estimate is not valid for
``safety.dob_warmup_s`` after it. A run's first state restarts it in the same
way (a run joined after its start, a restarted driver whose module kept its spring
deflected), unless it is state 0 of a plant at rest (zero deflection and torque),
which steps the observer from rest as the in-process run does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from sea_control.dob import DisturbanceObserver
from sea_control.nominal_model import NominalPlant

__all__ = ["Estimate", "StateObserver"]


@dataclass(frozen=True)
class Estimate:
    """d_hat [N m] for a sample (NaN for an invalid state), whether it may be used,
    and how it was made: "step", "gap" (interpolated over ``missed`` samples),
    "restart", "invalid" or "resent" (the sample was seen before)."""
    d_hat: float
    valid: bool
    how: str
    missed: int = 0


class StateObserver:
    def __init__(self, cfg):
        """``cfg``: a StackConfig (plant, dob, safety, sample_time_s)."""
        dt = cfg.sample_time_s
        self.observer = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant),
                                                        cfg.dob, dt)
        self.restart_gap = max(1, round(cfg.safety.dob_restart_gap_s / dt))
        self.warmup = round(cfg.safety.dob_warmup_s / dt)
        self.reset()

    def reset(self) -> None:
        """From rest at the next state (a new run)."""
        self.observer.reset()
        self.last_seq = -1
        self.warm_until = 0   # the first sample whose estimate is valid again
        self._last = Estimate(math.nan, False, "invalid")

    @property
    def warming_up(self) -> bool:
        return 0 <= self.last_seq < self.warm_until

    def feed(self, seq: int, deflection: float, applied_torque_prev: float,
             valid: bool = True) -> Estimate:
        """The estimate for sample ``seq`` from its state (deflection [rad], the
        torque applied over the period before [N m])."""
        if seq <= self.last_seq:
            return Estimate(self._last.d_hat, self._last.valid and seq == self.last_seq,
                            "resent")
        gap = seq - self.last_seq - 1
        # a run's first state restarts the observer like a long gap unless it is
        # state 0 of a plant at rest: a step from rest onto a deflection that is not
        # at rest (a run joined after its start, the feeder's link matched late, a
        # restarted driver whose module kept its deflected spring) would kick d_hat
        # and offer it as valid
        joined = self.last_seq < 0 and not (
            seq == 0 and deflection == 0.0 and applied_torque_prev == 0.0)
        if not valid:
            d_hat, how = math.nan, "invalid"
        elif gap >= self.restart_gap or joined:
            d_hat, how = self.observer.restart(deflection, applied_torque_prev), "restart"
            self.warm_until = seq + self.warmup
        elif gap:
            d_hat, how = self.observer.step_over_gap(deflection, applied_torque_prev, gap), "gap"
        else:
            d_hat, how = self.observer.step(deflection, applied_torque_prev), "step"
        self.last_seq = seq
        self._last = Estimate(d_hat, math.isfinite(d_hat) and seq >= self.warm_until, how, gap)
        return self._last
