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
    """Parameters
    ----------
    observers : list of DisturbanceObserver
        One per lane of the last axis of ``shape``.
    shape : tuple, optional
        The lanes' shape (..., len(observers)); default (len(observers),).

    Both filters of every observer are one bank (F of the observers, then their Q1,
    along the last axis): one step a period for the two.
    """

    def __init__(self, observers: list[DisturbanceObserver], shape: tuple | None = None):
        self.lanes = n = len(observers)
        shape = tuple(shape) if shape is not None else (n,)
        self.ahead = np.array([o.reads_ahead for o in observers])
        self.any_ahead = bool(self.ahead.any())
        self.bank = FilterBank([o.inverse_model_filter for o in observers]
                               + [o.q1_filter for o in observers], shape[:-1] + (2 * n,))
        self._inputs = np.zeros(shape[:-1] + (2 * n,))

    def step(self, deflection: np.ndarray, applied_torque_prev: np.ndarray) -> np.ndarray:
        """theta_d[k] [rad], tau[k-1] [N m] per lane -> the estimate [N m] per lane."""
        n, x = self.lanes, self._inputs
        x[..., :n] = deflection
        x[..., n:] = applied_torque_prev
        out = self.bank.step(x)
        from_tau = out[..., n:]
        if self.any_ahead:   # fed tau[k-1], Q1's next output less its feedthrough
            from_tau = np.where(self.ahead, self.bank.peek()[..., n:], from_tau)
        return out[..., :n] - from_tau

    def clear(self, lanes: np.ndarray) -> None:
        """Zero the observers' states of the lanes selected by the boolean mask ``lanes``."""
        self.bank.clear(np.concatenate((lanes, lanes), axis=-1))
