"""Linear offset-free MPC on the nominal plant (Section II-B, eq. 6-11), solved by OSQP.

Model: P_n discretised with zero-order hold at the MPC's own sample time
``mpc.sample_time_s`` (n control periods; n = 1 by default), output either the
deflection [rad] or the spring torque K theta_d [N m] (``output_unit``).
Offset-free as MATLAB's MPC Toolbox is by default: an integrated-white-noise
output disturbance d is appended (y = C x + d, d+ = d + w, the d(t) of eq. 11),
and a steady-state Kalman filter estimates [x; d] from the measured output.

QP (condensed, decision variables the M moves dU, one per MPC sample):

    min  sum_{j=1..P} We (y[k+j] - r[k+j])^2 + sum_{j=0..M-1} Wu v[k+j]^2
    s.t. u_L <= u[k+j] <= u_H,  j = 0..M-1   (u held after M, so this bounds all)

with v = du (``input_weight_on: delta_u``, MATLAB's rate weight) or v = u (eq. 6
read literally). Hessian and constraint matrix are built once; each solve only
q, l and u change, and OSQP warm-starts from the previous solution. When OSQP
fails or hits its cap, the same QP is solved exactly by a primal active-set
method on the box of the absolute moves (``solve_box_qp``): the fallback is the
constrained optimum, not a clipped unconstrained move.

Rates: ``step`` is called every control period. Every n periods the MPC measures,
solves and starts holding its first move (a zero-order hold, as its model
assumes); in between it holds that move. The estimator predicts every period
with the one-period model and the input that was applied, so a law switch or a
hand-over at any period finds it current; with a held input n one-period
predictions are the n-period model's one.
"""
from __future__ import annotations

import functools
import math
import time
import types
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg as la
import scipy.sparse as sparse

from sea_control.nominal_model import NominalPlant
from sea_control.params import MpcParams, whole_periods

__all__ = ["ModelPredictiveController", "MpcSolution", "preview_periods", "solve_box_qp"]

_OSQP_OK = {osqp.SolverStatus.OSQP_SOLVED}
_NO_PLAN = np.zeros(0)


@dataclass
class MpcSolution:
    """What one MPC step produced."""
    u: float             # motor torque u_c [N m]
    solved: bool         # False: OSQP failed or hit its cap; u is the exact fallback's
    iterations: int
    solve_time_us: float
    new_move: bool = True  # False: a period between solves, the last move held


def periods_per_sample(params: MpcParams, dt: float) -> int:
    """n, the control periods per MPC sample; a ValueError when not a whole number."""
    n = whole_periods(params.sample_time_s, dt)
    if n is None:
        raise ValueError(f"mpc.sample_time_s = {params.sample_time_s!r} s is not a whole "
                         f"number of control periods of {dt!r} s")
    return n


def preview_periods(params: MpcParams, dt: float) -> np.ndarray:
    """How many control periods ahead each previewed reference sample lies: n, 2n, ..,
    P n (the MPC's prediction instants); the preview is r at these offsets."""
    return periods_per_sample(params, dt) * np.arange(1, params.prediction_horizon + 1)


