"""Every run-time parameter of the controller and the DOB takes effect when set;
every other one is read-only (the plant's and the reference's all are)."""
import math
import os

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.nodes.dob_node import DobNode  # noqa: E402
from sea_control.params import SECTIONS, field_specs  # noqa: E402
from sea_sim.sim.nodes.plant_node import PlantNode  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def context(domain):
    rclpy.init(args=["--ros-args"], domain_id=domain)
    yield
    rclpy.try_shutdown()


def candidates(value, meta):
    """New values to try for a parameter: a change inside its range."""
    if meta["type"] is bool:
        return [not value]
    if meta.get("choices"):
        return [c for c in meta["choices"] if c != value][:1]
    if meta["type"] is int:
        return [value + 1, value - 1]
    if meta["type"] is float:
        return [value * 1.1, value * 0.9] if value else [1e-3, 0.5]
    return []


def in_range(v, meta):
    ok = [("gt", lambda b: v > b), ("ge", lambda b: v >= b), ("lt", lambda b: v < b),
          ("le", lambda b: v <= b)]
    return all(meta.get(k) is None or f(meta[k]) for k, f in ok)


def used(node, section, field):
    """The value the node's working objects were built from."""
    if isinstance(node, ControllerNode):
        if section == "safety":
            return getattr(node.loop.safety, field)
        return getattr(getattr(node.loop.controller.cfg, section), field)
    return getattr(getattr(node.cfg, section), field)


@pytest.mark.parametrize("make", [ControllerNode, DobNode], ids=["controller", "dob"])
def test_each_dynamic_parameter_takes_effect_and_the_rest_are_read_only(context, make):
    node = make()
    try:
        changed = read_only = 0
        for section, cls in SECTIONS.items():
            for field, meta in field_specs(cls).items():
                name = f"{section}.{field}"
                if not node.has_parameter(name):
                    continue
                desc = node.describe_parameter(name)
                value = node.get_parameter(name).value
                tries = [v for v in candidates(value, meta) if in_range(v, meta)]
                if desc.read_only:
                    result = node.set_parameters([Parameter(name, value=tries[0])])[0]
                    assert not result.successful, name
                    read_only += 1
                    continue
                results = []
                for new in tries:
                    result = node.set_parameters([Parameter(name, value=new)])[0]
                    results.append(result.reason)
                    if result.successful:
                        break
                assert result.successful, (name, results)
                effective = used(node, section, field)
                assert effective == new or (isinstance(new, float)
                                            and math.isclose(effective, new)), name
                changed += 1
        assert changed >= (30 if make is ControllerNode else 8) and read_only >= 4
        assert node.describe_parameter("sample_time_s").read_only
        # what the node does not use is read-only, not a set that changes nothing
        assert node.describe_parameter("safety.command_timeout_s").read_only
        # and the simulator's section is not declared at all
        assert not node.has_parameter("simulator.gravity")
    finally:
        node.destroy_node()


def test_the_plant_declares_its_stack_parameters_read_only(context):
    node = PlantNode(parameter_overrides=[Parameter("autostart", value=False)])
    try:
        names = [n for n in node._parameters if "." in n and n.split(".")[0] in SECTIONS]
        assert names and all(node.describe_parameter(n).read_only for n in names)
        result = node.set_parameters([Parameter("plant.link_inertia", value=0.05)])[0]
        assert not result.successful
    finally:
        node.destroy_node()


def test_the_controller_refuses_a_change_the_stability_gate_fails(context):
    """Through the parameter service: the paper's K_p times 10^4 leaves FF+PID+DOB
    unstable; refused with one line, the parameter and the running law unchanged.
    K_p times 10 is stable with its margins: applied. A mode whose loop fails is
    refused the same way."""
    node = ControllerNode(parameter_overrides=[Parameter("mode", value="ff_pid_dob")])
    try:
        kp = node.get_parameter("ff_pid.kp").value
        law = node.loop.controller
        result = node.set_parameters([Parameter("ff_pid.kp", value=kp * 1e4)])[0]
        assert not result.successful
        assert "stability gate" in result.reason and f"ff_pid.kp = {kp * 1e4:g}" in \
            result.reason and "\n" not in result.reason, result.reason
        assert node.get_parameter("ff_pid.kp").value == kp
        assert node.loop.controller is law and node.loop.cfg.ff_pid.kp == kp
        result = node.set_parameters([Parameter("ff_pid.kp", value=kp * 10)])[0]
        assert result.successful, result.reason
        assert node.loop.controller.cfg.ff_pid.kp == kp * 10
    finally:
        node.destroy_node()
    node = ControllerNode(parameter_overrides=[
        Parameter("mode", value="mpc_dob"), Parameter("ff_pid.kp", value=3e4),
        Parameter("safety.timing_fallback_mode", value="without_dob")])
    try:
        result = node.set_parameters([Parameter("mode", value="ff_pid_dob")])[0]
        assert not result.successful and "mode = ff_pid_dob" in result.reason, result.reason
        assert node.get_parameter("mode").value == "mpc_dob"
        assert node.loop.requested_mode == "mpc_dob"
        # the mode and a gain that makes it pass, atomically: judged together
        result = node.set_parameters_atomically([Parameter("ff_pid.kp", value=3.0),
                                                 Parameter("mode", value="ff_pid_dob")])
        assert result.successful, result.reason
        assert node.loop.requested_mode == "ff_pid_dob" and node.loop.cfg.ff_pid.kp == 3.0
    finally:
        node.destroy_node()
