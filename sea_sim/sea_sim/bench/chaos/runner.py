"""One run of the graph with one fault injected (or none: the baseline), and the
measurements it gives (``context.Measurements``).

The graph is started by ``graph`` (which processes, on which path); ``inject``
does the fault's action to it; the monitor node (``monitor``) records what the
nodes report. rclpy and the generated messages are imported only inside the
functions, so the pure modules (faults, scoring, report) import without ROS.
"""
from __future__ import annotations

import math
import os
import resource
import shutil
import signal
import subprocess
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sea_control.params import field_specs, load_stack_config
from sea_control.processes import cpu_snapshot
from sea_control.topics import COMMAND, REFERENCE, STATE
from sea_sim.bench.chaos import can_faults, combined, graph, processes
from sea_sim.bench.chaos.clock_step import clock_stepped
from sea_sim.bench.chaos.context import ChaosRun, Measurements
from sea_sim.bench.chaos.faults import (CLOCK_STEP_S, DEFLECTION_OFFSET_NM, DISK_ROOM_BYTES,
                                        FAULTS, INJECT_RATE_HZ, INJECT_S, STALL_S, Fault)
from sea_sim.bench.chaos.recording_check import disk_full_findings, states_recorded_findings
from sea_sim.bench.chaos.scoring import (BASELINE_FRESH, ORPHAN_WAIT_S, filled_length,
                                         force_error, max_abs_error, score_case,
                                         worst_on_time_share)
from sea_sim.bench.ros_graph import BareLoop

__all__ = ["FaultCase", "run_case", "scored_case", "inject", "second_plant_seen",
           "fill_disk", "run_baseline", "baseline_run", "machine_on_time",
           "extreme_parameters", "NYQUIST_SHARE", "BRINGUP_EXIT_S"]

NYQUIST_SHARE = 0.99       # param_extremes: cut-offs up to this share of Nyquist
BRINGUP_EXIT_S = 15.0      # bringup must have exited this soon after SIGINT/SIGTERM


@dataclass
class FaultCase:
    """One run in progress: the bench's context, the fault (None: the baseline),
    the mode and path, and the live handles (processes by node name, the monitor)."""
    run: ChaosRun
    fault: Fault | None
    mode: str
    path: str
    res: Measurements
    env: dict
    logs: Path
    tmp: Path
    args: SimpleNamespace          # bringup's arguments, for its node parameters
    marker: str = ""
    procs: dict = field(default_factory=dict)   # node -> its process (grouped nodes share one)
    logs_of: dict = field(default_factory=dict)  # node -> its process's log name, where not <node>.log
    extra: list = field(default_factory=list)   # processes that are not nodes of the graph
    monitor: object = None
    channel: tuple | None = None   # CAN path: the run's udp_multicast (group, port)
    routes: list = field(default_factory=list)   # its bus_route.Loopback, removed at the end

    @property
    def name(self) -> str:
        return self.fault.name if self.fault else "baseline"

    @property
    def kind(self) -> str:
        return self.fault.kind if self.fault else "track"

    def signal(self, node: str, signum) -> float:
        """Send ``signum`` to ``node``'s process; returns the monotonic time [s] it
        was sent (read at once before it, above the loop's priorities with --rt:
        ``processes.above_the_loop``)."""
        pid = self.procs[node].pid
        with processes.above_the_loop():
            sent = time.monotonic()
            os.kill(pid, signum)
        return sent


