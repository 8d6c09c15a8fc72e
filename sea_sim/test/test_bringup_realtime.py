"""The robot layout (plant, reference, DOB and controller in one process, messages
handed over locally) in real time: the plant arms and the run goes to its end."""
import json
import os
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
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, proc.stderr[-2000:]
    summary = json.loads(lines[-1])
    assert summary["ok"], (summary, proc.stderr[-2000:])
    assert summary["samples"] == round(duration_s / cfg.sample_time_s)
    assert summary["never_answered"] < summary["samples"] // 10, summary
