"""The graph of one run, per path: which processes, how the run's arming is seen,
when it ends, and where its trajectory comes from.

Each path's nodes (``GROUPS``) are laid out as ``ChaosRun.layout`` says
(``node_processes``): ``robot`` (the default), in one process as a robot runs them
(``python -m sea_control.nodes.group``; on the plant path the plant stands where
the driver stands on a robot), but each node a fault signals (kill, stall, restart:
``faults.signalled_nodes``) in a process of its own, unless the fault acts on its
target's process as it runs (``Fault.whole_process``: ``driver_restart`` kills and
restarts the group); ``separate``, a process per node.

* plant: plant, reference, dob, controller nodes (+ recorder, always a process of
  its own; or bringup for the bring-up faults, with ``--group`` for the robot
  layout); armed when the plant logs it; the
  run ends when the plant finishes (a loaded machine runs it late: up to twice its
  length); the trajectory is the plant's own .npz (``result_path``).
* can: the simulated SEA module (``python -m sea_sim.sim.can_module``) and the CAN
  driver node (``can_driver``, ``can.interface:=udp_multicast``) on a multicast
  group and port of the run's own, in place of the plant, with reference, dob and
  controller. Armed when the driver logs it; the run ends
  ``duration`` after the arming (the driver and module live in real time: no
  catching up). The trajectory is the driver's published states, every one, as the
  bench's monitor node took them (``traj_from_driver_states``): the spring torque
  and the applied torque the module reported, at the times the states arrived;
  the commands' arrivals from its command tap. Non-finite commands: the driver's
  counter (``driver_counter``) or what the command tap saw, the larger.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.nodes.robot_layout import GROUPED
from sea_sim.bench.chaos import bus_route, processes
from sea_sim.bench.chaos.context import LAYOUTS
from sea_sim.bench.chaos.faults import signalled_nodes
from sea_sim.bench.chaos.monitor import Monitor

__all__ = ["SECOND_NODES", "GROUPS", "node_processes", "split_out", "bringup_cmd", "process_pids", "cpu_cores",
           "node_log", "start_monitor",
           "start", "restart", "logged_arming", "wait_armed",
           "tap_shift", "TAP_LEAD_S", "TAP_WAIT_S", "end_of_run", "wait_end", "collect", "load_npz", "traj_from_states", "traj_from_driver_states",
           "driver_counter", "DRIVER_COUNTERS", "tail", "node_parameters_of"]


def _plant_armed(node: str) -> re.Pattern:
    """The log line of a plant node ``node`` whose run armed (group 1: its wall stamp)."""
    return re.compile(rb"\[INFO\] \[(\d+\.\d+)\] \[" + re.escape(node.encode())
                      + rb"\]: armed after")


_ARMED = {"plant": _plant_armed("plant"),
          "can": re.compile(rb"\[INFO\] \[(\d+\.\d+)\] \[can_driver\]: run [0-9a-f]+ armed by")}
CAN_END_S = 0.3     # CAN path: the run is stopped this long after its last sample is due
CAN_NODE_ID = 1

# The CAN driver's counters as its diagnostics name them (sea_control.can.driver:
# DriverStats fields, published as "<name>_total" in the /can_driver status): the one
# place to follow a rename in the driver.
DRIVER_COUNTERS = {"nonfinite": "nonfinite_commands", "other_writer": "other_writer_commands"}


def driver_counter(values: dict | None, what: str) -> int | None:
    """The driver's total of counter ``what`` (a DRIVER_COUNTERS key) from the values
    of its diagnostics statuses: 0 when it lists counters but not that one (its
    guard lists a count once it is non-zero); None when it lists no counters."""
    values = values or {}
    if "commands_total" not in values:
        return None
    try:
        return int(values.get(f"{DRIVER_COUNTERS[what]}_total", 0))
    except ValueError:
        return None


def tail(path: Path, n: int = 300) -> str:
    try:
        return " ".join(path.read_text(errors="replace")[-n:].split())
    except OSError:
        return ""


def node_parameters_of(name: str, args) -> dict:
    """bringup's parameters of a node, but a lifecycle node configures and activates
    itself (``autostart``, its own default): bringup drives their transitions, the
    bench starts the processes itself."""
    from sea_sim.sim.bringup import node_parameters
    params = dict(node_parameters(name, args))
    if "autostart" in params:
        params["autostart"] = True
    return params


def _node_cmd(name: str, args, extra_params=None) -> list[str]:
    from sea_sim.sim.bringup import node_command, ros_args
    return node_command(name) + ros_args({**node_parameters_of(name, args),
                                          **(extra_params or {})}, args.params_file)


def start_monitor(case) -> Monitor:
    name, kind = case.name, case.kind
    if case.path == "can":  # every state and command: they are the trajectory
        return Monitor(case.res.domain, state=True, command=True,
                       estimate=name == "driver_restart", complete=True)
    return Monitor(case.res.domain,
                   state=name in ("nan_reference", "nan_state", "plant_restart")
                   or kind == "bringup", command=name in ("plant_restart", "second_plant")
                   or (case.fault is not None and case.fault.action == "stall_during_restart"),
                   estimate=name == "plant_restart")


def start(case) -> Path:
    """Start the graph's processes; returns the log that says when the run armed."""
    run, args, env, logs = case.run, case.args, case.env, case.logs
    if case.path == "can":
        return _start_can(case)
    if case.kind == "bringup":
        case.procs["bringup"] = processes.popen(bringup_cmd(case), env, logs / "bringup.log")
        return logs / "bringup.log"
    _start_nodes(case, lambda nodes: _group_cmd(case, nodes) if len(nodes) > 1
                 else _node_cmd(nodes[0], args))
    if args.record:
        case.procs["recorder"] = processes.popen(_node_cmd("recorder", args), env,
                                                 logs / "recorder.log")
    _second_node(case)
    if case.fault is not None and case.fault.action == "stall_during_restart":
        from sea_sim.bench.chaos.combined import start_standby
        start_standby(case)
    return node_log(case, "plant")


