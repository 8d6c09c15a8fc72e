"""The two-mass SEA of Fig. 1-2, integrated for the simulator (eq. 1-5, 13).

States x = [theta_m, omega_m, theta_l, omega_l] (motor angle before the gear, link
angle) [rad, rad/s]:

    J_m dw_m = tau_m - B_m w_m - (K theta_d + D_s) / N
    J_l dw_l = K theta_d + D_s + D_l - B_l w_l - m_l g (l_l/2) sin(theta_l)
    theta_d  = theta_m / N - theta_l                                   (eq. 4)

D_s acts in the spring (on both sides), D_l on the link; gravity (eq. 13) is a
link torque of a pendulum hanging at theta_l = 0, so it restores. These signs
reproduce eq. (5) exactly; tests check it.

The linear part is ``sea_control.two_mass_model.continuous_model`` (the linear
analysis closes its loops around the same model).

Integration: the linear part is discretised exactly (zero-order hold) for a
substep of T_s / integration_substeps; motor torque is held over the period,
D_l, D_s and gravity are held over each substep.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as la

from sea_control.params import PlantParams, SimulatorParams
from sea_control.two_mass_model import continuous_model

__all__ = ["SeaPlant", "PlantState", "continuous_model"]


@dataclass
class PlantState:
    motor_angle: float      # theta_m [rad]
    motor_velocity: float   # [rad/s]
    link_angle: float       # theta_l [rad]
    link_velocity: float    # [rad/s]
    deflection: float       # theta_d [rad]
    spring_torque: float    # K theta_d [N m]


def _held(disturbance, first_s: float, last_s: float):
    """``disturbance`` (a number or a callable of time [s]) as a number when it
    holds one value from ``first_s`` to ``last_s`` (a Signal says so:
    ``value_if_constant``), else as it came."""
    held = getattr(disturbance, "value_if_constant", None)
    if held is None:
        return disturbance
    value = held(first_s, last_s)
    return disturbance if value is None else value


class SeaPlant:
    """Parameters
    ----------
    params : PlantParams
        The simulated plant (scenario variations already applied).
    dt : float
        Control period [s]; ``step`` advances by this much.
    gravity_on : bool
        Include the link gravity of eq. (13).
    simulator : SimulatorParams
        The link's gravity load and the integration substeps (``cfg.simulator``).
    """

    def __init__(self, params: PlantParams, dt: float, gravity_on: bool = True, *,
                 simulator: SimulatorParams):
        self.params, self.dt, self.simulator = params, dt, simulator
        self.substeps = simulator.integration_substeps
        h = dt / self.substeps
        a, b = continuous_model(params)
        # exact ZOH: expm([[A, B], [0, 0]] h)
        aug = np.zeros((7, 7))
        aug[:4, :4], aug[:4, 4:] = a, b
        e = la.expm(aug * h)
        self._ad, self._bd = e[:4, :4], e[:4, 4:]
        # [A_d | B_d] as rows of floats: a 4-state substep in plain floats costs a
        # fraction of two numpy products of this size
        self._rows = tuple(tuple(float(v) for v in row) for row in e[:4, :])
        self._gravity_torque = (simulator.link_mass * simulator.gravity
                                * simulator.link_length / 2.0 if gravity_on else 0.0)
        self.x = np.zeros(4)
        self.periods = 0   # control periods stepped: the time is periods x dt, not a sum
        self.applied_torque = 0.0

    @classmethod
    def with_variation(cls, nominal: PlantParams, dt: float, link_inertia_scale: float = 1.0,
                       link_damping_scale: float = 1.0, gravity_on: bool = True, *,
                       simulator: SimulatorParams) -> "SeaPlant":
        p = replace(nominal, link_inertia=nominal.link_inertia * link_inertia_scale,
                    link_damping=nominal.link_damping * link_damping_scale)
        return cls(p, dt, gravity_on, simulator=simulator)

    def reset(self) -> None:
        self.x = np.zeros(4)
        self.periods = 0   # control periods stepped: the time is periods x dt, not a sum
        self.applied_torque = 0.0

    @property
    def time(self) -> float:
        """Plant time [s]: k dt after k periods (a running sum of dt drifts below k dt,
        and a disturbance step due at k dt would start a substep late)."""
        return round(self.periods * self.dt, 12)

    def substep_times(self, periods: int) -> np.ndarray:
        """The times [s] ``step`` samples the disturbances at over the first
        ``periods`` control periods of a run, shaped (periods, substeps): substep j
        of the run at j h, rounded as ``step`` rounds it."""
        h = self.dt / self.substeps
        times = np.arange(periods * self.substeps) * h   # (k0 + i) * h, as step forms it
        scaled = times * 1e12
        # np.round is rint(t 1e12) / 1e12: round(t, 12) wherever the product's own
        # rounding cannot carry t 1e12 across a half (nor past exact integers)
        close = (np.abs(scaled - np.floor(scaled) - 0.5) <= np.spacing(scaled)) \
            | (scaled >= 2.0 ** 52)
        out = np.round(times, 12)
        out[close] = [round(t, 12) for t in times[close].tolist()]
        return out.reshape(periods, self.substeps)

    @property
    def deflection(self) -> float:
        return float(self.x[0] / self.params.gear_ratio - self.x[2])

    def state(self) -> PlantState:
        d = self.deflection
        return PlantState(float(self.x[0]), float(self.x[1]), float(self.x[2]), float(self.x[3]),
                          d, self.params.spring_stiffness * d)

    def step(self, motor_torque: float, spring_disturbance=0.0, link_disturbance=0.0) -> None:
        """Advance one control period holding ``motor_torque`` [N m].

        The disturbances [N m] are numbers or callables of time [s], sampled at the
        start of every substep. A non-finite torque is a caller bug: refused here.
        """
        if not math.isfinite(motor_torque):
            raise ValueError(f"non-finite motor torque {motor_torque!r}")
        lim = self.params.motor_torque_limit
        tau = min(max(motor_torque, -lim), lim)
        n, h = self.substeps, self.dt / self.substeps
        k0 = self.periods * n
        g = self._gravity_torque
        (a00, a01, a02, a03, b00, b01, b02), (a10, a11, a12, a13, b10, b11, b12), \
            (a20, a21, a22, a23, b20, b21, b22), (a30, a31, a32, a33, b30, b31, b32) = self._rows
        x0, x1, x2, x3 = (float(v) for v in self.x)
        ds_of, dl_of = spring_disturbance, link_disturbance
        if n > 1:   # a signal that holds one value over the period is read once
            first, last = round(k0 * h, 12), round((k0 + n - 1) * h, 12)
            ds_of, dl_of = _held(ds_of, first, last), _held(dl_of, first, last)
        ds_call, dl_call = callable(ds_of), callable(dl_of)
        ds, dl_held = (None if ds_call else ds_of), (None if dl_call else dl_of)
        for i in range(n):
            if ds_call or dl_call:
                t = round((k0 + i) * h, 12)   # substep k0 + i of the run, not a running sum
                if ds_call:
                    ds = ds_of(t)
                dl = dl_of(t) if dl_call else dl_held
            else:
                dl = dl_held
            if g:
                dl -= g * math.sin(x2)
            x0, x1, x2, x3 = (
                a00 * x0 + a01 * x1 + a02 * x2 + a03 * x3 + b00 * tau + b01 * ds + b02 * dl,
                a10 * x0 + a11 * x1 + a12 * x2 + a13 * x3 + b10 * tau + b11 * ds + b12 * dl,
                a20 * x0 + a21 * x1 + a22 * x2 + a23 * x3 + b20 * tau + b21 * ds + b22 * dl,
                a30 * x0 + a31 * x1 + a32 * x2 + a33 * x3 + b30 * tau + b31 * ds + b32 * dl)
        self.x = np.array((x0, x1, x2, x3))
        self.periods += 1
        self.applied_torque = tau
