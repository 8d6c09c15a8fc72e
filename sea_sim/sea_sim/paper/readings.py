"""The search over the paper's open readings: every combination, scored on Table III.

    python -m sea_sim.paper.readings          # (make readings) -> results/readings.json

The paper leaves open how its MPC runs (sample time, reference preview, MATLAB's
squared weights or eq. (6) as written, the error in rad or N m, W_u on u or du,
the output-disturbance estimator), the shape of Q2, the DOB's discretisation
(``dob.form``) and at what rate Table III was scored. Their effects interact,
so one variant at a time (``sea_sim.paper.choices``) cannot find the reading closest
to the paper; this runs the full factorial (``CHOICES``).

How it stays fast (a plain factorial is ~80,000 runs of 10 s):

- runs a choice does not affect are run once: the MPC lanes ignore Q2 and the
  DOB form of FF+PID+DOB; plain MPC ignores the DOB form; FF+PID+DOB ignores
  every MPC choice; the scoring rate needs no run at all (every run is scored at
  the control period and at the plant's substeps);
- the remaining ~9,300 runs are batched (``sea_sim.paper.readings_sim``): hundreds of
  lanes advance together in numpy, with the plant, the DOB filters, the Kalman
  filter and the QP data of the core's own objects; the QP is solved in closed
  form while no input limit is in the way, checked at every solve of every
  lane, and exactly (active set) where one is;
- the best reading is re-run through the full loop (``inprocess.simulate``,
  OSQP) and the largest difference reported.

Writes ``<out>/readings.json``: a list, best first, of {"choices",
"cells_within_30pct", "mean_abs_log_ratio", "conclusions", "keeps_conclusions",
"limit"}, the first ``--rows`` of them and today's configuration with their
"rows"; and
``<out>/readings_summary.json``: timing, the verification, the front between
matching cells and keeping the paper's conclusions, and where today's
configuration ranks.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.dob import DOB_FORMS
from sea_control.force_controller import PAPER_MODES
from sea_control.params import ConfigError, StackConfig, load_stack_config
from sea_control.scenario import Scenario, list_scenarios, load_scenario, scenario_path
from sea_sim.analysis.parallel import BACKENDS, cpu_seconds, parallel_map
from sea_sim.sim.inprocess import simulate
from sea_sim.paper.readings_sim import run_ff_pid_dob_lanes, run_mpc_lanes
from sea_sim.paper.table3 import paper_table

__all__ = ["CHOICES", "MPC_GRID", "score_reading", "conclusions", "search", "main"]

# every open choice and its levels; "scoring" is how Table III is computed, not a key
CHOICES: dict[str, tuple] = {
    "mpc.sample_time_s": (0.001, 0.002, 0.003, 0.005),
    "mpc.reference_preview": (False, True),
    "mpc.squared_weights": (True, False),
    "mpc.output_unit": ("rad", "nm"),
    "mpc.input_weight_on": ("delta_u", "u"),
    "mpc.estimator_disturbance_variance": (1.0, 1e-2, 1e-4, 1e-6),
    "ff_pid.q2_form": ("critically_damped", "butterworth"),
    "dob.form": DOB_FORMS,
    "scoring": ("control_period", "substeps"),
}
# one batch per MPC solve grid; the rest of the MPC choices are lanes of it
MPC_GRID = ("mpc.sample_time_s", "mpc.reference_preview")
MPC_LANES = ("mpc.squared_weights", "mpc.output_unit", "mpc.input_weight_on",
             "mpc.estimator_disturbance_variance")
# rows where the paper has MPC+DOB beating plain MPC (all but 5.3)
DOB_HELPS_MPC = ("1", "2", "3", "4", "5.1", "5.2", "6.1", "6.2")
J_L_ROWS = ("5.1", "5.2", "5.3")  # nominal, 0.75 J_l, 1.5 J_l
WITHIN = 0.3


def conclusions(rows: dict) -> dict:
    """The paper's conclusions, counted on our rows (row -> mode -> RMS)."""
    def spread(mode):
        base = rows[J_L_ROWS[0]][mode]
        return max(abs(rows[r][mode] / base - 1.0) for r in J_L_ROWS[1:])
    have = all(r in rows for r in J_L_ROWS)
    return {
        "mpc_dob_beats_ff_pid_dob_rows": sum(r["mpc_dob"] < r["ff_pid_dob"]
                                             for r in rows.values()),
        "dob_improves_mpc_rows": sum(rows[n]["mpc_dob"] < rows[n]["mpc"]
                                     for n in DOB_HELPS_MPC if n in rows),
        "ff_pid_dob_more_robust_to_J_l": bool(have and spread("ff_pid_dob")
                                              < spread("mpc_dob")),
        "mpc_beats_mpc_dob_in_5_3": bool("5.3" in rows
                                         and rows["5.3"]["mpc"] < rows["5.3"]["mpc_dob"]),
    }


