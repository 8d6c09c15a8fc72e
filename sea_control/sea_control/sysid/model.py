"""The grey-box model: five physical parameters -> P_n = theta_d / tau_m of eq. (3).

The free parameters are the fields of ``PlantParams`` named in ``FREE`` (J_m, B_m,
K, J_l, B_l); the gear ratio N and everything else come from a known
``PlantParams``. The transfer function is the stack's own
(``sea_control.nominal_model.NominalPlant``), so the model identified is the one
the DOB, the feedforward and the MPC are built on.

Simulation holds the motor torque over each period (zero-order hold), as the
plant and a real drive do, so on noise-free data from the simulator the fit can
recover the parameters to rounding.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.signal as signal

from sea_control.nominal_model import NominalPlant
from sea_control.params import PlantParams

__all__ = ["FREE", "SYMBOLS", "OUTPUTS", "with_values", "values_of", "numerators", "simulate",
           "simulate_deflection", "discrete_tf", "discrete_tfs",
           "frequency_response", "coefficients_to_params"]

FREE = ("motor_inertia", "motor_damping", "spring_stiffness", "link_inertia", "link_damping")
SYMBOLS = {"motor_inertia": "J_m", "motor_damping": "B_m", "spring_stiffness": "K",
           "link_inertia": "J_l", "link_damping": "B_l"}


def with_values(known: PlantParams, values) -> PlantParams:
    """``known`` with the FREE fields set to ``values`` (in FREE order)."""
    return dataclasses.replace(known, **{n: float(v) for n, v in zip(FREE, values)})


def values_of(p: PlantParams) -> np.ndarray:
    return np.array([getattr(p, n) for n in FREE])


# what a module measures and the model predicts: sea_msgs/ActuatorState's fields
OUTPUTS = ("deflection", "motor_velocity", "link_velocity")


def numerators(p: PlantParams) -> dict[str, np.ndarray]:
    """Numerator in s of each output over the common denominator of
    ``NominalPlant.from_params(p).den`` (descending powers).

    From eq. (1)-(5): theta_d = (J_l s + B_l) / N / den (eq. 3); the link side
    J_l s w_l = K theta_d - B_l w_l gives w_l = K / N / den; and w_m = N (s theta_d
    + w_l) (eq. 4) gives w_m = (J_l s^2 + B_l s + K) / den.
    """
    n, k = p.gear_ratio, p.spring_stiffness
    return {"deflection": np.array([p.link_inertia, p.link_damping]) / n,
            "motor_velocity": np.array([p.link_inertia, p.link_damping, k]),
            "link_velocity": np.array([k / n])}


def _zoh(num: np.ndarray, poles: np.ndarray, dden: np.ndarray, dt: float):
    """ZOH numerator in z of num / prod(s - poles), for distinct non-zero poles."""
    residues = np.polyval(num, poles) / np.polyval(dden, poles)
    zp = np.exp(poles * dt)
    gains = residues / poles * (zp - 1.0)
    num_z = np.zeros(len(poles), dtype=complex)
    for i in range(len(poles)):
        num_z += gains[i] * np.poly(np.delete(zp, i))
    return np.concatenate([[0.0], num_z.real])


def discrete_tfs(p: PlantParams, dt: float, outputs=OUTPUTS) -> tuple[dict, np.ndarray]:
    """({output: num}, den) in z of each output / tau_m, held with a zero-order hold.

    From the partial fractions (distinct poles p_i, residues r_i), each term
    r_i / (s - p_i) held over a period becomes (r_i / p_i)(e^(p_i dt) - 1) /
    (z - e^(p_i dt)): for the deflection the same as
    ``NominalPlant.discrete_state_space`` (a test checks it), at a fraction of the
    cost (the fit simulates the model hundreds of times).
    """
    nominal = NominalPlant.from_params(p)
    lead = nominal.den[0]
    den = nominal.den / lead
    nums = numerators(p)
    poles = np.roots(den)
    gaps = np.abs(poles[:, None] - poles[None, :])
    spread = np.min(gaps[~np.eye(len(poles), dtype=bool)])
    if not spread > 1e-6 * np.max(np.abs(poles)) or np.any(poles == 0):
        # repeated (or zero) poles: the general discretisation
        out = {}
        for name in outputs:
            n_d, d_d, _ = signal.cont2discrete((nums[name] / lead, den), dt, method="zoh")
            out[name] = np.concatenate([np.zeros(len(d_d) - len(n_d[0])), n_d[0]])
        return out, d_d
    dden = np.polyder(den)
    return ({name: _zoh(nums[name] / lead, poles, dden, dt) for name in outputs},
            np.poly(np.exp(poles * dt)).real)


def discrete_tf(p: PlantParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) in z of P_n = theta_d / tau_m held with a zero-order hold."""
    nums, den = discrete_tfs(p, dt, ("deflection",))
    return nums["deflection"], den