def _new_case(run: ChaosRun, fault: Fault | None, mode: str, path: str,
              recorded: bool = False) -> FaultCase:
    recorded = bool(fault.recorder) if fault else recorded
    name = fault.name if fault else "baseline_recorded" if recorded else "baseline"
    if fault is None and run.layout(path) == "separate":
        name += "_separate"   # its logs apart from a robot-layout baseline's
    domain = run.domains()
    marker = f"chaos-{uuid.uuid4().hex[:12]}"
    tmp = Path(tempfile.mkdtemp(prefix=f"sea_chaos_{name}_{mode}_"))
    logs = run.logs / (f"{name}_{mode}" if path == "plant" else f"{path}_{name}_{mode}")
    logs.mkdir(parents=True, exist_ok=True)
    for old in list(logs.glob("*.log")) + list(logs.glob("*.npz")) + list(logs.glob("*.mcap")):
        old.unlink()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", SEA_CHAOS_RUN=marker)
    duration = run.duration + (fault.extra_s if fault else 0.0)
    args = SimpleNamespace(clock="realtime", scenario=run.scenario_name, duration=duration,
                           result=tmp / "result.npz", reference_from_plant=False,
                           reference_source="scenario",
                           record=(tmp / "run.mcap") if recorded else None,
                           mode=mode, params_file=run.params_file, domain_id=domain,
                           timeout=duration + 60)
    res = Measurements(name=name, mode=mode, path=path, domain=domain)
    if dead := processes.clear_dead_ports(domain):
        res.info.append(f"{len(dead)} dead shared-memory port(s) of domain {domain} removed")
    return FaultCase(run, fault, mode, path, res, env, logs, tmp, args, marker)


# a baseline's CPU is read this long before its run's due end [s]: on the plant path
# the processes holding the plant end with its run, and a process gone reads as none
CPU_READ_LEAD_S = 0.5


def _cpu_before_the_end(case, t_end: float) -> dict:
    """The ``cpu_snapshot`` of the run's processes CPU_READ_LEAD_S before ``t_end``
    (monotonic [s]), or at once when one of them has already exited."""
    procs = list(dict.fromkeys(case.procs.values()))
    while time.monotonic() < t_end - CPU_READ_LEAD_S and all(p.poll() is None for p in procs):
        time.sleep(0.02)
    return cpu_snapshot(graph.process_pids(case))


def run_case(fault: Fault | None, mode: str, run: ChaosRun, path: str = "plant",
             recorded: bool = False) -> Measurements:
    """One run (fault None: the baseline; ``recorded``: its graph with a recorder, as
    a fault's with ``Fault.recorder``) on ``path``. Returns the raw measurements."""
    case = _new_case(run, fault, mode, path, recorded)
    res, busy, cpu_start, cpu_end = case.res, None, None, None
    try:
        if fault is not None and fault.action == "contention":
            busy = processes.busy_processes(2)
        case.monitor = graph.start_monitor(case)
        t_start = time.monotonic()
        armed_log = graph.start(case)
        res.t_arm = graph.wait_armed(case, armed_log, t_start + run.arm_timeout,
                                     list(case.procs.values()))
        if res.t_arm is None:
            res.notes.append("the run never armed: " + graph.tail(armed_log))
            return res
        # a baseline's CPU per process from its arming to its end (one /proc reading
        # at each end): what the graph costs the host without a fault
        cpu_start = cpu_snapshot(graph.process_pids(case)) if fault is None else None
        t_inject = res.t_arm + (run.fault_at if fault else 0.0)
        res.tap_shift_s = graph.tap_shift(case, t_inject)
        if res.tap_shift_s > 0.0:
            first = case.monitor.states[0][0] - res.t_arm
            res.info.append(f"the tap's first state {first:.2f} s after the arming: injection "
                            f"and end {res.tap_shift_s:.2f} s later")
        t_inject += res.tap_shift_s
        while time.monotonic() < t_inject:
            time.sleep(0.002)
        res.t_fault = time.monotonic()
        end_wait = graph.end_of_run(case, res.t_arm + res.tap_shift_s)
        if fault is not None:
            end_wait = inject(case, end_wait)
        else:
            cpu_end = _cpu_before_the_end(case, res.t_arm + res.tap_shift_s + run.duration)
        graph.wait_end(case, end_wait)
        if "controller" in case.procs:
            proc = case.procs["controller"]
            # grouped with the plant, the controller's process ends with the plant's run
            res.alive = proc.poll() is None or (proc is case.procs.get("plant")
                                                and proc.returncode == 0)
    finally:
        t_stop = time.monotonic()
        if cpu_start is not None:
            res.cpu_cores = graph.cpu_cores(cpu_start, cpu_end
                                            or cpu_snapshot(graph.process_pids(case)))
        forced = processes.stop(list(dict.fromkeys(case.procs.values())) + case.extra)
        if forced:
            res.info.append(f"{len(forced)} process(es) ignored SIGINT at the end, forced")
        for route in case.routes:
            route.remove()
        if busy:
            processes.kill_now(busy)
        if case.monitor is not None:
            _take_monitor(case.monitor, res)
            if fault is not None and fault.action == "stall_during_restart":
                res.info.append(combined.followed(res.diag_values))
            if fault is not None and fault.action == "second_plant":
                name = graph.SECOND_NODES["second_plant"][1]
                res.intruder = second_plant_seen(
                    res.diag_values, res.monitor_commands,
                    graph.logged_arming(case.logs / f"{name}.log", name), name)
        while time.monotonic() < t_stop + ORPHAN_WAIT_S:
            time.sleep(0.05)
        orphans = processes.find_orphans(case.marker, res.domain)
        res.orphans = len(orphans)
        if orphans:
            res.notes.append("orphans: " + ", ".join(processes.cmdline(p) for p in orphans)[:200])
            processes.kill_orphans(orphans)
    graph.collect(case)
    if fault is not None and fault.action == "disk_full":
        _check_recording(case)
    if fault is not None and fault.action in ("bus_off", "adapter_loss"):
        res.notes += can_faults.driver_log_findings(graph.node_log(case, "can_driver"))
    if fault is not None and fault.action == "sensor_fault":
        _check_states_recorded(case)
    for p in case.tmp.glob("*"):
        p.unlink()
    case.tmp.rmdir()
    return res


