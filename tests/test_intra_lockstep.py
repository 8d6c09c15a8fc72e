"""Lockstep through the nodes with local delivery between the nodes of a process
(sea_control.nodes.intra, SEA_INTRA) equals the in-process run, composed and in the
robot layout; with it off the same run goes over DDS as before."""
import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_sim.sim.inprocess import simulate  # noqa: E402


def run(domain, tmp_path, switch, *extra):
    result, stats = tmp_path / "result.npz", tmp_path / "intra"
    env = dict(os.environ, SEA_INTRA_STATS=str(stats))
    if switch is None:
        env.pop("SEA_INTRA", None)   # the default
    else:
        env["SEA_INTRA"] = switch
    proc = subprocess.run(
        [sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", "1", "--mode", "mpc_dob",
         "--clock", "lockstep", "--duration", "0.4", "--domain-id", str(domain),
         "--result", str(result), "--timeout", "90", *extra],
        capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    counts = [json.loads(p.read_text()) for p in sorted(stats.glob("intra-*.json"))] \
        if stats.exists() else []
    return json.loads(proc.stdout.strip().splitlines()[-1]), result, counts


def equals_inprocess(cfg, scenario, result):
    ref = simulate(cfg, dataclasses.replace(scenario("1"), duration_s=0.4), "mpc_dob")
    with np.load(result) as r:
        np.testing.assert_array_equal(r["spring_torque"], ref.spring_torque)
        np.testing.assert_array_equal(r["motor_torque"], ref.motor_torque)


@pytest.mark.parametrize("switch", [None, "on", "off"])
def test_lockstep_composed_equals_inprocess_with_intra(cfg, scenario, domain, tmp_path, switch):
    summary, result, counts = run(domain, tmp_path, switch, "--composed")
    equals_inprocess(cfg, scenario, result)
    assert summary["fresh_ratio"] == 1.0
    if switch == "off":
        assert counts == []
        return
    (c,) = counts   # one process; every control message handed over, none on DDS
    assert c["dds_publishes"] == 0 and c["dds_copies_dropped"] == 0, c
    assert c["local_deliveries"] >= 400 * 6, c


def test_lockstep_robot_layout_with_intra_equals_inprocess(cfg, scenario, domain, tmp_path):
    """plant, controller and DOB in one process, the reference in another: the state
    goes to DDS once per message (the reference node subscribes it), and no DDS copy
    of it comes back to the local controller and DOB (the group's profile,
    config/fastdds_local_delivery.xml, leaves the process's own endpoints unmatched);
    the command and the estimate stay local."""
    summary, result, counts = run(domain, tmp_path, "on", "--group", "plant,controller,dob")
    equals_inprocess(cfg, scenario, result)
    assert summary["processes"] == [["plant", "dob", "controller"], ["reference"]]
    group = max(counts, key=lambda c: c["local_deliveries"])
    assert group["dds_publishes"] >= 400, group       # the states (and resends)
    assert group["local_only_publishes"] >= 800, group  # commands and estimates
    assert group["dds_copies_dropped"] == 0, group
