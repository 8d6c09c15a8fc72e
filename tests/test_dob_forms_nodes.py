"""Every DOB form through the separate nodes in lockstep equals the in-process run:
with current_torque the DOB node publishes the estimate without its q0 tau[k]
part and the controller node closes it, exactly as in-process."""
import dataclasses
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


def params_file(tmp_path, form: str):
    text = (config_dir() / "sea.yaml").read_text()
    text, n = re.subn(r"(?m)^(\s+form:\s*)\S+", rf"\g<1>{form}", text)
    assert n == 1, "config/sea.yaml: no single dob.form line to replace"
    path = tmp_path / f"sea_{form}.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("form, mode", [("current_torque", "mpc_dob"),
                                        ("zoh_previous_torque", "ff_pid_dob")])
def test_lockstep_through_separate_nodes_equals_inprocess_for_each_form(
        scenario, domain, tmp_path, form, mode):
    path = params_file(tmp_path, form)
    cfg = load_stack_config(path)
    assert cfg.dob.form == form
    result = tmp_path / "result.npz"
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--domain-id", str(domain),
           "--result", str(result), "--timeout", "90", "--scenario", "4", "--mode", mode,
           "--clock", "lockstep", "--duration", "0.6", "--params-file", str(path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    ref = simulate(cfg, dataclasses.replace(scenario("4"), duration_s=0.6), mode)
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)
        np.testing.assert_allclose(run["motor_torque"], ref.motor_torque, rtol=0, atol=1e-12)
    # the other form's in-process run differs: the comparison can fail
    other = simulate(cfg.with_section("dob", form="previous_torque"),
                     dataclasses.replace(scenario("4"), duration_s=0.6), mode)
    assert np.abs(other.motor_torque - ref.motor_torque).max() > 1e-6
