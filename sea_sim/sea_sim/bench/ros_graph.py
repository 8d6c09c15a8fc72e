"""ROS benchmark: the node graph in lockstep and in real time, per wiring, against
the in-process run of the same scenario and duration.

Writes ``results/bench_ros.json``:

    {"lockstep": {"<wiring>": {"<mode>": {"samples_per_s", "arming_s", "rms_nm",
                                          "inprocess_rms_nm"}}},
     "realtime": {"<wiring>": {"mode", "duration_s", "repeats",
                               "rms_nm" {min, median, max}, "inprocess_rms_nm",
                               "rms_ratio" {..}, "fresh_ratio" {..},
                               "max_abs_force_error_nm" {..},
                               "inprocess_max_abs_force_error_nm",
                               "latency_us_median" {..}, "latency_us_p99" {..},
                               "bare_loop_on_time_ratio" {..}, "cpu_pct" {node: median},
                               "cpu_us_per_period" {..},
                               "cpu_breakdown_us_per_period" {total, compute, serialisation,
                                   main_thread_other, main_thread, middleware_threads,
                                   middleware_threads_by_name, processes, run},
                               "profile_top" {process: [[function, share], ...]} (--profile),
                               "lockstep_samples_per_s" {..} (--lockstep-rate),
                               "targets" {..}, "runs" [one dict per repetition]}},
     "realtime": {"actuators": {"<n>": ...}},   # --actuators: sea_sim.bench.actuators
     "cuts": {"<cut>": {"<wiring>": same as realtime}},   # --cuts: one change each
     "trace": {"<wiring>": {"hops_us", "compute_us", ...}},  # --trace: one traced run
     "codec_us": {"<type>": {"typed_serialize_us", "typed_deserialize_us", "raw_encode_us",
                             "raw_take_us", "new_message_us", "bytes"}},
     "machine_on_time_ratio", "host": {"add_loop_s" [before, after], "load_average_1min"},
     "compute_us": {"inprocess_cpu_us_per_sample", "controller_step_us_mean"},
     "notes": {"cpu_breakdown_us_per_period": {part: how it is measured}}}

CPU per period (``sea_sim.bench.cpu_budget``): bringup reads /proc for every process
of the graph and each of its threads when the plant arms and when its run is done
(``cpu_window`` in its summary); the total over the periods run, split into the
main threads (executor, callbacks, loop; of which ``compute``, the core's steps as
they cost in-process, and ``serialisation``, ``codec_us`` x the messages per
period) and the other threads (Fast DDS's), listed by name.

``--profile DIR``: one more real-time run per wiring with py-spy (``record
--nonblocking --function --rate 250 --format raw``) on each of the graph's processes for the
run window, ``DIR/<wiring>/<process>.txt`` (collapsed stacks); the functions with
the most own time in ``realtime.<wiring>.profile_top``.

Wirings (``WIRINGS``): ``separate`` (every node its own process), ``composed``
(one process), ``separate_reference_from_plant`` (the plant publishes the
reference), ``robot`` (plant, controller, DOB and the scenario's reference node in
one process: what a robot runs with its CAN driver in the plant's place),
``robot_reference_outside`` (the same, the reference from another process: an
application's setpoints).

Real time: every repetition runs every wiring in turn (so a change in the host's
load falls on all of them), each run beside a bare 1 kHz absolute-deadline loop
in this process whose on-time share (woken < half a period late) is what the
machine itself allows in that run. ``inprocess_*`` is sea_sim.sim.inprocess.simulate
of the same scenario, mode and duration (the lockstep result, sample for sample).

Targets (the issue's; reported in ``targets``, never asserted in tests):
composed and robot: fresh >= the bare loop's on-time share - 0.005 and RMS <=
1.05 x in-process; separate: fresh >= 0.95 and RMS <= 1.15 x in-process; every
wiring: max |force error| <= the in-process maximum + 1 N m; lockstep >= 1000
samples/s separate, >= 3000 composed.

``host.add_loop_s`` is the time of ``for i in range(10**7): s += i`` (how fast the
host ran plain Python): absolute figures move with it; compare within one run.
"""
from __future__ import annotations

import argparse
import atexit
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from sea_control.nodes import intra

