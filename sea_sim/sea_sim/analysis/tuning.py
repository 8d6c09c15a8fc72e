"""Automatic tuning of a mode's free parameters with scipy.optimize.

    python -m sea_sim.analysis.tuning                          # mpc_dob and ff_pid_dob
    python -m sea_sim.analysis.tuning --modes ff_pid_dob --budget 40 --out /tmp/t

Objective (``tuning.robust``): the worst case or the CVaR of the RMS force error
over a seeded set of perturbed plants (the nominal one and draws from the
ranges of config/sweep.yaml), each with and without the extra sample of delay,
each run through the core (``perturbed.run``); with ``objective: nominal`` the
weighted mean RMS over the training scenarios on the nominal plant of each
scenario (``inprocess.simulate``). Constraints, on the linear loop around the
nominal plant (``frequency.loop_metrics``): closed loop stable, gain margin,
phase margin and |S| peak within bounds, optionally also with one extra sample
of command delay; with a robust objective also on every perturbed plant
(``robust.plant_*``), and a stable linear loop on each of ``robust.stability_plants``
further draws at every delay. The report adds held-out plants (a seed of their own) and
the linear stability of the sweep's own plants, start vs tuned. A point that breaks a constraint is
not simulated; it scores ``PENALTY * (1 + violation)``, so the optimiser is
pushed back towards the feasible set. The start point (config/sea.yaml: the
paper's values) is always in the search (``x0`` of differential evolution, the
first vertex of Nelder-Mead), so the result is never worse than the start.

Reproducible: differential evolution is seeded and evaluates a whole
generation before updating (``updating='deferred'``), so the result does not
depend on ``workers``; Nelder-Mead is deterministic.

``--engine batch`` (the default) runs the closed-loop runs of a generation's
points together on the batched engine (``sea_sim.batch``: equal to the scalar
loop run by run), one block of points per worker, and the report's runs as one
batch; ``--engine loop`` runs ``perturbed.run`` per run, a point per worker task.
Same points, same budget, the same objective to the engine's rounding
(sea_sim/test/test_robust_tuning.py compares them).

Writes, per mode, into ``--out`` (default results/tuning):

- ``tuned_<mode>.yaml``: a complete ROS 2 parameter file in the format of
  config/sea.yaml (``--params-file`` of the nodes, ``load_stack_config``),
  with this mode's tuned values;
- ``tuning_<mode>.json``: parameters (start, tuned, bounds), objective,
  margins and the RMS per training and held-out scenario, start vs tuned; the
  optimisation's ``engine``, ``wall_s``, ``cpu_s`` (this process and its workers,
  the linear checks included), ``runs`` (closed-loop runs made) and
  ``cpu_s_per_run``;

and ``tuning_summary.json`` with the per-scenario ranking of the modes, at
the paper's parameters and tuned, and the whole command's ``engine``, ``wall_s``,
``cpu_s`` (the optimisations' ``runs`` and ``cpu_s_per_run``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import yaml
from scipy.optimize import differential_evolution, minimize

from sea_control.force_controller import MODES
from sea_control.params import (ConfigError, DobParams, FfPidParams, MpcParams,
                                StackConfig, SECTIONS, check_value, config_dir, field_specs,
                                from_mapping, load_stack_config, load_section, spec)
from sea_control.processes import MAX_DURATION_S
from sea_control.scenario import Scenario, load_scenario, scenario_path
from sea_sim.analysis.frequency import frequency_grid, robustness_metrics
from sea_control.analysis.linearize import LawBlocks, build_loop, closed_system, law_blocks
from sea_sim.analysis.parallel import cpu_seconds, parallel_map
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.analysis.sweep import SweepConfig, draw_samples, linear_stable, load_sweep_config
from sea_sim.batch import Lane
from sea_sim.batch.runs import perturbed_runs

__all__ = ["FreeParameter", "Constraints", "RobustTuningParams", "ROBUST_OBJECTIVES",
           "TuningConfig", "load_tuning_config", "Objective", "Evaluator", "RobustSet",
           "robust_set", "run_many", "tune", "write_params_yaml", "ENGINES", "main"]

PENALTY = 1000.0            # objective of an infeasible or unstable point [N m]
MARGIN_GRID_POINTS = 400    # frequency points for the constraint check (0.05 Hz .. Nyquist)
METHODS = ("differential_evolution", "nelder_mead")
ENGINES = ("batch", "loop")
_TUNABLE_SECTIONS = {"dob": DobParams, "ff_pid": FfPidParams, "mpc": MpcParams}


@dataclass(frozen=True)
class FreeParameter:
    """One tuned parameter: ``section.key`` of the stack config and its range."""
    section: str
    key: str
    low: float
    high: float
    log: bool

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}"

    def to_x(self, value: float) -> float:
        return math.log10(value) if self.log else value

    def from_x(self, x: float) -> float:
        return 10.0 ** x if self.log else x

    @property
    def bounds(self) -> tuple[float, float]:
        return self.to_x(self.low), self.to_x(self.high)


@dataclass(frozen=True)
class Constraints:
    """``tuning.constraints``: on the linear loop around the nominal plant."""
    min_gain_margin_db: float = spec("dB", "gain margin at least this", ge=0.0, le=60.0)
    min_phase_margin_deg: float = spec("deg", "phase margin at least this", ge=0.0, le=90.0)
    max_sensitivity_peak_db: float = spec("dB", "peak of |S| at most this (distance of L to "
                                                "-1 at least 10^(-this/20))", gt=0.0, le=40.0)
    with_extra_delay: bool = spec("", "the margins must also hold with one extra sample of "
                                      "delay (separate nodes)")
    force_bound_nm: float = spec("N m", "a training run above this |force| is unstable: "
                                        "rejected", gt=0.0, le=1e4)


@dataclass(frozen=True)
class OptimizerParams:
    """``tuning.optimizer``."""
    method: str = spec("", "differential_evolution (global, seeded) or nelder_mead (local)",
                       choices=METHODS)
    seed: int = spec("", "optimizer seed", ge=0, le=2**32 - 1)
    max_evaluations: int = spec("", "objective evaluations (differential_evolution: whole "
                                    "generations, at least one)", ge=1, le=100_000)
    popsize: int = spec("", "differential_evolution: population = popsize x parameters",
                        ge=1, le=1000)
    workers: int = spec("", "differential_evolution: parallel evaluations (cores)", ge=1,
                        le=1024)


@dataclass(frozen=True)
class RangeParams:
    """A free parameter's search range, ``tuning.modes.<mode>.<section.key>`` (the
    bounds themselves must lie in that key's own range)."""
    low: float = spec("", "lower end of the search range", ge=-1e12, le=1e12)
    high: float = spec("", "upper end of the search range (above low)", ge=-1e12, le=1e12)
    scale: str = spec("", "log: search log10(value) (low > 0); linear: the value",
                      choices=("log", "linear"))


