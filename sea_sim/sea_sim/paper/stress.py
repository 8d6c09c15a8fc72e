"""Stress plants beside Table III's rows: the RMS of every window, so a ring shows.

    python -m sea_sim.paper.table3 --stress              # config/stress_plants.yaml -> results/stress.json

Each plant of ``config/stress_plants.yaml`` (a ``perturbed.Perturbation``: J_l,
B_l, K scales, an extra sample of delay, deflection noise) runs each listed
scenario under each mode, and so does the nominal plant. A whole-run RMS hides
a loop that rings for a second after each edge of a square wave; the RMS of
each ``window_s`` window does not. Scored as the sweep scores: tau_ref -
K_nom theta_d on the true deflection.

A stress run *meets* its target when every window's RMS is at most (1 +
``window_rms_tolerance``) x the same window's RMS of the same mode and
scenario on the nominal plant. Doing better than nominal is never a miss.

``stress.json``::

    {"config_source", "stack_source", "window_s", "force_bound_nm", "duration_s"
     (null: each scenario's own), "scenarios",
     "modes", "dob", "engine", "wall_s", "cpu_s", "cpu_s_per_run", "overrides",
     "plants": {plant: {"perturbation": {...}, "window_rms_tolerance",
                        "modes": {mode: {scenario: {"rms_nm", "window_rms_nm": [...],
                                                    "worst_window_ratio", "met",
                                                    "diverged", "mpc_fallbacks"}}}}},
     "summary": {plant: {mode: true | false}}}

The nominal plant is the entry ``"nominal"`` (no ratio, no target). A diverged
run has ``rms_nm`` null, the windows it completed, and ``met`` false.

``engine`` "batch" (the default) runs every run together on the batched engine
(``sea_sim.batch``, its recorded series cut into the windows); "loop" a scalar
loop (``perturbed.run``) per run. ``cpu_s``: this process and its workers.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from sea_control.force_controller import check_mode
from sea_control.params import (ConfigError, StackConfig, config_dir, from_mapping,
                                load_section, spec)
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.analysis.parallel import cpu_seconds, parallel_map
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.batch.lanes import Lane
from sea_sim.batch.runs import perturbed_runs

__all__ = ["StressPlantParams", "StressParams", "StressConfig", "load_stress_config",
           "window_rms", "run_stress", "format_stress"]

NOMINAL = "nominal"
ENGINES = ("batch", "loop")
_PERTURBATION_KEYS = tuple(f.name for f in dataclasses.fields(Perturbation))


# -- the schema of config/stress_plants.yaml (an analysis file, never ROS parameters) ---

@dataclass(frozen=True)
class StressPlantParams:
    """One stress plant of ``config/stress_plants.yaml`` (``make stress``): how the simulated plant and its sensor differ from the nominal model,
    which the controllers keep. A key a plant leaves out is nominal."""
    window_rms_tolerance: float = spec(
        "", "target: every window's RMS at most (1 + this) x the nominal plant's, same "
        "mode, scenario and window", ge=0.0, le=10.0)
    link_inertia_scale: float = spec("", "J_l multiplier", ge=0.1, le=10.0, default=1.0)
    link_damping_scale: float = spec("", "B_l multiplier", ge=0.1, le=10.0, default=1.0)
    spring_stiffness_scale: float = spec("", "K multiplier (the force is still read as "
                                             "K_nom theta_d)", ge=0.2, le=5.0, default=1.0)
    motor_inertia_scale: float = spec("", "J_m multiplier", ge=0.1, le=10.0, default=1.0)
    motor_damping_scale: float = spec("", "B_m multiplier", ge=0.1, le=10.0, default=1.0)
    deflection_noise_std_rad: float = spec("rad", "std of white noise on the measured "
                                                  "deflection", ge=0.0, le=1e-3, default=0.0)
    extra_delay_samples: int = spec("samples", "command delay beyond the loop's own",
                                    ge=0, le=10, default=0)
    noise_seed: int = spec("", "seed of the noise sequence", ge=0, le=2**31 - 1, default=0)


@dataclass(frozen=True)
class StressParams:
    """The run settings of ``config/stress_plants.yaml`` (its plants: StressPlantParams)."""
    window_s: float = spec("s", "length of the windows whose RMS is reported", ge=0.01,
                           le=100.0)
    force_bound_nm: float = spec("N m", "a run is stopped as diverged above this |K_nom "
                                        "theta_d|", gt=0.0, le=1e4)


@dataclass(frozen=True)
class StressConfig:
    scenarios: tuple[str, ...]
    modes: tuple[str, ...]
    settings: StressParams
    plants: tuple[tuple[str, StressPlantParams], ...]
    source: str = ""

    def perturbation(self, plant: StressPlantParams) -> Perturbation:
        return Perturbation(**{k: getattr(plant, k) for k in _PERTURBATION_KEYS})


def _names(raw, where: str, source: str) -> tuple[str, ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{source}: '{where}' must be a non-empty list")
    return tuple(str(v) for v in raw)


def load_stress_config(path: Path | str | None = None) -> StressConfig:
    """Load and validate ``config/stress_plants.yaml`` (or ``path``); errors name the
    file and the key."""
    path = Path(path) if path is not None else config_dir() / "stress_plants.yaml"
    source = str(path)
    raw = load_section(path, "stress")
    keys = {"scenarios", "modes", "plants", "window_s", "force_bound_nm"}
    if set(raw) != keys:
        raise ConfigError(f"{source}: 'stress' needs exactly the keys {', '.join(sorted(keys))}"
                          f" (unknown: {', '.join(sorted(set(raw) - keys)) or 'none'})")
    scenarios = _names(raw["scenarios"], "stress.scenarios", source)
    modes = _names(raw["modes"], "stress.modes", source)
    try:
        for s in scenarios:
            scenario_path(s)
        for m in modes:
            check_mode(m)
    except ValueError as err:
        raise ConfigError(f"{source}: {err}") from None
    settings = from_mapping(StressParams, {k: raw[k] for k in ("window_s", "force_bound_nm")},
                            source, "stress.")
    if not isinstance(raw["plants"], Mapping) or not raw["plants"]:
        raise ConfigError(f"{source}: 'stress.plants' must map plant names to settings")
    plants = []
    for name, entry in raw["plants"].items():
        if str(name) == NOMINAL:
            raise ConfigError(f"{source}: 'stress.plants.{NOMINAL}' is reserved (always run)")
        if not isinstance(entry, Mapping):
            raise ConfigError(f"{source}: 'stress.plants.{name}' must be a mapping")
        plants.append((str(name), from_mapping(StressPlantParams, entry, source,
                                               f"stress.plants.{name}.")))
    return StressConfig(scenarios, modes, settings, tuple(plants), source)


def window_rms(error: np.ndarray, samples_per_window: int) -> list[float]:
    """RMS of consecutive windows of ``error`` (the last one may be shorter)."""
    error = np.asarray(error, dtype=float)
    return [float(np.sqrt(np.mean(error[i:i + samples_per_window] ** 2)))
            for i in range(0, error.size, samples_per_window)]


def _scenario(name: str, duration_s: float | None):
    scenario = load_scenario(scenario_path(name))
    return scenario if duration_s is None else dataclasses.replace(scenario,
                                                                   duration_s=duration_s)


def _scored(res, sample_time_s: float, window_s: float) -> dict:
    """One run's entry from its recorded series (``perturbed.run(..., record=True)``)."""
    per_window = max(1, round(window_s / sample_time_s))
    windows = window_rms(res.reference_torque - res.spring_torque, per_window) \
        if res.steps else []
    return {"rms_nm": None if res.diverged else round(res.rms_error, 6),
            "window_rms_nm": [round(w, 6) for w in windows],
            "diverged": res.diverged, "mpc_fallbacks": res.fallbacks}