from sea_control.force_controller import PAPER_MODES
from sea_control.params import config_dir, load_stack_config
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.bench import cpu_budget
from sea_sim.bench.host import HostSpeed
from sea_sim.sim.inprocess import simulate

__all__ = ["WIRINGS", "CUTS", "BareLoop", "spread", "targets", "run_summary", "main"]

WIRINGS = {
    "separate": [],
    "composed": ["--composed"],
    "separate_reference_from_plant": ["--reference-from-plant"],
    "robot": ["--group", "plant,controller,dob,reference"],
    "robot_reference_outside": ["--group", "plant,controller,dob", "--group", "reference"],
}
# the cuts of the period, each measured against the plain wiring in the same run:
# (bringup flags, or a function making them, extra environment, busy processes on
# the host)
CUTS = {
    "raw": (["--wire", "raw"], {}, 0),
    "shm": (["--dds-profile", str(config_dir() / "fastdds_one_host.xml")], {}, 0),
    "rt": (["--rt"], {}, 0),
    "raw_rt": (["--wire", "raw", "--rt"], {}, 0),
    "all": (["--wire", "raw", "--rt", "--dds-profile",
             str(config_dir() / "fastdds_one_host.xml")], {}, 0),
    "busy2": ([], {}, 2),
    "busy2_rt": (["--rt"], {}, 2),
    # every node process asks the scheduler for a 100 us slice (processes.request_slice)
    "slice": ([], {"SEA_SCHED_SLICE_US": "100"}, 0),
    "slice_busy2": ([], {"SEA_SCHED_SLICE_US": "100"}, 2),
    # what a late period applies (safety.late_command), against the shipped choice
    "late_hold": (lambda: params_variant(late_command="hold"), {}, 0),
    "late_plan": (lambda: params_variant(late_command="plan"), {}, 0),
    "late_hold_busy2": (lambda: params_variant(late_command="hold"), {}, 2),
    "late_plan_busy2": (lambda: params_variant(late_command="plan"), {}, 2),
    # the plan with a lower on-time floor for the timing fallback (safety.min_fresh_share)
    "plan_floor65": (lambda: params_variant(late_command="plan", min_fresh_share=0.65), {}, 0),
    "plan_floor50": (lambda: params_variant(late_command="plan", min_fresh_share=0.5), {}, 0),
    # ... and timing lost cleared sooner (safety.timing_recover_s)
    "plan_floor65_recover25": (lambda: params_variant(
        late_command="plan", min_fresh_share=0.65, timing_recover_s=0.25), {}, 0),
    "plan_floor50_recover25": (lambda: params_variant(
        late_command="plan", min_fresh_share=0.5, timing_recover_s=0.25), {}, 0),
    "plan_floor65_recover25_busy2": (lambda: params_variant(
        late_command="plan", min_fresh_share=0.65, timing_recover_s=0.25), {}, 2),
    # the safety values before the plan (0.1.0: hold, floor 0.8, 1 s), against the shipped ones
    "before_plan": (lambda: params_variant(
        late_command="hold", min_fresh_share=0.8, timing_recover_s=1.0), {}, 0),
}
LOCKSTEP_WIRINGS = ("separate", "composed", "separate_reference_from_plant")
# which target each wiring answers to: (fresh rule, RMS ratio bound)
TARGETS = {"separate": ("0.95", 1.15), "composed": ("bare-0.005", 1.05),
           "robot": ("bare-0.005", 1.05), "robot_reference_outside": ("bare-0.005", 1.05),
           "separate_reference_from_plant": ("0.95", 1.15)}
MAX_ERROR_MARGIN_NM = 1.0


_VARIANTS: dict = {}