def score_reading(rows: dict, paper: dict) -> dict:
    """Cells within +-30 % of the paper's, mean |ln(ours / paper)|, the conclusions,
    and whether the ones the paper's ranking rests on all hold (MPC+DOB better than
    FF+PID+DOB in every row, better than MPC wherever the paper has it, FF+PID+DOB
    the more robust to J_l)."""
    ratios = [rows[n][m] / paper[n][m] for n in rows for m in PAPER_MODES]
    logs = [abs(math.log(r)) if 0 < r < math.inf else math.inf for r in ratios]
    found = conclusions(rows)
    keeps = (found["mpc_dob_beats_ff_pid_dob_rows"] == len(rows)
             and found["dob_improves_mpc_rows"] == sum(n in rows for n in DOB_HELPS_MPC)
             and found["ff_pid_dob_more_robust_to_J_l"])
    return {"cells_within_30pct": sum(abs(r - 1.0) <= WITHIN for r in ratios),
            "mean_abs_log_ratio": float(np.mean(logs)), "conclusions": found,
            "keeps_conclusions": bool(keeps)}


def _sort_key(reading: dict):
    return (not reading["keeps_conclusions"], -reading["cells_within_30pct"],
            reading["mean_abs_log_ratio"])


# -- the runs -------------------------------------------------------------------
def _mpc_job(item):
    cfg, scenarios, configs, forms = item
    changes = [{k.split(".", 1)[1]: v for k, v in c.items()} for c in configs]
    return run_mpc_lanes(cfg, changes, scenarios, [None, *forms])


def _ff_job(item):
    cfgs, scenarios = item
    return run_ff_pid_dob_lanes(cfgs, scenarios)


def _dispatch(item):
    kind, payload = item
    return _ff_job(payload) if kind == "ff" else _mpc_job(payload)


def _levels(restrict: dict) -> dict:
    levels = dict(CHOICES)
    for key, values in restrict.items():
        levels[key] = tuple(values)
    return levels


