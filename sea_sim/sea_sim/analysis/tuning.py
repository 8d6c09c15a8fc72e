"""Automatic tuning of a mode's free parameters with scipy.optimize.

    python -m sea_sim.analysis.tuning                          # mpc_dob and ff_pid_dob
    python -m sea_sim.analysis.tuning --modes ff_pid_dob --budget 40 --out /tmp/t

Objective: the weighted mean RMS force error over the training scenarios of
config/tuning.yaml, each run through the core (``perturbed.run`` with the
nominal plant of the scenario, i.e. ``inprocess.simulate``). Constraints, on the
linear loop around the nominal plant (``frequency.loop_metrics``): closed loop
stable, gain margin, phase margin and |S| peak within bounds, optionally also
with one extra sample of command delay. A point that breaks a constraint is
not simulated; it scores ``PENALTY * (1 + violation)``, so the optimiser is
pushed back towards the feasible set. The start point (config/sea.yaml: the
paper's values) is always in the search (``x0`` of differential evolution, the
first vertex of Nelder-Mead), so the result is never worse than the start.

Reproducible: differential evolution is seeded and evaluates a whole
generation before updating (``updating='deferred'``), so the result does not
depend on ``workers``; Nelder-Mead is deterministic.

Writes, per mode, into ``--out`` (default results/tuning):

- ``tuned_<mode>.yaml``: a complete ROS 2 parameter file in the format of
  config/sea.yaml (``--params-file`` of the nodes, ``load_stack_config``),
  with this mode's tuned values;
- ``tuning_<mode>.json``: parameters (start, tuned, bounds), objective,
  margins and the RMS per training and held-out scenario, start vs tuned;

and ``tuning_summary.json`` with the per-scenario ranking of the modes, at
the paper's parameters and tuned.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import yaml
from scipy.optimize import differential_evolution, minimize

from sea_control.force_controller import MODES
from sea_control.params import (ConfigError, DobParams, FfPidParams, MpcParams, StackConfig,
                                SECTIONS, check_value, config_dir, field_specs, from_mapping,
                                load_stack_config, load_section, spec)
from sea_control.processes import MAX_DURATION_S
from sea_control.scenario import Scenario, load_scenario, scenario_path
from sea_sim.analysis.frequency import frequency_grid, robustness_metrics
from sea_sim.analysis.linearize import build_loop, law_blocks
from sea_sim.analysis.parallel import parallel_map
from sea_sim.analysis.perturbed import run

__all__ = ["FreeParameter", "Constraints", "TuningConfig", "load_tuning_config", "Objective",
           "tune", "write_params_yaml", "main"]

PENALTY = 1000.0            # objective of an infeasible or unstable point [N m]
MARGIN_GRID_POINTS = 400    # frequency points for the constraint check (0.05 Hz .. Nyquist)
METHODS = ("differential_evolution", "nelder_mead")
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
    if set(raw) != keys:
        raise ConfigError(f"{source}: 'tuning' needs exactly the keys {', '.join(sorted(keys))}")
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
    duration = raw["duration_s"]
    return TuningConfig(
        training=training, held_out=tuple(str(s) for s in raw["held_out"]),
        duration_s=_checked("tuning.duration_s", duration, _DURATION, source),
        constraints=constraints, method=o.method, seed=o.seed,
        max_evaluations=o.max_evaluations, popsize=o.popsize, workers=o.workers,
        modes=modes, source=source)


def _scenario(name: str, duration_s: float | None) -> Scenario:
    scenario = load_scenario(scenario_path(name))
    return scenario if duration_s is None else dataclasses.replace(scenario, duration_s=duration_s)


def apply_values(cfg: StackConfig, params, values) -> StackConfig:
    """``cfg`` with each free parameter set (validated again by the core)."""
    for p, v in zip(params, values):
        cfg = cfg.with_section(p.section, **{p.key: float(v)})
    return cfg


def check_constraints(cfg: StackConfig, mode: str, c: Constraints) -> tuple[float, dict]:
    """(violation >= 0, margins per delay case); violation 0 means feasible.

    Each shortfall is relative to its bound; an unstable loop counts 10.
    """
    grid = frequency_grid(cfg.sample_time_s, MARGIN_GRID_POINTS)
    violation, report = 0.0, {}
    law = law_blocks(cfg, mode)
    for delay in ((0, 1) if c.with_extra_delay else (0,)):
        m = robustness_metrics(build_loop(cfg, mode, extra_delay=delay, law=law), grid)
        report[f"extra_delay_{delay}"] = {k: m[k] for k in (
            "stable", "gain_margin_db", "phase_margin_deg", "sensitivity_peak_db")}
        if not m["stable"]:
            violation += 10.0
            continue
        gm = m["gain_margin_db"] if m["gain_margin_db"] is not None else math.inf
        pm = m["phase_margin_deg"] if m["phase_margin_deg"] is not None else 180.0
        violation += max(0.0, c.min_gain_margin_db - gm) / max(c.min_gain_margin_db, 1.0)
        violation += max(0.0, c.min_phase_margin_deg - pm) / max(c.min_phase_margin_deg, 1.0)
        violation += max(0.0, m["sensitivity_peak_db"] - c.max_sensitivity_peak_db) / max(
            c.max_sensitivity_peak_db, 1.0)
    return violation, report


class Objective:
    """x (search space) -> weighted mean RMS [N m]; picklable for parallel workers.

    Parameters
    ----------
    cfg : StackConfig
        Start configuration (everything not tuned stays as here).
    mode : str
    params : tuple of FreeParameter
    training : sequence of (scenario name, weight)
    duration_s : float or None
    constraints : Constraints
    """

    def __init__(self, cfg, mode, params, training, duration_s, constraints):
        self.cfg, self.mode, self.params = cfg, mode, tuple(params)
        self.scenarios = [(_scenario(s, duration_s), w) for s, w in training]
        self.constraints = constraints

    def values(self, x) -> list[float]:
        return [p.from_x(float(v)) for p, v in zip(self.params, x)]

    def evaluate(self, x) -> dict:
        """Everything about one point: objective, feasibility, margins, RMS per scenario."""
        values = self.values(x)
        try:
            cfg = apply_values(self.cfg, self.params, values)
            violation, margins = check_constraints(cfg, self.mode, self.constraints)
        except (ConfigError, ValueError, np.linalg.LinAlgError) as err:
            return {"objective": PENALTY * 11.0, "feasible": False, "error": str(err),
                    "values": values, "margins": None, "rms": {}}
        out = {"values": values, "margins": margins, "rms": {}, "violation": violation}
        if violation > 0:
            return out | {"objective": PENALTY * (1.0 + violation), "feasible": False}
        total = weight = 0.0
        for scenario, w in self.scenarios:
            res = run(cfg, scenario, self.mode, force_bound_nm=self.constraints.force_bound_nm)
            if res.diverged or not math.isfinite(res.rms_error):
                return out | {"objective": PENALTY, "feasible": False,
                              "error": f"diverged on scenario {scenario.name}"}
            out["rms"][scenario.name] = res.rms_error
            total, weight = total + w * res.rms_error, weight + w
        return out | {"objective": total / weight, "feasible": True}

    def __call__(self, x) -> float:
        return float(self.evaluate(x)["objective"])


def _optimise(obj: Objective, x0: np.ndarray, tc: TuningConfig, budget: int, workers: int):
    bounds = [p.bounds for p in obj.params]
    if tc.method == "nelder_mead":
        # first vertex = start, the others a tenth of each range away (inwards)
        simplex = [x0.copy()]
        for i, (lo, hi) in enumerate(bounds):
            v = x0.copy()
            step = 0.1 * (hi - lo)
            v[i] = v[i] + step if v[i] + step <= hi else v[i] - step
            simplex.append(v)
        res = minimize(obj, x0, method="Nelder-Mead", bounds=bounds,
                       options={"maxfev": budget, "initial_simplex": np.array(simplex),
                                "xatol": 1e-3, "fatol": 1e-5})
        return res.x, float(res.fun), int(res.nfev)
    # whole generations within the budget (the initial population counts as one),
    # but at least the initial population
    members = tc.popsize * len(bounds)
    maxiter = max(0, budget // members - 1)
    res = differential_evolution(obj, bounds, maxiter=maxiter, popsize=tc.popsize, rng=tc.seed,
                                 x0=x0, polish=False, init="latinhypercube", tol=0.0,
                                 updating="deferred", workers=workers)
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


def _rms_job(work) -> float:
    cfg, name, duration_s, mode, bound = work
    res = run(cfg, _scenario(name, duration_s), mode, force_bound_nm=bound)
    return None if res.diverged else round(res.rms_error, 6)


def tune(cfg: StackConfig, mode: str, tc: TuningConfig, budget: int | None = None,
         workers: int | None = None, progress: bool = True) -> tuple[StackConfig, dict]:
    """Tune ``mode``; returns (tuned config, report dict of ``tuning_<mode>.json``)."""
    if mode not in tc.modes:
        raise ConfigError(f"{tc.source}: no free parameters for mode {mode!r} "
                          f"(tuning.modes has {', '.join(tc.modes)})")
    params = tc.modes[mode]
    budget = budget or tc.max_evaluations
    workers = workers or tc.workers
    obj = Objective(cfg, mode, params, tc.training, tc.duration_s, tc.constraints)
    start_values = [getattr(getattr(cfg, p.section), p.key) for p in params]
    for p, v in zip(params, start_values):
        if not p.low <= v <= p.high:
            raise ConfigError(f"{tc.source}: start value {p.name} = {v} is outside "
                              f"[{p.low}, {p.high}]")
    x0 = np.array([p.to_x(v) for p, v in zip(params, start_values)])
    start = obj.evaluate(x0)
    t0 = time.perf_counter()
    x, best, nfev = _optimise(obj, x0, tc, budget, workers)
    wall = time.perf_counter() - t0
    tuned_eval = obj.evaluate(x)
    if not tuned_eval["objective"] <= start["objective"]:
        # cannot happen with x0 in the search; kept as a guard against optimiser changes
        x, tuned_eval = x0, start
    tuned_cfg = apply_values(cfg, params, tuned_eval["values"])
    # every scenario, start vs tuned (in parallel)
    names = [s for s, _ in tc.training] + [s for s in tc.held_out if s not in dict(tc.training)]
    work = [(c, s, tc.duration_s, mode, tc.constraints.force_bound_nm)
            for c in (cfg, tuned_cfg) for s in names]
    rms = parallel_map(_rms_job, work, "local", workers, progress=progress, desc=f"report {mode}")
    start_rms, tuned_rms = rms[:len(names)], rms[len(names):]
    per = {s: {"set": "training" if s in dict(tc.training) else "held_out",
               "start_rms_nm": a, "tuned_rms_nm": b}
           for s, a, b in zip(names, start_rms, tuned_rms)}
    report = {
        "mode": mode, "method": tc.method, "seed": tc.seed, "budget": budget,
        "evaluations": nfev, "wall_s": round(wall, 1), "workers": workers,
        "objective": {"definition": "weighted mean RMS over training scenarios [N m]",
                      "start": round(start["objective"], 6),
                      "tuned": round(tuned_eval["objective"], 6),
                      "optimiser_best": round(best, 6)},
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
        "stack_source": cfg.source, "tuning_source": tc.source}
    return tuned_cfg, report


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
                     f"{r['wall_s']:.0f} s)")
        for name, p in r["parameters"].items():
            lines.append(f"   {name:<40} {p['start']:>12.6g} -> {p['tuned']:>12.6g}")
        lines.append(f"   {'scenario':>8} {'set':>9} {'start':>8} {'tuned':>8}")
        for s, v in r["scenarios"].items():
            fmt = lambda x: f"{x:8.4f}" if x is not None else f"{'div':>8}"  # noqa: E731
            lines.append(f"   {s:>8} {v['set']:>9} {fmt(v['start_rms_nm'])} "
                         f"{fmt(v['tuned_rms_nm'])}")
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
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--duration", type=float, default=None, help="override duration_s [s]")
    ap.add_argument("--training", nargs="*", default=None, help="override training scenarios "
                    "(weight 1 each)")
    ap.add_argument("--held-out", nargs="*", default=None)
    ap.add_argument("--out", default="results/tuning")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        cfg = load_stack_config(args.config)
        tc = load_tuning_config(args.tuning)
        changes = {k: v for k, v in (("method", args.method), ("seed", args.seed),
                                     ("duration_s", args.duration)) if v is not None}
        if args.training is not None:
            changes["training"] = tuple((s, 1.0) for s in args.training)
        if args.held_out is not None:
            changes["held_out"] = tuple(args.held_out)
        tc = dataclasses.replace(tc, **changes)
        for s in [s for s, _ in tc.training] + list(tc.held_out):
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
    for mode in args.modes:
        tuned_cfg, report = tune(cfg, mode, tc, args.budget, args.workers, not args.no_progress)
        header = (f"Tuned by python -m sea_sim.analysis.tuning for mode {mode} "
                  f"({tc.method}, seed {tc.seed}, {report['evaluations']} evaluations).\n"
                  f"Objective (mean RMS over training {', '.join(s for s, _ in tc.training)}): "
                  f"{report['objective']['start']:.4f} -> {report['objective']['tuned']:.4f} N m.\n"
                  "Tuned: " + ", ".join(report["parameters"]) + ". Everything else: "
                  f"{cfg.source}.\nUse with the nodes: --params-file <this file>, mode {mode}.")
        report["params_file"] = str(write_params_yaml(tuned_cfg, out / f"tuned_{mode}.yaml",
                                                      header))
        (out / f"tuning_{mode}.json").write_text(json.dumps(report, indent=2))
        reports[mode] = report
    (out / "tuning_summary.json").write_text(json.dumps(
        {"modes": {m: {"objective": r["objective"], "mean_rms_nm": r["mean_rms_nm"],
                       "parameters": r["parameters"], "params_file": r["params_file"]}
                   for m, r in reports.items()},
         "scenarios": summary(reports)}, indent=2))
    print(format_report(reports))
    print(f"wrote {', '.join(r['params_file'] for r in reports.values())} and the reports in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