def _job(work) -> dict:
    cfg, scenario_name, mode, perturbation, window_s, bound, duration_s = work
    res = run(cfg, _scenario(scenario_name, duration_s), mode, perturbation,
              force_bound_nm=bound, record=True)
    return _scored(res, cfg.sample_time_s, window_s)


def _batch(work: list) -> list[dict]:
    """Every run of ``work`` (``_job``'s items, one force bound) on the batched engine."""
    lanes = [Lane(cfg, _scenario(s, duration_s), mode, perturbation)
             for cfg, s, mode, perturbation, _, _, duration_s in work]
    results = perturbed_runs(lanes, work[0][5], record=True)
    return [_scored(res, cfg.sample_time_s, window_s)
            for (cfg, _, _, _, window_s, _, _), res in zip(work, results)]


def _judge(run_: dict, nominal: dict, tolerance: float) -> dict:
    ratios = [w / n if n > 0 else math.inf
              for w, n in zip(run_["window_rms_nm"], nominal["window_rms_nm"])]
    worst = max(ratios) if ratios else None
    met = (not run_["diverged"] and worst is not None and worst <= 1.0 + tolerance)
    return run_ | {"worst_window_ratio": None if worst is None or not math.isfinite(worst)
                   else round(worst, 4), "met": met}


