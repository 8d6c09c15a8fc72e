"""Bring the stack up for one scenario and mode, run it to the end, stop it cleanly.

    bringup --scenario 1 --mode mpc_dob --clock lockstep            # separate processes
    bringup --scenario 1 --mode mpc_dob --clock realtime --composed  # one process
    bringup ... --record run.mcap                                    # + the MCAP recorder
    bringup ... --clock realtime --rt        # SCHED_FIFO + a core for plant and controller
    bringup ... --group plant,controller,dob,reference  # the robot layout: one process
    bringup ... --trace DIR                  # per-hop timing breakdown in the summary
    bringup --scenario check_1nm --clock realtime --reference-source setpoint
                                             # no reference node: an application's setpoints

The equivalent of ``ros2 launch sea_sim sim.launch.py`` on hosts that have
ros2launch (this machine has none). A simulator tool: the plant is sea_sim's; the
reference, DOB, controller and recorder are sea_control's (a robot runs those
without sea_sim: ``ros2 launch sea_control robot.launch.py``). Prints the run summary as JSON (stdout, last
line); the nodes' stdout is bringup's, their stderr is forwarded to bringup's.

The lifecycle nodes (controller, plant) start with ``autostart:=false``; bringup
configures and activates them, the controller first, through their
``~/change_state`` services (composed: directly), so the plant arms only once
the controller is active.

Exit status:
  0    the plant finished the scenario, no safety fault, every node stopped cleanly;
  1    a node died, the run timed out, the plant wrote no result or reported
       safety faults (the summary's "failure" says which);
  2    bad arguments or configuration: refused before any node starts (one line
       on stderr naming the argument, or the file and key), or refused by a node
       at start-up ("failure": "node(s) failed to start: <node> (exit 2): <its line>");
  130  interrupted by SIGINT (Ctrl-C), 143 by SIGTERM: every node started is
       stopped first, the summary says "ok": false, "failure": "interrupted (SIGINT)".
"""
from __future__ import annotations

import signal

_EARLY_SIGNALS: list = []
if __name__ == "__main__":  # python -m: a stop signal during the imports is recorded too
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, lambda signum, _frame: _EARLY_SIGNALS.append(signum))

import argparse
import contextlib
import importlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from sea_control.force_controller import MODES
from sea_control.node_params import CLOCK_MODES, REFERENCE_SOURCES
from sea_control.nodes import runner
from sea_control.nodes.lifecycle import TransitionError, drive_transitions
from sea_control.nodes.stamps import TRACE_ENV, breakdown, load_traces
from sea_control.nodes.wire import WIRE_ENV
from sea_control.params import ConfigError, config_dir, load_stack_config
from sea_control.processes import (PARENT_PID_ENV, STOP_SIGNALS, TEARDOWN_HUNG_RETURNCODE,
                                   check_duration, cpu_snapshot, discovery_profile,
                                   rt_environment, set_realtime,
                                   stop_processes, stop_signals_held, window_cpu)
from sea_control.scenario import load_scenario_param
from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE

__all__ = ["main", "node_command", "partition", "group_command", "NODES", "RT_PRIORITY",
           "MAX_DOMAIN_ID"]

# (package, executable, python module) of each node, in start order
NODES = {
    "plant": ("sea_sim", "plant", "sea_sim.sim.nodes.plant_node"),
    "reference": ("sea_control", "reference", "sea_control.nodes.reference_node"),
    "dob": ("sea_control", "dob", "sea_control.nodes.dob_node"),
    "controller": ("sea_control", "controller", "sea_control.nodes.controller_node"),
    "recorder": ("sea_control", "recorder", "sea_control.nodes.recorder_node"),
}
# nodes whose main is sea_control.nodes.runner.run_nodes (it unblocks the SIGINT
# held while the process starts; the recorder has its own main)
RUNNER_NODES = ("plant", "reference", "dob", "controller")