def search(cfg: StackConfig, scenarios: list[Scenario], restrict: dict | None = None,
           jobs: int | None = None, backend: str = "local", progress: bool = True,
           items_per_job: int = 2) -> dict:
    """Run every reading; returns {"readings": [...] best first, "runs": n}."""
    levels = _levels(restrict or {})
    paper = paper_table()
    names = [s.name for s in scenarios]
    mpc_keys = (*MPC_GRID, *MPC_LANES)
    configs = [dict(zip(mpc_keys, v)) for v in itertools.product(*(levels[k] for k in mpc_keys))]
    forms = list(levels["dob.form"])
    q2s = list(levels["ff_pid.q2_form"])
    # a few big batches (the cost per period is mostly numpy's per-call overhead),
    # each with every solve grid so that they cost about the same
    count = max(1, min(len(configs), (jobs or os.cpu_count() or 1) * items_per_job))
    chunks = [list(range(i, len(configs), count)) for i in range(count)]
    ff_cfgs = [cfg.with_section("ff_pid", q2_form=q).with_section("dob", form=f)
               for q in q2s for f in forms]
    items = [("mpc", (cfg, scenarios, [configs[i] for i in chunk], forms)) for chunk in chunks]
    items.append(("ff", (ff_cfgs, scenarios)))
    results = parallel_map(_dispatch, items, backend=backend, jobs=jobs, progress=progress,
                           desc="readings")
    ff_res = results[-1]
    ff = {qf: i for i, qf in enumerate(itertools.product(q2s, forms))}
    where = {}
    for chunk, res in zip(chunks, results[:-1]):
        for j, i in enumerate(chunk):
            where[i] = (res, j)

    readings = []
    for i, mpc_choice in enumerate(configs):
        res, c = where[i]
        for (fi, form), q2, scoring in itertools.product(enumerate(forms), q2s,
                                                         levels["scoring"]):
            field = "rms" if scoring == "control_period" else "rms_fine"
            f = ff[(q2, form)]
            ff_rms = getattr(ff_res, field)[f]
            mpc_rms, dob_rms = getattr(res, field)[c, 0], getattr(res, field)[c, 1 + fi]
            rows = {n: {"mpc": float(mpc_rms[s]), "mpc_dob": float(dob_rms[s]),
                        "ff_pid_dob": float(ff_rms[s])} for s, n in enumerate(names)}
            choices = dict(mpc_choice, **{"ff_pid.q2_form": q2, "dob.form": form,
                                          "scoring": scoring})
            reading = {"choices": choices, **score_reading(rows, paper)}
            reading["limit"] = {
                "mpc_solves_with_a_limit_in_the_way": int(res.limit_solves[c, [0, 1 + fi]]
                                                          .sum()),
                "saturated_periods": int(res.saturated_steps[c, [0, 1 + fi]].sum()
                                         + ff_res.saturated_steps[f].sum()),
                "diverged_runs": int(res.diverged[c, [0, 1 + fi]].sum()
                                     + ff_res.diverged[f].sum())}
            reading["rows"] = {n: {m: round(v, 6) for m, v in r.items()}
                               for n, r in rows.items()}
            readings.append(reading)
    readings.sort(key=_sort_key)
    runs = len(configs) * (1 + len(forms)) * len(names) + len(ff_cfgs) * len(names)
    return {"readings": readings, "runs": runs}


# -- reporting --------------------------------------------------------------------
def front(readings: list[dict], rows: int) -> list[dict]:
    """The readings no other beats on both cells within +-30 % and conclusions kept
    (of the four; ``rows`` Table III rows), best cells first."""
    def kept(r):
        c = r["conclusions"]
        return (c["mpc_dob_beats_ff_pid_dob_rows"] == rows) \
            + (c["dob_improves_mpc_rows"] == len(DOB_HELPS_MPC)) \
            + c["ff_pid_dob_more_robust_to_J_l"] + c["mpc_beats_mpc_dob_in_5_3"]
    points = {}
    for r in readings:
        key = (r["cells_within_30pct"], kept(r))
        if key not in points or r["mean_abs_log_ratio"] < points[key]["mean_abs_log_ratio"]:
            points[key] = r
    out = [r for (cells, k), r in points.items()
           if not any(c2 >= cells and k2 >= k and (c2, k2) != (cells, k)
                      for (c2, k2) in points)]
    out.sort(key=lambda r: -r["cells_within_30pct"])
    return [{"cells_within_30pct": r["cells_within_30pct"], "conclusions_kept": kept(r),
             "mean_abs_log_ratio": round(r["mean_abs_log_ratio"], 4),
             "choices": r["choices"]} for r in out]


def reading_config(cfg: StackConfig, choices: dict) -> StackConfig:
    """``cfg`` with a reading's choices set (the scoring is not a key)."""
    for key, value in choices.items():
        if key == "scoring":
            continue
        section, name = key.split(".", 1)
        cfg = cfg.with_section(section, **{name: value})
    return cfg


