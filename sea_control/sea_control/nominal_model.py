"""The nominal plant P_n = theta_d / tau_m of eq. (3), shared by the DOB, FF and MPC."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sea_control.lti_convert import cont2discrete_zoh, freqs, tf2ss
from sea_control.params import PlantParams

__all__ = ["NominalPlant"]


@dataclass(frozen=True)
class NominalPlant:
    """P_n(s) = N^-1 P_m / (1 + K P_l + K N^-2 P_m) with P_m = 1/(J_m s^2 + B_m s) and
    P_l = 1/(J_l s^2 + B_l s), eq. (1)-(3).

    The common factor s of the two-mass model cancels (the link is free, so the
    deflection does not integrate), leaving

        P_n = N^-1 (J_l s + B_l) /
              (s (J_m s + B_m)(J_l s + B_l) + K (J_m s + B_m) + K N^-2 (J_l s + B_l)),

    third order, relative degree 2. Input: motor torque [N m]; output:
    deflection [rad].
    """

    num: np.ndarray  # descending powers of s
    den: np.ndarray

    @classmethod
    def from_params(cls, p: PlantParams) -> "NominalPlant":
        n, k = p.gear_ratio, p.spring_stiffness
        motor = np.array([p.motor_inertia, p.motor_damping])
        link = np.array([p.link_inertia, p.link_damping])
        num = link / n
        den = np.polyadd(np.polymul([1.0, 0.0], np.polymul(motor, link)),
                         np.polyadd(k * motor, k / n**2 * link))
        # P_n(0) = B_l / (N K B_m + K B_l / N): the feedforward and the DOB invert
        # P_n, so a zero (B_l = 0) or non-finite coefficient is refused here
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ValueError("nominal plant: coefficients are not finite")
        if num[-1] == 0.0 or den[-1] == 0.0:
            raise ValueError("nominal plant: P_n(0) is 0 or infinite (link_damping must "
                             "be > 0)")
        return cls(num=num, den=den)

    @property
    def dc_gain(self) -> float:
        """theta_d / tau_m at s = 0 [rad/(N m)]."""
        return float(self.num[-1] / self.den[-1])

    @property
    def relative_degree(self) -> int:
        return len(self.den) - len(self.num)

    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    def zeros(self) -> np.ndarray:
        return np.roots(self.num)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Minimal continuous realisation (A, B, C, D), 3 states."""
        return tf2ss(self.num, self.den)

    def discrete_state_space(self, dt: float):
        """Zero-order-hold discretisation at ``dt`` [s]: exact for a held motor torque."""
        return cont2discrete_zoh(*self.state_space(), dt)

    def frequency_response(self, w_rad_s) -> np.ndarray:
        return freqs(self.num, self.den, np.asarray(w_rad_s, dtype=float))