def params_variant(**safety) -> list[str]:
    """``--params-file`` of config/sea.yaml with these safety keys changed (a file
    in a temporary folder, made once per variant)."""
    key = tuple(sorted(safety.items()))
    if key not in _VARIANTS:
        doc = yaml.safe_load((config_dir() / "sea.yaml").read_text())
        doc["/**"]["ros__parameters"]["safety"].update(safety)
        folder = Path(tempfile.mkdtemp(prefix="bench_ros_params_"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        path = folder / ("_".join(f"{k}_{v}" for k, v in key) + ".yaml")
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        load_stack_config(path)   # a variant the schema refuses must not run
        _VARIANTS[key] = ["--params-file", str(path)]
    return _VARIANTS[key]


def bringup(*args: str, env: dict | None = None,
            profile_dir: Path | None = None) -> tuple[dict, dict]:
    """(the run summary bringup printed, arrays of its result .npz). ``profile_dir``:
    py-spy on each of the graph's processes for the run window (``Profiler``)."""
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "r.npz"
        cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--result", str(result), *args]
        profiler = None
        if profile_dir is not None:
            profiler = Profiler(Path(tmp) / "window.jsonl", profile_dir)
            cmd += ["--window-file", str(profiler.window_file)]
            profiler.start()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                                  env=dict(os.environ, **(env or {})))
        finally:
            if profiler is not None:
                profiler.finish()
        lines = proc.stdout.strip().splitlines()
        if not lines:
            raise RuntimeError(f"bringup printed nothing: {proc.stderr[-2000:]}")
        arrays = {}
        if result.is_file():
            with np.load(result) as data:
                arrays = {k: data[k] for k in ("spring_torque", "reference_torque", "fresh")}
    return json.loads(lines[-1]), arrays


def py_spy() -> str | None:
    """The py-spy executable: $SEA_PY_SPY, else on PATH (the venv's), else None."""
    return os.environ.get("SEA_PY_SPY") or shutil.which("py-spy")


class Profiler(threading.Thread):
    """py-spy (a sampling profiler) on each process of a bringup run for its run
    window: bringup appends the window's open and close, with the pids, to
    ``window_file`` (``--window-file``); at open one ``py-spy record`` per process
    (``--nonblocking``: the process is not stopped to be read; ``--function``: frames
    by function, not line), stopped with SIGINT at close (it then writes
    ``profile_dir/<process>.txt``, collapsed stacks; its own output in
    ``<process>.log``)."""

    RATE_HZ = 250

    def __init__(self, window_file: Path, profile_dir: Path):
        super().__init__(daemon=True, name="profiler")
        self.window_file, self.profile_dir = window_file, profile_dir
        self.procs: dict = {}
        self._done = threading.Event()

    def _events(self) -> list[dict]:
        try:
            return [json.loads(line) for line in self.window_file.read_text().splitlines()
                    if line.strip()]
        except (OSError, ValueError):
            return []

    def run(self) -> None:
        exe = py_spy()
        started = False
        while not self._done.wait(0.02):
            events = {e["event"]: e for e in self._events()}
            if not started and "open" in events and exe:
                self.profile_dir.mkdir(parents=True, exist_ok=True)
                for label, pid in events["open"]["pids"].items():
                    log = open(self.profile_dir / f"{label}.log", "w")
                    self.procs[label] = (subprocess.Popen(
                        [exe, "record", "--pid", str(pid), "--rate", str(self.RATE_HZ),
                         "--nonblocking", "--function", "--format", "raw", "--output",
                         str(self.profile_dir / f"{label}.txt")],
                        stdout=log, stderr=subprocess.STDOUT), log)
                started = True
            if started and "close" in events:
                break
        self._stop_all()

    def _stop_all(self) -> None:
        for p, _log in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p, log in self.procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            log.close()

    def finish(self) -> None:
        """After bringup returned: stop what still runs."""
        self._done.set()
        self.join(30)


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


class Busy:
    """``n`` processes spinning on the CPU (the "two busy processes" of the targets)."""

    def __init__(self, n: int):
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                      for _ in range(n)]

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
            p.wait()