@functools.lru_cache(maxsize=16)
def _design(num: tuple, den: tuple, params: MpcParams, dt: float, output_scale: float) -> dict:
    """What ``ModelPredictiveController.__init__`` derives from the nominal model P_n
    (``num``, ``den``), ``params``, the control period ``dt`` [s] and the output
    scale: the augmented models, the Kalman gain, the prediction and cost matrices
    and the QP's scale, as {attribute: value}. Its arrays are read-only: they are
    shared by every controller built from the same values."""
    nominal = NominalPlant(num=np.array(num), den=np.array(den))
    p, m = params.prediction_horizon, params.control_horizon
    n = periods_per_sample(params, dt)
    d = types.SimpleNamespace(sample_time=n * dt, output_scale=output_scale)
    # augmented models z = [x; d]: A, B at the MPC's sample time (prediction,
    # Kalman gain), A_period, B_period over one control period (the estimator's
    # prediction every period); the same object when n = 1
    a, b, c, _ = nominal.discrete_state_space(d.sample_time)
    c = c * d.output_scale
    nx = a.shape[0]
    d.A = la.block_diag(a, np.eye(1))
    d.B = np.vstack([b, np.zeros((1, 1))])
    d.C = np.hstack([c, np.ones((1, 1))])
    if n == 1:
        a1, b1 = a, b
        d.A_period, d.B_period = d.A, d.B
    else:
        a1, b1, _, _ = nominal.discrete_state_space(dt)
        d.A_period = la.block_diag(a1, np.eye(1))
        d.B_period = np.vstack([b1, np.zeros((1, 1))])
    d._b_period = d.B_period.ravel()
    d._model_a, d._model_b, d._model_c = a1, b1, c
    nz = nx + 1

    d.kalman_gain = _kalman_gain(d.A, d.B, d.C, params)  # (nz, 1)

    # Y = Psi z + Gamma U over j = 1..P; U = 1 u_prev + T dU
    psi = np.zeros((p, nz))
    markov = np.zeros(p)  # C A^i B
    power = np.eye(nz)
    for i in range(p):
        markov[i] = (d.C @ power @ d.B).item()
        power = d.A @ power
        psi[i] = (d.C @ power).ravel()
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
    d._q_from_z = 2.0 * we * g.T @ psi
    d._q_from_u = 2.0 * we * g.T @ gamma.sum(axis=1)
    d._q_from_r = -2.0 * we * g.T
    if params.input_weight_on == "delta_u":
        hess += 2.0 * wu * np.eye(m)
    else:
        hess += 2.0 * wu * lower.T @ lower
        d._q_from_u = d._q_from_u + 2.0 * wu * lower.T @ np.ones(m)
    d.hessian = hess
    # pinv, not solve: with W_u = 0 and a long horizon the Hessian can be
    # singular to working precision; the fallback must still be a number
    d._hess_inv_first_row = la.pinvh(hess)[0] if _ill_conditioned(hess) \
        else np.linalg.solve(hess, np.eye(m))[0]
    d._lower = lower
    # the exact fallback works on the absolute moves U = u_prev + L dU, whose
    # constraints are a box: H_U = D^T H D with D = L^-1 (first differences)
    diff = np.linalg.inv(lower)
    d._box_hessian = diff.T @ hess @ diff
    d._box_from_q = diff.T
    d._box_from_u = -diff.T @ hess[:, 0]  # D 1 u_prev = e_0 u_prev
    d.box_iteration_budget = 4 * m + 10

    d._q_from_r_sum = d._q_from_r.sum(axis=1)  # a reference held over P
    # OSQP works on H / s and q / s (same minimiser): its tolerances and step
    # sizes are tuned for data of order one, and it refuses huge entries.
    # s is a power of two (exact) and 1 for a Hessian already of moderate size,
    # so the shipped tuning solves bit for bit as before.
    d.qp_scale = _qp_scale(hess)
    out = vars(d)
    del out["sample_time"], out["output_scale"]   # the controller sets these itself
    for value in out.values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return out