def bringup_cmd(case) -> list[str]:
    """The bring-up faults' bringup, in the plant path's layout (the baseline's graph:
    ``--group`` for the robot layout)."""
    run = case.run
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", run.scenario_name,
           "--mode", case.mode, "--clock", "realtime", "--duration",
           str(run.duration + 30), "--domain-id", str(case.res.domain), "--result",
           str(case.args.result), "--timeout", str(run.duration + 60)]
    if run.layout(case.path) == "robot":
        cmd += ["--group", ",".join(GROUPS["plant"])]
    return cmd


def _start_nodes(case, command) -> None:
    """Start the path's node processes (``node_processes``), ``command(nodes)`` each,
    logged as ``a+b+c.log`` (a group) or ``<node>.log``."""
    layout = case.run.layout(case.path)
    procs = node_processes(case.fault, case.path, layout)
    for nodes in procs:
        label = "+".join(nodes)
        proc = processes.popen(command(nodes), case.env, case.logs / f"{label}.log",
                               role=processes.group_role(nodes),
                               off_critical=split_out(layout, procs, nodes))
        for n in nodes:
            case.procs[n] = proc
            case.logs_of[n] = f"{label}.log"


# the intrusion faults' second node: (action) -> (node of the graph it is another of,
# its node name)
SECOND_NODES = {"second_controller": ("controller", "controller2"),
                "second_plant": ("plant", "second_plant")}


