"""Outer-loop laws on the force loop (plain Python, no rclpy): what spring torque to
ask of the inner force law (mpc_dob, ff_pid_dob, ...) each period, from the link's
measured state.

* impedance: a virtual spring and damper on the link,
  tau_ref = K_v (theta_d - theta_l) + D_v (omega_d - omega_l) + tau_ff;
* transparent: tau_ref = 0, so that a person moves the link against nothing but
  the loop's residual (``Impedance.transparent()``).

    law = Impedance(link_angle_rad=0.2, link_velocity_rad_s=0.0,
                    stiffness_nm_per_rad=50.0, damping_nm_s_per_rad=1.0)
    tau_ref = law.spring_torque_nm(link_angle_rad, link_velocity_rad_s)

Limits (``safety.setpoint_max_stiffness_share`` of the spring's stiffness,
``safety.setpoint_max_damping_nm_s_per_rad``) are checked by ``check``: a
virtual stiffness above the physical spring's cannot be rendered passively by an
SEA (Vallery et al., "Compliant actuation of rehabilitation robots", 2008), so
the share stays below 1; the loop's own stability limits are lower
(``sea_control.analysis.impedance``; the shipped values lie inside them on the
nominal plant: docs/ros-host.md, section 5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Impedance", "check"]


@dataclass(frozen=True)
class Impedance:
    """A virtual spring-damper on the link; SI units."""
    link_angle_rad: float = 0.0
    link_velocity_rad_s: float = 0.0
    stiffness_nm_per_rad: float = 0.0
    damping_nm_s_per_rad: float = 0.0
    feedforward_nm: float = 0.0

    @classmethod
    def transparent(cls) -> "Impedance":
        return cls()

    def spring_torque_nm(self, link_angle_rad: float, link_velocity_rad_s: float) -> float:
        """The spring-torque reference [N m] for the link at this angle and velocity."""
        return (self.stiffness_nm_per_rad * (self.link_angle_rad - link_angle_rad)
                + self.damping_nm_s_per_rad * (self.link_velocity_rad_s - link_velocity_rad_s)
                + self.feedforward_nm)


def check(law: Impedance, max_stiffness_nm_per_rad: float,
          max_damping_nm_s_per_rad: float) -> str | None:
    """Why ``law`` cannot be rendered (non-finite, negative or too large a gain), else
    None."""
    values = (law.link_angle_rad, law.link_velocity_rad_s, law.stiffness_nm_per_rad,
              law.damping_nm_s_per_rad, law.feedforward_nm)
    if not all(math.isfinite(v) for v in values):
        return "a non-finite impedance field"
    if not 0.0 <= law.stiffness_nm_per_rad <= max_stiffness_nm_per_rad:
        return (f"stiffness {law.stiffness_nm_per_rad:g} N m/rad outside 0 .. "
                f"{max_stiffness_nm_per_rad:g}")
    if not 0.0 <= law.damping_nm_s_per_rad <= max_damping_nm_s_per_rad:
        return (f"damping {law.damping_nm_s_per_rad:g} N m s/rad outside 0 .. "
                f"{max_damping_nm_s_per_rad:g}")
    return None
