"""The DOB's discretisations (``dob.form``) side by side: Table III, the margins
over the sweep's plants with and without one extra sample of delay, and the
sweep's unstable share.

    python -m sea_sim.analysis.dob_forms                   # -> results/dob_forms.json
    python -m sea_sim.analysis.dob_forms --samples 40 --no-table3
    python -m sea_sim.analysis.dob_forms --sweep-runs      # also the simulated sweep (slow)
    python -m sea_sim.analysis.dob_forms --merge a/dob_forms.json b/dob_forms.json

``--merge`` joins documents written by runs of one form each (on several hosts,
or in parallel) into one; they must share the sweep set-up and the grid.

For each form (``sea_control.dob``; everything else from the stack file):

- ``table3``: the three paper modes in-process on every Table III row, and the
  paper's rankings (``sea_sim.paper.choices.rankings``);
- ``nominal``: stability, |S| peak, gain and phase margin of each DOB mode's
  linear loop around the nominal plant, without and with one extra sample;
- ``link_inertia_scan``: the same around the nominal plant with J_l scaled by
  ``LINK_INERTIA_SCALES`` (the heavy links are where the sweep's runs fail);
- ``sweep_plants``: the same loop around each of the sweep's plants
  (config/sweep.yaml, scenario's J_l / B_l scales applied), every plant once
  with no extra delay and once with one sample (``no_extra_delay``,
  ``one_sample_delay``: share of unstable loops, and over the stable ones the
  worst and the median margins) and once with its own drawn delay
  (``as_drawn_linear_unstable_share``, the sweep's ``linear_unstable_share``);
- ``q1_scan``: per Q1 cut-off of ``--q1-scan`` (default ``Q1_SCAN_HZ``), each DOB
  mode's share of the sweep's plants whose linear loop is unstable as drawn, with
  no extra delay and with one sample, and its nominal margins with one sample
  (stability only over the plants: cheap, so the whole range of cut-offs);
- ``sweep`` (``--sweep-runs``): ``sweep.run_sweep``'s per-mode summary for the
  DOB modes (simulated runs with limits, noise and gravity; unstable = diverged
  or RMS above the sweep's threshold).

Writes ``<out>/dob_forms.json``: {"forms": {form: {"table3", "nominal",
"link_inertia_scan", "sweep_plants", "q1_scan", "sweep"?}}, "default_form", "modes", "sweep_config",
"grid_points", "stack_source", "engine", "wall_s", "cpu_s", "runs" (closed-loop runs
made), "cpu_s_per_run" (``cpu_s`` over them, the linear analysis included; null
without runs), "load_average_1min"}.

The simulated parts (``table3``, ``sweep``) run on the batched engine
(``--engine batch``, the default; ``sea_sim.batch``) or a scalar loop per run
(``--engine loop``); the linear parts are the same either way.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.dob import DOB_FORMS
from sea_control.force_controller import PAPER_MODES
from sea_control.params import ConfigError, StackConfig, load_stack_config
from sea_control.scenario import list_scenarios
from sea_sim.analysis.frequency import frequency_grid, robustness_metrics
from sea_control.analysis.linearize import build_loop, closed_system, law_blocks
from sea_sim.analysis.parallel import cpu_seconds, parallel_map
from sea_sim.analysis.sweep import _scenario, draw_samples, load_sweep_config, run_sweep
from sea_sim.paper.choices import rankings
from sea_sim.paper.table3 import ENGINES, apply_overrides, run_table

__all__ = ["DOB_MODES", "plant_margins", "summarize_margins", "compare_forms", "merge", "main"]

DOB_MODES = ("mpc_dob", "ff_pid_dob")
DELAYS = {"no_extra_delay": 0, "one_sample_delay": 1}
MARGIN_KEYS = ("gain_margin_db", "phase_margin_deg", "sensitivity_peak_db")
LINK_INERTIA_SCALES = (0.5, 1.5, 2.0)  # where the sweep's failures come from
# from well below the lightest resonance to near Nyquist (500 Hz at 1 kHz)
Q1_SCAN_HZ = (10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 150.0, 250.0, 300.0)


@functools.lru_cache(maxsize=16)
def _law(cfg: StackConfig, mode: str):
    return law_blocks(cfg, mode)


def plant_margins(work) -> dict:
    """Robustness metrics of one mode around one perturbed plant at each delay of
    ``DELAYS`` and at the plant's own drawn delay (module level: pickled by reference)."""
    cfg, mode, perturbation, scenario, grid_points = work
    grid = frequency_grid(cfg.sample_time_s, points=grid_points)
    plant = perturbation.plant_params(cfg.plant, scenario)
    law = _law(cfg, mode)
    out = {}
    for key, delay in DELAYS.items():
        m = robustness_metrics(build_loop(cfg, mode, plant=plant, extra_delay=delay, law=law),
                               grid)
        out[key] = {k: m[k] for k in ("stable",) + MARGIN_KEYS}
    drawn = perturbation.extra_delay_samples
    out["as_drawn_stable"] = out["no_extra_delay" if drawn == 0 else "one_sample_delay"]["stable"] \
        if drawn in DELAYS.values() else closed_system(cfg, mode, plant=plant,
                                                       extra_delay=drawn, law=law).is_stable()
    return out


