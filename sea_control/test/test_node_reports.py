"""Nodes say what they do: one INFO line at start (clock, resolved topics, key
parameters) and a warning while an input they need has not arrived for a second.

In-process, nothing else on a private domain: a node alone, as
``ros2 run sea_control controller --ros-args -p mode:=mpc_dob`` with no plant."""
import os
import re
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.announce import start_line  # noqa: E402
from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.nodes.dob_node import DobNode  # noqa: E402
from sea_control.nodes.reference_node import ReferenceNode  # noqa: E402
from sea_msgs.msg import ActuatorState  # noqa: E402

pytestmark = pytest.mark.ros


def spin_for(ex, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)


def lines(err, node, level):
    return [m.group(1) for m in re.finditer(rf"\[{level}\] \[[\d.]+\] \[{node}\]: (.*)", err)]


def test_start_line_lists_clock_topics_and_parameters():
    assert start_line("lockstep", ["/knee/state"], ["/knee/command"],
                      {"mode": "pid", "sample_time_s": 0.001, "autostart": False}) == \
        "clock lockstep; in /knee/state; out /knee/command; mode pid, sample_time_s 0.001, " \
        "autostart false"
    assert start_line(None, [], [], {}) == "in -; out -"


def test_nodes_alone_say_what_they_do_and_what_they_wait_for(ros, capfd):
    ex, nodes = ros
    ns = "/knee"
    ctl = ControllerNode(namespace=ns, parameter_overrides=[
        Parameter("mode", value="mpc_dob"), Parameter("clock_mode", value="lockstep")])
    pid = ControllerNode(namespace="/elbow", parameter_overrides=[
        Parameter("mode", value="ff_pid")])
    dob = DobNode(namespace=ns)
    ref = ReferenceNode(namespace=ns)
    nodes += [ctl, pid, dob, ref]
    for n in nodes:
        ex.add_node(n)
    spin_for(ex, 1.6)
    # one input comes, then stops: the DOB's warning then times it from that message
    io = rclpy.create_node("io", namespace=ns)
    nodes.append(io)
    ex.add_node(io)
    pub = io.create_publisher(ActuatorState, "state", 10)
    deadline = time.monotonic() + 10
    while dob.count_publishers("state") < 1 or pub.get_subscription_count() < 3:
        assert time.monotonic() < deadline
        ex.spin_once(timeout_sec=0.02)
    pub.publish(ActuatorState(seq=0, valid=True))
    spin_for(ex, 0.3)
    err = capfd.readouterr().err

    started = lines(err, "knee.controller", "INFO")
    assert started and started[0].startswith(
        "started: clock lockstep; in /knee/state, /knee/reference, /knee/disturbance_estimate; "
        "out /knee/command; mode mpc_dob, sample_time_s 0.001")
    assert len([s for s in started if s.startswith("started:")]) == 1
    warn = lines(err, "knee.controller", "WARN")
    # timed from the start of watching: at least the second, however slow the host
    assert warn and re.fullmatch(
        r"waiting for input: nothing on /knee/state for (\d+\.\d) s \(none yet\); "
        r"/knee/reference for \1 s \(none yet\); /knee/disturbance_estimate for \1 s "
        r"\(none yet\)", warn[0]), warn
    assert float(re.search(r"for (\d+\.\d) s", warn[0]).group(1)) >= 1.0
    # a mode without the DOB does not wait for its estimate
    pid_warn = lines(err, "elbow.controller", "WARN")
    assert pid_warn and "/elbow/state" in pid_warn[0] and "disturbance" not in pid_warn[0]
    assert "dob.q1_cutoff_hz" in lines(err, "knee.dob", "INFO")[0]
    assert re.fullmatch(r"waiting for input: nothing on /knee/state for \d+\.\d s \(none yet\)",
                        lines(err, "knee.dob", "WARN")[0])
    assert "back: /knee/state" in lines(err, "knee.dob", "INFO")
    ref_start = lines(err, "knee.reference", "INFO")[0]
    assert ref_start.startswith("started: in /knee/state; out /knee/reference; scenario ")
    assert lines(err, "knee.reference", "WARN")