def spread(values) -> dict:
    """{min, median, max} of the finite values (rounded), NaN when none."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"min": float("nan"), "median": float("nan"), "max": float("nan")}
    return {"min": round(float(v.min()), 4), "median": round(float(np.median(v)), 4),
            "max": round(float(v.max()), 4)}


def max_abs_error(arrays: dict) -> float:
    if not arrays:
        return float("nan")
    err = np.asarray(arrays["reference_torque"]) - np.asarray(arrays["spring_torque"])
    err = err[np.isfinite(err)]
    return float(np.max(np.abs(err))) if err.size else float("nan")


def run_summary(s: dict, arrays: dict, on_time: float) -> dict:
    """One real-time run: what the plant measured, the force error's maximum, the
    bare loop beside it."""
    return {"ok": s.get("ok", False), "failure": s.get("failure", ""),
            "fresh_ratio": s.get("fresh_ratio"), "rms_nm": s.get("rms_nm"),
            "max_abs_force_error_nm": round(max_abs_error(arrays), 4),
            "latency_us_median": s.get("latency_us_median"),
            "latency_us_p99": s.get("latency_us_p99"),
            "stale_command_periods": s.get("stale_command_periods"),
            "arming_s": s.get("arming_s"), "cpu_pct": s.get("cpu_pct", {}),
            "bare_loop_on_time_ratio": round(on_time, 4),
            "cpu_window": s.get("cpu_window", {}),
            "warnings": s.get("warnings", [])}


def cpu_figures(run: dict, wiring: str, wire: str, codec: dict, compute_us: float) -> None:
    """Add ``cpu_us_per_period`` and ``cpu_breakdown_us_per_period`` to one run's
    summary (from its ``cpu_window``; None and {} when it has none)."""
    pp = cpu_budget.per_period(run.get("cpu_window") or {})
    if not pp:
        run["cpu_us_per_period"], run["cpu_breakdown_us_per_period"] = None, {}
        return
    ser = cpu_budget.serialisation_us(
        codec, cpu_budget.messages_per_period(wiring, intra.mode()), wire)
    run["cpu_us_per_period"] = round(pp["total"], 1)
    run["cpu_breakdown_us_per_period"] = cpu_budget.breakdown(pp, compute_us, ser)


def targets(wiring: str, row: dict) -> dict:
    """The issue's targets for ``wiring`` against the median run of ``row``."""
    fresh_rule, ratio_bound = TARGETS.get(wiring, ("0.95", 1.15))
    bare = row["bare_loop_on_time_ratio"]["median"]
    fresh_min = 0.95 if fresh_rule == "0.95" else bare - 0.005
    max_error_bound = row["inprocess_max_abs_force_error_nm"] + MAX_ERROR_MARGIN_NM
    return {
        "fresh_ratio_min": round(fresh_min, 4), "rms_ratio_max": ratio_bound,
        "max_abs_force_error_nm_max": round(max_error_bound, 4),
        "fresh_met": bool(row["fresh_ratio"]["median"] >= fresh_min),
        "rms_met": bool(row["rms_ratio"]["median"] <= ratio_bound),
        "max_error_met": bool(row["max_abs_force_error_nm"]["max"] <= max_error_bound),
    }


def aggregate(wiring: str, runs: list[dict], mode: str, duration: float,
              inprocess) -> dict:
    rms_in = inprocess.rms_error
    max_in = float(np.max(np.abs(inprocess.reference_torque - inprocess.spring_torque)))
    cpu = {}
    for r in runs:
        for node, pct in (r.get("cpu_pct") or {}).items():
            cpu.setdefault(node, []).append(pct)
    row = {"mode": mode, "duration_s": duration, "repeats": len(runs),
           "rms_nm": spread(r["rms_nm"] for r in runs),
           "inprocess_rms_nm": round(rms_in, 4),
           "rms_ratio": spread((r["rms_nm"] or np.nan) / rms_in for r in runs),
           "fresh_ratio": spread(r["fresh_ratio"] for r in runs),
           "max_abs_force_error_nm": spread(r["max_abs_force_error_nm"] for r in runs),
           "inprocess_max_abs_force_error_nm": round(max_in, 4),
           "latency_us_median": spread(r["latency_us_median"] for r in runs),
           "latency_us_p99": spread(r["latency_us_p99"] for r in runs),
           "bare_loop_on_time_ratio": spread(r["bare_loop_on_time_ratio"] for r in runs),
           "lockstep_samples_per_s": spread(r.get("lockstep_samples_per_s") for r in runs),
           "cpu_pct": {n: round(float(np.median(v)), 1) for n, v in cpu.items()},
           "cpu_us_per_period": spread(r.get("cpu_us_per_period") for r in runs),
           "cpu_breakdown_us_per_period": {},
           "runs": runs}
    i = cpu_budget.median_run([r.get("cpu_us_per_period") for r in runs])
    if i is not None:  # the run whose total is the median: its parts sum to its total
        row["cpu_breakdown_us_per_period"] = {**runs[i]["cpu_breakdown_us_per_period"],
                                              "run": i}
    row["targets"] = targets(wiring, row)
    return row


