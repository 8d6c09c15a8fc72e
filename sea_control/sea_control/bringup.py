"""Bring the stack up for one scenario and mode, run it to the end, stop it cleanly.

    bringup --scenario 1 --mode mpc_dob --clock lockstep            # separate processes
    bringup --scenario 1 --mode mpc_dob --clock realtime --composed  # one process
    bringup ... --record run.mcap                                    # + the MCAP recorder

The equivalent of ``ros2 launch sea_control sea.launch.py`` on hosts that have
ros2launch (this machine has none). Exit status: 0 when the plant finished the
scenario and every node stopped cleanly; 1 when a node died or the run failed;
2 for bad arguments. Prints the run summary as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sea_control.force_controller import MODES
from sea_control.params import ConfigError, config_dir
from sea_control.processes import TEARDOWN_HUNG_RETURNCODE, stop_processes

__all__ = ["main", "node_command", "NODES"]

# (package, executable, python module) of each node, in start order
NODES = {
    "plant": ("sea_sim", "plant", "sea_sim.nodes.plant_node"),
    "reference": ("sea_sim", "reference", "sea_sim.nodes.reference_node"),
    "dob": ("sea_control", "dob", "sea_control.nodes.dob_node"),
    "controller": ("sea_control", "controller", "sea_control.nodes.controller_node"),
    "recorder": ("sea_control", "recorder", "sea_control.nodes.recorder_node"),
}


def node_command(name: str) -> list[str]:
    """The installed executable (what ``ros2 run`` runs), else ``python -m``."""
    package, exe, module = NODES[name]
    try:
        from ament_index_python.packages import get_package_prefix
        path = Path(get_package_prefix(package)) / "lib" / package / exe
        if path.is_file():
            return [str(path)]
    except Exception:  # noqa: BLE001 - not installed: fall back to the module
        pass
    return [sys.executable, "-m", module]


def node_parameters(name: str, args) -> dict:
    common = {"clock_mode": args.clock}
    per_node = {
        "plant": {"scenario": args.scenario, "duration_s": float(args.duration or 0.0),
                  "result_path": str(args.result), "publish_reference": args.reference_from_plant,
                  "expected_subscribers": (2 if args.reference_from_plant else 3)
                  + (1 if args.record else 0)},
        "reference": {"scenario": args.scenario},
        "dob": {},
        "controller": {"mode": args.mode},
        "recorder": {"output": str(args.record), "scenario": args.scenario, "mode": args.mode,
                     "params_file": str(args.params_file)},
    }[name]
    if name in ("reference", "recorder"):
        common = {}
    return {**common, **per_node}


def ros_args(params: dict, params_file: Path) -> list[str]:
    out = ["--ros-args", "--params-file", str(params_file)]
    for key, value in params.items():
        text = json.dumps(value) if isinstance(value, str) else str(value).lower() \
            if isinstance(value, bool) else repr(value)
        out += ["-p", f"{key}:={text}"]
    return out


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU time of a live process [s] (Linux /proc), None if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuMeter:
    """CPU % of each node over the last ``window_s`` of the run (start-up excluded)."""

    def __init__(self, window_s: float):
        self.window_s, self.samples = window_s, {}

    def sample(self, name: str, cpu_s: float | None) -> None:
        if cpu_s is not None:
            self.samples.setdefault(name, []).append((time.monotonic(), cpu_s))

    def percent(self, end: float) -> dict:
        out = {}
        for name, samples in self.samples.items():
            inside = [s for s in samples if end - self.window_s <= s[0] <= end]
            if len(inside) >= 2 and inside[-1][0] > inside[0][0]:
                (t0, c0), (t1, c1) = inside[0], inside[-1]
                out[name] = round(100.0 * (c1 - c0) / (t1 - t0), 1)
        return out


def run_separate(args, names) -> tuple[int, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    procs = {}
    for name in names:
        cmd = node_command(name) + ros_args(node_parameters(name, args), args.params_file)
        procs[name] = subprocess.Popen(cmd, env=env, start_new_session=True)
    deadline = time.monotonic() + args.timeout
    failure = ""
    while time.monotonic() < deadline:
        for name, p in procs.items():
            args.cpu.sample(name, process_cpu_s(p.pid))
        if procs["plant"].poll() is not None:
            break
        dead = [n for n, p in procs.items() if n != "plant" and p.poll() is not None]
        if dead:
            failure = f"node(s) died: {', '.join(f'{n} (exit {procs[n].returncode})' for n in dead)}"
            break
        time.sleep(0.05)
    else:
        failure = f"run did not finish within {args.timeout} s"
    forced = stop_processes(procs.values())
    names = [n for n, p in procs.items() if p in forced]
    if names:
        failure = failure or f"{', '.join(names)} ignored SIGINT and was killed"
    hung = [n for n, p in procs.items() if p.returncode == TEARDOWN_HUNG_RETURNCODE]
    if hung:  # after the run, inside rclpy: reported, not a failed run
        args.warnings.append(f"teardown hung in rclpy, ended by its watchdog: {', '.join(hung)}")
    if not failure:
        bad = {n: p.returncode for n, p in procs.items()
               if p.returncode not in (0, -2, TEARDOWN_HUNG_RETURNCODE)}
        if bad:
            failure = "non-zero exit: " + ", ".join(f"{n}={c}" for n, c in bad.items())
    return (1 if failure else 0), failure


def run_composed(args, names) -> tuple[int, str]:
    """All nodes in this process on one EventsExecutor (the fastest wiring here)."""
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from rclpy.parameter import Parameter

    from sea_control.nodes.runner import run_nodes

    def factory(name):
        package, exe, module = NODES[name]
        import importlib
        mod = importlib.import_module(module)
        cls = next(getattr(mod, a) for a in mod.__all__ if a.endswith("Node"))
        overrides = [Parameter(k, value=v) for k, v in node_parameters(name, args).items()]
        return lambda: cls(parameter_overrides=overrides)

    deadline = time.monotonic() + args.timeout

    next_sample = [0.0]

    def until(nodes):  # called after every executor event: keep it cheap
        now = time.monotonic()
        if now >= next_sample[0]:
            args.cpu.sample("composed", process_cpu_s(os.getpid()))
            next_sample[0] = now + 0.05
        return nodes[0].finished or now > deadline

    rc = run_nodes([factory(n) for n in names],
                   ["--ros-args", "--params-file", str(args.params_file)], until=until)
    if rc:
        return rc, "a node failed to start"
    if time.monotonic() > deadline:
        return 1, f"run did not finish within {args.timeout} s"
    return 0, ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1", help="Table III row or scenario YAML path")
    ap.add_argument("--mode", default="mpc_dob", help=f"one of {', '.join(MODES)}")
    ap.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"))
    ap.add_argument("--composed", action="store_true", help="all nodes in one process")
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: scenario)")
    ap.add_argument("--reference-from-plant", action="store_true",
                    help="the plant publishes the reference (no reference node)")
    ap.add_argument("--record", type=Path, default=None, help="write an MCAP recording here")
    ap.add_argument("--result", type=Path, default=None, help="trajectory .npz (default: temp)")
    ap.add_argument("--params-file", type=Path, default=None,
                    help="ROS parameter file (default config/sea.yaml)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)))
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after [s]")
    args = ap.parse_args(argv)
    if args.mode not in MODES:
        print(f"error: unknown mode {args.mode!r}; valid modes: {', '.join(MODES)}",
              file=sys.stderr)
        return 2
    try:
        args.params_file = args.params_file or config_dir() / "sea.yaml"
        from sea_sim.scenario import load_scenario_param
        load_scenario_param(args.scenario)
    except (ConfigError, ImportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tmp = None
    if args.result is None:
        tmp = tempfile.mkdtemp(prefix="sea_run_")
        args.result = Path(tmp) / "result.npz"
    names = ["plant"] + ([] if args.reference_from_plant else ["reference"]) \
        + ["dob", "controller"] + (["recorder"] if args.record else [])
    window = 0.8 * (args.duration or load_scenario_param(args.scenario).duration_s)
    args.cpu = CpuMeter(window)
    args.warnings = []
    t0 = time.perf_counter()
    rc, failure = (run_composed if args.composed else run_separate)(args, names)
    wall = time.perf_counter() - t0
    cpu_pct = args.cpu.percent(time.monotonic())
    summary = {"ok": False, "wall_s": round(wall, 2), "wiring":
               "composed" if args.composed else "separate"}
    if args.result.is_file():
        import numpy as np
        with np.load(args.result) as data:
            summary.update(json.loads(str(data["summary"])))
        summary["ok"] = rc == 0
        summary["cpu_pct"] = cpu_pct
    elif not failure:
        rc, failure = 1, "the plant wrote no result"
    if failure:
        summary["failure"] = failure
    if args.warnings:
        summary["warnings"] = args.warnings
    print(json.dumps(summary))
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
