"""Disturbance observer (Section II-D): d_hat = Q1 (P_n^-1 theta_d - tau).

d_hat is the input-equivalent disturbance at the motor [N m]: the plant behaves as
theta_d = P_n (tau + d), so commanding tau = u_c - d_hat makes it look nominal to
the outer controller u_c.

At sample k the observer knows theta_d[k] and the torque applied over the
previous period, tau[k-1] (the plant reports it with the state). Three
discretisations (``dob.form``), each d_hat[k] = F(z) theta_d[k] - T(z) tau[k]:

``previous_torque``
    F = Tustin(Q1 P_n^-1), T = z^-1 Tustin(Q1): Q1 is fed tau[k-1], so the DOB
    loop 1 / (1 - Q1 z^-1) carries one sample more lag than Q1 itself.
``current_torque``
    F, Q1 Tustin as above, T = Tustin(Q1) = q0 + Q1s on the torque of this very
    sample: an algebraic loop through the command, solved exactly by the
    controller, tau[k] = (u_c[k] - A[k] + (Q1s tau)[k]) / (1 - q0) with
    A = F theta_d. The observer publishes the part that does not depend on
    tau[k], A[k] - (Q1s tau)[k] (``estimate``); ``torque_feedthrough`` is q0, and
    ``compensation`` gives the whole d_hat once tau[k] is known.
``zoh_previous_torque``
    Model matching on the zero-order-hold nominal plant P_zoh(z) =
    b (z - z_m)(z - z_s) / D(z) (z_s its sampling zero near -1): T = Q_d =
    g (z - z_s) / A_Q(z), Q1's poles mapped by z = exp(s dt), unit DC gain,
    and F = Q_d / P_zoh = g D(z) / (b A_Q(z) (z - z_m)). Q_d is strictly proper,
    so T tau[k] needs tau[k-1] only: no algebraic loop, no sample lost, and on
    the nominal plant d_hat = Q_d d exactly. The sampling zero stays in Q_d and
    is never inverted.

Why not the exact inverse of the ZOH model with Tustin's Q1: its sampling zero
at z ~ -0.999 would become a pole and ring at the Nyquist frequency.

Either way the DOB stays a separate block (and a separate node) off the
critical path: it needs nothing of the current sample but theta_d[k].
"""
from __future__ import annotations

import math

import numpy as np

from sea_control.discrete_filter import DiscreteFilter, tustin
from sea_control.filters import butterworth2
from sea_control.lti_convert import ss2tf
from sea_control.nominal_model import NominalPlant
from sea_control.params import DobParams, field_specs
from sea_control.periods import across_gap

__all__ = ["DOB_FORMS", "DisturbanceObserver", "zoh_matched_filters"]

# the schema lists them (params.DobParams.form)
DOB_FORMS: tuple[str, ...] = field_specs(DobParams)["form"]["choices"]


def zoh_matched_filters(nominal: NominalPlant, q_den: np.ndarray, dt: float
                        ) -> tuple[DiscreteFilter, DiscreteFilter]:
    """(F, Q_d) of the ``zoh_previous_torque`` form (module docstring): Q_d strictly
    proper with the ZOH plant's sampling zero and the poles of the continuous
    denominator ``q_den`` mapped by z = exp(s dt); F = Q_d / P_zoh."""
    a, b, c, d = nominal.discrete_state_space(dt)
    num, den = ss2tf(a, b, c, d)
    num, den = np.ravel(num), np.ravel(den)
    # D = 0: the leading coefficient is rounding; relative degree 1 leaves 2 zeros
    num = num[len(num) - len(den) + 1:] if abs(num[0]) <= 1e-9 * np.abs(num).max() else num
    zeros = np.roots(num)
    gain = num[0] / den[0]
    a_q = np.real(np.poly(np.exp(np.roots(q_den) * dt)))
    if len(zeros) == 2 and np.all(np.abs(zeros.imag) > 0.0) and np.abs(zeros).max() < 0.9:
        # a plant fast against dt: the zeros form a complex pair well inside the
        # unit circle, nothing rings if both are inverted (Q_d of relative degree 2)
        g = np.polyval(a_q, 1.0)
        return (DiscreteFilter(g * den / den[0], gain * np.real(np.polymul(a_q, np.poly(zeros))),
                               dt), DiscreteFilter([0.0, 0.0, g], a_q, dt))
    if len(zeros) != 2 or np.any(np.abs(zeros.imag) > 1e-9 * max(1.0, np.abs(zeros).max())):
        raise ValueError("dob.form zoh_previous_torque: the ZOH nominal plant's zeros "
                         f"{zeros} cannot be matched; use previous_torque or current_torque")
    z_s, z_m = sorted(zeros.real)  # the sampling zero is the one near -1
    if not abs(z_m) < 1.0:
        raise ValueError(f"dob.form zoh_previous_torque: the ZOH nominal plant's zero "
                         f"{z_m:.6g} is not inside the unit circle (F would be unstable); "
                         "use previous_torque or current_torque")
    g = np.polyval(a_q, 1.0) / (1.0 - z_s)
    q_d = DiscreteFilter([g, -g * z_s], a_q, dt)
    inverse = DiscreteFilter(g * den / den[0], gain * np.polymul(a_q, [1.0, -z_m]), dt)
    return inverse, q_d