def summarize_margins(per_plant: list[dict]) -> dict:
    """Per delay: unstable share; over the stable loops, the worst and the median of
    each margin (a gain margin without upper limit counts as infinite: left out
    of the worst when others exist, None if none has one)."""
    out = {}
    for key in DELAYS:
        rows = [p[key] for p in per_plant]
        stable = [r for r in rows if r["stable"]]
        s = {"plants": len(rows), "unstable_share": round(1 - len(stable) / len(rows), 6)}
        for k in MARGIN_KEYS:
            vals = np.array([r[k] for r in stable if r[k] is not None], dtype=float)
            worst = (np.max if k == "sensitivity_peak_db" else np.min)
            s[f"worst_{k}"] = round(float(worst(vals)), 4) if vals.size else None
            s[f"median_{k}"] = round(float(np.median(vals)), 4) if vals.size else None
        out[key] = s
    out["as_drawn_linear_unstable_share"] = round(
        sum(not p["as_drawn_stable"] for p in per_plant) / len(per_plant), 6)
    return out


def _nominal(cfg: StackConfig, mode: str, grid_points: int) -> dict:
    grid = frequency_grid(cfg.sample_time_s, points=grid_points)
    law = _law(cfg, mode)
    return {key: robustness_metrics(build_loop(cfg, mode, extra_delay=d, law=law), grid)
            for key, d in DELAYS.items()}


def _link_inertia_scan(cfg: StackConfig, mode: str, grid_points: int) -> dict:
    """{J_l scale: {delay key: metrics}}: the nominal plant with only J_l scaled."""
    grid = frequency_grid(cfg.sample_time_s, points=grid_points)
    law = _law(cfg, mode)
    out = {}
    for scale in LINK_INERTIA_SCALES:
        plant = dataclasses.replace(cfg.plant, link_inertia=cfg.plant.link_inertia * scale)
        out[str(scale)] = {key: {k: m[k] for k in ("stable", "gain_crossover_hz") + MARGIN_KEYS}
                           for key, d in DELAYS.items()
                           for m in [robustness_metrics(build_loop(cfg, mode, plant=plant,
                                                                   extra_delay=d, law=law),
                                                        grid)]}
    return out


def _stable_job(work) -> bool:
    cfg, mode, perturbation, scenario, delay = work
    law = _law(cfg, mode)
    return closed_system(cfg, mode, plant=perturbation.plant_params(cfg.plant, scenario),
                         extra_delay=delay, law=law).is_stable()


def q1_scan(cfg: StackConfig, plants, scenario, cutoffs_hz, grid_points: int,
            jobs: int = 1, progress: bool = False) -> dict:
    """{cut-off: {mode: unstable shares over ``plants`` and nominal margins}} (``q1_scan``
    of the module docstring)."""
    cfgs = {q: cfg.with_section("dob", q1_cutoff_hz=float(q)) for q in cutoffs_hz}
    cases = [("as_drawn", None), ("no_extra_delay", 0), ("one_sample_delay", 1)]
    work = [(c, m, p, scenario, p.extra_delay_samples if d is None else d)
            for c in cfgs.values() for m in DOB_MODES for _, d in cases for p in plants]
    stable = iter(parallel_map(_stable_job, work, "local", jobs, None, progress,
                               desc=f"Q1 scan {cfg.dob.form}"))
    out: dict = {}
    for q, c in cfgs.items():
        out[f"{q:g}"] = {}
        for m in DOB_MODES:
            shares = {f"{key}_unstable_share":
                      round(sum(not next(stable) for _ in plants) / len(plants), 6)
                      for key, _ in cases}
            nominal = _nominal(c, m, grid_points)["one_sample_delay"]
            out[f"{q:g}"][m] = shares | {f"nominal_one_sample_{k}": nominal[k]
                                         for k in MARGIN_KEYS}
    return out


