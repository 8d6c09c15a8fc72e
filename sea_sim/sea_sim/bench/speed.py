"""In-process speed benchmark: per-step controller time per mode, QP solve time and
the whole Table III wall time. Writes ``results/bench.json`` and prints it.

Targets (2-core VM): MPC+DOB step p99 <= 200 us; whole table <= 60 s. They are
measured here, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.force_controller import MODES
from sea_control.params import load_stack_config
from sea_control.scenario import list_scenarios, load_scenario, scenario_path
from sea_sim.sim.inprocess import simulate
from sea_sim.paper.table3 import ENGINES, run_table


def percentiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": round(float(np.median(v)), 2), "p99": round(float(np.percentile(v, 99)), 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1")
    ap.add_argument("--out", default="results")
    ap.add_argument("--skip-table", action="store_true", help="skip the Table III wall time")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="the Table III engine timed (sea_sim.paper.table3 --engine)")
    args = ap.parse_args(argv)
    cfg = load_stack_config()
    scenario = load_scenario(scenario_path(args.scenario))
    step_us, solve_us = {}, []
    for mode in MODES:
        r = simulate(cfg, scenario, mode, time_steps=True)
        step_us[mode] = percentiles(r.step_time_us)
        if MODES[mode].law == "mpc":
            solve_us.append(r.solve_time_us)
    doc = {"step_us": step_us, "qp_solve_us": percentiles(np.concatenate(solve_us)),
           "scenario": args.scenario, "cpu_count": os.cpu_count()}
    if not args.skip_table:
        t0 = time.perf_counter()
        run_table(cfg, list_scenarios(), list(MODES), os.cpu_count() or 1, progress=False,
                  engine=args.engine)
        doc["table3_wall_s"] = round(time.perf_counter() - t0, 2)
        doc["table3_engine"] = args.engine
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
