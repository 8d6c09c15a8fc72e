"""Disturbance observer (Section II-D): d_hat = Q1 (P_n^-1 theta_d - tau).

d_hat is the input-equivalent disturbance at the motor [N m]: the plant behaves as
theta_d = P_n (tau + d), so commanding tau = u_c - d_hat makes it look nominal to
the outer controller u_c.

Discretisation: Q1 P_n^-1 (biproper, since Q1 has relative degree 2 like P_n) and
Q1 are each discretised with Tustin. The exact inverse of the zero-order-hold
model is not used: its sampling zero lies at z ~ -0.999, whose inverse would ring
at the Nyquist frequency.

Causality: at sample k the observer knows theta_d[k] and the torque applied over
the previous period, tau[k-1] (the plant reports it with the state). Using
tau[k-1] keeps the DOB a separate block (and a separate node) off the critical
path, with no algebraic loop through the command.
"""
from __future__ import annotations

import math

import numpy as np

from sea_control.discrete_filter import tustin
from sea_control.filters import butterworth2
from sea_control.nominal_model import NominalPlant

__all__ = ["DisturbanceObserver"]


class DisturbanceObserver:
    """Parameters
    ----------
    nominal : NominalPlant
        P_n of eq. (3).
    q1_cutoff_hz : float
        Cut-off of the Butterworth Q1 [Hz] (paper: 150 Hz).
    dt : float
        Sample time [s].
    """

    def __init__(self, nominal: NominalPlant, q1_cutoff_hz: float, dt: float):
        if not q1_cutoff_hz < 0.5 / dt:
            raise ValueError(f"q1_cutoff_hz = {q1_cutoff_hz} Hz is not below the Nyquist "
                             f"frequency {0.5 / dt} Hz")
        q_num, q_den = butterworth2(q1_cutoff_hz)
        # Q1 P_n^-1 = q_num den_Pn / (q_den num_Pn)
        self._inverse_model = tustin(np.polymul(q_num, nominal.den),
                                     np.polymul(q_den, nominal.num), dt)
        self._q1 = tustin(q_num, q_den, dt)
        self.dt = dt
        self.q1_cutoff_hz = q1_cutoff_hz
        self.estimate = 0.0
        self._last_inputs: tuple[float, float] | None = None  # (theta_d, tau) last taken

    @property
    def inverse_model_filter(self):
        """The discrete Q1 P_n^-1 (input theta_d [rad], output [N m])."""
        return self._inverse_model

    @property
    def q1_filter(self):
        """The discrete Q1 on the applied torque (input tau[k-1] [N m])."""
        return self._q1

    def reset(self) -> None:
        self._inverse_model.reset()
        self._q1.reset()
        self.estimate = 0.0
        self._last_inputs = None

    def step_over_gap(self, deflection: float, applied_torque_prev: float, missed: int) -> float:
        """Advance over ``missed`` samples that never came, then this one.

        The missed inputs are interpolated linearly between the last sample taken
        and this one. Stepping once over the gap instead (as if the jump had
        happened in one period) kicks d_hat by about 0.08 N m per missed sample on
        the paper's plant, ten times the estimate itself in scenario 3; the
        interpolated estimate stays within 1e-4 N m of the uninterrupted one for
        gaps up to 10 samples (docs/safety.md). Longer gaps: ``restart``."""
        last = self._last_inputs
        if missed > 0 and last is not None and math.isfinite(deflection) \
                and math.isfinite(applied_torque_prev):
            (d0, t0), n = last, missed + 1
            for j in range(1, n):
                f = j / n
                self.step(d0 + f * (deflection - d0), t0 + f * (applied_torque_prev - t0))
        return self.step(deflection, applied_torque_prev)

    def restart(self, deflection: float, applied_torque_prev: float) -> float:
        """Start again from the current measurement, as if ``deflection`` [rad] and
        ``applied_torque_prev`` [N m] had been constant for ever (after a gap in
        the samples: stepping once over it would kick the filters). Returns the
        estimate this gives, the static one P_n(0)^-1 theta_d - tau."""
        if not (math.isfinite(deflection) and math.isfinite(applied_torque_prev)):
            self.reset()
            return math.nan
        self._inverse_model.reset(deflection)
        self._q1.reset(applied_torque_prev)
        self._last_inputs = (deflection, applied_torque_prev)
        self.estimate = (self._inverse_model.dc_gain * deflection
                         - self._q1.dc_gain * applied_torque_prev)
        return self.estimate

    def step(self, deflection: float, applied_torque_prev: float) -> float:
        """Advance one sample.

        deflection : theta_d[k] [rad]; applied_torque_prev : tau[k-1] [N m], the
        motor torque actually applied over the period that ended at sample k.
        Returns d_hat[k] [N m]. A non-finite input leaves the filters untouched
        and returns NaN, so the caller cannot mistake it for an estimate.
        """
        if not (math.isfinite(deflection) and math.isfinite(applied_torque_prev)):
            return math.nan
        self.estimate = (self._inverse_model.step(deflection)
                         - self._q1.step(applied_torque_prev))
        self._last_inputs = (deflection, applied_torque_prev)
        return self.estimate
