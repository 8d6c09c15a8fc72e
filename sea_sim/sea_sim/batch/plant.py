"""``SeaPlant.step`` over lanes, behind the closed loop's port (``PerturbedPort``).

Each lane's plant is a ``SeaPlant`` built as the scalar loop builds it; its ZOH
matrices A_d, B_d, gravity torque and substeps are used as they are. Every
substep is x+ = A_d x + B_d [tau, D_s, D_l - g sin(theta_l)], as ``SeaPlant.step``
takes it; the disturbances are the scenario's signals at
``SeaPlant.substep_times``. The port part: the controllers read the deflection
plus the lane's seeded noise, the plant applies the command
``extra_delay_samples`` periods late (zero torque before the first arrives), and
what is scored is the true deflection.

One period in a few numpy calls, not a few per substep: unrolled, the n substeps
are linear in u = [x_0, tau, D_s(n), D_l(n)] but for gravity's sin(theta_l) at each
substep start, so the link angles theta_l,0..n-1 and x_n are y = u M + s G with
s_j = sin(theta_l,j) and G strictly lower triangular in its theta_l part (a
substep's gravity moves only the later ones). That is solved by fixed-point
iteration s <- sin(theta_l(s)) from gravity's absence: each iteration makes one
more substep's s exact (n iterations: all of them, and x_n), and the error shrinks
by the norm of G's theta_l part per iteration (~2e-5 for config/sea.yaml's plant:
4 iterations, not 10), so ``_iterations`` stops it once that has reached rounding. The result is the
scalar recursion's to rounding (the sums in another order). An iteration takes the
sines only of the substeps not yet exact (the others' stay bit for bit: G's zeros
are exact) and, but for the last, the product with G's theta_l columns only.
"""
from __future__ import annotations

import math

import numpy as np

from sea_sim.sim.plant import SeaPlant

__all__ = ["BatchPlant", "period_maps"]

THETA_L = 2  # the link angle's index in x


def period_maps(plant: SeaPlant) -> tuple[np.ndarray, np.ndarray]:
    """(M, G) of one control period of ``plant`` with n substeps: for the inputs
    u = [x_0 (4), tau, D_s at substeps 0..n-1, D_l at 0..n-1] and s_j =
    sin(theta_l at substep j), u M + s G = [theta_l at substeps 0..n-1, x_n (4)],
    as the substeps of ``SeaPlant.step`` compute them; M (5 + 2n, n + 4), G (n, n + 4)."""
    n = plant.substeps
    ad, bd = plant._ad, plant._bd
    powers = [np.eye(4)]
    for _ in range(n):
        powers.append(ad @ powers[-1])
    m = np.zeros((5 + 2 * n, n + 4))
    for i in range(n + 1):
        col = slice(i, i + 1) if i < n else slice(n, n + 4)
        pick = (lambda v: v[THETA_L:THETA_L + 1]) if i < n else (lambda v: v)  # noqa: E731
        m[:4, col] = pick(powers[i]).T
        for j in range(i):   # inputs held over substep j reach substep i through A^(i-1-j)
            reach = powers[i - 1 - j] @ bd          # (4, 3): tau, D_s, D_l
            m[4, col] += pick(reach[:, 0])
            m[5 + j, col] = pick(reach[:, 1])
            m[5 + n + j, col] = pick(reach[:, 2])
    return m, -plant._gravity_torque * m[5 + n:]


