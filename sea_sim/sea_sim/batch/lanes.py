"""What one lane of the batched engine is, and the data its lanes share.

A lane is one closed-loop run: a configuration (controllers, nominal plant), a
scenario (reference, disturbances, J_l / B_l scales, gravity), a mode and a
``Perturbation`` of the simulated plant and its sensor: exactly the arguments
of ``sea_sim.analysis.perturbed.run`` (``Perturbation()``: ``simulate``).
Objects that lanes share (controllers, plants, a scenario's sampled signals)
are built once per batch.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController, check_mode
from sea_control.params import StackConfig
from sea_control.scenario import Scenario
from sea_sim.analysis.perturbed import Perturbation
from sea_sim.sim.plant import SeaPlant

__all__ = ["Lane", "Shared"]


@dataclass(frozen=True)
class Lane:
    cfg: StackConfig
    scenario: Scenario
    mode: str
    perturbation: Perturbation = field(default_factory=Perturbation)

    def __post_init__(self):
        check_mode(self.mode)


def _sample(signal, times: np.ndarray) -> np.ndarray:
    """A scenario signal (a ``Signal``, or any callable of time such as a Chirp)."""
    if hasattr(signal, "sample"):
        return signal.sample(times)
    return np.array([signal(t) for t in np.ravel(times).tolist()]).reshape(np.shape(times))


class Shared:
    """Per batch: one ForceController and DOB per configuration, one SeaPlant per
    simulated plant, one table of signals per scenario."""

    def __init__(self):
        self._controllers: dict = {}
        self._plants: dict = {}
        self._signals: dict = {}
        self._observers: dict = {}
        self._times: dict = {}

    def controller(self, cfg: StackConfig) -> ForceController:
        """The laws of ``cfg`` (every law exists in any mode's controller)."""
        if cfg not in self._controllers:
            self._controllers[cfg] = ForceController(cfg, "mpc")
        return self._controllers[cfg]

    def observer(self, cfg: StackConfig) -> DisturbanceObserver:
        """The DOB of ``cfg`` (its filters' coefficients; the batch keeps the states)."""
        if cfg not in self._observers:
            self._observers[cfg] = DisturbanceObserver.from_params(
                self.controller(cfg).nominal, cfg.dob, cfg.sample_time_s)
        return self._observers[cfg]

    def plant(self, lane: Lane) -> SeaPlant:
        """The lane's simulated plant, as ``PerturbedPort`` builds it."""
        cfg = lane.cfg
        params = lane.perturbation.plant_params(cfg.plant, lane.scenario)
        key = (params, cfg.sample_time_s, lane.scenario.gravity, cfg.simulator)
        if key not in self._plants:
            self._plants[key] = SeaPlant(params, cfg.sample_time_s, lane.scenario.gravity,
                                         simulator=cfg.simulator)
        return self._plants[key]

    def signals(self, scenario: Scenario, plant: SeaPlant, steps: int, lead: int):
        """(reference at k dt for k < steps + lead, D_s and D_l at the plant's substep
        times of periods k < steps) [N m]; the same for every lane of the scenario."""
        key = (scenario, plant.dt, plant.substeps, steps, lead)
        if key not in self._signals:
            grid = (plant.dt, plant.substeps, steps)
            if grid not in self._times:
                self._times[grid] = plant.substep_times(steps)
            times = self._times[grid]
            reference = _sample(scenario.reference, np.arange(steps + lead) * plant.dt)
            self._signals[key] = (reference, _sample(scenario.spring_disturbance, times),
                                  _sample(scenario.link_disturbance, times))
        return self._signals[key]