def lockstep(args, cfg, scenario, common) -> dict:
    short = dataclasses.replace(scenario, duration_s=args.lockstep_duration)
    out = {}
    for wiring in LOCKSTEP_WIRINGS:
        rows = {}
        for mode in PAPER_MODES:
            s, _ = bringup(*common, "--mode", mode, "--clock", "lockstep", "--duration",
                           str(args.lockstep_duration), *WIRINGS[wiring])
            rows[mode] = {"samples_per_s": round(s["samples"] / s["run_wall_s"], 1),
                          "arming_s": round(s["arming_s"], 4), "rms_nm": s["rms_nm"],
                          "inprocess_rms_nm": simulate(cfg, short, mode).rms_error}
            print(f"lockstep {wiring} {mode}: {rows[mode]}", file=sys.stderr)
        out[wiring] = rows
    return out


def realtime(args, common, configs, codec: dict, compute_us: float) -> dict:
    """{(wiring, cut): [run, ...]}: every configuration once per repetition, in turn."""
    runs = {c: [] for c in configs}
    for rep in range(args.repeats):
        for wiring, cut in configs:
            flags, env, busy_n = CUTS[cut] if cut else ([], {}, 0)
            flags = flags() if callable(flags) else flags
            busy = Busy(busy_n)
            loop = BareLoop()
            loop.start()
            try:
                s, arrays = bringup(*common, "--mode", args.realtime_mode, "--clock",
                                    "realtime", "--duration", str(args.realtime_duration),
                                    *WIRINGS[wiring], *flags, env=env)
            finally:
                on_time = loop.stop()
                busy.stop()
            r = run_summary(s, arrays, on_time)
            cpu_figures(r, wiring, "raw" if "raw" in flags else "typed", codec, compute_us)
            if args.lockstep_rate:  # throughput: what a message costs, whatever the timing
                ls, _ = bringup(*common, "--mode", args.realtime_mode, "--clock", "lockstep",
                                "--duration", str(args.lockstep_duration), *WIRINGS[wiring],
                                *flags, env=env)
                r["lockstep_samples_per_s"] = round(ls["samples"] / ls["run_wall_s"], 1) \
                    if ls.get("run_wall_s") else None
            runs[(wiring, cut)].append(r)
            print(f"realtime {wiring}{'+' + cut if cut else ''} #{rep + 1}: "
                  f"fresh {r['fresh_ratio']}, rms {r['rms_nm']}, max |e| "
                  f"{r['max_abs_force_error_nm']}, bare {r['bare_loop_on_time_ratio']}, "
                  f"cpu {r['cpu_us_per_period']} us/period", file=sys.stderr)
    return runs


def inprocess_compute(cfg, scenario, duration_s: float, mode: str):
    """(sea_sim.sim.inprocess.simulate of ``scenario`` for ``duration_s`` in ``mode``,
    its CPU time per sample [us]): the CPU of that run less that of a run of
    ``SHORT_PERIODS`` samples (the set-up: controller, QP, plant), over the samples
    between them: what the core's steps (plant, DOB, controller) cost per period."""
    def cpu(d):
        c0 = time.process_time()
        run = simulate(cfg, dataclasses.replace(scenario, duration_s=d), mode, time_steps=True)
        return run, time.process_time() - c0
    short_s = SHORT_PERIODS * cfg.sample_time_s
    _, c_short = cpu(short_s)
    run, c_long = cpu(duration_s)
    extra = len(run.step_time_us) - SHORT_PERIODS
    return run, (max(c_long - c_short, 0.0) / extra * 1e6 if extra > 0 else float("nan"))


SHORT_PERIODS = 20


