"""The main job (``make demo``): the paper benchmark in-process and through the ROS nodes.

1. In-process Table III, all modes (``sea_sim.paper.table3``): results/table3.json + plots.
2. Every Table III row x paper mode through the nodes in lockstep, each run
   recorded to MCAP (results/runs/s<row>_<mode>.mcap); composed in one process
   by default (fast), ``--separate`` for one process per node.
3. The recordings scored offline (``sea_sim.paper.score_table``): results/recorded/table3.json +
   plots, and the largest difference to the in-process scores (must be ~0:
   lockstep through the nodes is the in-process run).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sea_control.force_controller import PAPER_MODES
from sea_control.scenario import list_scenarios
from sea_sim.paper import score_table, table3


def run_through_nodes(row: str, mode: str, runs: Path, domain: int, separate: bool) -> dict:
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", row, "--mode", mode,
           "--clock", "lockstep", "--record", str(runs / f"s{row}_{mode}.mcap"),
           "--domain-id", str(domain), "--timeout", "600"]
    if not separate:
        cmd.append("--composed")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {"ok": False}
    if proc.returncode != 0 or not summary.get("ok"):
        summary.setdefault("failure", proc.stderr[-1000:])
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--separate", action="store_true", help="one process per node")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="node graphs run side by side (each on its own ROS domain)")
    ap.add_argument("--skip-inprocess", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.skip_inprocess:
        print("== 1. Table III in-process ==", flush=True)
        if table3.main(["--out", str(out)]) != 0:
            return 1
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    for old in runs.glob("*.mcap"):
        old.unlink()
    work = [(row, mode) for row in list_scenarios() for mode in PAPER_MODES]
    print(f"\n== 2. {len(work)} runs through the nodes (lockstep, "
          f"{'separate processes' if args.separate else 'composed'}), recorded ==", flush=True)
    t0 = time.perf_counter()
    base = 60 + os.getpid() % 40
    with ThreadPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        futures = [pool.submit(run_through_nodes, row, mode, runs, base + i % max(args.jobs, 1),
                               args.separate) for i, (row, mode) in enumerate(work)]
        summaries = []
        for (row, mode), fut in zip(work, futures):
            s = fut.result()
            summaries.append(s)
            state = "ok" if s.get("ok") else f"FAILED: {s.get('failure', '')[:200]}"
            print(f"  row {row:>3} {mode:<10} RMS {s.get('rms_nm', float('nan')):.4f} N m, "
                  f"{s.get('samples', 0)} samples, {s.get('wall_s', 0):.1f} s  {state}", flush=True)
    print(f"  {len(work)} runs in {time.perf_counter() - t0:.0f} s", flush=True)
    failed = [s for s in summaries if not s.get("ok")]

    print("\n== 3. The recordings scored offline ==", flush=True)
    rc = score_table.main([str(runs), "--out", str(out / "recorded")])
    recorded = json.loads((out / "recorded" / "table3.json").read_text())["rows"]
    if not args.skip_inprocess:
        inproc = json.loads((out / "table3.json").read_text())["rows"]
        diffs = [abs(recorded[r][m] - inproc[r][m]) for r in recorded for m in recorded[r]
                 if m in inproc.get(r, {})]
        print(f"largest |RMS(recorded through the nodes) - RMS(in-process)|: "
              f"{max(diffs):.2e} N m over {len(diffs)} runs (both JSONs round to 1e-6 N m)")
    if failed:
        print(f"error: {len(failed)} run(s) failed", file=sys.stderr)
        return 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