def run_stress(cfg: StackConfig, sc: StressConfig, jobs: int = 1, progress: bool = True,
               duration_s: float | None = None, engine: str = "batch") -> dict:
    """Every (nominal + stress) plant x mode x scenario; the ``stress.json`` document.

    ``duration_s`` shortens every scenario [s] (None: the scenario's own). ``engine``
    "batch": every run together on the batched engine (this process); "loop": a
    scalar loop per run in ``jobs`` processes."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    plants = [(NOMINAL, None, Perturbation())] + [(n, p, sc.perturbation(p))
                                                  for n, p in sc.plants]
    work = [(cfg, s, m, pert, sc.settings.window_s, sc.settings.force_bound_nm, duration_s)
            for _, _, pert in plants for m in sc.modes for s in sc.scenarios]
    t0, c0 = time.perf_counter(), cpu_seconds()
    results = iter(_batch(work) if engine == "batch" else
                   parallel_map(_job, work, "local", jobs, progress=progress, desc="stress"))
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    doc_plants: dict[str, dict] = {}
    for name, params, pert in plants:
        modes = {m: {s: next(results) for s in sc.scenarios} for m in sc.modes}
        entry = {"perturbation": dataclasses.asdict(pert), "modes": modes}
        if params is not None:
            entry["window_rms_tolerance"] = params.window_rms_tolerance
        doc_plants[name] = entry
    nominal = doc_plants[NOMINAL]["modes"]
    for name, params, _ in plants[1:]:
        modes = doc_plants[name]["modes"]
        for m in sc.modes:
            for s in sc.scenarios:
                modes[m][s] = _judge(modes[m][s], nominal[m][s], params.window_rms_tolerance)
    summary = {name: {m: all(v["met"] for v in doc_plants[name]["modes"][m].values())
                      for m in sc.modes} for name, _, _ in plants[1:]}
    return {"config_source": sc.source, "stack_source": cfg.source,
            "window_s": sc.settings.window_s, "force_bound_nm": sc.settings.force_bound_nm,
            "duration_s": duration_s,
            "scenarios": list(sc.scenarios), "modes": list(sc.modes),
            "dob": dataclasses.asdict(cfg.dob), "engine": engine, "wall_s": round(wall, 2),
            "cpu_s": round(cpu, 2), "cpu_s_per_run": round(cpu / len(work), 4),
            "plants": doc_plants, "summary": summary}


def format_stress(doc: dict) -> str:
    """One line per plant x scenario: each mode's RMS and its worst window ratio."""
    modes = doc["modes"]
    head = f"{'plant':>22} {'scen.':>5} | " + " | ".join(f"{m:>22}" for m in modes)
    lines = [head, "-" * len(head)]
    for name, entry in doc["plants"].items():
        for s in doc["scenarios"]:
            cells = []
            for m in modes:
                r = entry["modes"][m][s]
                rms = f"{r['rms_nm']:7.3f}" if r["rms_nm"] is not None else "    div"
                if name == NOMINAL:
                    cells.append(f"{rms}{'':15}")
                else:
                    ratio = r["worst_window_ratio"]
                    ratio = f"x{ratio:5.2f}" if ratio is not None else "     -"
                    cells.append(f"{rms} {ratio} {'ok  ' if r['met'] else 'MISS'}   ")
            lines.append(f"{name:>22} {s:>5} | " + " | ".join(f"{c:>22}" for c in cells))
    lines.append(f"cells: RMS [N m], worst {doc['window_s']:g} s window / the nominal plant's "
                 "same window, target met (ok) or not (MISS)")
    return "\n".join(lines)
