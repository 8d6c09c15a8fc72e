"""Linear offset-free MPC on the nominal plant (Section II-B, eq. 6-11), solved by OSQP.

Model: P_n discretised with zero-order hold at the control period, output either
the deflection [rad] or the spring torque K theta_d [N m] (``output_unit``).
Offset-free as MATLAB's MPC Toolbox is by default: an integrated-white-noise
output disturbance d is appended (y = C x + d, d+ = d + w, the d(t) of eq. 11),
and a steady-state Kalman filter estimates [x; d] from the measured output.

QP (condensed, decision variables the M moves dU):

    min  sum_{j=1..P} We (y[k+j] - r[k+j])^2 + sum_{j=0..M-1} Wu v[k+j]^2
    s.t. u_L <= u[k+j] <= u_H,  j = 0..M-1   (u held after M, so this bounds all)

with v = du (``input_weight_on: delta_u``, MATLAB's rate weight) or v = u (eq. 6
read literally). Hessian and constraint matrix are built once; each step only
q, l and u change, and OSQP warm-starts from the previous solution.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg as la
import scipy.sparse as sparse

from sea_control.nominal_model import NominalPlant
from sea_control.params import MpcParams

__all__ = ["ModelPredictiveController", "MpcSolution"]

_OSQP_OK = {osqp.SolverStatus.OSQP_SOLVED}


@dataclass
class MpcSolution:
    """What one MPC step produced."""
    u: float             # motor torque u_c [N m]
    solved: bool         # False: OSQP failed or hit its cap; u is the clipped fallback
    iterations: int
    solve_time_us: float


class ModelPredictiveController:
    """Parameters
    ----------
    nominal : NominalPlant
    params : MpcParams
    dt : float
        Control period [s].
    spring_stiffness : float
        K [N m/rad], to weigh the error as spring torque when output_unit is 'nm'.
    torque_limit : float
        u_H = -u_L [N m].
    """

    def __init__(self, nominal: NominalPlant, params: MpcParams, dt: float,
                 spring_stiffness: float, torque_limit: float):
        p, m = params.prediction_horizon, params.control_horizon
        if m > p:
            raise ValueError("control_horizon must not exceed prediction_horizon")
        self.params, self.dt = params, dt
        self.horizon, self.moves = p, m
        self.u_min, self.u_max = -torque_limit, torque_limit
        self.output_scale = spring_stiffness if params.output_unit == "nm" else 1.0

        a, b, c, _ = nominal.discrete_state_space(dt)
        c = c * self.output_scale
        nx = a.shape[0]
        # augmented model z = [x; d]
        self.A = la.block_diag(a, np.eye(1))
        self.B = np.vstack([b, np.zeros((1, 1))])
        self.C = np.hstack([c, np.ones((1, 1))])
        self._model_a, self._model_b, self._model_c = a, b, c
        nz = nx + 1

        self.kalman_gain = _kalman_gain(self.A, self.B, self.C, params)  # (nz, 1)

        # Y = Psi z + Gamma U over j = 1..P; U = 1 u_prev + T dU
        psi = np.zeros((p, nz))
        markov = np.zeros(p)  # C A^i B
        power = np.eye(nz)
        for i in range(p):
            markov[i] = (self.C @ power @ self.B).item()
            power = self.A @ power
            psi[i] = (self.C @ power).ravel()
        gamma = np.zeros((p, p))
        for i in range(p):
            gamma[i, :i + 1] = markov[i::-1]
        hold = np.zeros((p, m))
        for i in range(p):
            hold[i, :min(i, m - 1) + 1] = 1.0
        g = gamma @ hold  # (P, M)

        we, wu = params.output_weight, params.input_weight
        if params.squared_weights:
            we, wu = we * we, wu * wu
        lower = np.tril(np.ones((m, m)))
        hess = 2.0 * we * g.T @ g
        self._q_from_z = 2.0 * we * g.T @ psi
        self._q_from_u = 2.0 * we * g.T @ gamma.sum(axis=1)
        self._q_from_r = -2.0 * we * g.T
        if params.input_weight_on == "delta_u":
            hess += 2.0 * wu * np.eye(m)
        else:
            hess += 2.0 * wu * lower.T @ lower
            self._q_from_u = self._q_from_u + 2.0 * wu * lower.T @ np.ones(m)
        self.hessian = hess
        # pinv, not solve: with W_u = 0 and a long horizon the Hessian can be
        # singular to working precision; the fallback must still be a number
        self._hess_inv_first_row = la.pinvh(hess)[0] if _ill_conditioned(hess) \
            else np.linalg.solve(hess, np.eye(m))[0]
        self._lower = lower

        self._q_from_r_sum = self._q_from_r.sum(axis=1)  # a reference held over P
        # OSQP works on H / s and q / s (same minimiser): its tolerances and step
        # sizes are tuned for data of order one, and it refuses huge entries.
        # s is a power of two (exact) and 1 for a Hessian already of moderate size,
        # so the shipped tuning solves bit for bit as before.
        self.qp_scale = _qp_scale(hess)
        self._solver = _QpSolver(hess / self.qp_scale, lower, self.u_min, self.u_max, params)
        self._bounds_lower = np.empty(m)
        self._bounds_upper = np.empty(m)
        self.fallbacks = 0
        self.reset()

    # -- state --------------------------------------------------------------
    def reset(self, u_prev: float = 0.0, measured_output: float | None = None) -> None:
        """Start from steady state at input ``u_prev`` [N m]; with ``measured_output``
        (in the MPC's output unit) the disturbance state absorbs the difference, so a
        hand-over from another controller is bumpless."""
        nx = self._model_a.shape[0]
        x_ss = np.linalg.solve(np.eye(nx) - self._model_a, self._model_b.ravel() * u_prev)
        y_ss = float((self._model_c @ x_ss).item())
        d = 0.0 if measured_output is None else measured_output - y_ss
        self._z_pred = np.concatenate([x_ss, [d]])
        self.u_prev = float(u_prev)

    def shift_input(self, u_new: float) -> None:
        """Continue as if ``u_new`` [N m] had been the input held so far, e.g. when the
        DOB's compensation is dropped or taken back (the law's output then jumps by
        d_hat). The model state moves by the steady-state effect of the change and
        the output-disturbance state takes it up, so the predicted output, and the
        move that holds it, stay where they were: the switch is bumpless and the
        disturbance the DOB was compensating is still compensated."""
        nx = self._model_a.shape[0]
        dx = np.linalg.solve(np.eye(nx) - self._model_a,
                             self._model_b.ravel() * (float(u_new) - self.u_prev))
        self._z_pred[:nx] += dx
        self._z_pred[nx] -= float((self._model_c @ dx).item())
        self.u_prev = float(u_new)

    def output_of(self, deflection: float) -> float:
        """The measured output in the MPC's unit from a deflection [rad]."""
        return deflection * self.output_scale

    def unconstrained_first_move(self, q: np.ndarray) -> float:
        """Closed-form first move du_0 of the QP without constraints."""
        return -float(self._hess_inv_first_row @ q)

    def linear_cost(self, z: np.ndarray, reference) -> np.ndarray:
        """q of the QP; ``reference`` in the output unit, a scalar (held over the
        horizon) or the P future values."""
        ref_term = self._q_from_r_sum * reference if np.ndim(reference) == 0 \
            else self._q_from_r @ reference
        return self._q_from_z @ z + self._q_from_u * self.u_prev + ref_term

    def track(self, deflection: float, u_applied: float) -> None:
        """Keep the estimator current while another law drives the plant: update
        with the measurement, then predict with the input that was applied."""
        z = self._z_pred + self.kalman_gain.ravel() * (
            self.output_of(deflection) - float((self.C @ self._z_pred).item()))
        self.u_prev = float(u_applied)
        self._z_pred = self.A @ z + self.B.ravel() * self.u_prev

    # -- the step -----------------------------------------------------------
    def step(self, deflection: float, reference_deflection) -> MpcSolution:
        """One control period.

        deflection : measured theta_d[k] [rad].
        reference_deflection : desired theta_d [rad], a scalar (held over the
            horizon) or an array of the next P samples r[k+1..k+P].
        Returns the move u[k] [N m] to hold over the next period.
        """
        y = self.output_of(deflection)
        innovation = y - float((self.C @ self._z_pred).item())
        z = self._z_pred + self.kalman_gain.ravel() * innovation
        if np.ndim(reference_deflection) == 0:
            ref = float(reference_deflection) * self.output_scale
        else:
            ref = np.asarray(reference_deflection, dtype=float) * self.output_scale
            if ref.shape != (self.horizon,):
                raise ValueError(f"reference preview must have {self.horizon} samples")
        q = self.linear_cost(z, ref)

        self._bounds_lower.fill(self.u_min - self.u_prev)
        self._bounds_upper.fill(self.u_max - self.u_prev)
        t0 = time.perf_counter()
        first, status, iterations = self._solver.solve(q / self.qp_scale, self._bounds_lower,
                                                       self._bounds_upper)
        solve_us = (time.perf_counter() - t0) * 1e6
        solved = status in _OSQP_OK and math.isfinite(first)
        if solved:
            du = first
        else:
            # Counted fallback: the unconstrained optimum, clipped to the limits.
            self.fallbacks += 1
            du = self.unconstrained_first_move(q)
            if not math.isfinite(du):  # never a NaN into u_prev and the estimator
                du = 0.0
        u = min(max(self.u_prev + du, self.u_min), self.u_max)
        self.u_prev = u
        self._z_pred = self.A @ z + self.B.ravel() * u
        return MpcSolution(u=u, solved=solved, iterations=iterations, solve_time_us=solve_us)


