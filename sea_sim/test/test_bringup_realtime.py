"""The robot layout (plant, reference, DOB and controller in one process, messages
handed over locally) in real time: the plant arms and the run goes to its end."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros


def test_the_robot_layout_arms_and_runs_in_real_time(tmp_path, domain, cfg):
    duration_s = 0.5
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--result", str(tmp_path / "r.npz"),
           "--mode", "mpc_dob", "--clock", "realtime", "--duration", str(duration_s),
           "--group", "plant,controller,dob,reference"]
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        # SIGTERM, not the SIGKILL of subprocess.run's timeout: bringup stops the node
        # process it started (it outlives a killed bringup) and prints its summary
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, err[-2000:]
    summary = json.loads(lines[-1])
    assert summary["ok"], (summary, err[-2000:])
    assert summary["samples"] == round(duration_s / cfg.sample_time_s)
    assert summary["never_answered"] < summary["samples"] // 10, summary


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except FileNotFoundError:
        return []


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_no_node_process_outlives_a_sigkilled_bringup(tmp_path, domain):
    """SIGKILL of bringup (no chance to stop what it started): each node process it
    started gets SIGTERM from the kernel and stops (processes.die_with_parent)."""
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--result", str(tmp_path / "r.npz"),
           "--mode", "ff_pid_dob", "--clock", "realtime", "--duration", "60",
           "--group", "plant,controller,dob,reference"]
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 30
        while not children and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            children = _children(proc.pid)
        assert children, "bringup started no node process"
        time.sleep(1.0)   # the node process past its imports, in its runner
    finally:
        proc.kill()
        proc.wait(timeout=10)
    deadline = time.monotonic() + 20
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [c for c in children if _alive(c)]
    for c in left:
        os.kill(c, signal.SIGKILL)
    assert not left, f"node processes {left} outlived bringup"