# --rt: SCHED_FIFO priorities. The critical path (plant or driver, controller) gets a
# core of its own; the DOB and the reference run on the other cores, at a priority too,
# above anything of normal priority there: a reference or an estimate a few samples
# late takes the torque to zero or the DOB out (safety.reference_max_age_s,
# estimate_max_age_s). (Alone this did not cure the robot layout's lost reference
# beside two busy processes; the middleware's priority did, docs/real-time.md.)
# The reference above the DOB: a late reference zeroes the torque, a late estimate
# only brings in the controller's standby observer; and a process runs its own exit
# (SIGKILL: its memory unmapped, milliseconds) and the backlog of a stall at its
# priority, which held the reference up that long when the DOB was the higher.
RT_PRIORITY = {"plant": 80, "controller": 70, "reference": 60, "dob": 50}
CRITICAL_PATH = ("plant", "controller")
COMPOSED_RT_PRIORITY = 80

MAX_DOMAIN_ID = 101  # Fast DDS ports above it fall in Linux's ephemeral range
# how a node stopped by bringup may end: 0 (stopped cleanly by the runner), -15
# (SIGTERM while still importing), -2 (SIGINT, a node of other code)
STOP_SIGNAL = signal.SIGTERM
OK_EXITS = (0, -signal.SIGINT, -signal.SIGTERM, TEARDOWN_HUNG_RETURNCODE)
CONFIG_EXIT = 2


class Interrupted(Exception):
    """A stop signal before any node was started: unwinds the imports and checks."""


class Interrupt:
    """The stop signal bringup received. Before the nodes start, the handler raises
    Interrupted; from then on it only records it (the run loop stops the nodes)."""
    signum: int | None = None
    raise_now = False
    started = False  # the run (and its nodes) started

    @classmethod
    def handler(cls, signum, _frame) -> None:
        if cls.signum is None:
            cls.signum = signum
        if cls.raise_now:
            raise Interrupted

    @classmethod
    def failure(cls) -> tuple[int, str]:
        return 128 + cls.signum, f"interrupted ({signal.Signals(cls.signum).name})"


def partition(groups, names) -> list[list[str]]:
    """The processes of a run: each ``--group`` ("plant,controller,dob") one process,
    every node of ``names`` in no group a process of its own, in start order.
    ValueError (naming the group) for an unknown node, a node in two groups, a node
    this run does not start, or the recorder in a group (it has its own main)."""
    out, seen = [], set()
    for spec in groups or ():
        members = [m.strip() for m in spec.split(",") if m.strip()]
        if not members:
            raise ValueError(f"--group {spec!r}: no node named")
        for m in members:
            if m not in NODES:
                raise ValueError(f"--group {spec!r}: unknown node {m!r}; nodes: "
                                 f"{', '.join(NODES)}")
            if m in seen:
                raise ValueError(f"--group {spec!r}: {m} is already in another group")
            if m not in names:
                raise ValueError(f"--group {spec!r}: this run starts no {m} "
                                 f"(it starts {', '.join(names)})")
            if m == "recorder" and len(members) > 1:
                raise ValueError(f"--group {spec!r}: the recorder runs in a process of its own")
            seen.add(m)
        out.append(sorted(members, key=names.index))
    out += [[n] for n in names if n not in seen]
    return sorted(out, key=lambda g: names.index(g[0]))


def group_label(group) -> str:
    return "+".join(group)


def group_command(group, args) -> list[str]:
    """One process for ``group``: the node's own executable when alone, else
    ``sea_control.nodes.group`` with each node's parameters of its own."""
    if len(group) == 1:
        return node_command(group[0]) + ros_args(node_parameters(group[0], args),
                                                 args.params_file)
    from sea_control.nodes.robot_layout import group_arguments
    own = group_arguments({name: node_parameters(name, args) for name in group},
                          {name: NODES[name][2] for name in group})
    return [sys.executable, "-m", "sea_control.nodes.group", *own, "--ros-args",
            "--params-file", str(args.params_file)]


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
                  "expected_subscribers": (3 if uses_reference_node(args) else 2)
                  + (1 if args.record else 0)},
        "reference": {"scenario": args.scenario},
        "dob": {},
        "controller": {"mode": args.mode, "reference_source": args.reference_source},
        "recorder": {"output": str(args.record), "scenario": args.scenario, "mode": args.mode,
                     "params_file": str(args.params_file),
                     # the run's first messages recorded: the recorder takes states (and
                     # so lets the plant start) once it matched each of these writers
                     "wait_for": ",".join(
                         ([REFERENCE] if args.reference_source == "scenario" else [])
                         + [COMMAND, DISTURBANCE])},
    }[name]
    if name in ("reference", "recorder"):
        common = {}
    if name in MANAGED:
        common = {**common, "autostart": False}  # bringup drives their transitions
    return {**common, **per_node}