def _kalman_gain(a, b, c, params: MpcParams) -> np.ndarray:
    """Steady-state Kalman gain of the augmented model z = [x; d].

    The process noise on the model states enters where the model is driven, at
    its input (variance ``estimator_state_variance`` [N^2 m^2] times B B^T): a
    noise of the same size on every state of a canonical realisation would
    weigh states that differ by ten orders of magnitude alike, and the Riccati
    equation has no reliable solution then.
    """
    nx = a.shape[0] - 1
    bx = b[:nx]
    q = np.zeros_like(a)
    q[:nx, :nx] = params.estimator_state_variance * (bx @ bx.T)
    q[nx, nx] = params.estimator_disturbance_variance
    r = np.array([[params.estimator_measurement_variance]])
    try:
        cov = la.solve_discrete_are(a.T, c.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"MPC estimator: no steady-state Kalman filter for these "
                         f"'mpc.estimator_*' variances ({err})") from None
    gain = cov @ c.T / (c @ cov @ c.T + r)
    if not np.all(np.isfinite(gain)):
        raise ValueError("MPC estimator: the Kalman gain is not finite for these "
                         "'mpc.estimator_*' variances")
    return gain


def _ill_conditioned(matrix: np.ndarray) -> bool:
    return not np.linalg.cond(matrix) < 1e12