def config_choices(cfg: StackConfig) -> dict:
    """The reading ``cfg`` is (scored at the control period, as Table III is)."""
    out = {}
    for key in CHOICES:
        if key == "scoring":
            out[key] = "control_period"
            continue
        section, name = key.split(".", 1)
        out[key] = getattr(getattr(cfg, section), name)
    return out


def _verify_job(item):
    cfg, scenario, mode = item
    return simulate(cfg, scenario, mode).rms_error


def verify(cfg: StackConfig, readings: list[dict], scenarios: list[Scenario], jobs, backend,
           progress) -> dict:
    """The best reading's cells through the full loop (OSQP, ``inprocess.simulate``,
    scored at the control period as it scores): the largest relative difference to
    the batched runs of the same reading scored so."""
    choices = dict(readings[0]["choices"], scoring="control_period")
    same = next((r for r in readings if r["choices"] == choices), None)
    if same is None:
        return {"checked": False, "why": "control-period scoring not among the levels"}
    c = reading_config(cfg, choices)
    work = [(c, s, m) for s in scenarios for m in PAPER_MODES]
    full = parallel_map(_verify_job, work, backend=backend, jobs=jobs, progress=progress,
                        desc="verify")
    worst = max(abs(rms / same["rows"][s.name][m] - 1.0)
                for (_, s, m), rms in zip(work, full))
    return {"checked": True, "choices": choices, "runs": len(work),
            "max_relative_difference": worst}


def _restrictions(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or key not in CHOICES:
            raise ConfigError(f"--only {item!r}: expected KEY=V1,V2 with KEY one of "
                              f"{', '.join(CHOICES)}")
        out[key] = []
        for text in raw.split(","):
            match = [v for v in CHOICES[key] if str(v).lower() == text.lower() or
                     (isinstance(v, float) and _float(text) == v)]
            if not match:
                raise ConfigError(f"--only {item!r}: {text!r} is not a level of {key} "
                                  f"({', '.join(map(str, CHOICES[key]))})")
            out[key].append(match[0])
    return out


def _float(text):
    try:
        return float(text)
    except ValueError:
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--config", default=None, help="stack parameter file (default config/sea.yaml)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--backend", choices=BACKENDS, default="local")
    ap.add_argument("--only", action="append", default=[], metavar="KEY=V1,V2",
                    help="restrict a choice to some of its levels (repeatable)")
    ap.add_argument("--duration", type=float, default=None,
                    help="shorten every scenario to this many seconds (a quick look)")
    ap.add_argument("--rows", type=int, default=50, help="readings written with their rows")
    ap.add_argument("--no-verify", action="store_true",
                    help="skip re-running the best reading through the full loop")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--markdown", action="store_true",
                    help="print the top readings and the front of <out>/readings*.json as "
                         "Markdown, run nothing")
    args = ap.parse_args(argv)
    if args.markdown:
        try:
            readings = json.loads((Path(args.out) / "readings.json").read_text())
            summary = json.loads((Path(args.out) / "readings_summary.json").read_text())
        except (OSError, ValueError) as err:
            print(f"error: --markdown: cannot read {args.out}/readings*.json: {err}",
                  file=sys.stderr)
            return 2
        print(markdown(readings, summary))
        return 0
    try:
        cfg = load_stack_config(args.config)
        restrict = _restrictions(args.only)
        if args.duration is not None and not 0 < args.duration <= 1e3:
            raise ConfigError(f"--duration {args.duration}: expected (0, 1000] s")
        scenarios = [load_scenario(scenario_path(n)) for n in list_scenarios()]
        if args.duration is not None:
            scenarios = [dataclasses.replace(s, duration_s=args.duration) for s in scenarios]
    except ValueError as err:  # ConfigError too
        print(f"error: {err}", file=sys.stderr)
        return 2
    progress = not args.no_progress
    t0, c0 = time.perf_counter(), cpu_seconds()
    found = search(cfg, scenarios, restrict, args.jobs, args.backend, progress)
    readings = found["readings"]
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    check = {"checked": False}
    if not args.no_verify and readings:
        check = verify(cfg, readings, scenarios, args.jobs, args.backend, progress)
    today = config_choices(cfg)
    rank = next((i for i, r in enumerate(readings) if r["choices"] == today), None)
    pareto = front(readings, len(scenarios))
    for i, r in enumerate(readings):
        if i >= args.rows and i != rank:  # today's configuration keeps its rows too
            r.pop("rows", None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "readings.json").write_text(json.dumps(readings, indent=1))
    summary = {"readings": len(readings), "runs": found["runs"],
               "search_wall_s": round(wall, 1), "search_cpu_s": round(cpu, 1),
               "jobs": args.jobs, "duration_s": args.duration or scenarios[0].duration_s,
               "verification": check, "config_rank": rank, "config_choices": today,
               "keeping_conclusions": sum(r["keeps_conclusions"] for r in readings),
               "front": pareto, "levels": {k: list(v) for k, v in
                                                    _levels(restrict).items()}}
    (out / "readings_summary.json").write_text(json.dumps(summary, indent=1))
    for r in readings[:10]:
        c = r["conclusions"]
        print(f"{r['cells_within_30pct']:2d} cells, mean |ln| {r['mean_abs_log_ratio']:.3f}, "
              f"keeps {r['keeps_conclusions']}, 5.3 {c['mpc_beats_mpc_dob_in_5_3']}: "
              f"{r['choices']}")
    print(f"{len(readings)} readings from {found['runs']} runs in {wall:.0f} s "
          f"({cpu:.0f} s CPU); today's configuration ranks {rank}; verification {check}; "
          f"wrote {out / 'readings.json'}")
    return 0