ROBUST_OBJECTIVES = ("nominal", "worst_case", "cvar")


@dataclass(frozen=True)
class RobustTuningParams:
    """``tuning.robust`` of ``config/tuning.yaml``: the set of
    perturbed plants the objective and the margin constraints cover. Plants are
    seeded draws from the ranges of ``config/sweep.yaml`` (the nominal plant is
    always one of them), each run with and without the extra sample of delay when
    ``tuning.constraints.with_extra_delay`` is on, each held to the plant_* margins."""
    objective: str = spec(
        "", "nominal: weighted mean RMS over the training scenarios on the nominal plant; "
        "worst_case: the largest RMS over plants x delays x robust scenarios; cvar: the "
        "mean of the worst cvar_share of those runs", choices=ROBUST_OBJECTIVES)
    cvar_share: float = spec("", "cvar: share of the worst runs averaged", gt=0.0, le=1.0)
    plants: int = spec("", "perturbed training plants beside the nominal one", ge=0, le=1000)
    seed: int = spec("", "seed of the training plants' draws", ge=0, le=2**31 - 1)
    duration_s: float = spec("s", "length of each run on a perturbed plant", ge=0.01,
                             le=100.0)
    stability_plants: int = spec(
        "", "seeded draws (seed) whose linear loop must be stable with and without the extra "
        "delay: a cheap check that reaches the corners of the ranges the few simulated "
        "training plants miss (the first `plants` of them are those plants)", ge=0, le=10_000)
    held_out_plants: int = spec("", "plants drawn with held_out_seed, only reported",
                                ge=0, le=10_000)
    held_out_seed: int = spec("", "seed of the held-out plants' draws", ge=0, le=2**31 - 1)
    # on each perturbed plant (the nominal one keeps tuning.constraints)
    plant_min_gain_margin_db: float = spec("dB", "gain margin on every perturbed plant at "
                                                 "least this", ge=0.0, le=60.0)
    plant_min_phase_margin_deg: float = spec("deg", "phase margin on every perturbed plant "
                                                    "at least this", ge=0.0, le=90.0)
    plant_max_sensitivity_peak_db: float = spec("dB", "|S| peak on every perturbed plant at "
                                                      "most this", gt=0.0, le=40.0)


# the keys of ``tuning`` that are not sections of their own
_WEIGHT = dict(type=float, unit="", description="weight of the scenario in the objective",
               gt=0.0, le=1e3)
_DURATION = dict(type=float, unit="s", description="shorten every scenario (null: its own)",
                 gt=0.0, le=MAX_DURATION_S, nullable=True)


@dataclass(frozen=True)
class TuningConfig:
    training: tuple[tuple[str, float], ...]   # (scenario, weight)
    held_out: tuple[str, ...]
    duration_s: float | None
    constraints: Constraints
    method: str
    seed: int
    max_evaluations: int
    popsize: int
    workers: int
    modes: Mapping[str, tuple[FreeParameter, ...]]
    robust: RobustTuningParams | None = None   # None (no 'robust' key): the nominal objective
    robust_scenarios: tuple[str, ...] = ()
    source: str = ""


def _checked(where: str, raw, meta: Mapping, source: str):
    """check_value with the file named: one validation path for every file."""
    try:
        return check_value(where, raw, meta)
    except ValueError as err:
        raise ConfigError(f"{source}: {err}") from None


def _free_parameter(name: str, raw, source: str) -> FreeParameter:
    where = f"tuning.modes.<mode>.{name}"
    section, _, key = name.partition(".")
    if section not in _TUNABLE_SECTIONS:
        raise ConfigError(f"{source}: '{where}': tunable sections are "
                          f"{', '.join(_TUNABLE_SECTIONS)} (the plant is not the controller's)")
    specs = field_specs(_TUNABLE_SECTIONS[section])
    if key not in specs or specs[key]["type"] is not float or specs[key]["read_only"]:
        raise ConfigError(f"{source}: '{where}': not a tunable (float, writable) parameter")
    r = from_mapping(RangeParams, raw, source, f"{where}.")
    log = r.scale == "log"
    low = _checked(f"{where}.low", r.low, specs[key], source)     # in the key's own range
    high = _checked(f"{where}.high", r.high, specs[key], source)
    if log and not low > 0:
        raise ConfigError(f"{source}: '{where}.low' = {low!r} must be > 0 with scale log")
    if not low < high:
        raise ConfigError(f"{source}: '{where}': low must be below high")
    return FreeParameter(section, key, low, high, log)


