"""Robustness sweep: every mode over seeded Monte-Carlo or grid plant variations.

    python -m sea_sim.analysis.sweep                         # config/sweep.yaml, results/
    python -m sea_sim.analysis.sweep --samples 20 --jobs 2 --bench
    python -m sea_sim.analysis.sweep --backend dask          # local Dask instance
    python -m sea_sim.analysis.sweep --backend ray --address auto
    python -m sea_sim.analysis.sweep --engine loop           # one scalar loop per run

The runs go through the batched engine (``sea_sim.batch``, equal to the scalar
loop run by run: sea_sim/test/test_batch.py) in blocks of lanes, as many blocks
as a multiple of ``--jobs`` (each at most ``MAX_LANES``), one per work item of
the backend; ``--engine loop`` makes each run its own work item.

Each sample is one ``perturbed.Perturbation`` (J_l, B_l, K, J_m, B_m scales,
deflection noise, extra delay), run under every mode with the same noise
sequence (common random numbers: modes are compared on identical plants).
Sample i is drawn from ``numpy.random.default_rng([seed, i])``, so a sample
does not depend on how many there are or which worker runs it.

A run is *unstable* if its state becomes non-finite or |K_nom theta_d| exceeds
``unstable.force_bound_nm`` (the run stops there), or its RMS error exceeds
``unstable.rms_nm``. The RMS statistics are over the stable runs only; the
unstable share is reported beside them.

Writes ``<out>/sweep.json``::

    {"scenario", "duration_s", "method", "samples", "seed", "engine", "backend", "jobs",
     "wall_s", "cpu_s" (local backend: CPU time of all workers), "cpu_s_per_run" (of
     every closed-loop run, the nominal ones included; its linear check in it),
     "load_average_1min":
     [before, after], "config_source", "stack_source",
     "unstable_definition": {"rms_nm", "force_bound_nm"},
     "parameters": {name: {distribution, low, high, values, value}},
     "modes": {mode: {"runs", "stable_runs", "unstable_runs", "unstable_share",
                      "linear_unstable_share", "median_rms_nm", "p95_rms_nm",
                      "worst_rms_nm", "nominal_rms_nm"}},
     "runs": [{"sample", "mode", "perturbation": {...}, "rms_nm" (null if
               diverged), "max_abs_force_nm", "unstable", "reason"
               (null | "diverged" | "rms"), "linear_stable", "mpc_fallbacks"}]}

``linear_stable`` cross-checks each run with the linear loop of ``linearize``
around the same plant and delay (no limits, gravity or noise): a run can be
unstable by the RMS rule yet linearly stable (a poorly damped loop) or, rarely,
linearly unstable but held by the torque limit below the RMS threshold.

and ``<out>/sweep.png`` (violin and box of the RMS per mode), with ``--bench``
also ``<out>/bench_sweep.json`` (wall time against the 5-minute bar).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from sea_control.force_controller import MODES
from sea_control.params import (ConfigError, StackConfig, config_dir, from_mapping,
                                load_section, load_stack_config, spec)
from sea_control.processes import MAX_DURATION_S
from sea_control.scenario import Scenario, load_scenario, scenario_path
from sea_control.analysis.linearize import closed_system, law_blocks
from sea_sim.analysis.parallel import BACKENDS, BackendUnavailable, cpu_seconds, parallel_map
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.batch import Lane, run_lanes
from sea_sim.batch.runs import loop_results
from sea_sim.paper.table3 import apply_overrides

__all__ = ["ParameterRange", "SweepConfig", "SweepParams", "UnstableParams",
           "DistributionParams", "load_sweep_config", "draw_samples",
           "run_sweep", "summarize", "plot_sweep", "main"]

PARAMETERS = tuple(f.name for f in dataclasses.fields(Perturbation) if f.name != "noise_seed")
DISTRIBUTIONS = ("uniform", "log_uniform", "choice", "fixed")
BENCH_TARGET_S = 300.0  # the target: 200 samples x 3 modes of a 10 s scenario in 5 minutes
ENGINES = ("batch", "loop")
MAX_LANES = 400  # lanes of one batched block: ~30 MB of noise and state per block


@dataclass(frozen=True)
class ParameterRange:
    """How one ``Perturbation`` field varies (see config/sweep.yaml)."""
    name: str
    distribution: str
    low: float | None = None
    high: float | None = None
    values: tuple | None = None
    value: float | None = None

    def draw(self, rng: np.random.Generator):
        if self.distribution == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.distribution == "log_uniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        if self.distribution == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        return self.value

    def grid(self) -> tuple:
        if self.values is not None:
            return self.values
        return (self.value,) if self.distribution == "fixed" else ()


@dataclass(frozen=True)
class SweepConfig:
    scenario: str
    duration_s: float | None
    modes: tuple[str, ...]
    method: str
    samples: int
    seed: int
    parameters: tuple[ParameterRange, ...]
    rms_unstable_nm: float
    force_bound_nm: float
    source: str = ""


@dataclass(frozen=True)
class SweepParams:
    """The run settings of ``config/sweep.yaml`` (its ``parameters`` and ``unstable``
    sections: DistributionParams, UnstableParams)."""
    scenario: str = spec("", "Table III row to run (its own J_l/B_l scales also apply)")
    duration_s: float | None = spec("s", "run length (null: the scenario's own)", gt=0.0,
                                    le=MAX_DURATION_S)
    modes: tuple[str, ...] = spec("", "the modes to run", choices=tuple(MODES))
    method: str = spec("", "monte_carlo: `samples` seeded draws; grid: every combination of "
                           "the parameters' values", choices=("monte_carlo", "grid"))
    samples: int = spec("", "Monte-Carlo draws (grid: ignored)", ge=1, le=1_000_000)
    seed: int = spec("", "Monte-Carlo and noise seed: same seed, same samples", ge=0,
                     le=2**32 - 1)


@dataclass(frozen=True)
class UnstableParams:
    """``sweep.unstable``: a run is unstable if any of these holds."""
    rms_nm: float = spec("N m", "RMS force error above this", gt=0.0, le=1e4)
    force_bound_nm: float = spec("N m", "|K_nom theta_d| ever above this (the run is "
                                        "stopped), or non-finite", gt=0.0, le=1e4)


# every Perturbation quantity is a non-negative scale, standard deviation or delay
_VALUE = dict(ge=0.0, le=1e3)


@dataclass(frozen=True)
class DistributionParams:
    """``sweep.parameters.<name>``: how one Perturbation field varies."""
    distribution: str = spec("", "uniform, log_uniform (low, high), choice (values, equal "
                                 "probability) or fixed (value)", choices=DISTRIBUTIONS)
    low: float | None = spec("", "uniform, log_uniform: lower end", **_VALUE, default=None)
    high: float | None = spec("", "uniform, log_uniform: upper end", **_VALUE, default=None)
    values: tuple[float, ...] | None = spec("", "choice: the values; method grid: the grid",
                                            **_VALUE, default=None)
    value: float | None = spec("", "fixed: the value", **_VALUE, default=None)


def _parameter(name: str, raw, source: str) -> ParameterRange:
    where = f"sweep.parameters.{name}"
    if name not in PARAMETERS:
        raise ConfigError(f"{source}: unknown parameter '{where}'; one of {', '.join(PARAMETERS)}")
    d = from_mapping(DistributionParams, raw, source, f"{where}.")
    dist, positive = d.distribution, name.endswith("_scale")
    needs = {"uniform": ("low", "high"), "log_uniform": ("low", "high"), "choice": ("values",),
             "fixed": ("value",)}[dist]
    for key in needs:
        if getattr(d, key) is None:
            raise ConfigError(f"{source}: missing key '{where}.{key}' for {dist}")
    # rules across the keys: scales and log-uniform ends are > 0, low <= high
    for key in ("low", "high", "value", "values"):
        given = getattr(d, key)
        for v in (given if isinstance(given, tuple) else (given,)):
            if v is not None and (positive or (dist == "log_uniform" and key != "values")) \
                    and not v > 0:
                raise ConfigError(f"{source}: '{where}.{key}' must be > 0, got {v!r}")
    low, high, value = (d.low, d.high, None) if dist in ("uniform", "log_uniform") else \
        (None, None, d.value if dist == "fixed" else None)
    if low is not None and not low <= high:
        raise ConfigError(f"{source}: '{where}': low must not exceed high")
    values = d.values
    if name == "extra_delay_samples":
        if low is not None:
            raise ConfigError(f"{source}: '{where}' is an integer: use choice or fixed")
        values = None if values is None else tuple(int(v) for v in values)
        value = None if value is None else int(value)
    rng = ParameterRange(name, dist, low, high, values, value)
    try:  # the Perturbation checks signs and integrality
        for v in (rng.low, rng.high, rng.value, *(rng.values or ())):
            if v is not None:
                Perturbation(**{name: v})
    except ValueError as err:
        raise ConfigError(f"{source}: '{where}': {err}") from None
    return rng


def load_sweep_config(path: Path | str | None = None) -> SweepConfig:
    """Load and validate ``config/sweep.yaml`` (or ``path``); errors name file and key."""
    path = Path(path) if path is not None else config_dir() / "sweep.yaml"
    source = str(path)
    raw = dict(load_section(path, "sweep"))
    sections = {}
    for key in ("parameters", "unstable"):
        if key not in raw:
            raise ConfigError(f"{source}: missing key 'sweep.{key}'")
        sections[key] = raw.pop(key)
    if not isinstance(sections["parameters"], Mapping):
        raise ConfigError(f"{source}: 'sweep.parameters' must be a mapping")
    if isinstance(raw.get("scenario"), (int, float)) and not isinstance(raw["scenario"], bool):
        raw["scenario"] = str(raw["scenario"])  # a Table III row written as a number
    run = from_mapping(SweepParams, raw, source, "sweep.")
    unstable = from_mapping(UnstableParams, sections["unstable"], source, "sweep.unstable.")
    return SweepConfig(
        scenario=run.scenario, duration_s=run.duration_s, modes=run.modes, method=run.method,
        samples=run.samples, seed=run.seed,
        parameters=tuple(_parameter(n, r, source) for n, r in sections["parameters"].items()),
        rms_unstable_nm=unstable.rms_nm, force_bound_nm=unstable.force_bound_nm,
        source=source)


def draw_samples(sc: SweepConfig) -> list[Perturbation]:
    """The sweep's plants: ``samples`` seeded draws, or the grid's combinations.

    Every sample carries its own noise seed, drawn from the same stream.
    """
    if sc.method == "grid":
        axes = [(p.name, p.grid()) for p in sc.parameters if p.grid()]
        combos = itertools.product(*(values for _, values in axes))
        return [Perturbation(**dict(zip((n for n, _ in axes), combo)),
                             noise_seed=int(np.random.default_rng([sc.seed, i]).integers(2**31)))
                for i, combo in enumerate(combos)]
    samples = []
    for i in range(sc.samples):
        rng = np.random.default_rng([sc.seed, i])
        values = {p.name: p.draw(rng) for p in sc.parameters}
        samples.append(Perturbation(**values, noise_seed=int(rng.integers(2**31))))
    return samples


@functools.lru_cache(maxsize=16)
def _law(cfg: StackConfig, mode: str):
    # per worker process: the controller side of the linear loop is the same for
    # every sample (the controllers keep the nominal model)
    return law_blocks(cfg, mode)


def linear_stable(cfg: StackConfig, mode: str, perturbation: Perturbation,
                  scenario: Scenario | None = None) -> bool:
    """Is the linear loop (``linearize``: no limits, gravity and noise off) around
    the perturbed plant (times the scenario's J_l / B_l scales), with its extra
    delay, stable?"""
    return closed_system(cfg, mode, plant=perturbation.plant_params(cfg.plant, scenario),
                         extra_delay=perturbation.extra_delay_samples,
                         law=_law(cfg, mode)).is_stable()


def _job(work) -> dict:
    """One run (module level so that every backend can pickle it by reference)."""
    cfg, scenario, mode, index, perturbation, rms_limit, force_bound = work
    res = run(cfg, scenario, mode, perturbation, force_bound_nm=force_bound)
    return _record(cfg, scenario, mode, index, perturbation, rms_limit, res)


def _batch_job(work) -> list[dict]:
    """A block of runs on the batched engine, one lane each (module level, as ``_job``)."""
    lanes = [Lane(cfg, scenario, mode, perturbation)
             for cfg, scenario, mode, _, perturbation, _, _ in work]
    results = loop_results(run_lanes(lanes, force_bound_nm=work[0][6]))
    return [_record(cfg, scenario, mode, index, perturbation, rms_limit, res)
            for (cfg, scenario, mode, index, perturbation, rms_limit, _), res
            in zip(work, results)]


def blocks(work: list, jobs: int, max_lanes: int = MAX_LANES) -> list[list]:
    """``work`` in consecutive blocks for the batched engine, of equal length to one:
    a multiple of ``jobs`` of them (every worker gets as many; fewer when there is
    less work than workers), each at most ``max_lanes`` long (memory)."""
    jobs = max(1, jobs)
    count = min(len(work), jobs * max(1, math.ceil(len(work) / (jobs * max_lanes))))
    size, extra = divmod(len(work), max(1, count))
    starts = [i * size + min(i, extra) for i in range(count + 1)]
    return [work[a:b] for a, b in zip(starts, starts[1:])]


def _record(cfg, scenario, mode, index, perturbation, rms_limit, res) -> dict:
    """One run's entry of ``runs`` (see the module docstring)."""
    reason = "diverged" if res.diverged else ("rms" if res.rms_error > rms_limit else None)
    return {"sample": index, "mode": mode, "perturbation": dataclasses.asdict(perturbation),
            "rms_nm": None if res.diverged else round(res.rms_error, 6),
            "max_abs_force_nm": None if res.diverged else round(res.max_abs_force, 4),
            "unstable": reason is not None, "reason": reason,
            "linear_stable": linear_stable(cfg, mode, perturbation, scenario),
            "mpc_fallbacks": res.fallbacks}


def summarize(runs: list[dict], modes) -> dict:
    """Per mode: run counts, unstable share, median / p95 / worst RMS of stable runs."""
    out = {}
    for mode in modes:
        mine = [r for r in runs if r["mode"] == mode]
        rms = np.array([r["rms_nm"] for r in mine if not r["unstable"]], dtype=float)
        unstable = sum(r["unstable"] for r in mine)
        stat = (lambda f: round(float(f(rms)), 6)) if rms.size else (lambda f: None)
        linear = sum(not r["linear_stable"] for r in mine)
        out[mode] = {"runs": len(mine), "stable_runs": int(rms.size), "unstable_runs": unstable,
                     "unstable_share": round(unstable / len(mine), 6) if mine else None,
                     "linear_unstable_share": round(linear / len(mine), 6) if mine else None,
                     "median_rms_nm": stat(np.median),
                     "p95_rms_nm": stat(lambda v: np.percentile(v, 95)),
                     "worst_rms_nm": stat(np.max)}
    return out


def _scenario(sc: SweepConfig) -> Scenario:
    scenario = load_scenario(scenario_path(sc.scenario))
    if sc.duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=sc.duration_s)
    return scenario