def _second_node(case) -> None:
    """duplicate_controller, second_plant: the second node's process (another
    controller; another plant, with its own run id and no result file: the followed
    plant's is the run's) starts with the others and imports its modules (seconds on
    a loaded machine) but creates its node only at the injection, when the bench
    creates ``go_file``. With --rt the second controller takes the controller's
    scheduling (the robot's own launch, started twice); the second plant runs at
    normal priority: it stands for a stray simulator on the robot's domain, which
    nothing starts on the loop's core at the loop's priority (what a process there
    does to the loop's timing is cpu_contention's question, not the intrusion's)."""
    if case.fault is None or case.fault.action not in SECOND_NODES:
        return
    from sea_sim.sim.bringup import NODES, ros_args
    node, name = SECOND_NODES[case.fault.action]
    params = node_parameters_of(node, case.args)
    if "result_path" in params:
        params["result_path"] = ""
    case.args.go_file = case.tmp / f"go_{name}"
    cmd = [sys.executable, "-m", "sea_sim.bench.chaos.prewarmed", str(case.args.go_file),
           NODES[node][2]] + ros_args(params, case.args.params_file) + ["-r", f"__node:={name}"]
    role = node if case.fault.action == "second_controller" else None
    case.extra.append(processes.popen(cmd, case.env, case.logs / f"{name}.log", role=role))


# each path's nodes that the robot layout puts in one process, in start order (the
# state's source first: the controller's first state comes from it); on the plant
# path the plant stands in the driver's place
GROUPS = {"can": GROUPED, "plant": ("plant",) + GROUPED[1:]}


def node_processes(fault, path: str, layout: str) -> list[tuple[str, ...]]:
    """``path``'s node processes, in start order: ``robot``, its ``GROUPS`` in one
    process but for each node ``fault`` signals (a process of its own each, after
    the group); ``separate``, each node alone. ValueError for another layout."""
    nodes = GROUPS[path]
    if layout not in LAYOUTS:
        raise ValueError(f"--{path}-layout {layout!r}: one of {', '.join(LAYOUTS)}")
    if layout == "separate":
        return [(n,) for n in nodes]
    own = [n for n in nodes if n in signalled_nodes(fault)]
    return [tuple(n for n in nodes if n not in own)] + [(n,) for n in own]


def split_out(layout: str, procs, nodes) -> bool:
    """Whether ``nodes`` (one of ``procs``, ``node_processes``' answer for ``layout``) is
    a node split out of the robot group. With --rt it runs off the critical core: the
    group has that core to itself, as a robot's one process has
    (beside the group there, the controller's own DDS traffic overloaded it)."""
    return layout == "robot" and len(procs) > 1 and len(nodes) == 1


def process_pids(case) -> dict:
    """{label: pid} of the run's processes for a CPU reading: each node process once
    (a group by its nodes, ``a+b``), the simulated module, and the bench's own (its
    tap; ``bench``)."""
    import os
    out = {}
    for node, proc in case.procs.items():
        label = case.logs_of.get(node, f"{node}.log").removesuffix(".log")
        out.setdefault(label, proc.pid)
    for proc in case.extra:
        if "sea_sim.sim.can_module" in proc.args:
            out["can_module"] = proc.pid
    out["bench"] = os.getpid()
    return out


def cpu_cores(start: dict, end: dict) -> dict:
    """{label: cores} between two ``sea_control.processes.cpu_snapshot`` readings (CPU
    seconds / wall seconds, every thread), and ``total``."""
    from sea_control.processes import window_cpu
    w = window_cpu(start, end)
    if w["seconds"] <= 0:
        return {}
    out = {label: round(p["cpu_s"] / w["seconds"], 2) for label, p in w["processes"].items()}
    out["total"] = round(sum(out.values()), 2)
    return out


def node_log(case, node: str) -> Path:
    """The log of the process holding ``node`` (the group's when grouped)."""
    return case.logs / case.logs_of.get(node, f"{node}.log")


def _start_can(case) -> Path:
    run, env, logs = case.run, case.env, case.logs
    case.channel = run.channels()
    group, port = case.channel
    case.res.info.append(f"udp_multicast {group}:{port}")
    # before any bus opens (its members join the group where the route says)
    route = bus_route.Loopback(group)
    if (why := route.add()) is not None:
        case.res.info.append(f"the bus over the default route (not over lo: {why})")
    case.routes.append(route)
    module = [sys.executable, "-m", "sea_sim.sim.can_module", "--interface", "udp_multicast",
              "--channel", group, "--port", str(port), "--node-id", str(CAN_NODE_ID),
              "--scenario", run.scenario_name]
    case.extra.append(processes.popen(module, env, logs / "can_module.log", role="can_module"))
    _start_nodes(case, lambda nodes: _group_cmd(case, nodes) if len(nodes) > 1
                 else _driver_cmd(case) if nodes == ("can_driver",)
                 else _node_cmd(nodes[0], case.args))
    _second_node(case)
    return node_log(case, "can_driver")


