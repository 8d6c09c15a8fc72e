"""``DisturbanceObserver.step`` over lanes, each lane its own observer's filters.

d_hat[k] = F theta_d[k] - Q1 tau[k-1] (previous_torque), or F theta_d[k] less the
part of T(z) tau[k] already fixed (the forms that read ahead: Q1 fed tau[k-1],
its ``peek`` read), as the observer steps them.
"""
from __future__ import annotations

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_sim.batch.filters import FilterBank

__all__ = ["BatchDob"]


class BatchDob:
    def __init__(self, observers: list[DisturbanceObserver]):
        lanes = (len(observers),)
        self.ahead = np.array([o.reads_ahead for o in observers])
        self.any_ahead = bool(self.ahead.any())
        self.inverse = FilterBank([o.inverse_model_filter for o in observers], lanes)
        self.q1 = FilterBank([o.q1_filter for o in observers], lanes)

    def step(self, deflection: np.ndarray, applied_torque_prev: np.ndarray) -> np.ndarray:
        """theta_d[k] [rad], tau[k-1] [N m] per lane -> the estimate [N m] per lane."""
        from_y = self.inverse.step(deflection)
        from_tau = self.q1.step(applied_torque_prev)
        if self.any_ahead:
            from_tau = np.where(self.ahead, self.q1.peek(), from_tau)
        return from_y - from_tau

    def clear(self, lanes: np.ndarray) -> None:
        self.inverse.clear(lanes)
        self.q1.clear(lanes)
