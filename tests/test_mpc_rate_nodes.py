"""The MPC at its own sample time through the ROS nodes: lockstep still equals the
in-process run sample for sample (the controller node steps the same law)."""
import dataclasses
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.params import config_dir, load_stack_config  # noqa: E402
from sea_sim.sim.inprocess import simulate  # noqa: E402


def test_lockstep_with_the_mpc_at_3_periods_equals_inprocess(scenario, domain, tmp_path):
    text = (config_dir() / "sea.yaml").read_text()
    text, n = re.subn(r"sample_time_s: [0-9.]+( +# the MPC)", r"sample_time_s: 0.003\1", text)
    assert n == 1
    assert text.count("output_unit: rad") == 1
    text = text.replace("output_unit: rad", "output_unit: nm")
    params = tmp_path / "sea_mpc_3ms.yaml"
    params.write_text(text)
    cfg = load_stack_config(params)
    assert cfg.mpc.sample_time_s == pytest.approx(3 * cfg.sample_time_s)
    result = tmp_path / "result.npz"
    proc = subprocess.run([sys.executable, "-m", "sea_sim.sim.bringup", "--domain-id", str(domain),
                           "--result", str(result), "--timeout", "90", "--scenario", "1",
                           "--mode", "mpc_dob", "--clock", "lockstep", "--duration", "0.6",
                           "--composed", "--params-file", str(params)],
                          capture_output=True, text=True, timeout=150)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0, (summary, proc.stderr[-3000:])
    ref = simulate(cfg, dataclasses.replace(scenario("1"), duration_s=0.6), "mpc_dob")
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)
        np.testing.assert_allclose(run["motor_torque"], ref.motor_torque, rtol=0, atol=1e-12)
    # the move is held: the MPC's output changes at most every third period
    changes = np.flatnonzero(np.diff(ref.controller_output) != 0.0) + 1
    assert len(changes) > 10 and np.all(changes % 3 == 0)