def _driver_params(case) -> dict:
    """The CAN driver's parameters beyond the files: the run's multicast group."""
    group, port = case.channel
    return {"can.interface": "udp_multicast", "can.channel": group, "can.udp_port": port,
            "can.node_id": CAN_NODE_ID,
            # DOB, controller and the bench's tap: the tap sees the run from state 0
            "expected_subscribers": 3}


def _can_yaml(case) -> Path:
    return case.run.can_params_file or case.run.params_file.with_name("can.yaml")


def _driver_cmd(case) -> list[str]:
    """The CAN driver node alone (the installed executable, what ``ros2 run sea_control
    can_driver`` runs; else ``python -m``) on the run's multicast group."""
    from sea_sim.sim.bringup import ros_args
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix("sea_control")) / "lib" / "sea_control" / "can_driver"
        cmd = [str(exe)] if exe.is_file() else None
    except Exception:  # noqa: BLE001 - not installed: the module
        cmd = None
    cmd = cmd or [sys.executable, "-m", "sea_control.nodes.can_driver_node"]
    return cmd + ros_args(_driver_params(case), case.run.params_file, _can_yaml(case))


def _group_cmd(case, nodes, args=None) -> list[str]:
    """``nodes`` in one process as the robot layout runs them (``sea_control.nodes.group``,
    each node its own parameters, from ``args``, default the case's; the files
    shared, on the CAN path can.yaml too)."""
    from sea_control.nodes.robot_layout import MODULES, group_arguments
    from sea_sim.sim.bringup import NODES
    args = args or case.args
    own = {n: _driver_params(case) if n == "can_driver" else node_parameters_of(n, args)
           for n in nodes}
    files = [case.run.params_file] + ([_can_yaml(case)] if case.path == "can" else [])
    return [sys.executable, "-m", "sea_control.nodes.group",
            *group_arguments(own, {**MODULES, "plant": NODES["plant"][2]}),
            "--ros-args", *[a for f in files for a in ("--params-file", str(f))]]


def restart(case, node: str) -> Path:
    """Start the process of ``node`` again (after its kill), where the killed one ran
    (split out of the robot group: off the critical core), as ``<node>2`` in
    ``case.procs``: ``node`` alone, or its whole group (``Fault.whole_process``);
    returns its log."""
    layout = case.run.layout(case.path)
    procs = node_processes(case.fault, case.path, layout)
    nodes = next(p for p in procs if node in p)
    args = case.args
    if case.path == "plant":
        args = type(args)(**{**vars(args), "result": args.result.with_name("result2.npz")})
    if len(nodes) > 1:
        cmd = _group_cmd(case, nodes, args)
    elif case.path == "can":
        cmd = _driver_cmd(case)
    else:
        cmd = _node_cmd(node, args)
    log = case.logs / f"{'+'.join(n + '2' for n in nodes)}.log"
    case.procs[f"{node}2"] = processes.popen(cmd, case.env, log,
                                             role=processes.group_role(nodes),
                                             off_critical=split_out(layout, procs, nodes))
    return log


def logged_arming(log: Path, node: str) -> float | None:
    """Monotonic time a plant node ``node`` armed its run, from its log line's wall
    stamp (as ``wait_armed`` reads it); None if its log says it never did."""
    try:
        m = _plant_armed(node).search(log.read_bytes())
    except OSError:
        return None
    return float(m.group(1)) - (time.time() - time.monotonic()) if m else None


