"""``ModelPredictiveController.step`` over the lanes of one MPC (one ``cfg.mpc``).

The MPC's own matrices: its Kalman gain, one-period model and condensed QP
(``condensed_law``). Every ``periods_per_sample`` periods each lane measures,
updates its estimate and solves: with no input limit in the way of its planned
moves, the QP's optimum is the unconstrained one, ``-H^-1 q``; a lane whose
planned absolute moves leave the limits gets the exact constrained optimum
(``sea_sim.batch.qp``). In between, each lane holds its move and its estimator
predicts one period with it, as the scalar MPC does.
"""
from __future__ import annotations

import numpy as np

from sea_control.mpc import ModelPredictiveController
from sea_sim.batch.qp import solve_limited

__all__ = ["BatchMpc"]

_max, _min = np.maximum.reduce, np.minimum.reduce   # without ndarray.max's Python layer


class BatchMpc:
    """Parameters
    ----------
    mpc : ModelPredictiveController
        The lanes' MPC (a ``ForceController``'s ``.mpc``; its ``u_prev`` is used as
        scratch by the exact solver).
    lanes : int
    previews : bool
        Whether the MPC previews the reference (``mpc.reference_preview``).
    """

    def __init__(self, mpc: ModelPredictiveController, lanes: int, previews: bool):
        self.mpc = mpc
        law = mpc.condensed_law()
        self.law = law
        self.q_z_t = law["q_from_z"].T                  # (nz, M)
        self.q_u = law["q_from_u"]                      # (M,)
        self.q_r_t = law["q_from_r"].T                  # (P, M)
        self.q_r_sum = law["q_from_r"].sum(axis=1)      # (M,)
        self.h_inv_t = law["hessian_inverse"].T         # (M, M)
        self.gain = mpc.kalman_gain.ravel()
        self.c = mpc.C.ravel()
        self.a1_t = mpc.A_period.T
        self.b1 = mpc.B_period.ravel()
        self.scale = mpc.output_scale
        self.every = mpc.periods_per_sample
        self.offsets = mpc.preview_offsets()
        self.previews = previews
        self.u_min, self.u_max = mpc.u_min, mpc.u_max
        self.z_pred = np.zeros((lanes, mpc.A.shape[0]))
        self.u = np.zeros(lanes)
        self.fixed = np.zeros((lanes, mpc.moves), dtype=np.int8)  # warm starts of the exact QP
        self.limit_solves = np.zeros(lanes, dtype=int)

    def step(self, k: int, deflection: np.ndarray, reference, alive: np.ndarray) -> np.ndarray:
        """Period k: theta_d[k] [rad] per lane and the reference in deflection [rad]
        (per lane, or (L, P) previewed at ``offsets``) -> u_c [N m] per lane."""
        if k % self.every:
            self.z_pred = self.z_pred @ self.a1_t + self.b1 * self.u[:, None]
            return self.u
        y = deflection * self.scale
        z = self.z_pred + self.gain * (y - self.z_pred @ self.c)[:, None]
        if self.previews:
            ref_term = (reference * self.scale) @ self.q_r_t
        else:
            ref_term = self.q_r_sum * (reference * self.scale)[:, None]
        u_prev = self.u
        q = z @ self.q_z_t + self.q_u * u_prev[:, None] + ref_term
        plan = -(q @ self.h_inv_t)
        du = plan[:, 0]
        absolute = u_prev[:, None] + plan.cumsum(axis=1)
        # every lane's planned moves inside the limits (the usual case): no lane to test
        # one by one (NaN fails the test and is tested: a stopped lane is not solved)
        if not (_max(absolute, axis=None) <= self.u_max
                and _min(absolute, axis=None) >= self.u_min):
            blocked = alive & ((_max(absolute, axis=1) > self.u_max)
                               | (_min(absolute, axis=1) < self.u_min))
            if blocked.any():
                rows = np.flatnonzero(blocked)
                du = du.copy()
                du[rows], self.fixed[rows] = solve_limited(self.mpc, self.law, q[rows],
                                                           u_prev[rows], self.fixed[rows])
                self.limit_solves += blocked
        self.u = np.minimum(np.maximum(u_prev + du, self.u_min), self.u_max)
        self.z_pred = z @ self.a1_t + self.b1 * self.u[:, None]
        return self.u

    def clear(self, lanes: np.ndarray) -> None:
        self.z_pred[lanes] = 0.0
        self.u = np.where(lanes, 0.0, self.u)
