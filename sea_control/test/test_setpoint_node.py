"""The controller node with reference_source 'setpoint': an application's setpoints on
~/setpoint (sea_msgs/ActuatorSetpoint) and ~/setpoint_torque (std_msgs/Float64) drive
the force law; nothing moves before the first; setpoints in lockstep are refused."""
import os
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_msgs.msg import ActuatorSetpoint, ActuatorState, MotorTorqueCommand  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from sea_control.topics import COMMAND, STATE, control_qos  # noqa: E402


def test_setpoints_from_an_application_drive_the_law(domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sea_control.nodes import intra
    from sea_control.nodes.controller_node import ControllerNode

    intra.uninstall()
    context = rclpy.Context()
    rclpy.init(args=["--ros-args"], context=context, domain_id=domain % 100 + 1)
    try:
        ns = f"/setpoint_{os.getpid()}"
        node = ControllerNode(namespace=ns, context=context, parameter_overrides=[
            Parameter("mode", value="pid"), Parameter("clock_mode", value="realtime"),
            Parameter("reference_source", value="setpoint")])
        app = rclpy.create_node("app", namespace=ns, context=context)
        q = control_qos()
        torque_pub = app.create_publisher(Float64, "controller/setpoint_torque", q)
        setpoint_pub = app.create_publisher(ActuatorSetpoint, "controller/setpoint", q)
        state_pub = app.create_publisher(ActuatorState, STATE, q)
        got = []
        app.create_subscription(MotorTorqueCommand, COMMAND,
                                lambda m: got.append((m.seq, m.motor_torque)), q)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        ex.add_node(app)
        deadline = time.monotonic() + 20
        while (torque_pub.get_subscription_count() < 1 or setpoint_pub.get_subscription_count()
               < 1 or state_pub.get_subscription_count() < 1) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)

        def states(first, n):
            for k in range(first, first + n):
                state_pub.publish(ActuatorState(seq=k, run_id=5, valid=True,
                                                answered_command_seq=max(k - 1, 0)))
                end = time.monotonic() + 2.0
                while not any(s == k for s, _ in got) and time.monotonic() < end:
                    ex.spin_once(timeout_sec=0.001)
            answers = dict(got)   # one per state (a resent one answered again)
            return [answers[k] for k in range(first, first + n) if k in answers]

        before = states(0, 20)
        assert len(before) == 20 and all(tau == 0.0 for tau in before)   # none yet: nothing moves
        torque_pub.publish(Float64(data=2.0))
        up = states(20, 40)
        assert len(up) == 40 and max(up) > 0.0 and min(up) >= 0.0   # pushed towards +2 N m
        setpoint_pub.publish(ActuatorSetpoint(spring_torque=-2.0))
        down = states(60, 80)
        assert min(down) < 0.0                                          # ... then towards -2
        report = node.loop.report()
        assert report["setpoints"] == 2 and report["setpoint_nm"] == -2.0
        # an impedance (a virtual spring pulling the link to +0.1 rad), then a bad mode
        setpoint_pub.publish(ActuatorSetpoint(mode=ActuatorSetpoint.MODE_IMPEDANCE,
                                              link_angle=0.1, stiffness=50.0))
        pulled = states(140, 60)
        assert max(pulled) > 0.0 and node.loop.report()["setpoint_mode"] == "impedance"
        setpoint_pub.publish(ActuatorSetpoint(mode=7))
        states(200, 5)
        assert node.loop.report()["refused_setpoints"] == 1
        # two writers of the reference (here both topics) are an ERROR, one is not
        level, text = node._diag_level()
        assert level.name == "ERROR" and "publishers on the reference" in text, text
        app.destroy_publisher(torque_pub)
        end = time.monotonic() + 10
        while node._diag_level()[0].name == "ERROR" and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        assert node._diag_level()[0].name != "ERROR"
        ex.shutdown()
        node.destroy_node()
        with pytest.raises(ValueError, match="real time only"):
            ControllerNode(namespace=ns + "_lockstep", context=context, parameter_overrides=[
                Parameter("clock_mode", value="lockstep"),
                Parameter("reference_source", value="setpoint")])
        app.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