def load_tuning_config(path: Path | str | None = None) -> TuningConfig:
    """Load and validate ``config/tuning.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir() / "tuning.yaml"
    source = str(path)
    raw = load_section(path, "tuning")
    keys = {"training", "held_out", "duration_s", "constraints", "optimizer", "modes"}
    if not keys <= set(raw) <= keys | {"robust"}:
        raise ConfigError(f"{source}: 'tuning' needs exactly the keys {', '.join(sorted(keys))}"
                          " (and optionally robust)")
    if not isinstance(raw["training"], Mapping) or not raw["training"]:
        raise ConfigError(f"{source}: 'tuning.training' must map scenarios to weights")
    training = tuple((str(s), _checked(f"tuning.training.{s}", w, _WEIGHT, source))
                     for s, w in raw["training"].items())
    if not isinstance(raw["held_out"], list):
        raise ConfigError(f"{source}: 'tuning.held_out' must be a list of scenarios")
    constraints = from_mapping(Constraints, raw["constraints"], source, "tuning.constraints.")
    o = from_mapping(OptimizerParams, raw["optimizer"], source, "tuning.optimizer.")
    if not isinstance(raw["modes"], Mapping) or any(m not in MODES for m in raw["modes"]):
        raise ConfigError(f"{source}: 'tuning.modes' keys must be modes ({', '.join(MODES)})")
    modes = {}
    for mode, params in raw["modes"].items():
        if not isinstance(params, Mapping) or not params:
            raise ConfigError(f"{source}: 'tuning.modes.{mode}' must map parameters to ranges")
        modes[mode] = tuple(_free_parameter(n, r, source) for n, r in params.items())
    robust, robust_scenarios = _robust_section(raw.get("robust"), source)
    duration = raw["duration_s"]
    return TuningConfig(
        training=training, held_out=tuple(str(s) for s in raw["held_out"]),
        duration_s=_checked("tuning.duration_s", duration, _DURATION, source),
        constraints=constraints, method=o.method, seed=o.seed,
        max_evaluations=o.max_evaluations, popsize=o.popsize, workers=o.workers,
        modes=modes, robust=robust, robust_scenarios=robust_scenarios, source=source)


def _robust_section(raw, source: str):
    if raw is None:
        return None, ()
    if not isinstance(raw, Mapping) or "scenarios" not in raw:
        raise ConfigError(f"{source}: 'tuning.robust' must be a mapping with 'scenarios'")
    scenarios = raw["scenarios"]
    if not isinstance(scenarios, list) or not scenarios:
        raise ConfigError(f"{source}: 'tuning.robust.scenarios' must be a non-empty list")
    params = from_mapping(RobustTuningParams, {k: v for k, v in raw.items() if k != "scenarios"},
                          source, "tuning.robust.")
    return params, tuple(str(s) for s in scenarios)


def _scenario(name: str, duration_s: float | None) -> Scenario:
    scenario = load_scenario(scenario_path(name))
    return scenario if duration_s is None else dataclasses.replace(scenario, duration_s=duration_s)


def apply_values(cfg: StackConfig, params, values) -> StackConfig:
    """``cfg`` with each free parameter set (validated again by the core)."""
    for p, v in zip(params, values):
        cfg = cfg.with_section(p.section, **{p.key: float(v)})
    return cfg


def check_constraints(cfg: StackConfig, mode: str, c: Constraints,
                      law: LawBlocks | None = None) -> tuple[float, dict]:
    """(violation >= 0, margins per delay case); violation 0 means feasible.

    Each shortfall is relative to its bound; an unstable loop counts 10. ``law``:
    ``law_blocks(cfg, mode)`` already built (the checks of a point share one).
    """
    grid = frequency_grid(cfg.sample_time_s, MARGIN_GRID_POINTS)
    violation, report = 0.0, {}
    law = law or law_blocks(cfg, mode)
    for delay in ((0, 1) if c.with_extra_delay else (0,)):
        m = robustness_metrics(build_loop(cfg, mode, extra_delay=delay, law=law), grid)
        report[f"extra_delay_{delay}"] = {k: m[k] for k in (
            "stable", "gain_margin_db", "phase_margin_deg", "sensitivity_peak_db")}
        violation += _violation(m, c)
    return violation, report


def _violation(m: dict, c: Constraints) -> float:
    """Shortfall of one loop's metrics, each relative to its bound; unstable: 10."""
    if not m["stable"]:
        return 10.0
    gm = m["gain_margin_db"] if m["gain_margin_db"] is not None else math.inf
    pm = m["phase_margin_deg"] if m["phase_margin_deg"] is not None else 180.0
    return (max(0.0, c.min_gain_margin_db - gm) / max(c.min_gain_margin_db, 1.0)
            + max(0.0, c.min_phase_margin_deg - pm) / max(c.min_phase_margin_deg, 1.0)
            + max(0.0, m["sensitivity_peak_db"] - c.max_sensitivity_peak_db)
            / max(c.max_sensitivity_peak_db, 1.0))


@dataclass(frozen=True)
class RobustSet:
    """The perturbed plants of a robust objective, and how runs on them are scored.

    ``plants`` carry no delay: each runs once per entry of ``delays``. The first
    is the nominal plant (its margins are the nominal constraint check's).
    """
    objective: str
    cvar_share: float
    plants: tuple[Perturbation, ...]
    delays: tuple[int, ...]
    scenarios: tuple[Scenario, ...]
    plant_constraints: Constraints | None = None   # None: the nominal plant's
    # linear stability only, at every delay: cheap enough for many plants
    stability_plants: tuple[Perturbation, ...] = ()

    def runs(self):
        """Every (perturbation with its delay, scenario) the objective runs."""
        return [(dataclasses.replace(p, extra_delay_samples=d), s)
                for p in self.plants for d in self.delays for s in self.scenarios]

    def score(self, rms: list[float]) -> float:
        """worst_case: the largest; cvar: the mean of the worst ceil(share x n)."""
        ordered = sorted(rms, reverse=True)
        if self.objective == "worst_case":
            return ordered[0]
        tail = max(1, math.ceil(self.cvar_share * len(ordered) - 1e-9))
        return float(np.mean(ordered[:tail]))


