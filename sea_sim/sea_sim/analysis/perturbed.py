"""One closed-loop run of the core with a perturbed plant, sensor noise and delay.

The sweep and the tuner need more than ``simulate``'s nominal plant: plant
parameters beyond J_l / B_l, noise on the measured deflection, an extra sample
of command delay, a reference that is not a scenario signal (a chirp), and an
early stop when a run diverges.
``run`` is the core's closed loop (``sea_sim.sim.inprocess.run_closed_loop``) with
the plant behind a ``PerturbedPort``, so with ``Perturbation()`` it reproduces
``simulate`` exactly (a test checks it).

What is scored: the RMS of tau_ref - K_nom theta_d, theta_d the true
(noise-free) deflection and K_nom the nominal stiffness, i.e. the force the
controller regulates as a perfect sensor would report it. With K varied, the
physical spring torque K theta_d differs from it by the calibration factor
K / K_nom, which no controller can see and which is not scored.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sea_control.params import PlantParams, StackConfig
from sea_control.scenario import Scenario
from sea_control.scoring import rms_tracking_error
from sea_sim.sim.inprocess import run_closed_loop
from sea_sim.sim.plant import SeaPlant

__all__ = ["Perturbation", "LoopResult", "Chirp", "run", "deflection_noise", "PerturbedPort"]


@dataclass(frozen=True)
class Perturbation:
    """How the simulated plant and its sensor differ from the nominal model.

    Scales multiply the nominal value (and a scenario's own J_l / B_l scale);
    the controllers always keep the nominal model.

    Attributes
    ----------
    link_inertia_scale, link_damping_scale : float
        J_l, B_l.
    spring_stiffness_scale : float
        K.
    motor_inertia_scale : float
        J_m.
    motor_damping_scale : float
        B_m: the motor and gear viscous friction, reflected to the motor.
    deflection_noise_std_rad : float
        Standard deviation of white Gaussian noise added to every deflection
        sample the DOB and the controller read [rad] (0.1 N m of force noise at
        K = 5000 N m/rad is 2e-5 rad).
    extra_delay_samples : int
        Samples between a command and the plant applying it, on top of the one
        the loop has by construction (what separate nodes add).
    noise_seed : int
        Seed of the noise sequence (same seed, same noise for every mode).
    """
    link_inertia_scale: float = 1.0
    link_damping_scale: float = 1.0
    spring_stiffness_scale: float = 1.0
    motor_inertia_scale: float = 1.0
    motor_damping_scale: float = 1.0
    deflection_noise_std_rad: float = 0.0
    extra_delay_samples: int = 0
    noise_seed: int = 0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_scale") and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} = {value!r} must be a positive number")
        if not self.deflection_noise_std_rad >= 0:
            raise ValueError("deflection_noise_std_rad must be >= 0")
        if int(self.extra_delay_samples) != self.extra_delay_samples \
                or self.extra_delay_samples < 0:
            raise ValueError("extra_delay_samples must be a non-negative integer")

    def plant_params(self, nominal: PlantParams, scenario: Scenario | None = None) -> PlantParams:
        """The simulated plant's parameters (scenario scales times these)."""
        jl = scenario.link_inertia_scale if scenario is not None else 1.0
        bl = scenario.link_damping_scale if scenario is not None else 1.0
        return dataclasses.replace(
            nominal,
            link_inertia=nominal.link_inertia * jl * self.link_inertia_scale,
            link_damping=nominal.link_damping * bl * self.link_damping_scale,
            spring_stiffness=nominal.spring_stiffness * self.spring_stiffness_scale,
            motor_inertia=nominal.motor_inertia * self.motor_inertia_scale,
            motor_damping=nominal.motor_damping * self.motor_damping_scale)


@dataclass(frozen=True)
class Chirp:
    """Linear chirp A sin(2 pi (f0 u + (f1 - f0) u^2 / (2 T))), u = t - start_s, for
    0 <= u < T, else 0.

    A reference signal [N m] of time [s] (a scenario's ``reference`` slot). The
    zero lead-in ``start_s`` lets a previewing MPC see the chirp coming, as it
    would in the middle of a long record.
    """
    amplitude_nm: float
    f0_hz: float
    f1_hz: float
    sweep_s: float
    start_s: float = 0.0

    def __call__(self, t: float) -> float:
        t = t - self.start_s
        if not 0.0 <= t < self.sweep_s:
            return 0.0
        rate = (self.f1_hz - self.f0_hz) / self.sweep_s
        return self.amplitude_nm * math.sin(2.0 * math.pi * (self.f0_hz * t + 0.5 * rate * t * t))


@dataclass
class LoopResult:
    """Outcome of one ``run``.

    rms_error : RMS of tau_ref - K_nom theta_d over the samples run [N m].
    max_abs_force : largest |K_nom theta_d| seen [N m].
    diverged : stopped early: non-finite state or |force| above ``force_bound_nm``.
    steps : samples run (all of them unless diverged).
    fallbacks : MPC QP fallbacks.
    reference_torque, spring_torque, motor_torque : series [N m] when ``record``.
    """
    rms_error: float
    max_abs_force: float
    diverged: bool
    steps: int
    fallbacks: int
    reference_torque: np.ndarray | None = None
    spring_torque: np.ndarray | None = None
    motor_torque: np.ndarray | None = None


def deflection_noise(perturbation: Perturbation, samples: int) -> np.ndarray:
    """The noise [rad] added to each of ``samples`` deflection samples: seeded by
    ``noise_seed``, so every mode (and the batched engine) sees the same."""
    if not perturbation.deflection_noise_std_rad > 0:
        return np.zeros(samples)
    return np.random.default_rng(perturbation.noise_seed).normal(
        0.0, perturbation.deflection_noise_std_rad, samples)


class PerturbedPort:
    """The perturbed SeaPlant behind the closed loop's plant port: noise on the
    deflection the DOB and controller read, and ``extra_delay_samples`` of
    command delay (the plant holds zero torque until the first command arrives)."""

    def __init__(self, cfg: StackConfig, scenario: Scenario, perturbation: Perturbation):
        self.plant = SeaPlant(perturbation.plant_params(cfg.plant, scenario), cfg.sample_time_s,
                              scenario.gravity, simulator=cfg.simulator)
        self.scenario = scenario
        self._noise = deflection_noise(perturbation, scenario.steps(cfg.sample_time_s))
        self._pending = deque([0.0] * perturbation.extra_delay_samples)
        self._k = 0

    def sample(self) -> tuple[float, float]:
        return self.plant.deflection + self._noise[self._k], self.plant.applied_torque

    def true_deflection(self) -> float:
        return self.plant.deflection

    def apply(self, k: int, motor_torque: float) -> None:
        self._pending.append(motor_torque)
        self.plant.step(self._pending.popleft(), self.scenario.spring_disturbance,
                        self.scenario.link_disturbance)
        self._k += 1


def run(cfg: StackConfig, scenario: Scenario, mode: str,
        perturbation: Perturbation = Perturbation(), *, force_bound_nm: float = math.inf,
        record: bool = False) -> LoopResult:
    """Run ``scenario`` under ``mode`` on the perturbed plant (the core's closed loop,
    ``sea_sim.sim.inprocess.run_closed_loop``, with a ``PerturbedPort``).

    Parameters
    ----------
    cfg : StackConfig
        Controllers and nominal plant.
    scenario : Scenario
        Reference, disturbances, gravity, duration; its J_l / B_l scales apply.
        Any callable of time can stand in for ``reference`` (e.g. a ``Chirp``).
    mode : str
        One of ``sea_control.force_controller.MODES``.
    perturbation : Perturbation
    force_bound_nm : float
        Stop as diverged once |K_nom theta_d| exceeds this [N m].
    record : bool
        Keep the reference, force and motor-torque series.
    """
    r = run_closed_loop(cfg, scenario, mode, PerturbedPort(cfg, scenario, perturbation),
                        force_bound_nm=force_bound_nm)
    steps = len(r.time_s)
    if r.diverged:
        rms, max_force = math.inf, math.inf
    else:
        rms = rms_tracking_error(r.reference_torque, r.spring_torque) if steps else math.nan
        max_force = float(np.max(np.abs(r.spring_torque))) if steps else 0.0
    return LoopResult(rms, max_force, r.diverged, steps, r.fallbacks,
                      r.reference_torque if record else None,
                      r.spring_torque if record else None,
                      r.motor_torque if record else None)
