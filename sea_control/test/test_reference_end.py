"""The reference node's reference ends with its scenario: zero after duration_s (it
once repeated the scenario for as long as the driver ran)."""
import dataclasses
import os

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.nodes.reference_node import reference_message  # noqa: E402


def test_the_reference_is_zero_once_the_scenario_is_over(cfg, scenario):
    sc = dataclasses.replace(scenario("1"), duration_s=0.5)
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    n = sc.steps(dt)
    last = reference_message(sc, dt, K, n - 1)
    assert last.spring_torque == sc.reference((n - 1) * dt) != 0.0
    assert last.deflection == pytest.approx(last.spring_torque / K)
    for k in (n, n + 1, 10 * n):
        after = reference_message(sc, dt, K, k)
        assert after.spring_torque == 0.0 and after.deflection == 0.0 and after.seq == k