def codec_costs(number: int = 5000) -> dict:
    """Per message type, the CPU cost [us] of what a hop does to a message in
    Python: rclpy's typed serialise / deserialise against the wire mode's encode
    and take (sea_control.nodes.wire), and building a new message object (what a
    node that does not reuse its message pays per tick)."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message

    from sea_control.nodes.wire import Codec
    from sea_msgs.msg import (ActuatorState, DisturbanceEstimate, ForceReference,
                              MotorTorqueCommand)
    out = {}
    for cls in (ActuatorState, ForceReference, MotorTorqueCommand, DisturbanceEstimate):
        msg = cls()
        # the strings a run's messages carry
        if hasattr(msg, "controller_id"):
            msg.controller_id = "/controller#0123abcd"
        if hasattr(msg, "mode"):
            msg.mode = "mpc_dob"
        msg.header.frame_id = "sea"
        data, codec = serialize_message(msg), Codec(cls)

        def us(fn):
            return round(min(timeit.repeat(fn, number=number, repeat=3)) / number * 1e6, 2)
        out[cls.__name__] = {"typed_serialize_us": us(lambda: serialize_message(msg)),
                             "typed_deserialize_us": us(lambda: deserialize_message(data, cls)),
                             "raw_encode_us": us(lambda: codec.encode(msg)),
                             "raw_take_us": us(lambda: codec.take(data)),
                             "new_message_us": us(cls), "bytes": len(data)}
    return out


def traced(args, common, wirings) -> dict:
    """One real-time run per wiring in the tracing mode (bringup --trace): the hops'
    breakdown, and what the run scored with the tracer's own cost in it."""
    out = {}
    for wiring in wirings:
        with tempfile.TemporaryDirectory() as tmp:
            s, arrays = bringup(*common, "--mode", args.realtime_mode, "--clock", "realtime",
                                "--duration", str(args.realtime_duration), *WIRINGS[wiring],
                                "--trace", str(Path(tmp) / "trace"))
        out[wiring] = {**s.get("trace", {}), "fresh_ratio": s.get("fresh_ratio"),
                       "rms_nm": s.get("rms_nm"), "cpu_pct": s.get("cpu_pct", {})}
        print(f"traced {wiring}: fresh {s.get('fresh_ratio')}", file=sys.stderr)
    return out