# lifecycle nodes, in the order bringup configures and activates them: the
# controller is ready before the plant may arm and start its run
MANAGED = ("controller", "plant")
LIFECYCLE_TIMEOUT_S = 60.0


class Lifecycle(threading.Thread):
    """Configure and activate the separate processes' managed nodes, beside the
    loop that watches the processes (a node that dies meanwhile is reported by
    that loop, not waited for here). ``error`` says why it failed, if it did."""

    def __init__(self, domain_id: int, names):
        super().__init__(daemon=True, name="lifecycle")
        self.domain_id, self.names = domain_id, [n for n in MANAGED if n in names]
        self.error = ""
        self._context = rclpy.Context()
        self._stopping = False

    def run(self) -> None:
        context = self._context
        discovery_profile()
        rclpy.init(context=context, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = Node("bringup_lifecycle", context=context)
            try:
                for name in self.names:
                    if self._stopping:
                        break
                    drive_transitions(name, ["configure", "activate"], LIFECYCLE_TIMEOUT_S,
                                      node=node)
            finally:
                node.destroy_node()
        except TransitionError as err:
            if not self._stopping:
                self.error = f"lifecycle: {err}"
        except Exception:  # noqa: BLE001 - the context shut down under a call by stop()
            if not self._stopping:
                raise
        finally:
            rclpy.try_shutdown(context=context)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the thread before bringup returns. A thread still inside rclpy when
        the interpreter exits aborts the process ('terminate called without an
        active exception', exit -6), seen when a node refused its configuration
        while its transitions were being driven."""
        self._stopping = True
        if self.is_alive():
            rclpy.try_shutdown(context=self._context)
            self.join(timeout_s)


def activated(make, name):
    """``make`` (a node factory) followed by configure and activate, for the
    composed wiring, where bringup drives its in-process nodes directly
    (``ManagedNode.start``: under ``runner.start_nodes`` every node is configured
    before the first is activated)."""
    def build():
        node = make()
        if name in MANAGED:
            node.start()
        return node
    build.node_name = name
    return build


def ros_args(params: dict, params_file: Path, *more_files: Path) -> list[str]:
    """``--ros-args``: the parameter files in order, then ``params`` as ``-p`` (after
    the files: a file given after a ``-p`` would override it)."""
    out = ["--ros-args"]
    for f in (params_file, *more_files):
        out += ["--params-file", str(f)]
    for key, value in params.items():
        text = json.dumps(value) if isinstance(value, str) else str(value).lower() \
            if isinstance(value, bool) else repr(value)
        out += ["-p", f"{key}:={text}"]
    return out


class CpuWindow:
    """The CPU time of the graph's processes and of each of their threads over the
    run window, from the plant's arming to its run's end: one reading of /proc
    (``sea_control.processes.cpu_snapshot``) at each end, nothing in between. The
    ends come from the plant's own log lines ("armed after", "run done:", as its
    process writes them to stderr) or, composed, from the plant node itself.

    ``file`` (``--window-file``): each end is also appended there as a JSON line
    {"event": "open" | "close", "t" (monotonic), "pids" {process: pid}}, for a
    profiler to attach for the window."""

    ARMED = re.compile(r"\[(?:[\w.]*\.)?plant\]: armed after ")
    DONE = re.compile(r"\[(?:[\w.]*\.)?plant\]: run done: ")

    def __init__(self, file: Path | None = None):
        self.pids: dict = {}
        self.start = self.end = None
        self.closed_by = ""
        self.file = file
        self._lock = threading.Lock()

    def open(self) -> None:
        with self._lock:
            if self.start is None and self.pids:
                self.start = cpu_snapshot(self.pids)
                self._note("open", self.start["t"])

    def close(self, how: str = "run done") -> None:
        with self._lock:
            if self.start is not None and self.end is None:
                self.end = cpu_snapshot(self.pids)
                self.closed_by = how
                self._note("close", self.end["t"])

    def on_line(self, line: str) -> None:
        """A stderr line of the process holding the plant."""
        if self.start is None:
            if self.ARMED.search(line):
                self.open()
        elif self.end is None and self.DONE.search(line):
            self.close()

    def _note(self, event: str, t: float) -> None:
        if self.file is not None:
            with open(self.file, "a") as f:
                f.write(json.dumps({"event": event, "t": t, "pids": self.pids}) + "\n")

    def summary(self, sample_time_s: float) -> dict:
        """{"seconds", "periods" (seconds / sample time), "closed_by", "processes"
        (``window_cpu``)}, or {"error"} when the window never opened or closed."""
        if self.start is None or self.end is None:
            return {"error": "the run never armed" if self.start is None else
                    "the window did not close"}
        w = window_cpu(self.start, self.end)
        return {"seconds": round(w["seconds"], 6),
                "periods": round(w["seconds"] / sample_time_s, 1),
                "closed_by": self.closed_by, "processes": w["processes"]}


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


class StderrTail(threading.Thread):
    """Forwards a child's stderr to ours and keeps its last non-blank line."""

    def __init__(self, stream, on_line=None):
        super().__init__(daemon=True)
        self.stream, self.last, self.on_line = stream, "", on_line
        self.start()

    def run(self) -> None:
        out = getattr(sys.stderr, "buffer", None)
        for raw in iter(self.stream.readline, b""):
            try:
                if out is not None:
                    out.write(raw)
                    out.flush()
                else:
                    sys.stderr.write(raw.decode(errors="replace"))
            except (OSError, ValueError):
                pass
            line = raw.decode(errors="replace").strip()
            if line:
                self.last = line
                if self.on_line is not None:
                    self.on_line(line)
        self.stream.close()

    def line(self, wait_s: float = 2.0) -> str:
        self.join(wait_s)
        return self.last


def rt_plan() -> tuple[set | None, set | None, list[str]]:
    """(cores of the critical path, cores of the rest, problems)."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None, None, [f"only {len(cpus)} CPU: no core of its own for the critical path"]
    return {cpus[-1]}, set(cpus[:-1]), []


def apply_rt(pid: int, priority: int | None, cpus) -> list[str]:
    problems = []
    for what, kw in (("SCHED_FIFO", dict(priority=priority)), ("CPU affinity", dict(cpus=cpus))):
        if next(iter(kw.values())) is None:
            continue
        try:
            set_realtime(pid, **kw)
        except OSError as err:
            problems.append(f"{what} not set ({err.strerror or err})")
    return problems


def rt_warning(args, problems: list[str]) -> None:
    if problems:
        text = "--rt: " + "; ".join(dict.fromkeys(problems)) + "; running anyway"
        print(f"warning: {text}", file=sys.stderr, flush=True)
        args.warnings.append(text)


def describe_exits(procs, tails, names) -> tuple[int, str]:
    """(2 when every one of the named processes refused its configuration, else 1;
    'node(s) failed to start: controller (exit 2): <its last stderr line>' and/or
    'node(s) died: ...')."""
    def one(n):
        line = tails[n].line() if n in tails else ""
        return f"{n} (exit {procs[n].returncode})" + (f": {line}" if line else "")
    failed = [one(n) for n in names if procs[n].returncode == CONFIG_EXIT]
    died = [one(n) for n in names if procs[n].returncode != CONFIG_EXIT]
    text = "; ".join(([f"node(s) failed to start: {', '.join(failed)}"] if failed else [])
                     + ([f"node(s) died: {', '.join(died)}"] if died else []))
    return (1 if died else CONFIG_EXIT), text


def dds_environment(args) -> dict:
    """The environment every node process gets for DDS: the domain, localhost
    discovery, and ``--dds-profile`` (a Fast DDS XML profile) when given."""
    env = {"ROS_DOMAIN_ID": str(args.domain_id)}
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") is None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if getattr(args, "dds_profile", None):
        profile = str(Path(args.dds_profile).resolve())
        env.update(FASTRTPS_DEFAULT_PROFILES_FILE=profile, FASTDDS_DEFAULT_PROFILES_FILE=profile)
    if getattr(args, "trace", None):
        env[TRACE_ENV] = str(Path(args.trace).resolve())
    if getattr(args, "wire", None):
        env[WIRE_ENV] = args.wire
    return env


def run_separate(args, names) -> tuple[int, str]:
    """One process per group (``--group``; default: one per node)."""
    groups = partition(getattr(args, "group", None), names)
    os.environ.update(dds_environment(args))  # bringup's own participant (lifecycle) too
    # each node process stops (SIGTERM) when this one dies, even by SIGKILL
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_PID_ENV: str(os.getpid())})
    procs, tails = {}, {}
    rc, failure = 0, ""
    critical = rest = lifecycle = None
    problems = []
    plant = next(group_label(g) for g in groups if "plant" in g)
    if args.rt:
        critical, rest, problems = rt_plan()
        if rest:  # bringup itself and what it starts; the critical path is moved
            problems += apply_rt(0, None, rest)
    try:
        for group in groups:
            if Interrupt.signum is not None:
                break
            label = group_label(group)
            runner_main = any(n in RUNNER_NODES for n in group)
            priority = max((RT_PRIORITY[n] for n in group if n in RT_PRIORITY), default=None)
            child_env = env
            if args.rt and priority is not None and runner_main:
                # taken by the process once its nodes exist (runner): its imports run
                # at normal priority, not starving the kernel's threads on that core
                cores = critical if any(n in CRITICAL_PATH for n in group) else rest
                child_env = rt_environment(env, priority, cores)
            with stop_signals_held() if runner_main else contextlib.nullcontext():
                p = subprocess.Popen(group_command(group, args), env=child_env,
                                     start_new_session=True, stderr=subprocess.PIPE)
            procs[label] = p
            args.window.pids[label] = p.pid
            tails[label] = StderrTail(p.stderr,
                                      args.window.on_line if "plant" in group else None)
        if args.rt:
            rt_warning(args, problems)
        lifecycle = Lifecycle(args.domain_id, [n for g in groups for n in g
                                               if group_label(g) in procs])
        lifecycle.start()
        deadline = time.monotonic() + args.timeout
        while Interrupt.signum is None:
            if time.monotonic() >= deadline:
                rc, failure = 1, f"run did not finish within {args.timeout} s"
                break
            if lifecycle.error:
                rc, failure = 1, lifecycle.error
                break
            for name, p in procs.items():
                args.cpu.sample(name, process_cpu_s(p.pid))
            if procs[plant].poll() is not None:
                if procs[plant].returncode not in OK_EXITS:
                    rc, failure = describe_exits(procs, tails, [plant])
                break
            dead = [n for n, p in procs.items() if n != plant and p.poll() is not None]
            if dead:
                rc, failure = describe_exits(procs, tails, dead)
                break
            time.sleep(0.05)
    finally:
        args.run_end = time.monotonic()  # the CPU window ends here, not after the stop
        args.window.close("stop")  # if the plant's "run done" line never came
        forced = stop_processes(procs.values(), sig=STOP_SIGNAL)
        if lifecycle is not None:
            lifecycle.stop()
    if Interrupt.signum is not None:
        return Interrupt.failure()
    names = [n for n, p in procs.items() if p in forced]
    if names:
        failure = failure or f"{', '.join(names)} ignored SIGTERM and was killed"
    hung = [n for n, p in procs.items() if p.returncode == TEARDOWN_HUNG_RETURNCODE]
    if hung:  # after the run, inside rclpy: reported, not a failed run
        args.warnings.append(f"teardown hung in rclpy, ended by its watchdog: {', '.join(hung)}")
    if not failure:
        bad = {n: p.returncode for n, p in procs.items() if p.returncode not in OK_EXITS}
        if bad:
            failure = "non-zero exit: " + ", ".join(f"{n}={c}" for n, c in bad.items())
    for t in tails.values():
        t.join(2.0)
    return (rc or (1 if failure else 0)), failure


def run_composed(args, names) -> tuple[int, str]:
    """All nodes in this process on one EventsExecutor (the fastest wiring here)."""
    os.environ.update(dds_environment(args))
    if args.rt:  # the whole process: before rclpy starts its threads, they inherit it.
        # No core of its own: pinned to one core, its main thread (busy while the
        # plant catches up) starved its own FIFO middleware threads (seen: a livelock
        # that also ignored SIGTERM). On all cores it is what README measured
        # (`chrt -f 50`, composed).
        rt_warning(args, apply_rt(0, COMPOSED_RT_PRIORITY, None))
    def factory(name):
        package, exe, module = NODES[name]
        mod = importlib.import_module(module)
        cls = next(getattr(mod, a) for a in mod.__all__ if a.endswith("Node"))
        overrides = [Parameter(k, value=v) for k, v in node_parameters(name, args).items()]
        make = lambda: cls(parameter_overrides=overrides)  # noqa: E731
        make.node_name = name
        return make

    factories = [activated(factory(n), n) for n in names]
    if Interrupt.signum is not None:
        return Interrupt.failure()
    deadline = time.monotonic() + args.timeout

    next_sample = [0.0]
    args.window.pids["composed"] = os.getpid()

    def until(nodes):  # called after every executor event: keep it cheap
        now = time.monotonic()
        if now >= next_sample[0]:
            args.cpu.sample("composed", process_cpu_s(os.getpid()))
            next_sample[0] = now + 0.05
        plant = nodes[0]
        if plant.armed and args.window.start is None:
            args.window.open()
        if plant.finished:
            args.window.close()
        return plant.finished or now > deadline or Interrupt.signum is not None

    rc = runner.run_nodes(factories, ["--ros-args", "--params-file", str(args.params_file)],
                          until=until)
    if runner.stop_signal() is not None:
        Interrupt.handler(runner.stop_signal(), None)
    if Interrupt.signum is not None:
        return Interrupt.failure()
    if rc:
        what = "failed to start" if rc == CONFIG_EXIT else "died"
        return rc, f"node(s) {what}: composed (exit {rc}): {runner.startup_failure()}"
    if time.monotonic() > deadline:
        return 1, f"run did not finish within {args.timeout} s"
    return 0, ""


def refuse(msg: str) -> int:
    if Interrupt.signum is None:  # else: an import cut short by the interrupt
        print(f"error: {msg}", file=sys.stderr)
    return 2


def check_arguments(args) -> int:
    """0, or 2 after one line on stderr naming the argument (or file and key)."""
    if args.mode not in MODES:
        return refuse(f"unknown mode {args.mode!r}; valid modes: {', '.join(MODES)}")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return refuse(f"--timeout must be > 0 s, got {args.timeout:g}")
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        return refuse(f"--domain-id must be 0..{MAX_DOMAIN_ID}, got {args.domain_id}")
    try:
        args.params_file = args.params_file or config_dir() / "sea.yaml"
        cfg = load_stack_config(args.params_file)
        scenario = load_scenario_param(args.scenario)
    except (ConfigError, OSError) as err:
        return refuse(str(err))
    try:
        if args.duration is not None:
            check_duration(args.duration, cfg.sample_time_s, name="--duration")
        else:
            check_duration(scenario.duration_s, cfg.sample_time_s,
                           name=f"scenario {args.scenario!r}: duration_s")
    except ValueError as err:
        return refuse(str(err))
    args.scenario_duration_s = scenario.duration_s
    args.sample_time_s = cfg.sample_time_s
    if args.reference_source == "setpoint" and args.clock != "realtime":
        return refuse("--reference-source setpoint runs in real time only (--clock realtime)")
    if args.reference_source == "setpoint" and args.reference_from_plant:
        return refuse("--reference-source setpoint and --reference-from-plant exclude each "
                      "other (the plant would publish the scenario's reference beside them)")
    if args.group and args.composed:
        return refuse("--group and --composed exclude each other (--composed: one process)")
    try:
        partition(args.group, run_nodes_of(args))
    except ValueError as err:
        return refuse(str(err))
    if args.trace is not None and args.trace.exists() and (
            not args.trace.is_dir() or any(args.trace.iterdir())):
        return refuse(f"--trace {args.trace}: must be a new or empty folder")
    if args.dds_profile is not None and not args.dds_profile.is_file():
        return refuse(f"--dds-profile {args.dds_profile}: no such file")
    return 0


def uses_reference_node(args) -> bool:
    return not args.reference_from_plant and args.reference_source == "scenario"


def run_nodes_of(args) -> list[str]:
    """The nodes this run starts, in start order."""
    return ["plant"] + (["reference"] if uses_reference_node(args) else []) \
        + ["dob", "controller"] + (["recorder"] if args.record else [])


def plant_faults(summary: dict) -> list[str]:
    faults = summary.get("faults")
    if not faults:
        return []
    return [str(f) for f in faults] if isinstance(faults, (list, tuple)) else [str(faults)]


def main(argv=None) -> int:
    # from the start: a stop signal during the imports (scipy: seconds on a busy
    # machine) or the checks is recorded, and no node is started after it
    Interrupt.signum = _EARLY_SIGNALS[0] if _EARLY_SIGNALS else None
    Interrupt.raise_now, Interrupt.started = True, False
    previous = {sig: signal.signal(sig, Interrupt.handler) for sig in STOP_SIGNALS}
    rc = None
    try:
        if Interrupt.signum is None:
            rc = _main(argv)
    except BaseException:
        # raised by the handler, or what an extension module's init made of it
        # ("ImportError: initialization failed"): an interrupt if one came first
        Interrupt.raise_now = False
        if Interrupt.signum is None or Interrupt.started:
            raise
    finally:
        Interrupt.raise_now = False
        for sig, handler in previous.items():
            if handler is not None:
                signal.signal(sig, handler)
    if Interrupt.signum is not None and not Interrupt.started:  # nothing started yet
        rc, failure = Interrupt.failure()
        print(json.dumps({"ok": False, "failure": failure}), flush=True)
    return rc


def _main(argv) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1", help="Table III row or scenario YAML path")
    ap.add_argument("--mode", default="mpc_dob", help=f"one of {', '.join(MODES)}")
    ap.add_argument("--clock", default="lockstep", choices=CLOCK_MODES)
    ap.add_argument("--composed", action="store_true", help="all nodes in one process")
    ap.add_argument("--duration", type=float, default=None,
                    help="seconds (default: scenario); at least 10 sample periods, at most "
                    "1 hour (less if the plant's arrays would not fit in memory)")
    ap.add_argument("--reference-from-plant", action="store_true",
                    help="the plant publishes the reference (no reference node)")
    ap.add_argument("--group", action="append", default=None, metavar="NODE,NODE",
                    help="run these nodes in one process (repeatable; each node stays its "
                    "own node on its own topics); nodes in no group get a process each. "
                    "The robot layout: --group plant,controller,dob,reference")
    ap.add_argument("--dds-profile", type=Path, default=None,
                    help="a Fast DDS XML profile for every node (e.g. "
                    "config/fastdds_one_host.xml: shared memory only)")
    ap.add_argument("--trace", type=Path, default=None, metavar="DIR",
                    help="tracing: every node writes its per-sample stamps to DIR/<node>.npz; "
                    "the summary gets the per-hop breakdown (costs time itself)")
    ap.add_argument("--wire", choices=("typed", "raw"), default=None,
                    help="raw: the control topics' messages taken and sent as CDR bytes "
                    "(no rclpy message objects on the hot path); default typed")
    ap.add_argument("--window-file", type=Path, default=None, metavar="FILE",
                    help="append the run window's start (the plant armed) and end (its run "
                    "done) to FILE as JSON lines with the processes' pids (for a profiler); "
                    "the summary's cpu_window holds the CPU time read at those two moments")
    ap.add_argument("--reference-source", choices=REFERENCE_SOURCES, default="scenario",
                    help="setpoint: no reference node; the controller takes an application's "
                    "setpoints (~/setpoint, ~/setpoint_torque; real time only) and the summary "
                    "has no rms_nm (the scenario gives only the disturbances and the duration)")
    ap.add_argument("--record", type=Path, default=None, help="write an MCAP recording here")
    ap.add_argument("--result", type=Path, default=None, help="trajectory .npz (default: temp)")
    ap.add_argument("--params-file", type=Path, default=None,
                    help="ROS parameter file (default config/sea.yaml)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                    help=f"ROS_DOMAIN_ID, 0..{MAX_DOMAIN_ID}")
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after [s]")
    ap.add_argument("--rt", action="store_true",
                    help="SCHED_FIFO (plant %(p)d, controller %(c)d, DOB %(d)d, reference "
                    "%(r)d) and one core for plant and controller, the rest on the others "
                    "(--composed: the process at %(k)d, on every core); where not "
                    "permitted: a warning, and the run goes on"
                    % dict(p=RT_PRIORITY["plant"], c=RT_PRIORITY["controller"],
                           d=RT_PRIORITY["dob"], r=RT_PRIORITY["reference"],
                           k=COMPOSED_RT_PRIORITY))
    args = ap.parse_args(argv)
    rc = check_arguments(args)
    if rc:
        return rc
    tmp = None
    try:
        if args.result is None:
            tmp = tempfile.mkdtemp(prefix="sea_run_")
            args.result = Path(tmp) / "result.npz"
        else:  # a result left by an earlier run is not this run's
            args.result.unlink(missing_ok=True)
        names = run_nodes_of(args)
        args.cpu = CpuMeter(0.8 * (args.duration or args.scenario_duration_s))
        args.window = CpuWindow(args.window_file)
        args.warnings = []
        t0 = time.perf_counter()
        # from here on the handler only records; the run loops stop what they started
        Interrupt.raise_now, Interrupt.started = False, True
        if Interrupt.signum is not None:
            rc, failure = Interrupt.failure()
        else:
            rc, failure = (run_composed if args.composed else run_separate)(args, names)
        wall = time.perf_counter() - t0
        cpu_pct = args.cpu.percent(getattr(args, "run_end", time.monotonic()))
        summary = {"ok": False, "wall_s": round(wall, 2), "wiring":
                   "composed" if args.composed else "separate",
                   "processes": [names] if args.composed else
                   [g for g in partition(args.group, names)]}
        if args.result.is_file() and Interrupt.signum is None:
            with np.load(args.result) as data:
                summary.update(json.loads(str(data["summary"])))
            faults = plant_faults(summary)
            if faults:
                rc = rc or 1
                failure = "; ".join(([failure] if failure else [])
                                    + [f"safety fault(s): {'; '.join(faults)}"])
            summary["ok"] = rc == 0
            summary["reference_source"] = args.reference_source
            if args.reference_source == "setpoint":   # not the scenario's reference
                summary["rms_nm"] = None
            summary["cpu_pct"] = cpu_pct
            summary["cpu_window"] = args.window.summary(args.sample_time_s)
            if args.trace is not None:
                summary["trace"] = breakdown(*load_traces(args.trace), skip=1)
        elif not failure:
            rc, failure = 1, "the plant wrote no result"
        if failure:
            summary["failure"] = failure
        if args.warnings:
            summary["warnings"] = args.warnings
        print(json.dumps(summary), flush=True)
        return rc
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
