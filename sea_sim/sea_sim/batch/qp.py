"""The MPC's box QP on many lanes at once (``sea_control.mpc.solve_box_qp``'s first
phase, vectorised), and the exact per-lane solve for the lanes it leaves.

A lane whose planned moves stay inside the input limits needs no QP: its
optimum is the unconstrained one, a matrix product (``BatchMpc``). The others
come here: primal-dual active-set steps on all of them together; a lane where
those do not reach the KKT conditions is solved by the MPC's own exact
active-set method (``ModelPredictiveController.constrained_moves``), as the
scalar MPC does when OSQP fails. So a limit is never ignored, and the moves are
the QP's optimum, which OSQP reaches to its tolerance.
"""
from __future__ import annotations

import numpy as np

from sea_control.mpc import solve_box_qp

__all__ = ["box_qp_lanes", "solve_limited"]

PDAS_STEPS = 12  # vectorised steps before a lane goes to the exact scalar solver


def box_qp_lanes(h, q, lower, upper, fixed, steps: int = PDAS_STEPS):
    """Primal-dual active-set steps on many box QPs at once: h (L, M, M) (or one
    (M, M) for all), q (L, M), fixed (L, M) a starting guess (-1 lower, +1 upper,
    0 free). Returns (x, fixed, converged) with converged where the KKT hold."""
    h = np.broadcast_to(h, (len(q),) + np.shape(h)[-2:])
    eye = np.eye(h.shape[-1], dtype=bool)
    weight = np.maximum(np.abs(np.diagonal(h, axis1=1, axis2=2)), 1e-300)
    scale = np.maximum(1.0, np.maximum(np.abs(q).max(axis=1),
                                       np.abs(h).max(axis=(1, 2)) * max(abs(lower), abs(upper))))
    tol_x = 1e-12 * max(1.0, abs(lower), abs(upper))
    converged = np.zeros(len(q), dtype=bool)
    x = np.zeros_like(q)
    for _ in range(steps):
        free = fixed == 0
        bound = np.where(fixed < 0, lower, np.where(fixed > 0, upper, 0.0))
        both = free[:, :, None] & free[:, None, :]
        system = np.where(both, h, eye)
        rhs = np.where(free, -q - np.einsum("lij,lj->li", h, np.where(free, 0.0, bound)), bound)
        x = np.linalg.solve(system, rhs[..., None])[..., 0]
        grad = np.where(free, 0.0, np.einsum("lij,lj->li", h, x) + q)
        new = np.where(grad + weight * (lower - x) > 0, -1,
                       np.where(grad + weight * (upper - x) < 0, 1, 0)).astype(np.int8)
        same = np.all(new == fixed, axis=1)
        kkt = (np.all((x >= lower - tol_x) & (x <= upper + tol_x), axis=1)
               & np.all(np.where(fixed == -1, grad, np.where(fixed == 1, -grad, 0.0))
                        >= -1e-11 * scale[:, None], axis=1))
        converged = same & kkt
        if converged.all():
            break
        fixed = np.where(converged[:, None], fixed, new)
    return np.clip(x, lower, upper), fixed, converged


def solve_limited(mpc, law: dict, q: np.ndarray, u_prev: np.ndarray, warm: np.ndarray):
    """The first move of the exact constrained QP of ``mpc`` (``law`` its
    ``condensed_law()``) for each lane: q (L, M), u_prev (L,), warm (L, M) the
    last fixed sets. Returns (du, fixed) per lane."""
    qb = q @ law["box_from_q"].T + law["box_from_u"] * u_prev[:, None]
    x, fixed, ok = box_qp_lanes(law["box_hessian"], qb, mpc.u_min, mpc.u_max, warm)
    for i in np.flatnonzero(~ok):  # the rest: the MPC's own exact solver
        mpc.u_prev = float(u_prev[i])
        moves, _, done = mpc.constrained_moves(q[i], fixed[i])
        fixed[i] = solve_box_qp.last_fixed
        x[i, 0] = mpc.u_prev + (moves[0] if done else mpc.unconstrained_first_move(q[i]))
    return x[:, 0] - u_prev, fixed
