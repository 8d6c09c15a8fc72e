"""The robot layout (plant, reference, DOB and controller in one process, messages
handed over locally) in real time: the plant arms and the run goes to its end."""
import json
import os
import signal
import subprocess
import sys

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
