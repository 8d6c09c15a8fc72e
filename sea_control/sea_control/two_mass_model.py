"""The linear two-mass SEA of Fig. 1-2 in state space (eq. 1-5): the physics the
simulated plant integrates and the linear analysis closes its loops around.

States x = [theta_m, omega_m, theta_l, omega_l] (motor angle before the gear, link
angle) [rad, rad/s]:

    J_m dw_m = tau_m - B_m w_m - (K theta_d + D_s) / N
    J_l dw_l = K theta_d + D_s + D_l - B_l w_l
    theta_d  = theta_m / N - theta_l                                   (eq. 4)

D_s acts in the spring (on both sides), D_l on the link (the simulator adds the
link's gravity there). ``NominalPlant`` is the transfer function tau_m -> theta_d
of the same model.
"""
from __future__ import annotations

import numpy as np

from sea_control.params import PlantParams

__all__ = ["continuous_model"]


def continuous_model(p: PlantParams):
    """(A, B) of the linear part; inputs [tau_m, D_s, D_l + gravity] [N m]."""
    n, k = p.gear_ratio, p.spring_stiffness
    jm, bm, jl, bl = p.motor_inertia, p.motor_damping, p.link_inertia, p.link_damping
    a = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-k / (n * n * jm), -bm / jm, k / (n * jm), 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [k / (n * jl), 0.0, -k / jl, -bl / jl],
    ])
    b = np.array([
        [0.0, 0.0, 0.0],
        [1.0 / jm, -1.0 / (n * jm), 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 1.0 / jl, 1.0 / jl],
    ])
    return a, b