def wait_armed(case, log: Path, deadline: float, procs=()) -> float | None:
    """Monotonic time the run armed (from the log line's wall stamp), None if it did
    not by ``deadline`` or a process of ``procs`` exited."""
    pattern = _ARMED[case.path]
    offset = time.time() - time.monotonic()
    while time.monotonic() < deadline:
        try:
            m = pattern.search(log.read_bytes())
        except OSError:
            m = None
        if m:
            return float(m.group(1)) - offset
        if any(p.poll() is not None for p in procs):
            return None
        time.sleep(0.005)
    return None


TAP_LEAD_S = 0.5      # CAN path: the tap sees this much of the run before the injection
TAP_WAIT_S = 10.0     # ... and waits this long at most for its first state


def tap_shift(case, t_inject: float) -> float:
    """CAN path: how much later than ``t_inject`` the fault must come for the bench's
    tap, the run's only trajectory there, to have seen TAP_LEAD_S of the run first
    (its reliable reader may match the driver's states a while after the driver
    counted it: what came before is not sent again); the run's end moves as much.
    0 on the plant path (the plant writes its own trajectory)."""
    if case.path != "can":
        return 0.0
    deadline = time.monotonic() + TAP_WAIT_S
    while not case.monitor.states and time.monotonic() < deadline:
        time.sleep(0.002)
    if not case.monitor.states:
        return 0.0
    return max(0.0, case.monitor.states[0][0] + TAP_LEAD_S - t_inject)


def end_of_run(case, t_arm: float) -> float:
    """The latest time the run may end, from its arming at ``t_arm``: a loaded
    machine runs the plant late (it catches up), so up to twice its length; the CAN
    driver keeps real time, so its run ends its length after the arming."""
    if case.path == "can":
        return t_arm + case.args.duration + CAN_END_S
    return t_arm + 2 * case.args.duration + case.run.end_grace


def wait_end(case, end_wait: float) -> None:
    procs = case.procs
    if case.path == "can":
        driver = procs.get("can_driver2") or procs["can_driver"]
        while time.monotonic() < end_wait and driver.poll() is None:
            time.sleep(0.02)
        if driver.poll() is not None:
            case.res.notes.append(f"the CAN driver exited ({driver.returncode}) during the run")
        return
    waited_for = procs.get("plant2") or procs.get("plant") or procs.get("bringup")
    while time.monotonic() < end_wait and waited_for.poll() is None:
        time.sleep(0.02)
    if waited_for.poll() is None and case.kind != "bringup":
        case.res.info.append("the plant did not finish in time")


def collect(case) -> None:
    """The run's trajectory and summary into ``case.res`` (after its processes stopped)."""
    res = case.res
    if case.path == "can":
        _collect_can(case)
        return
    path = case.tmp / ("result2.npz" if "plant2" in case.procs else "result.npz")
    res.traj, res.summary = load_npz(path)
    if path.is_file():  # kept beside the logs, to look at or score again
        shutil.copyfile(path, case.logs / "result.npz")
    if res.traj is None and case.kind == "bringup" and res.monitor_states:
        res.traj = traj_from_states(res.monitor_states, case.run.scenario, case.run.dt,
                                    res.t_fault)
        res.traj_source = "the monitor's states before the signal"
    res.rejected = int(res.summary.get("rejected_commands", 0) or 0)


def _collect_can(case) -> None:
    res, run = case.res, case.run
    n = int(round((case.args.duration + res.tap_shift_s) / run.dt))
    res.traj, res.summary = traj_from_driver_states(
        res.monitor_states, res.monitor_commands, run.scenario, run.dt, n,
        own=res.monitor_own_states)
    res.traj_source = "the CAN driver's states (the monitor's tap)"
    if res.traj is not None:
        np.savez(case.logs / "result.npz", **res.traj, summary=json.dumps(res.summary))
    if res.summary.get("missed_states"):
        res.info.append(f"{res.summary['missed_states']} of {n} samples missing (the driver "
                        "fell behind, or the tap missed them)")
    counted = driver_counter(res.diag_values.get("/can_driver"), "nonfinite")
    if counted is None:
        res.info.append("the driver's non-finite command count not in its diagnostics")
    res.rejected = max(counted or 0, res.summary.get("nonfinite_commands_seen", 0))
    module = _last_json_line(case.logs / "can_module.log")
    if module:
        res.info.append(f"module: {module.get('commands')} commands, "
                        f"{module.get('plant_time_s')} s")


