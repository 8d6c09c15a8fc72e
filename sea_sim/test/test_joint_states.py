"""sensor_msgs/JointState from the plant node and the CAN driver node: every n-th
sample's motor and link angle and velocity, effort = spring torque, the same
values as the ActuatorState of that sample; the rate from ``joint_state_rate_hz``."""
import itertools
import math
import os
import threading
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from sea_control.can.codec import SeaCodec  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.nodes.joint_state import JOINT_STATES, samples_per_message  # noqa: E402
from sea_control.params import ConfigError, JOINT_STATE_RATE_SPEC  # noqa: E402
from sea_control.topics import COMMAND, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.can_module import SimulatedModule  # noqa: E402
from sea_sim.sim.nodes.plant_node import PlantNode  # noqa: E402
from sea_sim.sim.plant import SeaPlant  # noqa: E402

_ids = itertools.count()


def stamp_ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_samples_per_message_rounds_to_whole_samples():
    assert samples_per_message(100.0, 1e-3) == 10
    assert samples_per_message(300.0, 1e-3) == 3       # 333 Hz: the nearest whole number
    assert samples_per_message(5000.0, 1e-3) == 1      # at most every sample
    assert samples_per_message(0.0, 1e-3) == 0         # none
    assert JOINT_STATE_RATE_SPEC["default"] == 100.0


def joint_states_match(joint_states, states, every, prefix="sea"):
    """Every JointState equals the ActuatorState with its stamp, whose seq is a
    multiple of ``every``; returns the matched seqs."""
    by_stamp = {stamp_ns(s.header.stamp): s for s in states}
    seqs = []
    for js in joint_states:
        s = by_stamp[stamp_ns(js.header.stamp)]
        assert s.seq % every == 0
        assert list(js.name) == [f"{prefix}_motor", f"{prefix}_link"]
        assert js.header.frame_id == prefix
        assert list(js.position) == [s.motor_angle, s.link_angle]
        assert list(js.velocity) == [s.motor_velocity, s.link_velocity]
        assert list(js.effort) == [s.spring_torque, s.spring_torque]
        seqs.append(s.seq)
    return seqs


@pytest.mark.parametrize("rate_hz", [100.0, 250.0, 0.0])
def test_the_plant_publishes_joint_states_every_nth_sample(ros, rate_hz, capfd):
    ex, nodes = ros
    ns = f"/js_plant_{os.getpid()}_{next(_ids)}"
    plant = PlantNode(namespace=ns, parameter_overrides=[
        Parameter("clock_mode", value="lockstep"), Parameter("expected_subscribers", value=1),
        Parameter("duration_s", value=0.1), Parameter("joint_state_rate_hz", value=rate_hz)])
    io = rclpy.create_node("io", namespace=ns)
    nodes += [plant, io]
    ex.add_node(plant)
    ex.add_node(io)
    states, joint_states = [], []
    io.create_subscription(ActuatorState, STATE, states.append, control_qos())
    io.create_subscription(JointState, JOINT_STATES, joint_states.append, control_qos(200))
    pub = io.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
    done = [0]
    deadline = time.monotonic() + 60
    while not plant.finished:
        assert time.monotonic() < deadline, "the plant did not finish"
        ex.spin_once(timeout_sec=0.01)
        for s in states[done[0]:]:   # a torque that moves both masses
            done[0] += 1
            pub.publish(MotorTorqueCommand(seq=s.seq, run_id=s.run_id, controller_id="/c",
                                           motor_torque=0.05 * math.sin(0.1 * s.seq),
                                           solver_status=MotorTorqueCommand.SOLVER_OK))
    every = samples_per_message(rate_hz, plant.dt)
    # its start line names what it listens to and publishes, the rate it really gets
    start = [ln for ln in capfd.readouterr().err.splitlines() if "]: started: " in ln]
    assert len(start) == 1 and f"in {ns}/command; out {ns}/state, /clock" in start[0]
    assert (f"{ns}/joint_states" in start[0]) == bool(every)
    assert f"joint_state_rate_hz {1.0 / (every * plant.dt) if every else 0.0:g}" in start[0]
    if not every:
        assert plant.joint_states.publisher is None and plant.count_publishers(JOINT_STATES) == 0
        return
    end = time.monotonic() + 5
    while len(joint_states) < plant.n // every and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    seqs = joint_states_match(joint_states, states, every)
    assert seqs == list(range(0, plant.n, every))   # state 0's arming resends: once
    assert any(js.position[0] != 0.0 and js.velocity[1] != 0.0 for js in joint_states)


@pytest.mark.parametrize("bad", [-1.0, 2e5])
def test_a_joint_state_rate_outside_the_schema_is_refused_in_one_line(ros, bad):
    with pytest.raises(ConfigError, match=r"joint_state_rate_hz.*must be"):
        PlantNode(parameter_overrides=[Parameter("joint_state_rate_hz", value=bad)])


def test_the_can_driver_publishes_joint_states_of_the_modules_states(ros, cfg, capfd):
    ex, nodes = ros
    channel = f"js-test-{os.getpid()}-{next(_ids)}"
    ns = f"/js_can_{os.getpid()}_{next(_ids)}"
    node = CanDriverNode(namespace=ns, parameter_overrides=[
        Parameter("can.interface", value="virtual"), Parameter("can.channel", value=channel),
        Parameter("safety.command_timeout_s", value=0.05),
        Parameter("joint_state_rate_hz", value=200.0)])
    io = rclpy.create_node("io", namespace=ns)
    nodes += [node, io]
    ex.add_node(node)
    ex.add_node(io)
    states, joint_states = [], []
    pub = io.create_publisher(MotorTorqueCommand, COMMAND, control_qos())

    def on_state(s):
        states.append(s)
        pub.publish(MotorTorqueCommand(seq=s.seq, run_id=s.run_id, controller_id="/c",
                                       motor_torque=0.05,
                                       solver_status=MotorTorqueCommand.SOLVER_OK))
    io.create_subscription(ActuatorState, STATE, on_state, control_qos(100))
    io.create_subscription(JointState, JOINT_STATES, joint_states.append, control_qos(100))
    stop = threading.Event()
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    module = SimulatedModule(bus, SeaCodec(1), SeaPlant(cfg.plant, cfg.sample_time_s,
                                                        simulator=cfg.simulator))
    thread = threading.Thread(target=module.run, args=(stop,), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while len(joint_states) < 5:   # the runner's loop: spin, then the exchange
            assert time.monotonic() < deadline, (len(states), len(joint_states))
            due = node.next_deadline()
            ex.spin_once(timeout_sec=min(0.01, max(0.0, due - time.monotonic())))
            node.on_deadline()
        # the states of the last JointStates may still be on their way (another topic)
        stamps = lambda msgs: {stamp_ns(m.header.stamp) for m in msgs}  # noqa: E731
        end = time.monotonic() + 5
        while not stamps(joint_states) <= stamps(states) and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        stop.set()
        thread.join(timeout=5)
        node.close()
        bus.shutdown()
    every = samples_per_message(200.0, cfg.sample_time_s)
    start = [ln for ln in capfd.readouterr().err.splitlines() if "]: started: " in ln]
    assert len(start) == 1 and f"in {ns}/command; out {ns}/state, {ns}/joint_states" in start[0]
    assert f"can.channel {channel}" in start[0]
    seqs = joint_states_match(joint_states, states, every)
    assert len(seqs) >= 5 and seqs == sorted(set(seqs))