class DisturbanceObserver:
    """Parameters
    ----------
    nominal : NominalPlant
        P_n of eq. (3).
    q1_cutoff_hz : float
        Cut-off of the Butterworth Q1 [Hz] (paper: 150 Hz).
    dt : float
        Sample time [s].
    form : str
        One of ``DOB_FORMS`` (module docstring).
    """

    def __init__(self, nominal: NominalPlant, q1_cutoff_hz: float, dt: float,
                 form: str = "previous_torque"):
        if not q1_cutoff_hz < 0.5 / dt:
            raise ValueError(f"q1_cutoff_hz = {q1_cutoff_hz} Hz is not below the Nyquist "
                             f"frequency {0.5 / dt} Hz")
        if form not in DOB_FORMS:
            raise ValueError(f"unknown dob.form {form!r}: {', '.join(DOB_FORMS)}")
        q_num, q_den = butterworth2(q1_cutoff_hz)
        if form == "zoh_previous_torque":
            self._inverse_model, self._q1 = zoh_matched_filters(nominal, q_den, dt)
        else:
            # Q1 P_n^-1 = q_num den_Pn / (q_den num_Pn)
            self._inverse_model = tustin(np.polymul(q_num, nominal.den),
                                         np.polymul(q_den, nominal.num), dt)
            self._q1 = tustin(q_num, q_den, dt)
        # previous_torque reads Q1's output on tau[k-1]; the other forms read, after
        # taking tau[k-1], the part of (T tau)[k] that is already fixed
        self._ahead = form != "previous_torque"
        self.form = form
        self.dt = dt
        self.q1_cutoff_hz = q1_cutoff_hz
        self.estimate = 0.0
        self._last_inputs: tuple[float, float] | None = None  # (theta_d, tau) last taken

    @classmethod
    def from_params(cls, nominal: NominalPlant, params: DobParams, dt: float
                    ) -> "DisturbanceObserver":
        return cls(nominal, params.q1_cutoff_hz, dt, params.form)

    @property
    def inverse_model_filter(self):
        """The discrete F = Q1 P_n^-1 (input theta_d [rad], output [N m])."""
        return self._inverse_model

    @property
    def q1_filter(self):
        """The discrete Q1 on the applied torque: fed tau[k-1] (previous_torque), or
        T(z) on tau[k] (the other forms; fed tau[k-1], its ``peek`` is read)."""
        return self._q1

    @property
    def reads_ahead(self) -> bool:
        """True if ``estimate`` is F theta_d[k] less the fixed part of T(z) tau[k]
        (``q1_filter`` on tau[k]); False if it is F theta_d[k] - Q1(z) tau[k-1]."""
        return self._ahead

    @property
    def torque_feedthrough(self) -> float:
        """q0: the part of d_hat[k] per N m of tau[k] that ``estimate`` leaves out
        (current_torque; 0 for the other forms)."""
        return self._q1.feedthrough if self._ahead else 0.0

    def compensation(self, estimate: float, motor_torque: float) -> float:
        """The whole d_hat[k] [N m] from ``estimate`` [N m] and tau[k] [N m]."""
        return estimate - self.torque_feedthrough * motor_torque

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
            for d, t in across_gap(missed, last, (deflection, applied_torque_prev)):
                self.step(d, t)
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
        torque_part = self._q1.peek() if self._ahead else self._q1.dc_gain * applied_torque_prev
        self.estimate = self._inverse_model.dc_gain * deflection - torque_part
        return self.estimate

    def step(self, deflection: float, applied_torque_prev: float) -> float:
        """Advance one sample.

        deflection : theta_d[k] [rad]; applied_torque_prev : tau[k-1] [N m], the
        motor torque actually applied over the period that ended at sample k.
        Returns d_hat[k] [N m] (current_torque: without its q0 tau[k] part, see
        ``compensation``). A non-finite input leaves the filters untouched and
        returns NaN, so the caller cannot mistake it for an estimate.
        """
        if not (math.isfinite(deflection) and math.isfinite(applied_torque_prev)):
            return math.nan
        if self._ahead:
            self._q1.step(applied_torque_prev)
            self.estimate = self._inverse_model.step(deflection) - self._q1.peek()
        else:
            self.estimate = (self._inverse_model.step(deflection)
                             - self._q1.step(applied_torque_prev))
        self._last_inputs = (deflection, applied_torque_prev)
        return self.estimate
