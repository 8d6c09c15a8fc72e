"""The impedance mode's linear loop: its stability, the passivity of its port, and
the largest virtual stiffness that keeps both.

The loop is what ``sea_control.setpoint`` runs for an impedance setpoint
(``sea_control.impedance``): every control period k, on the link's state at the
period's start,

    tau_ref[k] = tau_ff[k] - K_v theta_l[k] - D_v omega_l[k]      (theta_d = omega_d = 0)
    r[k]       = tau_ref[k] / K_nom                                (K_nom: cfg.plant)

is the reference of the inner force law (each mode's, ``linearize.law_blocks``),
closed around the plant's link side (``linearize.link_plant_block``) with the
command in its own period or ``extra_delay`` periods late. Linear: no slew or
torque limit of the setpoint path, no torque limit, no gravity; an MPC's
unconstrained law with its reference held over the horizon (a setpoint has no
future: ``ForceController.step`` without a preview).

The port is the link as a person holding it feels it: the interaction torque
tau_e [N m] a person (an environment) applies to the link (the plant's ``d_l``),
held over each sample, and the link's mean velocity over the sample, v_l [rad/s]
(``link_plant_block``). The work the person does in sample k is exactly
tau_e[k] v_l[k] T_s, so the energy into the port is E[k] = T_s sum_{j<k} tau_e v_l.
The driving-point impedance is Z(z) = tau_e / v_l = 1 / Y(z), Y the loop's
response from ``d_l`` to ``v_l``.

What ``passivity`` checks: the loop is stable and, on the frequency grid from
``f_min_hz`` up to and including Nyquist 1 / (2 T_s), Re Z(exp(j 2 pi f T_s)) >=
-``tolerance`` [N m s/rad]. For a stable loop that is the discrete positive-real
condition: E[k] >= 0 for every held torque sequence from rest (the port never
gives out more energy than it took in), to within the grid's resolution. Re Z is
the damping the port shows at f (B_l + D_v at low frequency for a loop that
renders its damping). An MPC that solves every n > 1 periods makes the loop
periodic: there the check is on its lifting over a frame (``lti.PeriodicSystem``),
the smallest eigenvalue of the Hermitian part of the lifted Z, up to the frame's
Nyquist 1 / (2 n T_s) (which covers every frequency up to 1 / (2 T_s) through
its aliases); at n = 1 it is Re Z.

``stiffness_limit`` gives, for one D_v, the largest K_v below which every K_v
is stable and passive (a scan, then bisection on the first failure). The physical
bound (Vallery et al., "Compliant actuation of rehabilitation robots", IEEE RAM
2008) is K_v <= K of the spring: an SEA cannot passively render a spring stiffer
than its own; the computed limit says what this loop, with its inner law and
delays, actually leaves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sea_control.analysis.linearize import LawBlocks, close_loop, law_blocks, link_plant_block
from sea_control.analysis.lti import PeriodicSystem, System, delay, static
from sea_control.analysis.margins import frequency_grid
from sea_control.params import PlantParams, StackConfig

__all__ = ["ImpedanceLoop", "PortVerdict", "impedance_loop", "port_real_part", "passivity",
           "judge", "stiffness_limit", "damping_limit", "PASSIVITY_TOLERANCE", "GRID_POINTS",
           "F_MIN_HZ", "SCAN_STEPS"]

PASSIVITY_TOLERANCE = 1e-6   # N m s/rad: Re Z this far below zero still counts as passive
GRID_POINTS = 400            # log-spaced frequencies of the passivity check (and Nyquist)
F_MIN_HZ = 1e-4              # lowest frequency checked [Hz]: a slow integral in the force
                             # law shows as a lagging virtual spring down there
SCAN_STEPS = 24              # log-spaced gains of a limit's scan
INPUTS = ("d_l", "tau_ff", "d_s")
FORCE, VELOCITY = "d_l", "v_l"


@dataclass(frozen=True)
class ImpedanceLoop:
    """One mode's impedance loop around one plant.

    system : inputs (d_l: the interaction torque on the link, tau_ff: the
        impedance's feed-forward, d_s) [N m]; outputs (y [rad], omega_l, v_l
        [rad/s], tau_a [N m], and theta_l [rad] when K_v != 0).
    """
    mode: str
    stiffness_nm_per_rad: float
    damping_nm_s_per_rad: float
    system: System | PeriodicSystem

    @property
    def dt(self) -> float:
        return self.system.dt

    def spectral_radius(self) -> float:
        """Largest |pole| (per sample, for a periodic loop). With K_v = 0 the link
        angle is not a state (``link_plant_block`` without it): its free position is
        no instability."""
        return self.system.spectral_radius()

    def is_stable(self) -> bool:
        return self.system.is_stable()

    def admittance(self, f_hz) -> np.ndarray:
        """Y(z) = v_l / d_l at ``f_hz`` [rad/(N m s)] (a periodic loop's 0th harmonic)."""
        return self.system.freqresp(f_hz, VELOCITY, FORCE)

    def impedance(self, f_hz) -> np.ndarray:
        """Z(z) = d_l / v_l at ``f_hz`` [N m s/rad]: the driving-point impedance."""
        return 1.0 / self.admittance(f_hz)


def impedance_loop(cfg: StackConfig, mode: str, stiffness_nm_per_rad: float,
                   damping_nm_s_per_rad: float, plant: PlantParams | None = None,
                   extra_delay: int = 0, law: LawBlocks | None = None) -> ImpedanceLoop:
    """The linear impedance loop of ``mode`` (module docstring) around ``plant``
    (default: the nominal one; the controllers keep ``cfg.plant``).

    ``law``: ``law_blocks(cfg, mode)`` already built (the costly part: build it once
    for many gains or plants)."""
    dt = cfg.sample_time_s
    law = law or law_blocks(cfg, mode)
    k_nom = cfg.plant.spring_stiffness
    with_angle = stiffness_nm_per_rad != 0.0
    link = ("theta_l",) if with_angle else ()
    gains = ([-stiffness_nm_per_rad / k_nom] if with_angle else []) + \
        [-damping_nm_s_per_rad / k_nom, 1.0 / k_nom]
    outer = [static([gains], link + ("omega_l", "tau_ff"), ("r",))]
    if law.preview:   # a setpoint's reference is held over the MPC's horizon
        g = law.mpc
        outer.append(static([[g.output_scale * float(g.kr.sum())]], ("r",), ("r_mpc",)))
    around = [link_plant_block(plant or cfg.plant, dt, with_angle),
              delay("c", "tau_a", extra_delay),
              static([[1.0]], ("tau_a",), ("tau_phys",))] + outer
    system = close_loop(law, around, INPUTS, ("y", "omega_l", "v_l", "tau_a") + link, dt)
    return ImpedanceLoop(mode, float(stiffness_nm_per_rad), float(damping_nm_s_per_rad), system)


def port_real_part(system: System | PeriodicSystem, f_hz, force: str = FORCE,
                   velocity: str = VELOCITY) -> np.ndarray:
    """Re Z at ``f_hz`` [N m s/rad], Z = force / velocity the port's impedance, from
    ``system``'s response velocity / force. A periodic system: the smallest
    eigenvalue of the Hermitian part of its lifted Z (module docstring); ``f_hz``
    are then frame frequencies, up to 1 / (2 n T_s)."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if system.periods == 1:
        return (1.0 / system.freqresp(f, velocity, force)).real
    z = np.linalg.inv(system.lifted_freqresp(f, velocity, force))
    herm = 0.5 * (z + np.conj(np.swapaxes(z, 1, 2)))
    return np.linalg.eigvalsh(herm)[:, 0]


@dataclass(frozen=True)
class PortVerdict:
    """Stability and passivity of one loop (module docstring: what is checked)."""
    stable: bool
    spectral_radius: float
    passive: bool
    min_real_part_nm_s_per_rad: float | None   # None when unstable (no response)
    at_hz: float | None                        # where the minimum is

    @property
    def ok(self) -> bool:
        return self.stable and self.passive


def passivity(system: System | PeriodicSystem, f_min_hz: float = F_MIN_HZ,
              points: int = GRID_POINTS, tolerance: float = PASSIVITY_TOLERANCE,
              force: str = FORCE, velocity: str = VELOCITY) -> PortVerdict:
    """Is ``system`` stable and its port (``force`` -> ``velocity``) passive? See the
    module docstring for exactly what is checked."""
    radius = system.spectral_radius()
    if not system.is_stable():
        return PortVerdict(False, radius, False, None, None)
    grid = frequency_grid(system.dt * system.periods, points=points, f_min_hz=f_min_hz)
    re = port_real_part(system, grid, force, velocity)
    i = int(np.argmin(re))
    return PortVerdict(True, radius, bool(re[i] >= -tolerance), float(re[i]), float(grid[i]))


def judge(cfg: StackConfig, mode: str, stiffness_nm_per_rad: float,
          damping_nm_s_per_rad: float, plant: PlantParams | None = None,
          extra_delay: int = 0, law: LawBlocks | None = None,
          check_port: bool = True) -> PortVerdict:
    """``passivity`` of ``impedance_loop`` with these gains; ``check_port`` False:
    stability only (passive then False, no frequency response computed)."""
    loop = impedance_loop(cfg, mode, stiffness_nm_per_rad, damping_nm_s_per_rad, plant,
                          extra_delay, law)
    if check_port:
        return passivity(loop.system)
    stable = loop.is_stable()
    return PortVerdict(stable, loop.spectral_radius(), False, None, None)


def _largest(ok, upper: float, smallest: float, steps: int, rel_tol: float) -> float | None:
    """The largest x in [0, ``upper``] with ok on all of [0, x], as far as a scan can
    tell: ok(0) first (None if it fails), then ``steps`` log-spaced values from
    ``smallest`` to ``upper`` in order; the first that fails is bisected against
    the one before to ``rel_tol``. ``upper`` when none fails."""
    if not ok(0.0):
        return None
    lo = 0.0
    for x in np.geomspace(smallest, upper, steps):
        if ok(float(x)):
            lo = float(x)
            continue
        hi = float(x)
        while hi - lo > rel_tol * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo
    return lo


def stiffness_limit(cfg: StackConfig, mode: str, damping_nm_s_per_rad: float,
                    plant: PlantParams | None = None, extra_delay: int = 0,
                    law: LawBlocks | None = None, passive: bool = True,
                    max_share: float = 2.0, steps: int = SCAN_STEPS,
                    rel_tol: float = 1e-3) -> float | None:
    """The largest K_v [N m/rad] such that every K_v in [0, it] is stable (and, with
    ``passive``, passive: ``judge``) with this D_v, searched from 1e-3 K to
    ``max_share`` K (K the nominal spring's). None: K_v = 0 already fails;
    ``max_share`` K: no failure up to there. A scan: a failing island between two
    of its ``steps`` values would be missed."""
    law = law or law_blocks(cfg, mode)
    k_nom = cfg.plant.spring_stiffness

    def ok(k: float) -> bool:
        v = judge(cfg, mode, k, damping_nm_s_per_rad, plant, extra_delay, law,
                  check_port=passive)
        return v.ok if passive else v.stable
    return _largest(ok, max_share * k_nom, 1e-3 * k_nom, steps, rel_tol)


def damping_limit(cfg: StackConfig, mode: str, stiffness_nm_per_rad: float = 0.0,
                  plant: PlantParams | None = None, extra_delay: int = 0,
                  law: LawBlocks | None = None, passive: bool = False,
                  max_damping_nm_s_per_rad: float = 1000.0, steps: int = SCAN_STEPS,
                  rel_tol: float = 1e-3) -> float | None:
    """The largest D_v [N m s/rad] such that every D_v in [0, it] is stable (and,
    with ``passive``, passive) with this K_v; searched from 1e-3 to
    ``max_damping_nm_s_per_rad`` as ``stiffness_limit``."""
    law = law or law_blocks(cfg, mode)

    def ok(d: float) -> bool:
        v = judge(cfg, mode, stiffness_nm_per_rad, d, plant, extra_delay, law,
                  check_port=passive)
        return v.ok if passive else v.stable
    return _largest(ok, max_damping_nm_s_per_rad, 1e-3, steps, rel_tol)