def draw_plants(sweep: SweepConfig, count: int, seed: int) -> list[Perturbation]:
    """``count`` seeded draws from the sweep's ranges, without their extra delay (the
    robust objective runs each plant with and without it)."""
    if count == 0:
        return []
    draws = draw_samples(dataclasses.replace(sweep, method="monte_carlo", samples=count,
                                             seed=seed))
    return [dataclasses.replace(p, extra_delay_samples=0) for p in draws]


def robust_set(tc: TuningConfig, sweep: SweepConfig) -> RobustSet | None:
    """The training plants of ``tc.robust`` (None for the nominal objective)."""
    r = tc.robust
    if r is None or r.objective == "nominal":
        return None
    scenarios = tuple(_scenario(s, r.duration_s) for s in tc.robust_scenarios)
    plants = (Perturbation(),) + tuple(draw_plants(sweep, r.plants, r.seed))
    plant_constraints = dataclasses.replace(
        tc.constraints, min_gain_margin_db=r.plant_min_gain_margin_db,
        min_phase_margin_deg=r.plant_min_phase_margin_deg,
        max_sensitivity_peak_db=r.plant_max_sensitivity_peak_db)
    return RobustSet(r.objective, r.cvar_share, plants,
                     (0, 1) if tc.constraints.with_extra_delay else (0,), scenarios,
                     plant_constraints, tuple(draw_plants(sweep, r.stability_plants, r.seed)))


def check_stability(cfg: StackConfig, mode: str, plants, delays,
                    law: LawBlocks | None = None) -> tuple[float, dict]:
    """(violation, counts): each unstable linear loop of ``plants`` x ``delays`` adds
    ``_violation``'s 10 for an unstable loop divided by the number of loops, so that
    one is enough to make a point infeasible and fewer is always better."""
    if not plants:
        return 0.0, {"loops": 0, "unstable": 0}
    law = law or law_blocks(cfg, mode)
    unstable = sum(not closed_system(cfg, mode, plant=p.plant_params(cfg.plant),
                                     extra_delay=d, law=law).is_stable()
                   for p in plants for d in delays)
    loops = len(plants) * len(delays)
    return 10.0 * unstable / loops, {"loops": loops, "unstable": unstable}


def check_plant_constraints(cfg: StackConfig, mode: str, c: Constraints,
                            plants, law: LawBlocks | None = None) -> tuple[float, dict]:
    """``check_constraints`` on the linear loop around each perturbed plant (and each
    delay case); (summed violation, the worst margins over them and how many fail)."""
    grid = frequency_grid(cfg.sample_time_s, MARGIN_GRID_POINTS)
    law = law or law_blocks(cfg, mode)
    violation, unstable, failing = 0.0, 0, 0
    gm = pm = math.inf
    s_peak = -math.inf
    for p in plants:
        for delay in ((0, 1) if c.with_extra_delay else (0,)):
            m = robustness_metrics(build_loop(cfg, mode, plant=p.plant_params(cfg.plant),
                                              extra_delay=delay, law=law), grid)
            v = _violation(m, c)
            violation, failing = violation + v, failing + (v > 0)
            if not m["stable"]:
                unstable += 1
                continue
            gm = min(gm, m["gain_margin_db"] if m["gain_margin_db"] is not None else math.inf)
            pm = min(pm, m["phase_margin_deg"] if m["phase_margin_deg"] is not None else 180.0)
            s_peak = max(s_peak, m["sensitivity_peak_db"])
    finite = lambda v: round(v, 3) if math.isfinite(v) else None  # noqa: E731
    return violation, {"loops": len(plants) * (2 if c.with_extra_delay else 1),
                       "unstable": unstable, "failing": failing,
                       "min_gain_margin_db": finite(gm), "min_phase_margin_deg": finite(pm),
                       "max_sensitivity_peak_db": finite(s_peak)}


