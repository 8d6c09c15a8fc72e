"""Several actuators in one process, each under its namespace, in lockstep: every
one equals the in-process run (sea_sim.bench.actuators)."""
import dataclasses
import json
import os
import subprocess
import sys

import pytest

from sea_sim.sim.inprocess import simulate

pytestmark = pytest.mark.ros


def test_two_actuators_in_one_process_each_equal_the_inprocess_run(cfg, scenario, domain):
    duration = 0.25
    cmd = [sys.executable, "-m", "sea_sim.bench.actuators", "--actuators-one", "2",
           "--clock", "lockstep", "--mode", "mpc_dob", "--scenario", "1",
           "--duration", str(duration), "--sample-time-s", str(cfg.sample_time_s)]
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, proc.stderr[-2000:]
    row = json.loads(lines[-1])
    assert "error" not in row, row
    ref = simulate(cfg, dataclasses.replace(scenario("1"), duration_s=duration), "mpc_dob")
    assert len(row["rms_nm"]) == 2
    for rms in row["rms_nm"]:
        assert rms == pytest.approx(ref.rms_error, rel=0, abs=1e-12)
    assert row["fresh_ratio"] == [1.0, 1.0] and row["faults"] == [[], []]
