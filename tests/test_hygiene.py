"""Process hygiene: bringup stops what it started, nodes stop without tracebacks,
bad input is refused before any node starts, the summary tells the truth, --rt."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.params import config_dir  # noqa: E402
from sea_control.processes import (MAX_DURATION_S, MIN_PERIODS, check_duration,  # noqa: E402
                                   stop_signals_held)
from sea_sim.sim import bringup  # noqa: E402

BRINGUP = [sys.executable, "-m", "sea_sim.sim.bringup"]


# -- /proc helpers ----------------------------------------------------------------------
def _stat(pid):
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return {"state": fields[0], "ppid": int(fields[1]), "start": int(fields[19])}


def _cmdline(pid) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def children(ppid) -> dict:
    """{pid: (start time, command line)} of the live children of ``ppid``."""
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st and st["ppid"] == ppid and st["state"] != "Z":
                out[int(entry)] = (st["start"], _cmdline(int(entry)))
    return out


def alive(pid, start) -> bool:
    st = _stat(pid)
    return st is not None and st["start"] == start and st["state"] != "Z"


def in_domain(domain) -> list:
    """Live node processes whose environment has ROS_DOMAIN_ID=domain."""
    needle = f"\0ROS_DOMAIN_ID={domain}\0".encode()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            env = b"\0" + Path(f"/proc/{entry}/environ").read_bytes()
        except OSError:
            continue
        cmd = _cmdline(int(entry))
        if needle in env and any(n in cmd for n in bringup.NODES) and "bringup" not in cmd:
            st = _stat(int(entry))
            if st and st["state"] != "Z":
                found.append((int(entry), cmd))
    return found


def wait_for_nodes(proc, count, timeout_s=20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        kids = children(proc.pid)
        if len(kids) >= count or proc.poll() is not None:
            return kids
        time.sleep(0.05)
    return children(proc.pid)


# -- 1. bringup stops every node on SIGINT / SIGTERM ------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_to_bringup_stops_every_node_it_started(sig, domain):
    proc = subprocess.Popen(BRINGUP + ["--scenario", "1", "--mode", "mpc_dob", "--clock",
                                       "realtime", "--duration", "20", "--timeout", "60",
                                       "--domain-id", str(domain)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    try:
        kids = wait_for_nodes(proc, 4)
        assert len(kids) == 4, (kids, proc.poll())
        time.sleep(max(0.0, 3.0 - (time.monotonic() - t0)))
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and (
            [p for p, (s, _) in kids.items() if alive(p, s)] or in_domain(domain)):
        time.sleep(0.1)
    left = [(p, c) for p, (s, c) in kids.items() if alive(p, s)] + in_domain(domain)
    for p, _ in left:  # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"still running after bringup exited: {left}"
    assert proc.returncode == 128 + sig, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["ok"] is False
    assert summary["failure"] == f"interrupted ({signal.Signals(sig).name})"
    assert "Traceback" not in err, err[-3000:]


# -- 2. a node stopped on purpose prints no traceback -------------------------------------
NODE_SCRIPT = """
import sys, time
from rclpy.node import Node
from sea_control.nodes.runner import run_nodes

class ProbeNode(Node):
    def __init__(self):
        print("constructing", flush=True)
        if "slow" in sys.argv:
            time.sleep(1.5)
        super().__init__("probe")
        self.create_timer(0.05, lambda: print("spinning", flush=True))

sys.exit(run_nodes([ProbeNode], ["--ros-args"]))
"""


def _start_probe(*argv):
    with stop_signals_held():  # as bringup starts a node
        return subprocess.Popen([sys.executable, "-c", NODE_SCRIPT, *argv],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, ROS_DOMAIN_ID="0",
                                         ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"))


def _wait_line(proc, word, timeout_s=20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if word in line or not line:
            return
    raise AssertionError(f"no {word!r} from the probe node")


@pytest.mark.parametrize("when,sig", [("importing", signal.SIGINT),
                                      ("importing", signal.SIGTERM),
                                      ("constructing", signal.SIGTERM),
                                      ("spinning", signal.SIGINT),
                                      ("spinning", signal.SIGTERM)])
def test_a_node_stopped_at_any_moment_exits_0_without_a_traceback(when, sig):
    proc = _start_probe("slow" if when == "constructing" else "")
    try:
        if when != "importing":
            _wait_line(proc, when)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # SIGTERM before the runner's handler is installed: its default action, silent
    assert proc.returncode in ((0, -signal.SIGTERM) if sig == signal.SIGTERM and
                               when == "importing" else (0,)), err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


RUNTIME_ERROR_SCRIPT = """
import os, signal, sys
from sea_control.nodes import runner