def _last_json_line(path: Path) -> dict:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return {}
    for line in reversed(lines):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return {}
    return {}


def traj_from_driver_states(states, commands, scenario, dt: float, n: int, run_id=None,
                            own=()) -> tuple[dict | None, dict]:
    """The trajectory of one run of the CAN driver from the states it published and
    the commands that answered them, as the monitor took them, and a summary.

    ``states``: (t, seq, run_id, spring_torque, applied_motor_torque,
    answered_command_seq), monotonic arrival times; ``commands``: (t, seq, run_id,
    controller_id, motor_torque). ``run_id``: the run (default: the last state's, so
    after a driver restart the new run). States the monitor injected itself
    (``own``: (run_id, seq), non-finite) are left out. Sample k keeps the last state
    k that came (state 0 repeats while the run arms) and the torque applied over
    [k, k+1), which state k+1 reports; a sample without both is left out, so the
    arrays hold the samples the tap saw, in order, with their times in
    ``publish_monotonic_s``. ``fresh``: state k+1 answers command k. The summary:
    samples, missed_states (of ``n``), fresh_ratio, nonfinite_commands_seen.
    """
    own = set(own)
    mine = [s for s in states if not ((s[2], s[1]) in own and not math.isfinite(s[3]))]
    if not mine:
        return None, {}
    rid = mine[-1][2] if run_id is None else run_id
    by_seq = {}
    for s in mine:
        if s[2] == rid and 0 <= s[1] <= n:
            by_seq[s[1]] = s
    ks = [k for k in sorted(by_seq) if k < n and k + 1 in by_seq]
    cmds = [c for c in commands if c[2] == rid]
    nonfinite = sum(1 for c in commands if not math.isfinite(c[4]))
    if not ks:
        return None, {"samples": 0, "missed_states": n, "nonfinite_commands_seen": nonfinite}
    first_cmd = {}
    for c in cmds:
        first_cmd.setdefault(c[1], c[0])
    seq = np.array(ks)
    pub = np.array([by_seq[k][0] for k in ks])
    arrival = np.array([first_cmd.get(k, math.nan) for k in ks])
    received = np.isfinite(arrival)
    fresh = np.array([by_seq[k + 1][5] == k for k in ks])
    traj = {"seq": seq,
            "reference_torque": np.array([scenario.reference(k * dt) for k in ks]),
            "spring_torque": np.array([by_seq[k][3] for k in ks], float),
            "motor_torque": np.array([by_seq[k + 1][4] for k in ks], float),
            "received": received, "latency_s": np.where(received, arrival - pub, math.nan),
            "publish_monotonic_s": pub, "fresh": fresh}
    summary = {"samples": len(ks), "missed_states": n - len(ks),
               "fresh_ratio": float(fresh.mean()), "run_id": int(rid),
               "nonfinite_commands_seen": nonfinite}
    return traj, summary


def load_npz(path: Path) -> tuple[dict | None, dict]:
    if not path.is_file():
        return None, {}
    with np.load(path) as data:
        traj = {k: data[k] for k in data.files if k != "summary"}
        summary = json.loads(str(data["summary"])) if "summary" in data.files else {}
    return traj, summary


def traj_from_states(states, scenario, dt, t_until):
    """A trajectory from the states the monitor received (bring-up runs, whose plant
    is stopped before it writes one): samples before the signal only."""
    rows = [(s[1], s[3]) for s in states if t_until is None or s[0] < t_until]
    if not rows:
        return None
    seq = np.array([r[0] for r in rows])
    spring = np.array([r[1] for r in rows])
    ref = np.array([scenario.reference(k * dt) for k in seq])
    return {"reference_torque": ref, "spring_torque": spring,
            "motor_torque": np.full(seq.size, np.nan), "received": np.ones(seq.size, bool),
            "latency_s": np.zeros(seq.size)}
