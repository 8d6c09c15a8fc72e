"""Every node that publishes a control topic keeps ``CONTROL_WRITER_DEPTH`` samples
in its writer's history (``topics.control_writer_qos``): what a reliable reader that
was stalled, the recorder on a loaded host, is sent again. Its readers keep their own
depth (``control_qos``, ``input_qos``)."""
import os

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.nodes.dob_node import DobNode  # noqa: E402
from sea_control.nodes.reference_node import ReferenceNode  # noqa: E402
from sea_control.topics import (COMMAND, CONTROL_QOS_DEPTH, CONTROL_WRITER_DEPTH,  # noqa: E402
                                DISTURBANCE, REFERENCE, STATE)
from sea_sim.sim.nodes.plant_node import PlantNode  # noqa: E402

pytestmark = pytest.mark.ros

CONTROL = (STATE, COMMAND, REFERENCE, DISTURBANCE)
NO_START = [Parameter("autostart", value=False)]


@pytest.fixture
def context(domain):
    rclpy.init(args=["--ros-args"], domain_id=domain)
    yield
    rclpy.try_shutdown()


@pytest.mark.parametrize("make, publishes", [
    (lambda: PlantNode(parameter_overrides=NO_START + [
        Parameter("publish_reference", value=True)]), {STATE, REFERENCE}),
    (lambda: CanDriverNode(parameter_overrides=NO_START + [
        Parameter("can.interface", value="virtual")]), {STATE}),
    (lambda: ControllerNode(parameter_overrides=NO_START), {COMMAND}),
    (lambda: DobNode(), {DISTURBANCE}),
    (lambda: ReferenceNode(), {REFERENCE}),
], ids=["plant", "can_driver", "controller", "dob", "reference"])
def test_control_topic_writers_keep_a_second_of_samples(context, make, publishes):
    assert CONTROL_WRITER_DEPTH > CONTROL_QOS_DEPTH
    node = make()
    try:
        writers = {p.topic_name.rsplit("/", 1)[-1]: p.qos_profile.depth
                   for p in node.publishers if p.topic_name.rsplit("/", 1)[-1] in CONTROL}
        assert writers == {t: CONTROL_WRITER_DEPTH for t in publishes}
        readers = [s.qos_profile.depth for s in node.subscriptions
                   if s.topic_name.rsplit("/", 1)[-1] in CONTROL]
        assert readers and all(d <= CONTROL_QOS_DEPTH for d in readers)
    finally:
        node.destroy_node()