def _qp_scale(hessian: np.ndarray) -> float:
    """A power of two near the Hessian's largest diagonal entry, or 1 when that
    entry lies within [2^-40, 2^40] already.

    Scaling divides OSQP's dual residual by the scale while its tolerances stay
    put, so a scaled QP is solved less exactly in the original units: with the
    error weighed in N m (Hessian ~2e8) a window of [2^-10, 2^10] cost the chirp
    cross-check its 1e-3 agreement (2e-2). Only what OSQP cannot take is scaled."""
    top = float(np.max(np.abs(np.diag(hessian))))
    if not (math.isfinite(top) and top > 0.0):
        raise ValueError("MPC: the QP Hessian is not finite and positive; check the weights")
    if 2.0 ** -40 <= top <= 2.0 ** 40:
        return 1.0
    return 2.0 ** round(math.log2(top))


class _QpSolver:
    """OSQP behind the one call the 1 kHz loop needs.

    The public ``OSQP.solve()`` rebuilds a results namespace and a derivative
    cache on every call, about as long as the solve itself here; the extension
    object it wraps (``OSQP._solver``, osqp 1.x) solves the same problem without
    them. Where that object is missing (another osqp version) the public API
    is used: same result, slower.
    """

    def __init__(self, hessian, constraints, u_min, u_max, params: MpcParams):
        m = hessian.shape[0]
        self._osqp = osqp.OSQP()
        self._osqp.setup(P=sparse.triu(sparse.csc_matrix(hessian), format="csc"),
                         q=np.zeros(m), A=sparse.csc_matrix(constraints),
                         l=np.full(m, u_min), u=np.full(m, u_max),
                         eps_abs=params.osqp_eps_abs, eps_rel=params.osqp_eps_rel,
                         max_iter=params.osqp_max_iter, warm_starting=True,
                         polishing=False, verbose=False)
        ext = getattr(self._osqp, "_solver", None)
        self._ext = ext if all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info",
                                                          "solution")) else None

    def solve(self, q, lower, upper) -> tuple[float, int, int]:
        """(first decision variable, OSQP status value, iterations)."""
        if self._ext is not None:
            self._ext.update_data_vec(q=q, l=lower, u=upper)
            self._ext.solve()
            info = self._ext.info
            return float(self._ext.solution.x[0]), info.status_val, info.iter
        self._osqp.update(q=q, l=lower, u=upper)
        res = self._osqp.solve(raise_error=False)
        x0 = float(res.x[0]) if res.x is not None else math.nan
        return x0, res.info.status_val, res.info.iter