class ModelPredictiveController:
    """Parameters
    ----------
    nominal : NominalPlant
    params : MpcParams
    dt : float
        Control period [s]; the MPC runs every ``params.sample_time_s`` (a whole
        number of these).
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
        self.periods_per_sample = n = periods_per_sample(params, dt)
        self.sample_time = n * dt
        self.horizon, self.moves = p, m
        self.u_min, self.u_max = -torque_limit, torque_limit
        self.output_scale = spring_stiffness if params.output_unit == "nm" else 1.0

        # the matrices, a pure function of the model, the weights and the rates, are
        # designed once per such set and shared read-only: a run-time change of
        # another law's gains rebuilds this law (its state, its QP) from them
        for name, value in _design(tuple(nominal.num.tolist()), tuple(nominal.den.tolist()),
                                   params, float(dt), float(self.output_scale)).items():
            setattr(self, name, value)
        self._solver = _QpSolver(self.hessian / self.qp_scale, self._lower, self.u_min,
                                 self.u_max, params)
        self._bounds_lower = np.empty(m)
        self._bounds_upper = np.empty(m)
        self.fallbacks = 0
        self._countdown = 0  # control periods until the next solve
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
        self._countdown = 0
        self._plan, self._plan_at = _NO_PLAN, 0

    def restart_at(self, measured_output: float, u_prev: float = 0.0) -> None:
        """Start from rest at ``measured_output`` (in the MPC's output unit), as at a
        run's start: the model's state the steady state that has that output, the
        output disturbance zero, and ``u_prev`` [N m] the input held so far (after a
        zero-torque hold: 0). What the estimator had learned of the disturbance
        belongs to before the hold (after a new run, to another run altogether).

        ``reset(u_prev, measured_output)`` puts the whole difference between the
        measurement and the steady state of ``u_prev`` into the output-disturbance
        state, which the estimator moves only slowly: after a hold at zero torque
        with the spring loaded, that is the whole spring torque, and the law would
        track with an offset of several N m for about a second. Here the deflection
        is where the plant has it, in the model's state."""
        nx = self._model_a.shape[0]
        per_unit = np.linalg.solve(np.eye(nx) - self._model_a, self._model_b.ravel())
        gain = float((self._model_c @ per_unit).item())
        self._z_pred = np.concatenate([per_unit * (measured_output / gain), [0.0]])
        self.u_prev = float(u_prev)
        self._countdown = 0
        self._plan, self._plan_at = _NO_PLAN, 0

    def continue_from(self, other: "ModelPredictiveController", u_prev: float) -> bool:
        """Go on from ``other``'s estimate of the plant if ``other`` has the same
        model (the same nominal plant, sample time and output unit; weights,
        horizons and the estimator's variances may differ): its state, disturbance
        estimate and held input, then shifted bumplessly to ``u_prev`` [N m]
        (``shift_input``: the DOB's compensation may differ between the two). The
        first move is solved in the next period. False (nothing changed) if the
        models differ."""
        same = self.periods_per_sample == other.periods_per_sample and \
            self.output_scale == other.output_scale and all(
                np.array_equal(mine, theirs) for mine, theirs in (
                    (self.A_period, other.A_period), (self._b_period, other._b_period),
                    (self.C, other.C), (self._model_a, other._model_a),
                    (self._model_b, other._model_b)))
        if not same:
            return False
        self._z_pred = np.array(other._z_pred, dtype=float)
        self.u_prev = float(other.u_prev)
        self.shift_input(u_prev, solve_next=True)
        return True

    def shift_input(self, u_new: float, solve_next: bool = True) -> None:
        """Continue as if ``u_new`` [N m] had been the input held so far, e.g. when the
        DOB's compensation is dropped or taken back (the law's output then jumps by
        d_hat). The model state moves by the steady-state effect of the change and
        the output-disturbance state takes it up, so the predicted output, and the
        move that holds it, stay where they were: the switch is bumpless and the
        disturbance the DOB was compensating is still compensated.

        ``solve_next``: solve in the next period (the move held so far was another
        law's); False keeps the MPC's own sampling instants, and ``u_new`` is held
        until the next of them (the DOB dropped or taken back: the held move was this
        MPC's, shifted by d_hat). At one period per sample the two are the same."""
        nx = self._model_a.shape[0]
        dx = np.linalg.solve(np.eye(nx) - self._model_a,
                             self._model_b.ravel() * (float(u_new) - self.u_prev))
        self._z_pred[:nx] += dx
        self._z_pred[nx] -= float((self._model_c @ dx).item())
        self.u_prev = float(u_new)
        if solve_next:
            self._countdown = 0
        self._plan, self._plan_at = _NO_PLAN, 0  # the plan was for the input before

    def output_of(self, deflection: float) -> float:
        """The measured output in the MPC's unit from a deflection [rad]."""
        return deflection * self.output_scale

    def unconstrained_first_move(self, q: np.ndarray) -> float:
        """Closed-form first move du_0 of the QP without constraints."""
        return -float(self._hess_inv_first_row @ q)

    def constrained_moves(self, q: np.ndarray, start: np.ndarray | None = None
                          ) -> tuple[np.ndarray, int, bool]:
        """The exact solution dU of the QP with the input limits, from ``q`` and
        ``u_prev``: (moves, active-set iterations, converged). ``start``: a guess of
        which absolute moves sit at a limit (see ``solve_box_qp``)."""
        q_box = self._box_from_q @ q + self._box_from_u * self.u_prev
        u, iterations, ok = solve_box_qp(self._box_hessian, q_box, self.u_min, self.u_max,
                                         self.box_iteration_budget, start)
        return np.diff(u, prepend=self.u_prev), iterations, ok

    def condensed_law(self) -> dict[str, np.ndarray]:
        """The QP's data as arrays, for batched or linear analysis: q = q_from_z z +
        q_from_u u_prev + q_from_r r (r the P previewed samples); the unconstrained
        moves are -hessian_inverse q; the box form is what ``constrained_moves``
        solves."""
        inverse = la.pinvh(self.hessian) if _ill_conditioned(self.hessian) \
            else np.linalg.solve(self.hessian, np.eye(self.moves))
        return {"q_from_z": self._q_from_z.copy(), "q_from_u": self._q_from_u.copy(),
                "q_from_r": self._q_from_r.copy(), "hessian_inverse": inverse,
                # the same QP in the absolute moves U, whose limits are a box:
                # 1/2 U^T box_hessian U + (box_from_q q + box_from_u u_prev)^T U
                "box_hessian": self._box_hessian.copy(), "box_from_q": self._box_from_q.copy(),
                "box_from_u": self._box_from_u.copy()}

    def preview_offsets(self) -> np.ndarray:
        """Control periods ahead of each previewed reference sample (n, 2n, .., P n)."""
        return self.periods_per_sample * np.arange(1, self.horizon + 1)

    def linear_cost(self, z: np.ndarray, reference) -> np.ndarray:
        """q of the QP; ``reference`` in the output unit, a scalar (held over the
        horizon) or the P future values."""
        ref_term = self._q_from_r_sum * reference if np.ndim(reference) == 0 \
            else self._q_from_r @ reference
        return self._q_from_z @ z + self._q_from_u * self.u_prev + ref_term

    def _set_plan(self, u: float, moves: np.ndarray | None) -> None:
        # kept as the solve left it and expanded only when asked for (nobody asks
        # with late_command: hold): the 1 kHz step need not pay for it
        self._plan, self._plan_at = None, 0
        self._plan_from = (u, self.u_prev, moves)

    def planned_inputs(self) -> np.ndarray:
        """u_c [N m] the last solve planned for the control periods after the
        current one, one per period, as far as its M moves reach (u is held after
        them); empty while no plan is current (before the first solve, while
        another law drives the plant). What a plant applies when this period's
        command is late (``safety.late_command: plan``)."""
        if self._plan is None:
            # the M moves the QP chose as inputs per control period from the
            # solve's (each held n periods; the first is u, the one applied);
            # without them (the clipped fallback) u held. Python floats: M values,
            # where numpy's per-call cost would dominate
            u, level, moves = self._plan_from
            absolute = [u]
            if moves is not None:
                steps = moves.tolist()
                level += steps[0]
                for du in steps[1:]:
                    level += du
                    absolute.append(min(max(level, self.u_min), self.u_max))
            self._plan = np.repeat(absolute, self.periods_per_sample)
        return self._plan[self._plan_at + 1:]

    def track(self, deflection: float, u_applied: float) -> None:
        """Keep the estimator current while another law drives the plant (one call
        per control period): update with the measurement at the MPC's sample
        instants, then predict one period with the input that was applied."""
        z = self._z_pred
        if self._countdown == 0:
            z = z + self.kalman_gain.ravel() * (
                self.output_of(deflection) - float((self.C @ z).item()))
            self._countdown = self.periods_per_sample
        self._countdown -= 1
        self.u_prev = float(u_applied)
        self._plan, self._plan_at = _NO_PLAN, 0
        self._z_pred = self.A_period @ z + self._b_period * self.u_prev

    # -- the step -----------------------------------------------------------
    def step(self, deflection: float, reference_deflection) -> MpcSolution:
        """One control period.

        deflection : measured theta_d[k] [rad].
        reference_deflection : desired theta_d [rad], a scalar (held over the
            horizon) or an array of the P samples at ``preview_offsets()``
            periods ahead (r[k+1..k+P] at n = 1). Read only when a solve is due.
        Returns the move u[k] [N m] to hold over the next period: a new one every
        n periods, the last one in between.
        """
        if self._countdown > 0:
            self._countdown -= 1
            self._plan_at += 1
            self._z_pred = self.A_period @ self._z_pred + self._b_period * self.u_prev
            return MpcSolution(u=self.u_prev, solved=True, iterations=0, solve_time_us=0.0,
                               new_move=False)
        self._countdown = self.periods_per_sample - 1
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
        moves = None
        if solved:
            du = first
            moves = self._solver.moves()
        else:
            # Counted fallback: the same QP solved exactly (active set on the box of
            # the absolute moves); the clipped unconstrained move only if even that
            # fails (a non-finite q), and never a NaN into u_prev and the estimator.
            self.fallbacks += 1
            moves, extra, ok = self.constrained_moves(q)
            iterations += extra
            du = float(moves[0]) if ok and math.isfinite(moves[0]) \
                else self.unconstrained_first_move(q)
            if not (ok and np.all(np.isfinite(moves))):
                moves = None
            if not math.isfinite(du):
                du = 0.0
            solve_us = (time.perf_counter() - t0) * 1e6
        u = min(max(self.u_prev + du, self.u_min), self.u_max)
        self._set_plan(u, moves)
        self.u_prev = u
        self._z_pred = self.A_period @ z + self._b_period * u
        return MpcSolution(u=u, solved=solved, iterations=iterations, solve_time_us=solve_us)


def solve_box_qp(hessian: np.ndarray, q: np.ndarray, lower: float, upper: float,
                 max_iter: int, start: np.ndarray | None = None
                 ) -> tuple[np.ndarray, int, bool]:
    """min 1/2 x^T H x + q^T x subject to lower <= x_i <= upper: a primal active-set
    method, exact (to rounding) when it converges.

    Starts from the minimiser with the components of ``start`` fixed (-1 at the
    lower bound, +1 at the upper, 0 free; default: none fixed) clipped to the box,
    the clipped components fixed too; each iteration either steps to the minimiser
    with the fixed set held (stopping at the first bound in the way, which joins
    the set) or, at that minimiser, frees the fixed component whose multiplier has
    the wrong sign. Returns (x, iterations, converged); the cost falls at every
    step, so the number of iterations is small for the 10 moves here (the budget
    is a guard, see ``ModelPredictiveController.box_iteration_budget``). The fixed
    set it ended with is ``solve_box_qp.last_fixed`` (a warm start for the next).
    """
    h = np.asarray(hessian, dtype=float)
    q = np.asarray(q, dtype=float)
    n = q.size
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(q))):
        return np.zeros(n), 0, False
    fixed = np.zeros(n, dtype=np.int8) if start is None else np.array(start, dtype=np.int8)
    scale = max(1.0, float(np.max(np.abs(q))),
                float(np.max(np.abs(h))) * max(abs(lower), abs(upper)))
    tol_x = 1e-12 * max(1.0, abs(lower), abs(upper))
    tol_g = 1e-11 * scale
    # First a few primal-dual active-set steps (each set from the last point's
    # bound violations and multiplier signs): they usually land on the optimal set
    # at once. The primal method below then proves it, or finishes the job from there.
    weight = np.maximum(np.abs(np.diag(h)), 1e-300)
    pdas = min(_PDAS_STEPS, max_iter)
    iteration = 0
    while True:
        x = np.where(fixed < 0, lower, np.where(fixed > 0, upper, 0.0))
        x = _fixed_set_minimiser(h, q, x, fixed == 0)
        iteration += 1
        if iteration > pdas:
            break
        grad = np.where(fixed == 0, 0.0, h @ x + q)
        new = np.where(grad + weight * (lower - x) > 0, -1,
                       np.where(grad + weight * (upper - x) < 0, 1, 0)).astype(np.int8)
        if np.array_equal(new, fixed):
            if (np.all(x >= lower - tol_x) and np.all(x <= upper + tol_x)
                    and np.all(np.where(fixed == -1, grad, np.where(fixed == 1, -grad, 0.0))
                               >= -tol_g)):
                solve_box_qp.last_fixed = fixed  # the optimum: KKT hold
                return np.clip(x, lower, upper), iteration, True
            break
        fixed = new
    x = np.clip(x, lower, upper)
    fixed[(fixed == 0) & (x <= lower)] = -1
    fixed[(fixed == 0) & (x >= upper)] = 1
    for iteration in range(iteration + 1, max_iter + 1):
        free = fixed == 0
        step = _fixed_set_minimiser(h, q, x, free) - x
        if np.max(np.abs(step), initial=0.0) <= tol_x:
            grad = h @ x + q
            multiplier = np.where(fixed == -1, grad, np.where(fixed == 1, -grad, np.inf))
            worst = int(np.argmin(multiplier))
            if not multiplier[worst] < -tol_g:
                solve_box_qp.last_fixed = fixed
                return x, iteration, True
            fixed[worst] = 0
            continue
        alpha, blocking = 1.0, -1
        for i in np.flatnonzero(free & (step != 0.0)):
            bound = upper if step[i] > 0 else lower
            a_i = (bound - x[i]) / step[i]
            if a_i < alpha:
                alpha, blocking = max(a_i, 0.0), int(i)
        x = x + alpha * step
        if blocking >= 0:
            side = 1 if step[blocking] > 0 else -1
            fixed[blocking] = side
            x[blocking] = upper if side > 0 else lower
        np.clip(x, lower, upper, out=x)
    solve_box_qp.last_fixed = fixed
    return x, max_iter, False


