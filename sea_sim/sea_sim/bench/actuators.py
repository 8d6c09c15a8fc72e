"""Several actuators in one process: N sets of plant, DOB and controller nodes, each
set under its own namespace (``/a0``, ``/a1``, ...: its own topics), composed on one
executor (``sea_control.nodes.runner.run_nodes``), each plant publishing its
reference (no reference node). The robot layout for N modules, with simulated
plants in the drivers' place.

    python -m sea_sim.bench.actuators                         # N = 1, 2, 4, real time
    python -m sea_sim.bench.actuators --actuators 2 --clock lockstep --duration 0.5

Each N runs in a process of its own (a fresh DDS participant per run, its own
domain). Writes ``results/bench_actuators.json``:

    {"realtime" | "lockstep": {"actuators": {"<n>": {
        "cpu_us_per_period",          # CPU of the process from arming to the end / samples [us]
        "cpu_us_per_period_per_actuator",
        "fresh_ratio" [per actuator], "rms_nm" [..], "rms_ratio" [.. / in-process],
        "faults" [per actuator: the plant's safety faults], "wall_s",
        "inprocess_rms_nm", "bare_loop_on_time_ratio"}}},
     "mode", "scenario", "duration_s"}

``make bench-ros`` runs the same (``scaling``) for N = 1, 2, 4 in real time into
``realtime.actuators.<n>`` of ``results/bench_ros.json``.

In lockstep every actuator must equal the in-process run (rms_ratio 1 to the
JSON's precision); in real time the targets are the issue's (fresh >= the bare
loop - 1 point, RMS <= 1.05x in-process, per actuator), reported, never asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["run_one", "scaling", "main"]


def _factories(n: int, args, results: Path):
    """Node factories for N actuators: plant, DOB, controller under /a<i>, started
    configured and active (the plant arms once its DOB and controller are there)."""
    from rclpy.parameter import Parameter

    from sea_control.nodes.controller_node import ControllerNode
    from sea_control.nodes.dob_node import DobNode
    from sea_sim.sim.bringup import activated
    from sea_sim.sim.nodes.plant_node import PlantNode

    def make(cls, name, ns, params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        build = lambda: cls(namespace=ns, parameter_overrides=overrides)  # noqa: E731
        build.node_name = name
        return activated(build, name)

    out = []
    for i in range(n):
        ns = f"/a{i}"
        clock = {"clock_mode": args.clock}
        out += [make(ControllerNode, "controller", ns,
                     {**clock, "mode": args.mode, "autostart": False}),
                make(DobNode, "dob", ns, clock),
                make(PlantNode, "plant", ns,
                     {**clock, "scenario": args.scenario, "duration_s": args.duration,
                      "publish_reference": True, "expected_subscribers": 2,
                      "result_path": str(results / f"a{i}.npz"), "autostart": False})]
    return out


def run_one(args) -> dict:
    """One run of N actuators in this process; the figures of each."""
    import numpy as np

    from sea_control.nodes import runner

    n = args.actuators_one
    results = Path(tempfile.mkdtemp(prefix="sea_actuators_"))
    factories = _factories(n, args, results)
    window = {}

    def until(nodes):
        plants = [x for x in nodes if hasattr(x, "finished")]
        if "start" not in window and plants and all(p.armed for p in plants):
            window["start"], window["cpu0"] = time.monotonic(), time.process_time()
        if plants and all(p.finished for p in plants):
            window.setdefault("end", time.monotonic())
            window.setdefault("cpu1", time.process_time())
            return True
        return False

    t0 = time.monotonic()
    rc = runner.run_nodes(factories, ["--ros-args"], until=until)
    if rc or "end" not in window:
        return {"error": f"run failed (exit {rc}): {runner.startup_failure() or 'not finished'}"}
    # per sample of the run: in real time a sample is a period; in lockstep the
    # loop runs as fast as it can, and this is its CPU cost per sample
    samples = max(args.duration / args.sample_time_s, 1.0)
    cpu_us = (window["cpu1"] - window["cpu0"]) / samples * 1e6
    per = []
    for i in range(n):
        with np.load(results / f"a{i}.npz") as data:
            per.append(json.loads(str(data["summary"])))
    return {"cpu_us_per_period": round(cpu_us, 1),
            "cpu_us_per_period_per_actuator": round(cpu_us / n, 1),
            "fresh_ratio": [round(s["fresh_ratio"], 4) for s in per],
            "rms_nm": [s["rms_nm"] for s in per],
            "faults": [s.get("faults", []) for s in per],
            "wall_s": round(time.monotonic() - t0, 2)}


def _machine_on_time(seconds: float = 2.0) -> float:
    """The share of a bare 1 kHz absolute-deadline loop's wake-ups less than half a
    period late: what the host allows at the moment."""
    period, t0 = 1e-3, time.monotonic()
    on, k = 0, 0
    while (k := k + 1) * period < seconds:
        due = t0 + k * period
        time.sleep(max(0.0, due - time.monotonic()))
        on += time.monotonic() - due < period / 2
    return on / max(k - 1, 1)


def scaling(counts, clock: str, mode: str, scenario: str, duration: float,
            domain_id: int | None = None) -> dict:
    """Runs of N actuators for each N of ``counts``, each in a process of its own:
    {"<n>": run_one's figures + ``rms_ratio`` per actuator, ``inprocess_rms_nm`` and
    ``bare_loop_on_time_ratio`` (a bare 1 kHz loop's on-time share just before the
    run, in real time)}."""
    import dataclasses

    from sea_control.params import load_stack_config
    from sea_control.scenario import load_scenario_param
    from sea_sim.sim.inprocess import simulate

    cfg = load_stack_config()
    scen = dataclasses.replace(load_scenario_param(scenario), duration_s=duration)
    reference_rms = simulate(cfg, scen, mode).rms_error
    out = {}
    for k, n in enumerate(counts):
        bare = _machine_on_time() if clock == "realtime" else None
        env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id or 60 + k),
               "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        cmd = [sys.executable, "-m", "sea_sim.bench.actuators", "--actuators-one", str(n),
               "--clock", clock, "--mode", mode, "--scenario", scenario,
               "--duration", str(duration), "--sample-time-s", str(cfg.sample_time_s)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                              timeout=120 + 20 * duration * n)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        row = json.loads(lines[-1]) if lines else {
            "error": f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}"}
        if "rms_nm" in row:
            row["rms_ratio"] = [round(r / reference_rms, 4) for r in row["rms_nm"]]
        row["inprocess_rms_nm"] = reference_rms
        row["bare_loop_on_time_ratio"] = None if bare is None else round(bare, 4)
        out[str(n)] = row
        print(f"{n} actuator(s), {clock}: " + (row.get("error") or (
            f"CPU {row['cpu_us_per_period']} us/period, fresh {row['fresh_ratio']}, "
            f"RMS x{row['rms_ratio']}")), flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.actuators",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--actuators", default="1,2,4", help="N values, comma-separated")
    ap.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    ap.add_argument("--mode", default="mpc_dob")
    ap.add_argument("--scenario", default="1")
    ap.add_argument("--duration", type=float, default=5.0, help="run length [s]")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--out", default="results/bench_actuators.json")
    ap.add_argument("--actuators-one", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--sample-time-s", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.duration <= 0:
        ap.error("--duration must be positive")
    if args.actuators_one is not None:
        print(json.dumps(run_one(args)), flush=True)
        return 0
    try:
        counts = [int(x) for x in args.actuators.split(",")]
        if any(c < 1 or c > 16 for c in counts):
            raise ValueError
    except ValueError:
        ap.error(f"--actuators {args.actuators!r}: whole numbers from 1 to 16, comma-separated")

    out = {"mode": args.mode, "scenario": args.scenario, "duration_s": args.duration,
           args.clock: {"actuators": scaling(counts, args.clock, args.mode, args.scenario,
                                             args.duration, args.domain_id)}}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