class Objective:
    """x (search space) -> weighted mean RMS [N m]; picklable for parallel workers.

    With ``robust`` the objective is instead its score (worst case or CVaR) of the
    RMS over every perturbed plant x delay x robust scenario, and margin
    constraints hold on every one of those plants too (``robust.plant_constraints``);
    a diverged run is infeasible.

    Parameters
    ----------
    cfg : StackConfig
        Start configuration (everything not tuned stays as here).
    mode : str
    params : tuple of FreeParameter
    training : sequence of (scenario name, weight)
    duration_s : float or None
    constraints : Constraints
    robust : RobustSet or None
    """

    def __init__(self, cfg, mode, params, training, duration_s, constraints, robust=None):
        self.cfg, self.mode, self.params = cfg, mode, tuple(params)
        self.scenarios = [(_scenario(s, duration_s), w) for s, w in training]
        self.constraints = constraints
        self.robust = robust

    def values(self, x) -> list[float]:
        return [p.from_x(float(v)) for p, v in zip(self.params, x)]

    def prepare(self, x) -> tuple[dict, StackConfig | None]:
        """One point's constraints: (its result so far, the configuration to simulate);
        the configuration is None when the point is not simulated (the result is final)."""
        values = self.values(x)
        try:
            cfg = apply_values(self.cfg, self.params, values)
            law = law_blocks(cfg, self.mode)   # the controller side of every check's loop
            violation, margins = check_constraints(cfg, self.mode, self.constraints, law)
            if self.robust is not None:
                extra, margins["perturbed_plants"] = check_plant_constraints(
                    cfg, self.mode, self.robust.plant_constraints or self.constraints,
                    self.robust.plants[1:], law)
                unstable, margins["stability_plants"] = check_stability(
                    cfg, self.mode, self.robust.stability_plants, self.robust.delays, law)
                violation += extra + unstable
        except (ConfigError, ValueError, np.linalg.LinAlgError) as err:
            return {"objective": PENALTY * 11.0, "feasible": False, "error": str(err),
                    "values": values, "margins": None, "rms": {}, "runs": 0}, None
        out = {"values": values, "margins": margins, "rms": {}, "violation": violation,
               "runs": 0}
        if violation > 0:
            return out | {"objective": PENALTY * (1.0 + violation), "feasible": False}, None
        return out, cfg

    def runs(self) -> list[tuple[Scenario, Perturbation]]:
        """The closed-loop runs of a simulated point, in the order they are scored."""
        if self.robust is not None:
            return [(s, p) for p, s in self.robust.runs()]
        return [(s, Perturbation()) for s, _ in self.scenarios]

    def score(self, out: dict, results) -> dict:
        """The objective from the ``runs()``' results (``LoopResult``s, in their order,
        read up to the first that diverged: an iterator may run them lazily)."""
        rms = []
        for (scenario, perturbation), res in zip(self.runs(), results):
            out["runs"] += 1
            if res.diverged or not math.isfinite(res.rms_error):
                where = f"scenario {scenario.name}" + (f", {perturbation}" if self.robust
                                                       is not None else "")
                return out | {"objective": PENALTY, "feasible": False,
                              "error": f"diverged on {where}"}
            rms.append(res.rms_error)
        if self.robust is not None:
            score = self.robust.score(rms)
            return out | {"objective": score, "feasible": True,
                          "robust_rms": {"runs": len(rms), "mean_nm": float(np.mean(rms)),
                                         "worst_nm": max(rms), "score_nm": score}}
        total = weight = 0.0
        for (scenario, w), value in zip(self.scenarios, rms):
            out["rms"][scenario.name] = value
            total, weight = total + w * value, weight + w
        return out | {"objective": total / weight, "feasible": True}

    def evaluate(self, x) -> dict:
        """Everything about one point: objective, feasibility, margins, RMS per scenario
        (or the robust runs' summary), ``runs`` simulated; each run a scalar loop."""
        out, cfg = self.prepare(x)
        if cfg is None:
            return out
        bound = self.constraints.force_bound_nm
        return self.score(out, (run(cfg, s, self.mode, p, force_bound_nm=bound)
                                for s, p in self.runs()))

    def evaluate_many(self, xs) -> list[dict]:
        """``evaluate`` of every point, the runs of all of them together on the batched
        engine (``sea_sim.batch``)."""
        prepared = [self.prepare(x) for x in xs]
        runs = self.runs()
        lanes = [Lane(cfg, s, self.mode, p) for _, cfg in prepared if cfg is not None
                 for s, p in runs]
        results = iter(perturbed_runs(lanes, self.constraints.force_bound_nm) if lanes else ())
        out = []
        for result, cfg in prepared:
            if cfg is not None:
                result = self.score(result, [next(results) for _ in runs])
            out.append(result)
        return out

    def __call__(self, x) -> float:
        return float(self.evaluate(x)["objective"])


def _evaluate_points(work) -> list[dict]:
    """A worker's share of ``Evaluator.many`` (module level: pickled by reference)."""
    obj, engine, xs = work
    return obj.evaluate_many(xs) if engine == "batch" else [obj.evaluate(x) for x in xs]


class Evaluator:
    """The points of ``obj`` evaluated on ``engine`` ("batch": each worker's points
    together on the batched engine; "loop": a scalar loop per run) in ``pool``'s
    ``workers`` processes (None: in this one); counts the closed-loop runs.
    As a map-like callable, ``workers`` of differential_evolution (its ``func`` is
    ``obj``'s objective: unused)."""

    def __init__(self, obj: Objective, engine: str, workers: int = 1, pool=None):
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
        self.obj, self.engine, self.workers, self.pool = obj, engine, workers, pool
        self.runs = 0

    def many(self, xs) -> list[dict]:
        xs = [np.asarray(x, dtype=float) for x in xs]
        # loop: a point per task (they differ in cost); batch: one block per worker
        if self.engine == "loop":
            parts = [[x] for x in xs]
        else:
            blocks = min(self.workers, len(xs)) if self.pool is not None else 1
            parts = [[xs[i] for i in idx]
                     for idx in np.array_split(np.arange(len(xs)), max(1, blocks))]
        work = [(self.obj, self.engine, part) for part in parts]
        if self.pool is not None and len(work) > 1:
            done = list(self.pool.map(_evaluate_points, work))
        else:
            done = [_evaluate_points(w) for w in work]
        results = [r for part in done for r in part]
        self.runs += sum(r["runs"] for r in results)
        return results

    def __call__(self, func, xs) -> list[float]:
        return [float(r["objective"]) for r in self.many(list(xs))]


def _optimise(ev: Evaluator, x0: np.ndarray, tc: TuningConfig, budget: int):
    bounds = [p.bounds for p in ev.obj.params]
    objective = lambda x: float(ev.many([x])[0]["objective"])  # noqa: E731
    if tc.method == "nelder_mead":
        # first vertex = start, the others a tenth of each range away (inwards)
        simplex = [x0.copy()]
        for i, (lo, hi) in enumerate(bounds):
            v = x0.copy()
            step = 0.1 * (hi - lo)
            v[i] = v[i] + step if v[i] + step <= hi else v[i] - step
            simplex.append(v)
        res = minimize(objective, x0, method="Nelder-Mead", bounds=bounds,
                       options={"maxfev": budget, "initial_simplex": np.array(simplex),
                                "xatol": 1e-3, "fatol": 1e-5})
        return res.x, float(res.fun), int(res.nfev)
    # whole generations within the budget (the initial population counts as one),
    # but at least the initial population; a generation is one call of ``ev``
    members = tc.popsize * len(bounds)
    maxiter = max(0, budget // members - 1)
    res = differential_evolution(objective, bounds, maxiter=maxiter, popsize=tc.popsize,
                                 rng=tc.seed, x0=x0, polish=False, init="latinhypercube",
                                 tol=0.0, updating="deferred", workers=ev)
    return res.x, float(res.fun), int(res.nfev)


def write_params_yaml(cfg: StackConfig, path: Path, header: str = "") -> Path:
    """``cfg`` as a ROS 2 parameter file in the layout of config/sea.yaml."""
    params = {"sample_time_s": float(cfg.sample_time_s)}
    for section in SECTIONS:  # every section: the file is complete, as the loader wants
        params[section] = dataclasses.asdict(getattr(cfg, section))
    text = yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False)
    comment = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    path.write_text(comment + text)
    return path