def run_sweep(cfg: StackConfig, sc: SweepConfig, backend: str = "local", jobs: int | None = None,
              address: str | None = None, progress: bool = True, engine: str = "batch") -> dict:
    """Run the sweep and return the ``sweep.json`` document (see the module docstring).

    ``engine`` "batch": the runs in blocks of lanes on the batched engine
    (``sea_sim.batch``), the backend's workers taking a block each; "loop": one
    scalar loop (``perturbed.run``) per run and work item."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    scenario = _scenario(sc)
    samples = draw_samples(sc)
    nominal = Perturbation()
    work = [(cfg, scenario, mode, -1, nominal, sc.rms_unstable_nm, sc.force_bound_nm)
            for mode in sc.modes]
    work += [(cfg, scenario, mode, i, p, sc.rms_unstable_nm, sc.force_bound_nm)
             for i, p in enumerate(samples) for mode in sc.modes]
    jobs = max(1, jobs or os.cpu_count() or 1)
    load_before = os.getloadavg()[0]
    cpu0 = cpu_seconds()
    t0 = time.perf_counter()
    if engine == "batch":
        results = [r for block in parallel_map(_batch_job, blocks(work, jobs), backend, jobs,
                                               address, progress, desc="sweep blocks")
                   for r in block]
    else:
        results = parallel_map(_job, work, backend, jobs, address, progress, desc="sweep")
    wall = time.perf_counter() - t0
    cpu = cpu_seconds() - cpu0
    nominal_runs, runs = results[:len(sc.modes)], results[len(sc.modes):]
    modes = summarize(runs, sc.modes)
    for r in nominal_runs:
        modes[r["mode"]]["nominal_rms_nm"] = r["rms_nm"]
    return {"scenario": sc.scenario, "duration_s": scenario.duration_s, "method": sc.method,
            "samples": len(samples), "seed": sc.seed, "engine": engine, "backend": backend,
            "jobs": jobs,
            "wall_s": round(wall, 2), "cpu_s": round(cpu, 2) if backend == "local" else None,
            "cpu_s_per_run": round(cpu / len(work), 4) if backend == "local" else None,
            "load_average_1min": [round(load_before, 2),
                                                             round(os.getloadavg()[0], 2)],
            "config_source": sc.source, "stack_source": cfg.source,
            "unstable_definition": {"rms_nm": sc.rms_unstable_nm,
                                    "force_bound_nm": sc.force_bound_nm},
            "parameters": {p.name: {k: v for k, v in dataclasses.asdict(p).items()
                                    if k != "name" and v is not None} for p in sc.parameters},
            "modes": modes, "runs": runs}


def plot_sweep(doc: dict, path: Path) -> Path:
    """Violin + box of the stable runs' RMS per mode; unstable share and nominal marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    modes = list(doc["modes"])
    data = [np.array([r["rms_nm"] for r in doc["runs"] if r["mode"] == m and not r["unstable"]])
            for m in modes]
    fig, ax = plt.subplots(figsize=(2.2 + 2.0 * len(modes), 5))
    pos = np.arange(1, len(modes) + 1)
    filled = [i for i, d in enumerate(data) if d.size]
    if filled:
        ax.violinplot([data[i] for i in filled], positions=pos[filled], showextrema=False)
        ax.boxplot([data[i] for i in filled], positions=pos[filled], widths=0.15,
                   showfliers=True, flierprops=dict(markersize=3))
    for i, m in enumerate(modes):
        s = doc["modes"][m]
        if s.get("nominal_rms_nm") is not None:
            ax.plot(pos[i], s["nominal_rms_nm"], "r*", ms=10,
                    label="nominal plant" if i == 0 else None)
    ax.set_xticks(pos, [f"{m}\nunstable {100 * doc['modes'][m]['unstable_share']:.1f} %"
                        for m in modes])
    ax.set_yscale("log")
    ax.set_ylabel("RMS force error [N m] (stable runs)")
    ax.set_title(f"Scenario {doc['scenario']}: {doc['samples']} {doc['method']} samples")
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default=None, help="sweep file (default config/sweep.yaml)")
    ap.add_argument("--config", default=None, help="stack parameter file (default config/sea.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a controller parameter (repeatable)")
    ap.add_argument("--samples", type=int, default=None, help="override sweep.samples")
    ap.add_argument("--seed", type=int, default=None, help="override sweep.seed")
    ap.add_argument("--method", choices=("monte_carlo", "grid"), default=None)
    ap.add_argument("--scenario", default=None, help="override sweep.scenario")
    ap.add_argument("--duration", type=float, default=None, help="override sweep.duration_s [s]")
    ap.add_argument("--modes", nargs="*", default=None, help="override sweep.modes")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="batch: blocks of runs together in numpy (default); loop: one "
                         "scalar loop per run")
    ap.add_argument("--backend", choices=BACKENDS, default="local")
    ap.add_argument("--address", default=None, help="join this Ray/Dask cluster")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="results")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--bench", action="store_true", help="also write <out>/bench_sweep.json")
    args = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_stack_config(args.config), args.set)
        sc = load_sweep_config(args.sweep)
        changes = {k: v for k, v in (("samples", args.samples), ("seed", args.seed),
                                     ("method", args.method), ("scenario", args.scenario),
                                     ("duration_s", args.duration)) if v is not None}
        if args.modes:
            bad = [m for m in args.modes if m not in MODES]
            if bad:
                raise ConfigError(f"unknown mode(s) {', '.join(bad)}; valid: {', '.join(MODES)}")
            changes["modes"] = tuple(args.modes)
        sc = dataclasses.replace(sc, **changes)
        scenario_path(sc.scenario)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        doc = run_sweep(cfg, sc, args.backend, args.jobs, args.address, not args.no_progress,
                        args.engine)
    except BackendUnavailable as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    doc["overrides"] = args.set
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(doc, indent=1))
    print(f"{'mode':>11} {'median':>8} {'p95':>8} {'worst':>8} {'nominal':>8} {'unstable':>9} "
          f"{'lin.unst':>9}")
    fmt = lambda v: f"{v:8.4f}" if v is not None else f"{'-':>8}"  # noqa: E731
    for mode, s in doc["modes"].items():
        print(f"{mode:>11} {fmt(s['median_rms_nm'])} {fmt(s['p95_rms_nm'])} "
              f"{fmt(s['worst_rms_nm'])} {fmt(s['nominal_rms_nm'])} "
              f"{100 * s['unstable_share']:8.1f}% {100 * s['linear_unstable_share']:8.1f}%")
    runs = len(doc["runs"]) + len(doc["modes"])
    print(f"{runs} runs ({doc['samples']} samples x {len(doc['modes'])} modes + nominal) in "
          f"{doc['wall_s']:.1f} s on {doc['jobs']} {doc['backend']} worker(s); "
          f"wrote {out / 'sweep.json'}")
    if not args.no_plots:
        print(f"plot: {plot_sweep(doc, out / 'sweep.png')}")
    if args.bench:
        bench = {"what": "robustness sweep wall time", "engine": doc["engine"],
                 "samples": doc["samples"],
                 "modes": list(doc["modes"]), "runs": runs, "scenario": doc["scenario"],
                 "duration_s": doc["duration_s"], "backend": doc["backend"], "jobs": doc["jobs"],
                 "cpu_count": os.cpu_count(), "wall_s": doc["wall_s"],
                 "cpu_s": doc["cpu_s"],
                 "cpu_s_per_run": round(doc["cpu_s"] / runs, 3) if doc["cpu_s"] else None,
                 # what the same work takes on an otherwise idle machine with `jobs` cores
                 "idle_estimate_s": round(doc["cpu_s"] / min(doc["jobs"], os.cpu_count() or 1),
                                          1) if doc["cpu_s"] else None,
                 "target_s": BENCH_TARGET_S, "met": doc["wall_s"] <= BENCH_TARGET_S,
                 # other work on the machine slows the sweep: 1-min load before, after
                 "load_average_1min": doc["load_average_1min"],
                 "python": platform.python_version(),
                 "date": time.strftime("%Y-%m-%d %H:%M:%S")}
        (out / "bench_sweep.json").write_text(json.dumps(bench, indent=2))
        print(f"bench: {bench['wall_s']} s (target {BENCH_TARGET_S:.0f} s, "
              f"{'met' if bench['met'] else 'NOT met'}); wrote {out / 'bench_sweep.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
