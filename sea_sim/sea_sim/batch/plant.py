"""``SeaPlant.step`` over lanes, behind the closed loop's port (``PerturbedPort``).

Each lane's plant is a ``SeaPlant`` built as the scalar loop builds it; its ZOH
matrices A_d, B_d, gravity torque and substeps are used as they are. Every
substep is x+ = A_d x + B_d [tau, D_s, D_l - g sin(theta_l)], as ``SeaPlant.step``
takes it (the sums in another order: equal to rounding); the disturbances are
the scenario's signals at ``SeaPlant.substep_times``. The port part: the
controllers read the deflection plus the lane's seeded noise, the plant applies
the command
``extra_delay_samples`` periods late (zero torque before the first arrives),
and what is scored is the true deflection.
"""
from __future__ import annotations

import numpy as np

from sea_sim.sim.plant import SeaPlant

__all__ = ["BatchPlant"]


class BatchPlant:
    """Parameters
    ----------
    plants : list of SeaPlant
        One per lane (objects may repeat); all with the same substeps.
    spring, link : ndarray (S, n, substeps)
        D_s and D_l [N m] of each scenario at its plant's substep times.
    scenario_of_lane : ndarray of int (L,)
    noise : ndarray (L, n)
        Added to the deflection the controllers read [rad].
    delay : ndarray of int (L,)
        Periods between a command and the plant applying it, beyond the loop's own.
    """

    def __init__(self, plants: list[SeaPlant], spring: np.ndarray, link: np.ndarray,
                 scenario_of_lane: np.ndarray, noise: np.ndarray, delay: np.ndarray):
        subs = {p.substeps for p in plants}
        if len(subs) != 1:
            raise ValueError("the lanes of a batch must share simulator.integration_substeps")
        self.substeps = subs.pop()
        lanes = len(plants)
        ad = np.stack([p._ad for p in plants])                 # (L, 4, 4)
        bd = np.stack([p._bd for p in plants])                 # (L, 4, 3): tau, D_s, D_l
        self.ad_t = np.ascontiguousarray(ad.transpose(0, 2, 1))  # x_next = x @ A_d^T
        self.b_tau, self.b_spring, self.b_link = bd[:, None, :, 0], bd[:, None, :, 1], \
            bd[:, None, :, 2]                                  # (L, 1, 4)
        self.b_gravity = bd[:, :, 2] * np.array([p._gravity_torque for p in plants])[:, None]
        self.gear = np.array([p.params.gear_ratio for p in plants])
        self.limit = np.array([p.params.motor_torque_limit for p in plants])
        self.spring, self.link = spring, link
        self.scenario = np.asarray(scenario_of_lane)
        self.noise = noise
        self.delay = np.asarray(delay, dtype=int)
        self._queue = np.zeros((lanes, int(self.delay.max(initial=0)) + 1))
        self._lane = np.arange(lanes)
        self._x = np.zeros((lanes, 4))
        self.applied = np.zeros(lanes)

    @property
    def x(self) -> np.ndarray:
        """[theta_m, omega_m, theta_l, omega_l] per lane, (L, 4)."""
        return self._x

    def true_deflection(self) -> np.ndarray:
        """theta_d = theta_m / N - theta_l [rad] per lane, as ``SeaPlant.deflection``."""
        return self._x[:, 0] / self.gear - self._x[:, 2]

    def sample(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Measured theta_d[k] [rad] and the torque applied over [k-1, k) [N m]."""
        return self.true_deflection() + self.noise[:, k], self.applied

    def apply(self, k: int, motor_torque: np.ndarray) -> None:
        """Queue ``motor_torque`` (L,) and advance one period with each lane's due one."""
        q = self._queue
        q[:, 1:] = q[:, :-1]
        q[:, 0] = motor_torque
        self.step(k, q[self._lane, self.delay])

    def step(self, k: int, motor_torque: np.ndarray) -> None:
        """One period holding ``motor_torque`` (L,) clipped to each plant's limit."""
        tau = np.clip(motor_torque, -self.limit, self.limit)
        # the inputs held over each substep but gravity's, (L, substeps, 4)
        drive = (self.b_tau * tau[:, None, None]
                 + self.b_spring * self.spring[self.scenario, k][..., None]
                 + self.b_link * self.link[self.scenario, k][..., None])
        x, a_t, b_g = self._x, self.ad_t, self.b_gravity
        for i in range(self.substeps):
            x = np.matmul(x[:, None, :], a_t)[:, 0] + drive[:, i] - b_g * np.sin(x[:, 2:3])
        self._x = x
        self.applied = tau

    def clear(self, lanes: np.ndarray) -> None:
        """Zero the state of the lanes selected (a stopped lane: no inf, no NaN)."""
        self._x[lanes] = 0.0
        self._queue[lanes] = 0.0
        self.applied = np.where(lanes, 0.0, self.applied)