def _run_job(work):
    cfg, scenario, mode, perturbation, bound = work
    return run(cfg, scenario, mode, perturbation, force_bound_nm=bound)


def run_many(work: list, engine: str, workers: int, progress: bool = False, desc: str = ""):
    """``perturbed.run`` of every (cfg, scenario, mode, perturbation, force bound) of
    ``work`` (one force bound): "loop", a scalar loop each in ``workers`` processes;
    "batch", all together on the batched engine (in this process)."""
    if engine == "loop":
        return parallel_map(_run_job, work, "local", workers, progress=progress, desc=desc)
    if engine != "batch":
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    if not work:
        return []
    return perturbed_runs([Lane(c, s, m, p) for c, s, m, p, _ in work], work[0][4])


def tune(cfg: StackConfig, mode: str, tc: TuningConfig, budget: int | None = None,
         workers: int | None = None, progress: bool = True, sweep: SweepConfig | None = None,
         sweep_check: bool = True, engine: str = "batch") -> tuple[StackConfig, dict]:
    """Tune ``mode``; returns (tuned config, report dict of ``tuning_<mode>.json``).

    ``sweep`` (default config/sweep.yaml) gives the ranges the perturbed plants are
    drawn from; ``sweep_check``: also count, start vs tuned, the sweep's own plants
    whose linear loop is unstable. ``engine``: the closed-loop runs on the batched
    engine ("batch": a generation's points together, one block per worker) or a
    scalar loop each ("loop"); the same points, the same objective to rounding.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    if mode not in tc.modes:
        raise ConfigError(f"{tc.source}: no free parameters for mode {mode!r} "
                          f"(tuning.modes has {', '.join(tc.modes)})")
    params = tc.modes[mode]
    budget = budget or tc.max_evaluations
    workers = workers or tc.workers
    if tc.robust is not None and tc.robust.objective != "nominal" and sweep is None:
        sweep = load_sweep_config()
    rs = robust_set(tc, sweep) if sweep is not None else None
    obj = Objective(cfg, mode, params, tc.training, tc.duration_s, tc.constraints, rs)
    start_values = [getattr(getattr(cfg, p.section), p.key) for p in params]
    for p, v in zip(params, start_values):
        if not p.low <= v <= p.high:
            raise ConfigError(f"{tc.source}: start value {p.name} = {v} is outside "
                              f"[{p.low}, {p.high}]")
    x0 = np.array([p.to_x(v) for p, v in zip(params, start_values)])
    start = Evaluator(obj, engine).many([x0])[0]
    t0, c0 = time.perf_counter(), cpu_seconds()
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as pool:
        ev = Evaluator(obj, engine, workers, pool)
        x, best, nfev = _optimise(ev, x0, tc, budget)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0   # the pool's workers reaped
    tuned_eval = Evaluator(obj, engine).many([x])[0]
    if not tuned_eval["objective"] <= start["objective"]:
        # cannot happen with x0 in the search; kept as a guard against optimiser changes
        x, tuned_eval = x0, start
    tuned_cfg = apply_values(cfg, params, tuned_eval["values"])
    # every scenario, start vs tuned (in parallel)
    names = [s for s, _ in tc.training] + [s for s in tc.held_out if s not in dict(tc.training)]
    work = [(c, _scenario(s, tc.duration_s), mode, Perturbation(), tc.constraints.force_bound_nm)
            for c in (cfg, tuned_cfg) for s in names]
    rms = [None if r.diverged else round(r.rms_error, 6)
           for r in run_many(work, engine, workers, progress, f"report {mode}")]
    start_rms, tuned_rms = rms[:len(names)], rms[len(names):]
    per = {s: {"set": "training" if s in dict(tc.training) else "held_out",
               "start_rms_nm": a, "tuned_rms_nm": b}
           for s, a, b in zip(names, start_rms, tuned_rms)}
    report = {
        "mode": mode, "method": tc.method, "seed": tc.seed, "budget": budget,
        "evaluations": nfev, "engine": engine, "workers": workers,
        # the optimisation's (not the start, tuned and report runs'): wall time, CPU time
        # of this process and its workers (linear checks included) per closed-loop run
        "wall_s": round(wall, 1), "cpu_s": round(cpu, 2), "runs": ev.runs,
        "cpu_s_per_run": round(cpu / ev.runs, 4) if ev.runs else None,
        "objective": {"definition": _definition(rs),
                      "start": round(start["objective"], 6),
                      "tuned": round(tuned_eval["objective"], 6),
                      "optimiser_best": round(best, 6),
                      # false: no point met every constraint; the least violating is kept
                      "feasible_start": bool(start["feasible"]),
                      "feasible_tuned": bool(tuned_eval["feasible"])},
        "parameters": {p.name: {"start": v0, "tuned": v1, "low": p.low, "high": p.high,
                                "scale": "log" if p.log else "linear"}
                       for p, v0, v1 in zip(params, start_values, tuned_eval["values"])},
        "margins": {"start": start["margins"], "tuned": tuned_eval["margins"]},
        "constraints": dataclasses.asdict(tc.constraints),
        "training": dict(tc.training), "held_out": list(tc.held_out),
        "duration_s": tc.duration_s, "scenarios": per,
        "mean_rms_nm": {group: {"start": _mean([v["start_rms_nm"] for v in per.values()
                                                if v["set"] == group]),
                                "tuned": _mean([v["tuned_rms_nm"] for v in per.values()
                                                if v["set"] == group])}
                        for group in ("training", "held_out")},
        "stack_source": cfg.source, "tuning_source": tc.source,
        "dob": dataclasses.asdict(cfg.dob)}
    if rs is not None:
        report["robust"] = robust_report(cfg, tuned_cfg, mode, tc, rs, sweep, start,
                                         tuned_eval, workers, progress, sweep_check, engine)
    return tuned_cfg, report


def _definition(rs: RobustSet | None) -> str:
    if rs is None:
        return "weighted mean RMS over training scenarios [N m]"
    what = "largest RMS" if rs.objective == "worst_case" else \
        f"CVaR: mean RMS of the worst {rs.cvar_share:g} share of the runs"
    return (f"{what} over {len(rs.plants)} plants (the nominal + seeded draws) x extra delay "
            f"{list(rs.delays)} x scenarios {[s.name for s in rs.scenarios]} [N m]")


def _held_out_run(res, rms_limit: float, linear: bool) -> dict:
    """One held-out run: its RMS (None if diverged), unstable by the sweep's rule, and
    the linear loop's verdict."""
    rms = None if res.diverged or not math.isfinite(res.rms_error) else res.rms_error
    return {"rms_nm": rms, "unstable": rms is None or rms > rms_limit, "linear_stable": linear}


