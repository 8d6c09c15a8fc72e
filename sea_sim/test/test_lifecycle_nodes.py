"""Plant and controller as lifecycle nodes, transitions driven by hand: no torque
outside ``active``."""
import os

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.topics import COMMAND, REFERENCE, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, ForceReference, MotorTorqueCommand  # noqa: E402
from test_fault_nodes import PlantHarness, spin_until  # noqa: E402,F401

pytestmark = pytest.mark.ros


def test_plant_runs_only_while_active_and_disables_the_torque_on_deactivate(ros):
    ex, nodes = ros
    h = PlantHarness(ex, nodes, autostart=False)
    h.plant.trigger_configure()
    assert h.plant.lifecycle_state == "inactive"
    for _ in range(30):  # inactive: the run does not start
        ex.spin_once(timeout_sec=0.01)
    assert not h.plant.started and not h.states
    h.plant.trigger_activate()
    h.answer(lambda w, k: 0.1, until=150)
    assert h.plant.armed and h.plant.k > 100
    k_off = h.plant.k
    h.plant.trigger_deactivate()
    h.answer(lambda w, k: 0.1)
    applied = h.plant.trajectory[2, :h.plant.n]
    assert h.plant.finished
    assert (applied[:k_off] == 0.1).all() and (applied[k_off:] == 0.0).all()


def test_controller_answers_zero_torque_outside_active(ros, cfg):
    ex, nodes = ros
    ctl = ControllerNode(parameter_overrides=[
        Parameter("mode", value="ff_pid"), Parameter("clock_mode", value="lockstep"),
        Parameter("autostart", value=False)])
    io = rclpy.create_node("io")
    nodes += [ctl, io]
    ex.add_node(ctl)
    ex.add_node(io)
    q = control_qos()
    state_pub = io.create_publisher(ActuatorState, STATE, q)
    ref_pub = io.create_publisher(ForceReference, REFERENCE, q)
    got = []
    io.create_subscription(MotorTorqueCommand, COMMAND, got.append, q)
    spin_until(ex, lambda: state_pub.get_subscription_count() and ref_pub.get_subscription_count()
               and ctl.count_subscribers(COMMAND))
    torque_nm = 5.0

    def exchange(k):
        ref_pub.publish(ForceReference(seq=k, run_id=7, spring_torque=torque_nm,
                                       deflection=torque_nm / cfg.plant.spring_stiffness))
        state_pub.publish(ActuatorState(seq=k, run_id=7, valid=True))
        # the answer to state k (on a loaded host an earlier one, or a deactivate's
        # zero command, can come in meanwhile)
        spin_until(ex, lambda: any(c.seq == k for c in got))
        return next(c for c in reversed(got) if c.seq == k)

    for k, transition in enumerate([None, ctl.trigger_configure, ctl.trigger_activate,
                                    ctl.trigger_deactivate, ctl.trigger_cleanup]):
        if transition is not None:
            transition()
        cmd = exchange(k)
        if ctl.lifecycle_state == "active":
            assert cmd.motor_torque > 0.01 and cmd.solver_status == MotorTorqueCommand.SOLVER_NONE
        else:
            assert cmd.motor_torque == 0.0, ctl.lifecycle_state
            assert cmd.solver_status == MotorTorqueCommand.SOLVER_STALE_STATE
    assert ctl.lifecycle_state == "unconfigured"
