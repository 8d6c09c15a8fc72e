"""What each of the paper's open choices does to Table III, one at a time.

    python -m sea_sim.paper.choices          # -> results/choices.json and a Markdown table

Each variant is config/sea.yaml with one or two parameters changed; for each it
reports the three paper modes' RMS per row and whether the paper's rankings hold.
The choices interact, so the reading closest to the paper comes from the full
factorial of ``sea_sim.paper.readings``, not from these.

``--engine batch`` (the default) runs each variant's table on the batched engine
(``sea_sim.batch``), ``loop`` a scalar loop per run on every core; the time and
CPU time they took go to stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from sea_control.force_controller import PAPER_MODES
from sea_control.params import load_stack_config
from sea_control.scenario import list_scenarios
from sea_sim.analysis.parallel import cpu_seconds
from sea_sim.paper.table3 import ENGINES, apply_overrides, paper_table, run_table

VARIANTS = {
    "default (config/sea.yaml)": [],
    "MPC: MATLAB default estimator (variance 1)": ["mpc.estimator_disturbance_variance=1.0"],
    "MPC: estimator variance 1e-2": ["mpc.estimator_disturbance_variance=1.0e-2"],
    "MPC: estimator variance 1e-6": ["mpc.estimator_disturbance_variance=1.0e-6"],
    "MPC: weights not squared (eq. 6 literally)": ["mpc.squared_weights=false"],
    "MPC: error in N m, weights not squared": ["mpc.output_unit=nm", "mpc.squared_weights=false"],
    "MPC: W_u on u, not du (eq. 6 literally)": ["mpc.input_weight_on=u"],
    "MPC: reference preview": ["mpc.reference_preview=true"],
    "MPC: at 2 ms (horizon 60 ms)": ["mpc.sample_time_s=0.002"],
    "MPC: at 5 ms (horizon 150 ms)": ["mpc.sample_time_s=0.005"],
    "FF: Butterworth Q2": ["ff_pid.q2_form=butterworth"],
    "DOB: Q1 at 150 rad/s (23.9 Hz)": ["dob.q1_cutoff_hz=23.873241463784300"],
}

# Rows where the paper has MPC+DOB beating plain MPC (all but 5.3).
_DOB_HELPS_MPC = ("1", "2", "3", "4", "5.1", "5.2", "6.1", "6.2")


def rankings(rows: dict) -> dict:
    return {
        "mpc_dob_beats_ff_pid_dob_rows": sum(r["mpc_dob"] < r["ff_pid_dob"] for r in rows.values()),
        "mpc_dob_beats_mpc_rows_as_paper": sum(rows[n]["mpc_dob"] < rows[n]["mpc"]
                                               for n in _DOB_HELPS_MPC if n in rows),
        "cells_within_30pct": sum(abs(rows[n][m] / paper_table()[n][m] - 1) <= 0.3
                                  for n in rows for m in PAPER_MODES),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="batch: each variant's runs together in numpy (default); loop: "
                         "one scalar loop per run")
    args = ap.parse_args(argv)
    base = load_stack_config()
    scenarios = list_scenarios()
    doc = {}
    t0, c0 = time.perf_counter(), cpu_seconds()
    for name, overrides in VARIANTS.items():
        cfg = apply_overrides(base, overrides)
        results = run_table(cfg, scenarios, list(PAPER_MODES), os.cpu_count() or 1,
                            progress=False, engine=args.engine)
        rows: dict = {}
        for r in results:
            rows.setdefault(r.scenario, {})[r.mode] = round(r.rms_error, 4)
        doc[name] = {"overrides": overrides, "rows": rows, **rankings(rows)}
        print(f"{name}: {rankings(rows)}", file=sys.stderr)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    runs = len(VARIANTS) * len(scenarios) * len(PAPER_MODES)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "choices.json").write_text(json.dumps(doc, indent=2))
    print(f"{runs} runs ({args.engine} engine) in {wall:.1f} s, {cpu:.1f} s CPU "
          f"({cpu / runs:.3f} s per run)", file=sys.stderr)
    total = len(scenarios)
    print("| variant | MPC s1 / s3 / s4 / 6.1 | MPC+DOB s1 / s3 / s4 / 6.1 | FF+PID+DOB s1 / s3 / s4 |"
          f" MPC+DOB < FF+PID+DOB (of {total}) | MPC+DOB < MPC (of 8) | cells within ±30 % (of "
          f"{3 * total}) |")
    print("|---|---|---|---|---|---|---|")
    for name, d in doc.items():
        r = d["rows"]
        mpc = " / ".join(f"{r[s]['mpc']:.3f}" for s in ("1", "3", "4", "6.1"))
        dob = " / ".join(f"{r[s]['mpc_dob']:.3f}" for s in ("1", "3", "4", "6.1"))
        ff = " / ".join(f"{r[s]['ff_pid_dob']:.3f}" for s in ("1", "3", "4"))
        print(f"| {name} | {mpc} | {dob} | {ff} | {d['mpc_dob_beats_ff_pid_dob_rows']} | "
              f"{d['mpc_dob_beats_mpc_rows_as_paper']} | {d['cells_within_30pct']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