def _linear_job(work) -> bool:
    cfg, mode, perturbation, scenario = work
    return linear_stable(cfg, mode, perturbation, scenario)


def _plant_summary(runs: list[dict]) -> dict:
    stable = [r["rms_nm"] for r in runs if not r["unstable"]]
    return {"runs": len(runs), "unstable": sum(r["unstable"] for r in runs),
            "linear_unstable": sum(not r["linear_stable"] for r in runs),
            "mean_rms_nm": _mean(stable),
            "worst_rms_nm": round(max(stable), 6) if stable else None}


def robust_report(cfg, tuned_cfg, mode, tc, rs, sweep, start, tuned_eval, workers, progress,
                  sweep_check=True, engine="batch") -> dict:
    """The ``robust`` key of ``tuning_<mode>.json``: the training plants' scores, start
    vs tuned, and the same on held-out plants (seeded draws of their own, with and
    without the extra delay; *unstable* by the sweep's rule: diverged or RMS above
    ``sweep.unstable.rms_nm``) and, with ``sweep_check``, how many of the sweep's
    own plants (its seed, its delays) have an unstable linear loop."""
    r = tc.robust
    held = RobustSet(rs.objective, rs.cvar_share,
                     tuple(draw_plants(sweep, r.held_out_plants, r.held_out_seed)), rs.delays,
                     rs.scenarios)
    runs = held.runs()
    work = [(c, s, mode, p, tc.constraints.force_bound_nm) for c in (cfg, tuned_cfg)
            for p, s in runs]
    results = run_many(work, engine, workers, progress, f"held-out plants {mode}")
    linear = parallel_map(_linear_job, [(c, m, p, s) for c, s, m, p, _ in work], "local",
                          workers, progress=progress, desc=f"held-out loops {mode}")
    out = [_held_out_run(res, sweep.rms_unstable_nm, lin) for res, lin in zip(results, linear)]
    held_out = {"plants": r.held_out_plants, "seed": r.held_out_seed,
                "start": _plant_summary(out[:len(runs)]),
                "tuned": _plant_summary(out[len(runs):])}
    doc = {"objective": rs.objective, "cvar_share": rs.cvar_share,
           "scenarios": [s.name for s in rs.scenarios], "duration_s": r.duration_s,
           "delays": list(rs.delays), "plants_seed": r.seed,
           "plant_constraints": dataclasses.asdict(rs.plant_constraints)
           if rs.plant_constraints is not None else None,
           "training_plants": [dataclasses.asdict(p) for p in rs.plants],
           "stability_plants": len(rs.stability_plants),
           "training": {"start": start.get("robust_rms"), "tuned": tuned_eval.get("robust_rms")},
           "held_out": held_out, "sweep_source": sweep.source}
    if sweep_check:
        scenario = _scenario(sweep.scenario, None)
        samples = draw_samples(sweep)
        verdicts = parallel_map(_linear_job, [(c, mode, p, scenario) for c in (cfg, tuned_cfg)
                                              for p in samples], "local", workers,
                                progress=progress, desc=f"sweep plants {mode}")
        doc["sweep_plants"] = {"samples": len(samples), "seed": sweep.seed,
                               "linear_unstable": {
                                   "start": sum(not v for v in verdicts[:len(samples)]),
                                   "tuned": sum(not v for v in verdicts[len(samples):])}}
    return doc


def _mean(values):
    values = [v for v in values if v is not None]
    return round(float(np.mean(values)), 6) if values else None


def summary(reports: dict) -> dict:
    """Per scenario: each mode's RMS at the start and tuned, and the ranking of each."""
    scenarios = list(next(iter(reports.values()))["scenarios"])
    out = {}
    for s in scenarios:
        row = {m: {k: r["scenarios"][s][k] for k in ("start_rms_nm", "tuned_rms_nm")}
               for m, r in reports.items()}
        rank = lambda key: sorted(row, key=lambda m: (row[m][key] is None,  # noqa: E731
                                                      row[m][key] or 0.0))
        out[s] = {"set": next(iter(reports.values()))["scenarios"][s]["set"], "rms": row,
                  "ranking_start": rank("start_rms_nm"), "ranking_tuned": rank("tuned_rms_nm")}
    return out