def profiled(args, common, wirings) -> dict:
    """One real-time run per wiring with py-spy on every process of the graph for
    the run window: {wiring: {process: top functions by own time}}; {wiring:
    {"skipped": why}} without py-spy."""
    if py_spy() is None:
        return {w: {"skipped": "py-spy not found (pip install py-spy, or SEA_PY_SPY=PATH)"}
                for w in wirings}
    out = {}
    for wiring in wirings:
        folder = Path(args.profile) / wiring
        if folder.exists():
            shutil.rmtree(folder)
        top = {}
        s, _ = bringup(*common, "--mode", args.realtime_mode, "--clock", "realtime",
                       "--duration", str(args.realtime_duration), *WIRINGS[wiring],
                       profile_dir=folder)
        for txt in sorted(folder.glob("*.txt")):
            top[txt.stem] = cpu_budget.profile_top(txt.read_text())
        for log in sorted(folder.glob("*.log")):
            if not top.get(log.stem):  # py-spy refused or failed: its last line says why
                lines = log.read_text().strip().splitlines()
                top[log.stem] = {"error": lines[-1] if lines else "py-spy wrote nothing"}
        out[wiring] = top or {"error": "no profile: the run window never opened "
                                                f"({s.get('failure', '')})"}
        print(f"profiled {wiring}: {folder}", file=sys.stderr)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1")
    ap.add_argument("--lockstep-duration", type=float, default=3.0)
    ap.add_argument("--realtime-duration", type=float, default=10.0)
    ap.add_argument("--realtime-mode", default="mpc_dob")
    ap.add_argument("--repeats", type=int, default=3, help="real-time runs per wiring")
    ap.add_argument("--wirings", default=",".join(WIRINGS),
                    help=f"real-time wirings, comma-separated: {', '.join(WIRINGS)}")
    ap.add_argument("--cuts", default="",
                    help=f"also run each wiring with each of these: {', '.join(CUTS)}")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--lockstep-rate", action="store_true",
                    help="also a lockstep run (--lockstep-duration) after each real-time run, "
                    "same wiring and cut: its samples/s (key lockstep_samples_per_s)")
    ap.add_argument("--trace", action="store_true",
                    help="also one traced run per wiring: the per-hop breakdown (key trace)")
    ap.add_argument("--profile", default=None, metavar="DIR",
                    help="also one real-time run per wiring with py-spy on each process for "
                    "the run window: DIR/<wiring>/<process>.txt (collapsed stacks), the top "
                    "functions by own time in realtime.<wiring>.profile_top")
    ap.add_argument("--actuators", default="",
                    help="also N actuators in one process (sea_sim.bench.actuators) in real "
                    "time for each N of this list, e.g. 1,2,4: realtime.actuators.<n>")
    ap.add_argument("--domain-id", type=int, default=77)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    try:
        counts = [int(x) for x in args.actuators.split(",") if x]
        if any(c < 1 or c > 16 for c in counts):
            raise ValueError
    except ValueError:
        print(f"error: --actuators {args.actuators!r}: whole numbers from 1 to 16, "
              "comma-separated", file=sys.stderr)
        return 2
    wirings = [w for w in args.wirings.split(",") if w]
    cuts = [c for c in args.cuts.split(",") if c]
    bad = [w for w in wirings if w not in WIRINGS] + [c for c in cuts if c not in CUTS]
    if bad or args.repeats < 1:
        print(f"error: unknown wiring or cut {', '.join(bad)}" if bad else
              "error: --repeats must be >= 1", file=sys.stderr)
        return 2
    cfg = load_stack_config()
    scenario = load_scenario(scenario_path(args.scenario))
    speed = HostSpeed()
    host = {**speed.sample(), "cpus": os.cpu_count()}
    common = ["--scenario", args.scenario, "--domain-id", str(args.domain_id)]
    doc = {"scenario": args.scenario, "date_utc": time.strftime("%Y-%m-%d %H:%M",
                                                                time.gmtime())}
    if not args.skip_lockstep:
        doc["lockstep"] = lockstep(args, cfg, scenario, common)
    configs = [(w, None) for w in wirings] + [(w, c) for c in cuts for w in wirings]
    doc["codec_us"] = codec_costs()
    inprocess, compute_us = inprocess_compute(cfg, scenario, args.realtime_duration,
                                              args.realtime_mode)
    doc["compute_us"] = {"inprocess_cpu_us_per_sample": round(compute_us, 1),
                         "controller_step_us_mean": round(float(np.mean(
                             inprocess.step_time_us)), 1) if len(inprocess.step_time_us)
                         else None}
    doc["notes"] = {"cpu_breakdown_us_per_period": cpu_budget.NOTES}
    if args.profile:
        doc["notes"]["profile_top"] = (
            "py-spy record --nonblocking --function --rate 250 --format raw on each process "
            "for the run window of one more real-time run per wiring; share = samples whose "
            "leaf frame is that function / all samples (idle samples left out); a Python "
            "function's own time includes the C code it calls (rclpy's executor and wait "
            "sets, serialisation: no --native)")
    runs = realtime(args, common, configs, doc["codec_us"], compute_us)
    doc["realtime"] = {w: aggregate(w, runs[(w, None)], args.realtime_mode,
                                    args.realtime_duration, inprocess) for w in wirings}
    if cuts:
        doc["cuts"] = {c: {w: aggregate(w, runs[(w, c)], args.realtime_mode,
                                        args.realtime_duration, inprocess) for w in wirings}
                       for c in cuts}
    if args.trace:
        doc["trace"] = traced(args, common, wirings)
    if args.profile:
        for w, top in profiled(args, common, wirings).items():
            doc["realtime"][w]["profile_top"] = top
    if counts:
        from sea_sim.bench.actuators import scaling
        doc["realtime"]["actuators"] = scaling(counts, "realtime", args.realtime_mode,
                                               args.scenario, args.realtime_duration,
                                               args.domain_id)
    plain = [r["bare_loop_on_time_ratio"] for w in wirings for r in runs[(w, None)]]
    doc["machine_on_time_ratio"] = round(float(np.median(plain)), 4)
    doc["host"] = {**speed.sample(), "cpus": host["cpus"]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_ros.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps({w: {k: doc["realtime"][w][k] for k in
                          ("fresh_ratio", "rms_nm", "inprocess_rms_nm", "max_abs_force_error_nm",
                           "bare_loop_on_time_ratio", "cpu_us_per_period")} for w in wirings},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
