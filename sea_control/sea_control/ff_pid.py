"""Model-based feedforward P_n^-1 Q2 and PID feedback on deflection (Section II-C, [1])."""
from __future__ import annotations

import collections
import math

import numpy as np

from sea_control.discrete_filter import DiscreteFilter, tustin
from sea_control.filters import lowpass2
from sea_control.nominal_model import NominalPlant
from sea_control.params import FfPidParams

__all__ = ["Feedforward", "PidController"]


class Feedforward:
    """u_ff = P_n^-1 Q2 theta_d_ref: the torque that makes the nominal plant follow
    the low-passed reference. Q2 is second order so that P_n^-1 Q2 (P_n has relative
    degree 2) is proper; Tustin-discretised.

    It keeps its last ``REPLAY_S`` of references, so that a feedforward of another
    design (a new Q2 or nominal plant at run time) can take over where this one
    stands (``continue_from``)."""

    REPLAY_S = 0.2   # [s] of references a new design replays: about 4 time constants at 3 Hz

    def __init__(self, nominal: NominalPlant, q2_form: str, q2_cutoff_hz: float, dt: float):
        q_num, q_den = lowpass2(q2_form, q2_cutoff_hz)
        self._filter = tustin(np.polymul(q_num, nominal.den), np.polymul(q_den, nominal.num), dt)
        self._history: collections.deque[float] = collections.deque(
            maxlen=max(1, round(self.REPLAY_S / dt)))
        self.last = 0.0

    @property
    def filter(self):
        """The discrete P_n^-1 Q2 (input theta_d_ref [rad], output [N m])."""
        return self._filter

    def reset(self, reference_deflection: float = 0.0) -> None:
        self._filter.reset(reference_deflection)
        self._history.clear()
        self.last = self._filter.dc_gain * reference_deflection

    def continue_from(self, other: "Feedforward") -> bool:
        """Take over from ``other`` where it stands: its state, if it is the same
        filter; else this design's response to the references ``other`` last took
        (from steady state at the oldest), as if this one had run all along. A
        feedforward reset to steady state in the middle of a motion steps its
        output, and the PID's integrator carries the step for seconds. False
        (nothing changed) if ``other`` has taken no reference."""
        if self._filter.continue_from(other._filter):
            self._history = collections.deque(other._history, maxlen=self._history.maxlen)
            self.last = other.last
            return True
        if not other._history:
            return False
        history = list(other._history)[-self._history.maxlen:]
        self.reset(history[0])
        for r in history:
            self.step(r)
        return True

    def step(self, reference_deflection: float) -> float:
        """theta_d_ref [rad] -> feedforward torque [N m]."""
        self._history.append(reference_deflection)
        self.last = self._filter.step(reference_deflection)
        return self.last


class PidController:
    """PID on the deflection error e = theta_d_ref - theta_d [rad], Table II gains.

    The derivative is rolled off by a first-order filter at ``derivative_filter_hz``;
    integral and derivative are Tustin-discretised. Anti-windup by conditional
    integration: the integrator holds while the torque that reaches the motor is
    at its limit and the error would drive it further out.
    """

    def __init__(self, params: FfPidParams, dt: float, torque_limit: float):
        self.kp, self.ki, self.kd = params.kp, params.ki, params.kd
        self.dt, self.limit = dt, torque_limit
        tf = 1.0 / (2.0 * math.pi * params.derivative_filter_hz)
        # K_d = 0: a zero filter (scipy warns on an all-zero numerator)
        self._derivative = tustin([self.kd, 0.0], [tf, 1.0], dt) if self.kd != 0.0 \
            else DiscreteFilter([0.0, 0.0], [1.0, 0.0], dt)
        self.reset()

    @property
    def derivative_filter(self):
        """The discrete, rolled-off K_d s (input error [rad], output [N m])."""
        return self._derivative

    def reset(self, integral_torque: float = 0.0) -> None:
        """``integral_torque`` [N m]: initial integrator output (for bumpless hand-over)."""
        self._derivative.reset()
        self.integral = float(integral_torque)
        self._e_prev = 0.0
        self.last_derivative = 0.0   # the derivative term's last output [N m]

    def continue_from(self, other: "PidController") -> bool:
        """Take ``other``'s derivative filter state and last error if its derivative
        filter is the same (K_d and its roll-off unchanged); the integrator is the
        caller's to set. False (nothing changed) if not."""
        if not self._derivative.continue_from(other._derivative):
            return False
        self._e_prev, self.last_derivative = other._e_prev, other.last_derivative
        return True

    def track(self, error: float, offset: float, applied: float) -> None:
        """Follow while another law drives the plant: keep the derivative filter
        current and set the integrator so that this PID plus ``offset`` would have
        produced ``applied`` [N m]."""
        self.last_derivative = self._derivative.step(error)
        p_d = self.kp * error + self.last_derivative
        self.integral = min(max(applied - offset, -self.limit), self.limit) - p_d
        self._e_prev = error

    def step(self, error: float, offset: float = 0.0,
             window: tuple[float, float] | None = None) -> tuple[float, float]:
        """Returns (pid output, output + offset clipped to ``window``) [N m].

        ``offset`` is what is added to the PID output (the feedforward); ``window``
        (low, high) [N m] is the range of output + offset that reaches the motor
        unclipped (default: +-limit; with a DOB the limit shifted by its
        compensation), so that anti-windup sees the torque actually applied."""
        low, high = (-self.limit, self.limit) if window is None else window
        candidate = self.integral + 0.5 * self.ki * self.dt * (error + self._e_prev)
        self.last_derivative = self._derivative.step(error)
        p_d = self.kp * error + self.last_derivative
        total = p_d + candidate + offset
        winding_out = (total > high and error > 0) or (total < low and error < 0)
        if not winding_out:
            self.integral = candidate
        self._e_prev = error
        out = p_d + self.integral
        return out, min(max(out + offset, low), high)
