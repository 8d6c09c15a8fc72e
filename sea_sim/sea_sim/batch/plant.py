"""``SeaPlant.step`` over lanes, behind the closed loop's port (``PerturbedPort``).

Each lane's plant is a ``SeaPlant`` built as the scalar loop builds it; its ZOH
rows [A_d | B_d], gravity torque and substeps are used as they are. Every
substep multiplies the state and inputs [x, tau, D_s, D_l - g sin(theta_l)] by
the rows, as ``SeaPlant.step`` does; the disturbances are the scenario's signals
at ``SeaPlant.substep_times``. The port part: the controllers read the
deflection plus the lane's seeded noise, the plant applies the command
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
        # rows [A_d | B_d] of every lane, (L, 4, 7): x_next = rows @ [x, tau, D_s, D_l']
        self.rows = np.stack([np.hstack([p._ad, p._bd]) for p in plants])
        self.gravity = np.array([p._gravity_torque for p in plants])
        self.gear = np.array([p.params.gear_ratio for p in plants])
        self.limit = np.array([p.params.motor_torque_limit for p in plants])
        self.spring, self.link = spring, link
        self.scenario = np.asarray(scenario_of_lane)
        self.noise = noise
        self.delay = np.asarray(delay, dtype=int)
        self._queue = np.zeros((lanes, int(self.delay.max(initial=0)) + 1))
        self._lane = np.arange(lanes)
        self.v = np.zeros((lanes, 7))      # [x (4), tau, D_s, D_l - gravity]
        self._prod = np.zeros((lanes, 4, 7))
        self.applied = np.zeros(lanes)

    @property
    def x(self) -> np.ndarray:
        return self.v[:, :4]

    def true_deflection(self) -> np.ndarray:
        """theta_d = theta_m / N - theta_l [rad] per lane, as ``SeaPlant.deflection``."""
        return self.v[:, 0] / self.gear - self.v[:, 2]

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
        v, prod, rows = self.v, self._prod, self.rows
        v[:, 4] = tau
        ds = self.spring[self.scenario, k]
        dl = self.link[self.scenario, k]
        g = self.gravity
        for i in range(self.substeps):
            v[:, 5] = ds[:, i]
            v[:, 6] = dl[:, i] - g * np.sin(v[:, 2])
            np.multiply(rows, v[:, None, :], out=prod)
            np.sum(prod, axis=-1, out=v[:, :4])
        self.applied = tau

    def clear(self, lanes: np.ndarray) -> None:
        """Zero the state of the lanes selected (a stopped lane: no inf, no NaN)."""
        self.v[lanes] = 0.0
        self._queue[lanes] = 0.0
        self.applied = np.where(lanes, 0.0, self.applied)