_SHORT = {"mpc.sample_time_s": "T_mpc", "mpc.reference_preview": "preview",
          "mpc.squared_weights": "squared", "mpc.output_unit": "unit",
          "mpc.input_weight_on": "W_u on", "mpc.estimator_disturbance_variance": "variance",
          "ff_pid.q2_form": "Q2", "dob.form": "DOB form", "scoring": "scoring"}


def markdown(readings: list[dict], summary: dict, top: int = 10) -> str:
    """The top readings and the front as Markdown tables (for docs/reproduction.md)."""
    keys = list(_SHORT)
    head = "| # | " + " | ".join(_SHORT[k] for k in keys) + \
        " | cells ±30 % | mean abs ln | MPC+DOB < FF+PID+DOB | DOB helps MPC (of 8) | " \
        "FF+PID+DOB robust to J_l | MPC < MPC+DOB in 5.3 |"
    rule = "|" + "---|" * (len(keys) + 7)

    def line(i, r):
        c = r["choices"]
        k = r["conclusions"]
        cells = " | ".join(f"{c[x] * 1e3:g} ms" if x == "mpc.sample_time_s" else str(c[x])
                           for x in keys)
        return (f"| {i} | {cells} | {r['cells_within_30pct']} | "
                f"{r['mean_abs_log_ratio']:.3f} | {k['mpc_dob_beats_ff_pid_dob_rows']} | "
                f"{k['dob_improves_mpc_rows']} | {k['ff_pid_dob_more_robust_to_J_l']} | "
                f"{k['mpc_beats_mpc_dob_in_5_3']} |")
    lines = [head, rule] + [line(i + 1, r) for i, r in enumerate(readings[:top])]
    lines += ["", "| cells ±30 % | conclusions kept (of 4) | mean abs ln | reading |",
              "|---|---|---|---|"]
    for f in summary["front"]:
        lines.append(f"| {f['cells_within_30pct']} | {f['conclusions_kept']} | "
                     f"{f['mean_abs_log_ratio']} | "
                     + ", ".join(f"{_SHORT[k]} {v}" for k, v in f["choices"].items()) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