def scored_case(fault_name: str, mode: str, run: ChaosRun, path: str,
                baseline: float) -> dict:
    """One fault's run on ``path``, scored against ``baseline`` (its max |force
    error| [N m]): the entry of chaos.json (what the bench runs in a process of its
    own: ``isolated``)."""
    fault = FAULTS[fault_name]
    return score_case(fault, run_case(fault, mode, run, path), baseline, run)


def _take_monitor(monitor, res: Measurements) -> None:
    res.diags = list(monitor.diags)
    res.diag_values = dict(monitor.values)
    res.monitor_states = list(monitor.states)
    res.monitor_commands = list(monitor.commands)
    res.monitor_estimates = list(monitor.estimates)
    res.monitor_own_states = set(monitor.own_states)
    monitor.close()


# -- the faults' actions -------------------------------------------------------------------
def inject(case: FaultCase, end_wait: float) -> float:
    """Do the fault's action now; returns the (possibly later) end-of-run deadline."""
    fault, res = case.fault, case.res
    action = fault.action
    if action == "kill":
        sent = case.signal(fault.target, signal.SIGKILL)
        res.t_ref = sent if fault.target == "reference" else None
    elif action == "stall":
        case.signal(fault.target, signal.SIGSTOP)
        time.sleep(STALL_S)
        case.signal(fault.target, signal.SIGCONT)
        res.t_resume = time.monotonic()
    elif action == "restart":
        return _restart(case, fault.target)
    elif action in graph.SECOND_NODES:
        _second_node(case)
    elif action == "nan":
        _inject_nan(case.monitor, fault.target)
    elif action == "set_params":
        results = case.monitor.set_parameters(f"/{fault.target}", extreme_parameters())
        bad = [n for n, ok, _r in results if not ok]
        res.param_note = f"{len(results) - len(bad)}/{len(results)} extremes accepted"
        if bad:  # a rule across fields (a cut-off above Nyquist) may refuse a bound
            res.info.append("refused: " + ", ".join(bad))
    elif action == "contention":
        res.t_fault = res.t_arm
    elif action == "disk_full":
        fill_disk(case.procs[fault.target].pid, case.args.record, res)
    elif action in ("bus_off", "adapter_loss"):
        return can_faults.inject(case, end_wait)
    elif action == "stall_during_restart":
        return combined.inject(case, end_wait)
    elif action == "clock_jump":
        with clock_stepped(CLOCK_STEP_S):
            time.sleep(STALL_S)
        res.info.append(f"CLOCK_REALTIME +{CLOCK_STEP_S:g} s for {STALL_S:g} s, then back")
    elif action == "sensor_fault":
        _sensor_fault(case)
    elif action == "signal":
        p = case.procs["bringup"]
        p.send_signal(getattr(signal, fault.target))
        try:
            p.wait(timeout=BRINGUP_EXIT_S)
            res.info.append(f"bringup exited {p.returncode} after "
                            f"{time.monotonic() - res.t_fault:.1f} s")
        except subprocess.TimeoutExpired:
            res.notes.append(f"bringup still running {BRINGUP_EXIT_S:g} s after the signal")
        return time.monotonic()
    return end_wait


