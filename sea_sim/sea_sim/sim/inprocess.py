"""One scenario under one controller mode, all in this process: the reference run.

The loop is the same sample-by-sample exchange the ROS nodes make (plant state k
-> DOB estimate k -> command k -> plant advances), so a lockstep run through the
nodes must give the same trajectory to rounding.
"""
from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.mpc import preview_periods
from sea_control.params import StackConfig
from sea_control.scenario import Scenario
from sea_control.scoring import RunResult
from sea_sim.sim.plant import SeaPlant

__all__ = ["RunResult", "simulate", "run_closed_loop", "PlantPort", "InProcessPort",
           "build_plant", "reference_preview"]


def build_plant(cfg: StackConfig, scenario: Scenario) -> SeaPlant:
    return SeaPlant.with_variation(cfg.plant, cfg.sample_time_s, scenario.link_inertia_scale,
                                   scenario.link_damping_scale, scenario.gravity,
                                   simulator=cfg.simulator)


def reference_preview(scenario: Scenario, cfg: StackConfig, k: int):
    """The reference in deflection [rad] at the MPC's P prediction instants after
    period k (r[k+1..k+P] when the MPC runs at the control period) when the MPC
    previews the reference, else None."""
    if not cfg.mpc.reference_preview:
        return None
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    return np.array([scenario.reference((k + j) * dt) / k_spring
                     for j in preview_periods(cfg.mpc, dt)])


class PlantPort(Protocol):
    """Where the closed loop meets the plant: the SeaPlant itself, a CAN bus with a
    (simulated) module behind it (sea_sim.sim.can_lockstep.CanPort), or a plant with
    sensor noise and delay (sea_sim.analysis.perturbed.PerturbedPort).

    A port may also have ``true_deflection() -> float``: what is scored when the
    measurement the controllers see is not the truth (noise)."""

    def sample(self) -> tuple[float, float]:
        """Measured theta_d[k] [rad] and the torque applied over [k-1, k) [N m]."""

    def apply(self, k: int, motor_torque: float) -> None:
        """Apply ``motor_torque`` [N m] over [k, k+1)."""


class InProcessPort:
    """The SeaPlant itself."""

    def __init__(self, cfg: StackConfig, scenario: Scenario):
        self.plant, self.scenario = build_plant(cfg, scenario), scenario

    def sample(self) -> tuple[float, float]:
        return self.plant.deflection, self.plant.applied_torque

    def apply(self, k: int, motor_torque: float) -> None:
        self.plant.step(motor_torque, self.scenario.spring_disturbance,
                        self.scenario.link_disturbance)


def run_closed_loop(cfg: StackConfig, scenario: Scenario, mode: str, port: PlantPort,
                    time_steps: bool = False, force_bound_nm: float = math.inf) -> RunResult:
    """Run ``scenario`` under ``mode`` with the plant behind ``port``.

    ``time_steps`` also records each controller step's wall time [us] (DOB + law)
    and the QP solve time [us] (MPC modes). The run stops early, ``diverged``, when
    the scored spring torque K theta_d (K of ``cfg``, theta_d true) is non-finite
    or beyond ``force_bound_nm`` [N m]; the series then end before that sample.
    """
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    n = scenario.steps(dt)
    ctrl = ForceController(cfg, mode)
    dob = DisturbanceObserver.from_params(ctrl.nominal, cfg.dob, dt)
    rec = np.zeros((6, n))
    step_us = np.zeros(n) if time_steps else np.zeros(0)
    solve_us = np.zeros(n) if time_steps else np.zeros(0)
    saturated = 0
    clock = time.perf_counter
    truth = getattr(port, "true_deflection", None)
    steps, diverged = n, False
    for k in range(n):
        t = k * dt
        deflection, applied_prev = port.sample()
        force = k_spring * (truth() if truth is not None else deflection)
        if not (math.isfinite(force) and abs(force) <= force_bound_nm):
            steps, diverged = k, True
            break
        t0 = clock()
        d_hat = dob.step(deflection, applied_prev)
        tau_ref = scenario.reference(t)
        out = ctrl.step(tau_ref / k_spring, deflection, d_hat,
                        reference_preview(scenario, cfg, k))
        if time_steps:
            step_us[k] = (clock() - t0) * 1e6
            solve_us[k] = out.solve_time_us
        saturated += out.saturated
        rec[:, k] = (t, tau_ref, force, out.motor_torque, out.controller_output, d_hat)
        port.apply(k, out.motor_torque)
    return RunResult(scenario.name, mode, *rec[:, :steps], fallbacks=ctrl.mpc.fallbacks,
                     saturated_steps=saturated, step_time_us=step_us[:steps],
                     solve_time_us=solve_us[:steps], diverged=diverged)


def simulate(cfg: StackConfig, scenario: Scenario, mode: str, time_steps: bool = False) -> RunResult:
    """Run ``scenario`` under ``mode`` on the simulated SEA (see run_closed_loop)."""
    return run_closed_loop(cfg, scenario, mode, InProcessPort(cfg, scenario), time_steps)