def simulate(p: PlantParams, torque_nm: np.ndarray, dt: float,
             outputs=OUTPUTS) -> dict[str, np.ndarray]:
    """Each output at k [rad, rad/s] from rest at k = 0, ``torque_nm[k]`` held over
    [k dt, (k+1) dt). Sample k depends on torques before k only."""
    nums, den = discrete_tfs(p, dt, outputs)
    u = np.asarray(torque_nm, dtype=float)
    return {name: signal.lfilter(nums[name], den, u) for name in outputs}


def simulate_deflection(p: PlantParams, torque_nm: np.ndarray, dt: float) -> np.ndarray:
    """theta_d[k] [rad] from rest (see ``simulate``)."""
    return simulate(p, torque_nm, dt, ("deflection",))["deflection"]


def frequency_response(p: PlantParams, f_hz) -> np.ndarray:
    """P_n(j 2 pi f) [rad/(N m)]."""
    return NominalPlant.from_params(p).frequency_response(2.0 * np.pi * np.asarray(f_hz))


def coefficients_to_params(gear_ratio: float, b1: float, b0: float, a2: float, a1: float,
                           a0: float) -> np.ndarray:
    """Physical (J_m, B_m, K, J_l, B_l) from P_n = (b1 s + b0) / (s^3 + a2 s^2 + a1 s + a0).

    Dividing eq. (3) by J_m J_l gives b1 = 1 / (N J_m), b0 = B_l / (N J_m J_l),
    a2 = B_l / J_l + B_m / J_m, a1 = B_m B_l / (J_m J_l) + K / J_l + K / (N^2 J_m) and
    a0 = K (B_m + B_l / N^2) / (J_m J_l): five coefficients, five parameters, so
    with N known the map is one to one. Solved here in closed form (B_m / J_m held
    at or above 1e-3 B_l / J_l, see below). Raises
    ValueError when the coefficients belong to no physical SEA (a parameter would
    be non-positive).
    """
    n2 = gear_ratio ** 2
    jm = 1.0 / (gear_ratio * b1)
    beta = b0 / b1                     # B_l / J_l
    # B_m / J_m is a small difference of two large numbers (B_m is ~0.3 % of a2 for
    # Table I): noise flips its sign easily. A floor keeps the start physical; the
    # non-linear fits that follow find B_m from the DC gain, where it weighs ~10 %.
    alpha = max(a2 - beta, 1e-3 * abs(beta))   # B_m / J_m
    c1 = a1 - alpha * beta             # K (1 / J_l + 1 / (N^2 J_m))
    mu = 1.0 / (n2 * jm)
    r = a0 / c1                        # (alpha x + beta mu) / (x + mu), x = 1 / J_l
    x = mu * (beta - r) / (r - alpha)
    k = c1 / (x + mu)
    jl = 1.0 / x
    values = np.array([jm, alpha * jm, k, jl, beta * jl])
    if not (np.all(np.isfinite(values)) and np.all(values[[0, 2, 3, 4]] > 0)):
        raise ValueError(f"coefficients give no physical SEA: {dict(zip(FREE, values))}")
    return values