def _second_node(case: FaultCase) -> None:
    """The pre-imported second node (``graph.SECOND_NODES``) starts its node now; the
    fault is timed from the moment its publisher (of ``command``, of ``state``) is seen."""
    res, action = case.res, case.fault.action
    topic = COMMAND if action == "second_controller" else STATE
    name = graph.SECOND_NODES[action][1]
    case.args.go_file.touch()
    t_end = time.monotonic() + 15
    while case.monitor.publishers(topic) < 2 and time.monotonic() < t_end:
        time.sleep(0.005)
    if case.monitor.publishers(topic) < 2:
        res.notes.append(f"{name}'s publisher never appeared")
    else:
        res.t_fault = time.monotonic()  # the second writer exists from now on


def second_plant_seen(diag_values: dict, commands, armed_at: float | None,
                      name: str = "second_plant") -> dict:
    """What the bench saw of the second plant (``second_plant``): whether it reported
    (its last status' values), its run id, the resends of its state 0 it counted (it
    published on ``state``), the arrival times of the commands of its run on the
    command tap (answers) and when it armed (``armed_at``: from its log; None: never).
    Times, monotonic [s], so that scoring tells the answers while the followed run
    was live from those after its end (then the second plant is the only one, and
    following it is a restart). No state tap: a 1 kHz callback in the bench's
    process is load the run does not need."""
    values = diag_values.get(f"/{name}") or {}
    try:
        run = int(values["run_id"], 16)
    except (KeyError, ValueError):
        run = None
    try:
        resends = int(values.get("arming_resend_total", 0))
    except ValueError:
        resends = 0
    return {"reported": run is not None, "run_id": run, "resends": resends,
            "answered_at": [c[0] for c in commands if run is not None and c[2] == run],
            "armed_at": armed_at}


def fill_disk(pid: int, path: Path, res: Measurements) -> None:
    """No file of process ``pid`` may grow past ``path``'s size + DISK_ROOM_BYTES
    (RLIMIT_FSIZE, set on the running process: prlimit(2), same user)."""
    try:
        size = path.stat().st_size
        _, hard = resource.prlimit(pid, resource.RLIMIT_FSIZE)
        resource.prlimit(pid, resource.RLIMIT_FSIZE, (size + DISK_ROOM_BYTES, hard))
    except OSError as err:
        res.notes.append(f"the disk could not be filled: {err}")
        return
    res.info.append(f"recorder's files limited to {size} + {DISK_ROOM_BYTES} bytes")


def _check_recording(case: FaultCase) -> None:
    """disk_full: the recorder's exit, log and file (kept beside the logs)."""
    log, path = case.logs / "recorder.log", case.args.record
    if path.is_file():
        shutil.copyfile(path, case.logs / path.name)
    try:
        text = log.read_text(errors="replace")
    except OSError:
        text = ""
    notes, info = disk_full_findings(case.procs["recorder"].returncode, text, path)
    case.res.notes += notes
    case.res.info += info


def _sensor_fault(case: FaultCase) -> None:
    """deflection_offset: the plant's sensor-fault parameter (``fault.target``) set
    now, DEFLECTION_OFFSET_NM of spring torque as a deflection [rad]."""
    from rclpy.parameter import Parameter
    value = DEFLECTION_OFFSET_NM / case.run.cfg.plant.spring_stiffness
    results = case.monitor.set_parameters("/plant", [Parameter(case.fault.target,
                                                               value=value)])
    refused = [f"{n}: {why}" for n, ok, why in results if not ok]
    if refused:
        case.res.notes.append("the sensor's fault was not set: " + "; ".join(refused))
    else:
        case.res.info.append(f"{case.fault.target} = {value:g}")