def compare_forms(cfg: StackConfig, forms, samples: int | None = None, jobs: int = 1,
                  table3: bool = True, sweep_runs: bool = False, grid_points: int = 400,
                  progress: bool = True, q1_cutoffs_hz=Q1_SCAN_HZ,
                  engine: str = "batch") -> dict:
    """The ``dob_forms.json`` document (module docstring); ``engine`` runs the
    simulated parts (``table3``, ``sweep``): "batch" or "loop" (``table3.ENGINES``)."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    sc = load_sweep_config()
    if samples is not None:
        sc = dataclasses.replace(sc, samples=samples)
    scenario = _scenario(sc)
    plants = draw_samples(sc)
    t0, c0 = time.perf_counter(), cpu_seconds()
    load0 = os.getloadavg()[0]
    runs = 0
    doc: dict = {"forms": {}, "default_form": cfg.dob.form, "modes": list(DOB_MODES),
                 "sweep_config": {"source": sc.source, "scenario": sc.scenario,
                                  "samples": len(plants), "seed": sc.seed},
                 "grid_points": grid_points + 1, "stack_source": cfg.source,
                 "engine": engine}
    for form in forms:
        fcfg = cfg.with_section("dob", form=form)
        entry: dict = {}
        if table3:
            results = run_table(fcfg, list_scenarios(), list(PAPER_MODES), jobs, progress,
                                engine)
            rows: dict = {}
            for r in results:
                rows.setdefault(r.scenario, {})[r.mode] = round(r.rms_error, 6)
            entry["table3"] = {"rows": rows, "rankings": rankings(rows)}
            runs += len(results)
        entry["nominal"] = {m: _nominal(fcfg, m, grid_points) for m in DOB_MODES}
        entry["link_inertia_scan"] = {m: _link_inertia_scan(fcfg, m, grid_points)
                                      for m in DOB_MODES}
        work = [(fcfg, m, p, scenario, grid_points) for m in DOB_MODES for p in plants]
        margins = parallel_map(plant_margins, work, "local", jobs, None, progress,
                               desc=f"margins {form}")
        entry["sweep_plants"] = {m: summarize_margins(margins[i * len(plants):
                                                               (i + 1) * len(plants)])
                                 for i, m in enumerate(DOB_MODES)}
        if q1_cutoffs_hz:
            entry["q1_scan"] = q1_scan(fcfg, plants, scenario, q1_cutoffs_hz, grid_points,
                                       jobs, progress)
        if sweep_runs:
            swept = run_sweep(fcfg, dataclasses.replace(sc, modes=DOB_MODES), "local", jobs,
                              progress=progress, engine=engine)
            entry["sweep"] = swept["modes"]
            runs += len(swept["runs"]) + len(DOB_MODES)   # and the nominal plant's
        doc["forms"][form] = entry
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    doc["cpu_s"] = round(cpu_seconds() - c0, 1)   # this process and its finished workers
    doc["runs"] = runs
    doc["cpu_s_per_run"] = _per_run(doc)
    doc["load_average_1min"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    return doc


def merge(paths) -> dict:
    """One document from several (``--merge``); a different sweep set-up, grid or
    overrides is refused (ValueError naming the file)."""
    docs = [json.loads(p.read_text()) for p in paths]
    out = dict(docs[0], forms={}, wall_s=0.0, cpu_s=0.0, runs=0,
               merged_from=[str(p) for p in paths])
    for p, d in zip(paths, docs):
        for key in ("sweep_config", "grid_points", "overrides", "stack_source", "engine"):
            if d.get(key) != docs[0].get(key):
                raise ValueError(f"{p}: '{key}' differs from {paths[0]}")
        out["forms"].update(d["forms"])
        out["wall_s"] = round(out["wall_s"] + d["wall_s"], 1)
        out["cpu_s"] = round(out["cpu_s"] + d.get("cpu_s", 0.0), 1)
        out["runs"] += d.get("runs", 0)
    out["cpu_s_per_run"] = _per_run(out)
    return out


def _per_run(doc: dict):
    return round(doc["cpu_s"] / doc["runs"], 4) if doc.get("runs") else None


def _fmt(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--forms", nargs="*", default=list(DOB_FORMS))
    ap.add_argument("--config", default=None, help="stack parameter file (default config/sea.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a parameter (repeatable)")
    ap.add_argument("--samples", type=int, default=None, help="override sweep.samples")
    ap.add_argument("--grid-points", type=int, default=400,
                    help="frequency points per loop (log-spaced, plus Nyquist)")
    ap.add_argument("--no-table3", action="store_true")
    ap.add_argument("--q1-scan", nargs="*", type=float, default=list(Q1_SCAN_HZ),
                    metavar="HZ", help="Q1 cut-offs of the stability scan (none: skip it)")
    ap.add_argument("--sweep-runs", action="store_true",
                    help="also run the simulated sweep for the DOB modes (slow)")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="the simulated runs (table3, --sweep-runs): batch, together in "
                         "numpy (default); loop, one scalar loop per run")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="results")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="join these dob_forms.json files instead of computing")
    args = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_stack_config(args.config), args.set)
        bad = [f for f in args.forms if f not in DOB_FORMS]
        if bad:
            raise ConfigError(f"--forms: unknown form(s) {', '.join(bad)}; valid: "
                              f"{', '.join(DOB_FORMS)}")
        if args.samples is not None and args.samples < 1:
            raise ConfigError(f"--samples must be >= 1, got {args.samples}")
        if not 10 <= args.grid_points <= 100000:
            raise ConfigError(f"--grid-points must be in [10, 100000], got {args.grid_points}")
        for q in args.q1_scan:  # the schema's bounds and rules, as for a file
            try:
                cfg.with_section("dob", q1_cutoff_hz=q)
            except ConfigError as err:
                raise ConfigError(f"--q1-scan {q:g}: {err}") from None
        load_sweep_config()  # a bad sweep file: one line, exit 2
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.merge:
        try:
            doc = merge([Path(p) for p in args.merge])
        except (OSError, ValueError, KeyError) as err:
            print(f"error: --merge: {err}", file=sys.stderr)
            return 2
    else:
        doc = compare_forms(cfg, args.forms, args.samples, max(1, args.jobs),
                            not args.no_table3, args.sweep_runs, args.grid_points,
                            not args.no_progress, tuple(args.q1_scan), args.engine)
        doc["overrides"] = args.set
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "dob_forms.json"
    path.write_text(json.dumps(doc, indent=1))
    print(f"{'form':>20} {'mode':>10} {'delay':>5} {'nomGM':>6} {'nomPM':>6} {'nom|S|':>6} "
          f"{'unst%':>6} {'wGM':>6} {'wPM':>6} {'w|S|':>6}")
    for form, e in doc["forms"].items():
        for mode in DOB_MODES:
            for key, tag in (("no_extra_delay", "0"), ("one_sample_delay", "+1")):
                n, s = e["nominal"][mode][key], e["sweep_plants"][mode][key]
                print(f"{form:>20} {mode:>10} {tag:>5} {_fmt(n['gain_margin_db']):>6} "
                      f"{_fmt(n['phase_margin_deg'], '.1f'):>6} "
                      f"{_fmt(n['sensitivity_peak_db']):>6} {100 * s['unstable_share']:6.1f} "
                      f"{_fmt(s['worst_gain_margin_db']):>6} "
                      f"{_fmt(s['worst_phase_margin_deg'], '.1f'):>6} "
                      f"{_fmt(s['worst_sensitivity_peak_db']):>6}")
        if "table3" in e:
            print(f"{form:>20} table3 rankings {e['table3']['rankings']}")
        for q, per_mode in e.get("q1_scan", {}).items():
            print(f"{form:>20} Q1 {q:>5} Hz: unstable as drawn " + ", ".join(
                f"{m} {100 * v['as_drawn_unstable_share']:.1f} %" for m, v in per_mode.items()))
        if "sweep" in e:
            print(f"{form:>20} sweep unstable share " + ", ".join(
                f"{m} {100 * s['unstable_share']:.1f} %" for m, s in e["sweep"].items()))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