def format_report(reports: dict) -> str:
    lines = []
    for mode, r in reports.items():
        lines.append(f"== {mode}: objective {r['objective']['start']:.4f} -> "
                     f"{r['objective']['tuned']:.4f} N m ({r['evaluations']} evaluations, "
                     f"{r['wall_s']:.0f} s)"
                     + ("" if r["objective"].get("feasible_tuned", True) else
                        "; INFEASIBLE: no point met every constraint, the least violating kept"))
        for name, p in r["parameters"].items():
            lines.append(f"   {name:<40} {p['start']:>12.6g} -> {p['tuned']:>12.6g}")
        lines.append(f"   {'scenario':>8} {'set':>9} {'start':>8} {'tuned':>8}")
        for s, v in r["scenarios"].items():
            fmt = lambda x: f"{x:8.4f}" if x is not None else f"{'div':>8}"  # noqa: E731
            lines.append(f"   {s:>8} {v['set']:>9} {fmt(v['start_rms_nm'])} "
                         f"{fmt(v['tuned_rms_nm'])}")
        if "robust" in r:
            rb = r["robust"]
            for group in ("start", "tuned"):
                h = rb["held_out"][group]
                sweep_line = (f", sweep plants linearly unstable "
                              f"{rb['sweep_plants']['linear_unstable'][group]}/"
                              f"{rb['sweep_plants']['samples']}" if "sweep_plants" in rb else "")
                lines.append(f"   held-out plants, {group}: {h['unstable']}/{h['runs']} unstable, "
                             f"mean RMS {h['mean_rms_nm']}, worst {h['worst_rms_nm']}{sweep_line}")
    if len(reports) > 1:
        lines.append("== ranking per scenario (best first): start | tuned")
        for s, v in summary(reports).items():
            lines.append(f"   {s:>8} {v['set']:>9}  {' < '.join(v['ranking_start'])}  |  "
                         f"{' < '.join(v['ranking_tuned'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="*", default=["mpc_dob", "ff_pid_dob"])
    ap.add_argument("--tuning", default=None, help="tuning file (default config/tuning.yaml)")
    ap.add_argument("--config", default=None, help="stack parameter file = start point "
                    "(default config/sea.yaml)")
    ap.add_argument("--budget", type=int, default=None, help="override max_evaluations")
    ap.add_argument("--method", choices=METHODS, default=None)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--popsize", type=int, default=None, help="override popsize")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--duration", type=float, default=None, help="override duration_s [s]")
    ap.add_argument("--training", nargs="*", default=None, help="override training scenarios "
                    "(weight 1 each)")
    ap.add_argument("--held-out", nargs="*", default=None)
    ap.add_argument("--objective", choices=("nominal", "worst_case", "cvar"), default=None,
                    help="override tuning.robust.objective")
    ap.add_argument("--sweep", default=None, help="ranges of the perturbed plants "
                    "(default config/sweep.yaml)")
    ap.add_argument("--no-sweep-check", action="store_true",
                    help="skip the linear check of the sweep's own plants")
    ap.add_argument("--out", default="results/tuning")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="batch: a generation's closed-loop runs together in numpy, one "
                         "block per worker (default); loop: one scalar loop per run")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        cfg = load_stack_config(args.config)
        tc = load_tuning_config(args.tuning)
        sweep = load_sweep_config(args.sweep)
        changes = {k: v for k, v in (("method", args.method), ("seed", args.seed),
                                     ("duration_s", args.duration), ("popsize", args.popsize))
                   if v is not None}
        if changes.get("popsize", 1) < 1:
            raise ConfigError(f"--popsize {args.popsize}: must be at least 1")
        if args.objective is not None:
            if tc.robust is None:
                raise ConfigError(f"--objective: {tc.source} has no 'tuning.robust' section")
            changes["robust"] = dataclasses.replace(tc.robust, objective=args.objective)
        if args.training is not None:
            changes["training"] = tuple((s, 1.0) for s in args.training)
        if args.held_out is not None:
            changes["held_out"] = tuple(args.held_out)
        tc = dataclasses.replace(tc, **changes)
        for s in [s for s, _ in tc.training] + list(tc.held_out) + list(tc.robust_scenarios):
            scenario_path(s)
        for m in args.modes:
            if m not in tc.modes:
                raise ConfigError(f"no free parameters for mode {m!r} in {tc.source}")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    reports = {}
    t0, c0 = time.perf_counter(), cpu_seconds()
    for mode in args.modes:
        tuned_cfg, report = tune(cfg, mode, tc, args.budget, args.workers, not args.no_progress,
                                 sweep, not args.no_sweep_check, args.engine)
        header = (f"Tuned by python -m sea_sim.analysis.tuning for mode {mode} "
                  f"({tc.method}, seed {tc.seed}, {report['evaluations']} evaluations).\n"
                  f"Objective ({report['objective']['definition']}): "
                  f"{report['objective']['start']:.4f} -> {report['objective']['tuned']:.4f} N m.\n"
                  "Tuned: " + ", ".join(report["parameters"]) + ". Everything else: "
                  f"{cfg.source}.\nUse with the nodes: --params-file <this file>, mode {mode}.")
        report["params_file"] = str(write_params_yaml(tuned_cfg, out / f"tuned_{mode}.yaml",
                                                      header))
        (out / f"tuning_{mode}.json").write_text(json.dumps(report, indent=2))
        reports[mode] = report
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    runs = sum(r["runs"] for r in reports.values())
    optimiser_cpu = sum(r["cpu_s"] for r in reports.values())
    (out / "tuning_summary.json").write_text(json.dumps(
        {"engine": args.engine, "wall_s": round(wall, 1), "cpu_s": round(cpu, 2),
         # the optimisations' CPU per closed-loop run they made (as each mode's report)
         "runs": runs, "cpu_s_per_run": round(optimiser_cpu / runs, 4) if runs else None,
         "modes": {m: {"objective": r["objective"], "mean_rms_nm": r["mean_rms_nm"],
                       "parameters": r["parameters"], "params_file": r["params_file"]}
                   | ({"robust": {k: r["robust"][k] for k in ("training", "held_out",
                                                               "sweep_plants")
                                  if k in r["robust"]}} if "robust" in r else {})
                   for m, r in reports.items()},
         "scenarios": summary(reports)}, indent=2))
    print(format_report(reports))
    print(f"{args.engine} engine: {wall:.1f} s, {cpu:.1f} s CPU; optimisation "
          f"{runs} closed-loop runs")
    print(f"wrote {', '.join(r['params_file'] for r in reports.values())} and the reports in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