def _check_states_recorded(case: FaultCase) -> None:
    """deflection_offset: the recording (kept beside the logs) holds every state of
    the run, the wrong ones and those with STATUS_FAULT too."""
    path = case.args.record
    if path.is_file():
        shutil.copyfile(path, case.logs / path.name)
    samples = (case.res.summary or {}).get("samples")
    notes, info = states_recorded_findings(path, samples)
    case.res.notes += notes
    case.res.info += info


def _restart(case: FaultCase, node: str) -> float:
    """SIGKILL ``node``'s process (the plant's, or the CAN driver's), start it again,
    measure how soon controller and DOB answer its new run (followers of another
    process, or the new process's own)."""
    res, monitor = case.res, case.monitor
    res.followers_lost = any(p is case.procs[node] for n, p in case.procs.items() if n != node)
    case.signal(node, signal.SIGKILL)
    case.procs[node].wait(timeout=5)
    last = monitor.last_state
    old_run = last.run_id if last is not None else 0
    old_seq = last.seq if last is not None else 0
    log = graph.restart(case, node)
    t_arm2 = graph.wait_armed(case, log, time.monotonic() + case.run.arm_timeout,
                              [case.procs[f"{node}2"]])
    res.recovered_s = _recovery(monitor, res.t_fault, old_run, old_seq)
    if t_arm2 is None:
        res.notes.append(f"the new {node} never armed: " + graph.tail(log))
        return time.monotonic()
    return graph.end_of_run(case, t_arm2)


def _inject_nan(monitor, target: str) -> None:
    """NaN references or states at INJECT_RATE_HZ for INJECT_S: the next seq of the
    last state seen, its run_id copied."""
    from sea_msgs.msg import ActuatorState, ForceReference
    t_end = time.monotonic() + INJECT_S
    while time.monotonic() < t_end:
        last = monitor.last_state
        if last is not None:
            if target == "reference":
                msg = ForceReference(seq=last.seq + 1, spring_torque=math.nan,
                                     deflection=math.nan)
                topic = REFERENCE
            else:
                msg = ActuatorState(seq=last.seq + 1, deflection=math.nan,
                                    spring_torque=math.nan, valid=True)
                msg.header = last.header
                topic = STATE
            if hasattr(msg, "run_id"):
                msg.run_id = getattr(last, "run_id", 0)
            monitor.publish(topic, msg)
        time.sleep(1.0 / INJECT_RATE_HZ)


def _recovery(monitor, t_kill, old_run, old_seq, timeout_s: float = 15.0):
    """Seconds from the new run's first state to the first command and estimate of
    its run (run_id when set; with run ids 0, seq below the old run's), None if never."""
    t_end = time.monotonic() + timeout_s

    def new_run(rid, seq):
        return rid != old_run if (rid or old_run) else seq < max(old_seq - 100, 1)

    while time.monotonic() < t_end:
        states = [s for s in monitor.states if s[0] > t_kill and new_run(s[2], s[1])]
        if states:
            t_s, rid = states[0][0], states[0][2]
            seqs = {s[1] for s in states}
            cmd = [c for c in monitor.commands if c[0] >= t_s and
                   (c[2] == rid if rid else c[1] in seqs)]
            est = [e for e in monitor.estimates if e[0] >= t_s and
                   (e[2] == rid if rid else e[1] in seqs)]
            if cmd and est:
                return round(max(cmd[0][0], est[0][0]) - t_s, 4)
        time.sleep(0.01)
    return None