solve_box_qp.last_fixed = None
_PDAS_STEPS = 6


def _fixed_set_minimiser(h, q, x, free):
    """x with its free components replaced by the minimiser over them (the others held)."""
    out = x.copy()
    if not free.any():
        return out
    h_ff = h[free][:, free]
    rhs = -(q[free] + h[free][:, ~free] @ x[~free])
    try:
        out[free] = np.linalg.solve(h_ff, rhs)
    except np.linalg.LinAlgError:  # singular (W_u = 0): one minimiser of the line
        out[free] = np.linalg.lstsq(h_ff, rhs, rcond=None)[0]
    if not np.all(np.isfinite(out)):
        out[free] = np.linalg.lstsq(h_ff, rhs, rcond=None)[0]
    return out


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


@functools.cache
def _osqp_algebra() -> dict:
    """OSQP's own default linear-algebra backend, looked up once: without it every
    OSQP() tries to import each backend it knows (a failed import is not cached),
    about 1 ms of a run-time rebuild of the laws. Empty for an osqp without the
    choice."""
    default = getattr(osqp, "default_algebra", None)
    return {"algebra": default()} if default is not None else {}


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
        self._osqp = osqp.OSQP(**_osqp_algebra())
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
            self._x = self._ext.solution.x
            return float(self._x[0]), info.status_val, info.iter
        self._osqp.update(q=q, l=lower, u=upper)
        res = self._osqp.solve(raise_error=False)
        self._x = res.x
        x0 = float(res.x[0]) if res.x is not None else math.nan
        return x0, res.info.status_val, res.info.iter

    def moves(self) -> np.ndarray:
        """Every decision variable of the last solve (a copy)."""
        return np.array(self._x, dtype=float)