def _iterations(g: np.ndarray, substeps: int) -> int:
    """Fixed-point iterations (products with G) after which every lane's s is its
    exact one to rounding: the error of s starts at most 2 (a sine) and each
    iteration multiplies it by at most the largest column sum of |G|'s theta_l
    part; never more than n (exact: G is nilpotent there), none without gravity."""
    contraction = float(np.abs(g[:, :, :substeps]).sum(axis=1).max(initial=0.0))
    if contraction == 0.0:
        return 0
    if contraction >= 1.0:
        return substeps
    return min(substeps, math.ceil(math.log(1e-17 / 2.0) / math.log(contraction)))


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
        self.substeps = n = subs.pop()
        lanes = len(plants)
        maps = {}
        for p in plants:
            if id(p) not in maps:
                maps[id(p)] = period_maps(p)
        self.m = np.stack([maps[id(p)][0] for p in plants])   # (L, 5 + 2n, n + 4)
        self.g = np.stack([maps[id(p)][1] for p in plants])   # (L, n, n + 4)
        self.iterations = _iterations(self.g, n)
        self.gear = np.array([p.params.gear_ratio for p in plants])
        self.limit = np.array([p.params.motor_torque_limit for p in plants])
        self.spring, self.link = spring, link
        self.scenario = np.asarray(scenario_of_lane)
        self.one_scenario = bool((self.scenario == self.scenario[0]).all())
        self.noise = noise
        self.delay = np.asarray(delay, dtype=int)
        self.any_delay = bool(self.delay.any())
        self._queue = np.zeros((lanes, int(self.delay.max(initial=0)) + 1))
        self._lane = np.arange(lanes)
        self._u = np.zeros((lanes, 1, 5 + 2 * n))   # the period's inputs, see period_maps
        # views of it and the scratch of a period, made once (a period of a few lanes
        # is a few dozen small numpy calls: each slice made per call would count)
        self._u_x, self._u_tau = self._u[:, 0, :4], self._u[:, 0, 4]
        self._u_spring, self._u_link = self._u[:, 0, 5:5 + n], self._u[:, 0, 5 + n:]
        self._spring0 = spring[self.scenario[0]]   # (n_periods, substeps): one scenario
        self._link0 = link[self.scenario[0]]
        self._neg_limit = -self.limit
        self._free = np.zeros((lanes, 1, n + 4))
        self._y = np.zeros((lanes, 1, n + 4))
        self._s = np.zeros((lanes, 1, n))
        self._free_theta = self._free[..., :n]
        self._theta = np.zeros((lanes, 1, n))
        self._g_theta = np.ascontiguousarray(self.g[..., :n])
        # (theta_l, its sines) of each iteration's substeps not yet settled, as views
        self._sines = [((self._free_theta if i == 0 else self._theta)[..., i:],
                        self._s[..., i:]) for i in range(min(self.iterations, n))]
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
        if not self.any_delay:
            self.step(k, motor_torque)
            return
        q = self._queue
        q[:, 1:] = q[:, :-1]
        q[:, 0] = motor_torque
        self.step(k, q[self._lane, self.delay])

    def step(self, k: int, motor_torque: np.ndarray) -> None:
        """One period holding ``motor_torque`` (L,) clipped to each plant's limit."""
        tau = np.minimum(np.maximum(motor_torque, self._neg_limit), self.limit)  # NaN stays
        self._u_x[...] = self._x
        self._u_tau[...] = tau
        if self.one_scenario:
            self._u_spring[...] = self._spring0[k]
            self._u_link[...] = self._link0[k]
        else:
            self._u_spring[...] = self.spring[self.scenario, k]
            self._u_link[...] = self.link[self.scenario, k]
        free = np.matmul(self._u, self.m, out=self._free)   # (L, 1, n + 4), gravity aside
        y = free
        if self.iterations:
            # y = free + sin(theta_l) G, theta_l from gravity's absence, then from the
            # last iteration's; only the last needs x_n (G's last 4 columns). Iteration i
            # leaves theta_l at substeps 0..i as they stay (G strictly lower triangular
            # there, its zeros exact): their sines are kept, not taken again
            *first, last = self._sines
            for theta, s in first:
                np.sin(theta, out=s)
                np.matmul(self._s, self._g_theta, out=self._theta)
                self._theta += self._free_theta
            theta, s = last
            np.sin(theta, out=s)
            y = np.matmul(self._s, self.g, out=self._y)
            y += free
        # the state read until the next period writes y (the inputs above read it first)
        self._x = y[:, 0, self.substeps:]
        self.applied = tau

    def clear(self, lanes: np.ndarray) -> None:
        """Zero the state of the lanes selected (a stopped lane: no inf, no NaN)."""
        self._x[lanes] = 0.0
        self._queue[lanes] = 0.0
        self.applied = np.where(lanes, 0.0, self.applied)
