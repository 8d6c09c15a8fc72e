"""ROS benchmark: the node graph in lockstep and in real time, separate and composed.

Writes ``results/bench_ros.json``:

    {"lockstep": {"<wiring>": {"<mode>": {"samples_per_s", "arming_s", "rms_nm",
                                          "inprocess_rms_nm"}}},
     "realtime": {"<wiring>": {"mode", "fresh_ratio", "latency_us": {"median", "p99"},
                               "cpu_pct": {"<node>": ..}, "arming_s", ...}},
     "machine_on_time_ratio": ..}

wiring: separate, composed, separate_reference_from_plant. samples_per_s counts
from the arming on (the plant's first valid answer; ``arming_s`` is the wait).

Targets (2-core VM): lockstep >= 1000 samples/s separate, >= 3000 composed; real
time fresh ratio >= 95 % separate, >= 99 % composed. ``machine_on_time_ratio`` is
a bare 1 kHz absolute-deadline loop running during the real-time runs: the
share of its wake-ups less than half a period late, i.e. what the machine itself
allows.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from sea_control.force_controller import PAPER_MODES
from sea_control.params import load_stack_config
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.inprocess import simulate


# "separate_reference_from_plant": separate processes, the plant publishing the
# reference (no reference node), the cheapest separate wiring.
WIRINGS = {"separate": [], "composed": ["--composed"],
           "separate_reference_from_plant": ["--reference-from-plant"]}


def bringup(*args: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-m", "sea_sim.bringup", "--result",
                               str(Path(tmp) / "r.npz"), *args],
                              capture_output=True, text=True, timeout=600)
    lines = proc.stdout.strip().splitlines()
    if not lines:
        raise RuntimeError(f"bringup printed nothing: {proc.stderr[-2000:]}")
    return json.loads(lines[-1])


class BareLoop(threading.Thread):
    """A 1 kHz absolute-deadline loop that does nothing but note its lateness."""

    def __init__(self, period_s: float = 1e-3):
        super().__init__(daemon=True)
        self.period, self.lateness, self._halt = period_s, [], threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._halt.is_set():
            k += 1
            deadline = t0 + k * self.period
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            self.lateness.append(time.monotonic() - deadline)

    def stop(self) -> float:
        self._halt.set()
        self.join()
        late = np.asarray(self.lateness)
        return float(np.mean(late < 0.5 * self.period)) if late.size else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1")
    ap.add_argument("--lockstep-duration", type=float, default=3.0)
    ap.add_argument("--realtime-duration", type=float, default=10.0)
    ap.add_argument("--realtime-mode", default="mpc_dob")
    ap.add_argument("--domain-id", type=int, default=77)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    cfg = load_stack_config()
    scenario = load_scenario(scenario_path(args.scenario))
    short = dataclasses.replace(scenario, duration_s=args.lockstep_duration)
    doc = {"lockstep": {}, "realtime": {}}
    common = ["--scenario", args.scenario, "--domain-id", str(args.domain_id)]
    for wiring in WIRINGS:
        flag = WIRINGS[wiring]
        rows = {}
        for mode in PAPER_MODES:
            s = bringup(*common, "--mode", mode, "--clock", "lockstep", "--duration",
                        str(args.lockstep_duration), *flag)
            rows[mode] = {"samples_per_s": round(s["samples"] / s["run_wall_s"], 1),
                          "arming_s": round(s["arming_s"], 4), "rms_nm": s["rms_nm"],
                          "inprocess_rms_nm": simulate(cfg, short, mode).rms_error}
            print(f"lockstep {wiring} {mode}: {rows[mode]}", file=sys.stderr)
        doc["lockstep"][wiring] = rows
    on_time = []
    for wiring in WIRINGS:
        flag = WIRINGS[wiring]
        loop = BareLoop()
        loop.start()
        s = bringup(*common, "--mode", args.realtime_mode, "--clock", "realtime",
                    "--duration", str(args.realtime_duration), *flag)
        on_time.append(loop.stop())
        doc["realtime"][wiring] = {
            "mode": args.realtime_mode, "fresh_ratio": s["fresh_ratio"],
            "latency_us": {"median": s["latency_us_median"], "p99": s["latency_us_p99"]},
            "cpu_pct": s.get("cpu_pct", {}), "rms_nm": s["rms_nm"],
            "stale_command_periods": s["stale_command_periods"],
            "arming_s": round(s["arming_s"], 4)}
        print(f"realtime {wiring}: {doc['realtime'][wiring]}", file=sys.stderr)
    doc["machine_on_time_ratio"] = round(float(np.mean(on_time)), 4)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_ros.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