class Executor:
    def add_node(self, node): pass
    def shutdown(self): pass
    def spin_once(self, timeout_sec=None):
        if "signal" in sys.argv:
            os.kill(os.getpid(), signal.SIGTERM)
        raise RuntimeError("Unable to convert call argument '0' to Python object")

class FakeNode:
    def destroy_node(self): pass

runner.make_executor = lambda kind: Executor()
sys.exit(runner.run_nodes([FakeNode], ["--ros-args"]))
"""


def test_the_executors_runtime_error_is_a_stop_after_a_signal_and_visible_otherwise():
    run = lambda *a: subprocess.run([sys.executable, "-c", RUNTIME_ERROR_SCRIPT, *a],  # noqa
                                    capture_output=True, text=True, timeout=60)
    stopped = run("signal")
    assert stopped.returncode == 0 and "Traceback" not in stopped.stderr, stopped.stderr
    real = run()
    assert real.returncode == 1 and "Unable to convert call argument" in real.stderr


CONFIG_ERROR_SCRIPT = """
import sys
from sea_control.nodes.runner import run_nodes

class GripperArmNode:
    def __init__(self):
        raise ValueError("speed = -1 must be\\n > 0")

sys.exit(run_nodes([GripperArmNode], ["--ros-args"]))
"""


def test_a_refused_configuration_is_one_line_naming_the_node_and_exit_2():
    proc = subprocess.run([sys.executable, "-c", CONFIG_ERROR_SCRIPT], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == "gripper_arm: error: speed = -1 must be > 0"


def test_bringup_names_the_node_that_failed_to_start_and_stops_the_rest(domain, tmp_path):
    params = tmp_path / "sea.yaml"  # valid for the stack, refused by the controller
    params.write_text((config_dir() / "sea.yaml").read_text()
                      + "/controller:\n  ros__parameters:\n    sample_time_s: -1.0\n")
    proc = subprocess.run(BRINGUP + ["--params-file", str(params), "--reference-from-plant",
                                     "--domain-id", str(domain), "--timeout", "60"],
                          capture_output=True, text=True, timeout=90)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 2, proc.stderr
    assert summary["ok"] is False
    assert summary["failure"].startswith(
        "node(s) failed to start: controller (exit 2): controller: error: "), summary
    assert "sample_time_s" in summary["failure"]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert not in_domain(domain)


# -- 3. bad input: exit 2 before any node starts ------------------------------------------
def test_check_duration():
    assert check_duration(1.0, 0.001) == 1000
    assert check_duration(MIN_PERIODS * 0.001, 0.001) == MIN_PERIODS
    for bad, why in [(0, "> 0"), (-1, "> 0"), (float("nan"), "> 0"), (float("inf"), "> 0"),
                     ("x", "number"), (1e-6, "sample periods"),
                     (MAX_DURATION_S * 1.01, "longer than")]:
        with pytest.raises(ValueError, match=why):
            check_duration(bad, 0.001, name="--duration")


@pytest.mark.parametrize("argv,names", [
    (["--duration", "1e-6"], "--duration"),
    (["--duration", "-1"], "--duration"),
    (["--duration", "1e7"], "--duration"),
    (["--timeout", "0"], "--timeout"),
    (["--domain-id", "102"], "--domain-id"),
    (["--domain-id", "-1"], "--domain-id"),
    (["--params-file", "/nonexistent/sea.yaml"], "/nonexistent/sea.yaml"),
    (["--scenario", "9.9"], "no scenario"),
    (["--scenario", "LONG"], "duration_s"),
    (["--reference-source", "setpoint", "--clock", "lockstep"], "real time only"),
    (["--reference-source", "setpoint", "--clock", "realtime", "--reference-from-plant"],
     "--reference-from-plant"),
])
def test_bad_input_exits_2_before_any_node_starts(argv, names, monkeypatch, capsys, tmp_path):
    if argv == ["--scenario", "LONG"]:  # a scenario file the plant could not hold
        path = tmp_path / "long.yaml"
        path.write_text((config_dir() / "scenarios" / "s1.yaml").read_text()
                        .replace("duration_s: 10.0", "duration_s: 1.0e7"))
        argv = ["--scenario", str(path)]

    def no_start(*a, **k):
        raise AssertionError("a node was started")
    monkeypatch.setattr(bringup.subprocess, "Popen", no_start)
    assert bringup.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and names in err[0], err


# -- 4. the plant's faults make the run fail ----------------------------------------------
@pytest.mark.parametrize("faults", [None, [], ["command watchdog tripped 3x",
                                               "spring torque outside the envelope"]])
def test_the_plants_faults_fail_the_run(faults, monkeypatch, capsys, tmp_path):
    result = tmp_path / "result.npz"

    def fake_run(args, names):  # what the plant writes at the end of a run
        summary = {"samples": 10}
        if faults is not None:
            summary["faults"] = faults
        np.savez(result, summary=json.dumps(summary))
        return 0, ""
    monkeypatch.setattr(bringup, "run_separate", fake_run)
    rc = bringup.main(["--result", str(result)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    if faults:
        assert rc == 1 and summary["ok"] is False
        assert summary["failure"] == "safety fault(s): " + "; ".join(faults)
    else:
        assert rc == 0 and summary["ok"] is True and "failure" not in summary


LIFECYCLE_STOPPED = """
import json, sys, time
from sea_sim.sim.bringup import Lifecycle
lc = Lifecycle(int(sys.argv[1]), ["controller", "plant"])  # nodes that never answer
lc.start()
time.sleep(1.0)  # inside its first configure call
t0 = time.monotonic()
lc.stop()
print(json.dumps({"alive": lc.is_alive(), "stop_s": time.monotonic() - t0, "error": lc.error}))
"""


def test_bringup_ends_its_lifecycle_thread_before_it_returns(domain):
    """A node that refuses its configuration ends bringup while the lifecycle thread
    still waits for it; left inside rclpy at interpreter exit, that thread once
    aborted bringup (exit -6, 'terminate called without an active exception')."""
    proc = subprocess.run([sys.executable, "-c", LIFECYCLE_STOPPED, str(domain)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["alive"] is False and out["error"] == "", out
    assert out["stop_s"] < 5.0, out  # not left to its 60 s transition deadline
    assert "Traceback" not in proc.stderr, proc.stderr


# -- 5. --rt -------------------------------------------------------------------------------
def test_rt_runs_the_plant_sched_fifo_on_a_core_of_its_own_and_the_dob_below_it(domain):
    proc = subprocess.Popen(BRINGUP + ["--clock", "realtime", "--rt", "--duration", "20",
                                       "--reference-from-plant", "--timeout", "60",
                                       "--domain-id", str(domain)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        kids = wait_for_nodes(proc, 3)
        by_name = {next(n for n in ("plant", "dob", "controller") if f"/{n} " in c + " "
                        or f"{n}_node" in c): p for p, (_, c) in kids.items()}
        # bringup sets each process's policy, then its cores, just after it starts it:
        # read once all three have both (or the deadline says they never did)
        deadline = time.monotonic() + 10.0
        while True:
            policy = {n: os.sched_getscheduler(p) for n, p in by_name.items()}
            cores = {n: os.sched_getaffinity(p) for n, p in by_name.items()}
            settled = all(v == os.SCHED_FIFO for v in policy.values()) and (
                len(os.sched_getaffinity(0)) < 2 or cores["plant"] == cores["controller"])
            if settled or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        prio = {n: os.sched_getparam(p).sched_priority for n, p in by_name.items()}
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=40)
    assert policy["plant"] == os.SCHED_FIFO and prio["plant"] == bringup.RT_PRIORITY["plant"]
    assert policy["controller"] == os.SCHED_FIFO, policy
    assert policy["dob"] == os.SCHED_FIFO, policy  # below the critical path, off its core
    assert prio["dob"] == bringup.RT_PRIORITY["dob"] < prio["controller"], prio
    if len(os.sched_getaffinity(0)) >= 2:
        assert cores["plant"] == cores["controller"] and not cores["plant"] & cores["dob"]
    assert "--rt" not in err, err[-2000:]  # no 'not permitted' warning as root


def test_rt_where_not_permitted_warns_once_and_runs(monkeypatch, capsys):
    def refused(pid, priority=None, cpus=None):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(bringup, "set_realtime", refused)

    class Args:
        warnings = []
    problems = bringup.apply_rt(1234, 80, {0})
    bringup.rt_warning(Args, problems)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not permitted" in err[0] and "running anyway" in err[0], err
    assert Args.warnings == [err[0].removeprefix("warning: ")]