def extreme_parameters(sections=("ff_pid", "mpc")) -> list:
    """In-range extremes of the controller's run-time parameters from the schema
    (sea_control.params.field_specs): the bound itself where it is inclusive, 1e-6
    above / below where it is strict; the configured value x 1000 where there is no
    upper bound; a cut-off [Hz] at most NYQUIST_SHARE of the Nyquist frequency (the
    schema's rule across fields refuses more). Read-only fields and choices are
    skipped."""
    from rclpy.parameter import Parameter
    cfg = load_stack_config()
    out = []
    for section in sections:
        values = getattr(cfg, section)
        for name, meta in field_specs(type(values)).items():
            if meta.get("read_only") or meta["type"] not in (int, float) or meta.get("choices"):
                continue
            typ, default = meta["type"], getattr(values, name)
            lo = meta["ge"] if meta.get("ge") is not None else (
                meta["gt"] + (1 if typ is int else 1e-6) if meta.get("gt") is not None else None)
            hi = meta["le"] if meta.get("le") is not None else (
                meta["lt"] - (1 if typ is int else 1e-6) if meta.get("lt") is not None else None)
            if hi is None:
                hi = default * 1000 if default else None
            if name.endswith("_hz") and hi is not None:  # the rule across fields: Nyquist
                hi = min(hi, NYQUIST_SHARE * 0.5 / cfg.sample_time_s)
            for v in (lo, hi):
                if v is not None:
                    out.append(Parameter(f"{section}.{name}", value=typ(v)))
    return out


# -- the bench around the cases ----------------------------------------------------------
def machine_on_time(duration_s: float) -> tuple[float, float]:
    """(share of 1 ms periods met, p99 lateness [s]) of a bare absolute-deadline loop."""
    loop = BareLoop()
    loop.start()
    time.sleep(duration_s)
    ratio = loop.stop()
    late = np.asarray(loop.lateness)
    return ratio, float(np.percentile(late, 99)) if late.size else 0.0


BASELINE_TRIES = 2   # a baseline on a loaded machine is tried again this often, at most


def baseline_run(mode: str, run: ChaosRun, path: str = "plant",
                 recorded: bool = False) -> tuple[float, float, float, list]:
    """One no-fault run (``recorded``: with a recorder): its max |force error| [N m],
    its fresh ratio, its lowest on-time share over 1 s windows and its notes. A
    period counts on time when its command came in time and was applied: one the
    actuator's guard held at zero (a latched stop) is not control, on time or not."""
    res = run_case(None, mode, run, path, recorded)
    fresh = res.summary.get("fresh_ratio", 0.0) if res.summary else 0.0
    err, worst = math.nan, 0.0
    if res.traj is not None:
        traj = res.traj
        err = max_abs_error(force_error(traj["reference_torque"], traj["spring_torque"]))
        if "fresh" in traj:
            applied = np.asarray(traj["fresh"], bool) & (np.asarray(traj["motor_torque"]) != 0.0)
            worst = worst_on_time_share(applied, 0, filled_length(traj["spring_torque"]))
    notes = list(res.notes)
    if res.cpu_cores:
        notes.append("CPU from the arming [cores]: " + ", ".join(
            f"{k} {v:.2f}" for k, v in res.cpu_cores.items()))
    return err, fresh, worst, notes


def run_baseline(mode: str, run: ChaosRun, path: str = "plant", tries: int = BASELINE_TRIES,
                 one_run=baseline_run, recorded: bool = False) -> tuple[float, float, str]:
    """The no-fault run's max |force error| [N m], its lowest on-time share over 1 s
    windows and a note; a run with a fresh ratio below BASELINE_FRESH (a loaded
    machine) is tried again, the better kept. ``recorded``: the graph with a
    recorder (the yardstick of the faults whose graph has one: the same graph but
    the fault). ``one_run(mode, run, path, recorded)``: how a try is run
    (``baseline_run``; the bench runs each in a process of its own)."""
    best = None
    for _ in range(tries):
        err, fresh, worst, notes = one_run(mode, run, path, recorded)
        if best is None or fresh > best[1]:
            best = (err, fresh, worst, notes)
        if fresh >= BASELINE_FRESH:
            break
    err, fresh, worst, notes = best
    note = (f"baseline{' (recorded)' if recorded else ''} fresh {fresh:.3f}"
            + (" (degraded: a loaded machine)" if fresh < BASELINE_FRESH else "")
            + f", worst 1 s on-time share {worst:.3f}")
    return err, worst, "; ".join([note] + list(notes))
