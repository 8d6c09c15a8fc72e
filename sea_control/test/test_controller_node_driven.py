"""The controller node driven by hand, lockstep: a fixed sequence of references,
DOB estimates and states in, one command out per state, each compared exactly
(==) with the core's ForceController fed the same sequence in this process: the
laws' outputs, the DOB compensation, saturation, solver status and mode, through
a non-finite reference (zero torque, then back) and a run-time mode switch
(``ros2 param set /controller mode ...``: the core's bumpless set_mode)."""
import math
import os
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.force_controller import ForceController, SolverStatus  # noqa: E402
from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE, control_qos  # noqa: E402
from sea_msgs.msg import (ActuatorState, DisturbanceEstimate, ForceReference,  # noqa: E402
                          MotorTorqueCommand)

pytestmark = pytest.mark.ros

RUN = 0x5EA


def inputs(k, stiffness):
    """(reference spring torque [N m], measured deflection [rad], d_hat [N m]) of sample
    k: a moving reference, a measurement lagging it, an estimate of a few 0.1 N m."""
    reference = 5.0 + 3.0 * math.sin(0.02 * k)
    measured = (5.0 + 3.0 * math.sin(0.02 * (k - 7))) / stiffness + 1e-5 * math.cos(0.4 * k)
    return reference, measured, 0.2 * math.sin(0.03 * k) + 0.1


class Harness:
    def __init__(self, ex, nodes, mode, clock_mode="lockstep"):
        ns = f"/ctl_driven_{os.getpid()}"
        self.ctl = ControllerNode(namespace=ns, parameter_overrides=[
            Parameter("mode", value=mode), Parameter("clock_mode", value=clock_mode)])
        self.io = rclpy.create_node("io", namespace=ns)
        nodes += [self.ctl, self.io]
        ex.add_node(self.ctl)
        ex.add_node(self.io)
        self.ex = ex
        q = control_qos()
        self.ref_pub = self.io.create_publisher(ForceReference, REFERENCE, q)
        self.est_pub = self.io.create_publisher(DisturbanceEstimate, DISTURBANCE, q)
        self.state_pub = self.io.create_publisher(ActuatorState, STATE, q)
        self.commands = {}
        self.io.create_subscription(MotorTorqueCommand, COMMAND,
                                    lambda m: self.commands.__setitem__(m.seq, m), q)
        deadline = time.monotonic() + 20
        while any(p.get_subscription_count() < 1 for p in
                  (self.ref_pub, self.est_pub, self.state_pub)) \
                or self.ctl.count_subscribers(COMMAND) < 1:
            assert time.monotonic() < deadline, "no match"
            ex.spin_once(timeout_sec=0.02)

    def sample(self, k, reference, measured, estimate):
        """Reference (none if None), estimate and state of sample k in; command k out."""
        # the controller tracks the torque over its nominal K; the deflection field is
        # informative (a sender's K), so a wrong one here must not change the command
        if reference is not None:
            self.ref_pub.publish(ForceReference(seq=k, run_id=RUN, spring_torque=reference,
                                                deflection=0.0))
        self.est_pub.publish(DisturbanceEstimate(seq=k, run_id=RUN, valid=True,
                                                 disturbance_torque=estimate))
        self.state_pub.publish(ActuatorState(seq=k, run_id=RUN, valid=True,
                                             deflection=measured,
                                             answered_command_seq=max(k - 1, 0)))
        deadline = time.monotonic() + 10
        while k not in self.commands:
            assert time.monotonic() < deadline, f"no command {k}"
            self.ex.spin_once(timeout_sec=0.01)
        return self.commands[k]


def check(cmd, out, k):
    got = (cmd.motor_torque, cmd.controller_output, cmd.disturbance_compensation,
           cmd.saturated, cmd.solver_status, cmd.mode)
    want = (out.motor_torque, out.controller_output, out.disturbance_compensation,
            out.saturated, int(out.solver_status), out.mode)
    assert got == want, (k, got, want)


@pytest.mark.parametrize("mode, switch_to", [("mpc_dob", "ff_pid_dob"), ("pid", "mpc")])
def test_the_controller_node_sends_exactly_the_cores_commands(ros, cfg, mode, switch_to):
    h = Harness(*ros, mode)
    core = ForceController(cfg, mode)
    core.hold_zero(SolverStatus.STALE_STATE)   # what activating the node does: from zero torque
    K = cfg.plant.spring_stiffness
    k = 0
    for k in range(60):
        r, y, d = inputs(k, K)
        check(h.sample(k, r, y, d), core.step(r / K, y, d), k)
    assert len({h.commands[j].motor_torque for j in range(60)}) > 50   # the laws work

    k += 1                                    # a non-finite reference: zero torque ...
    r, y, d = inputs(k, K)
    cmd = h.sample(k, math.nan, y, d)
    check(cmd, core.step(math.nan / K, y, d), k)
    assert cmd.motor_torque == 0.0 and cmd.solver_status == int(SolverStatus.INVALID_INPUT)
    for k in range(k + 1, k + 20):            # ... and the laws take over again
        r, y, d = inputs(k, K)
        check(h.sample(k, r, y, d), core.step(r / K, y, d), k)

    # a run-time switch, bumpless in both: the node hands the core's set_mode the
    # newest reference, the last deflection and the newest estimate
    assert h.ctl.set_parameters([Parameter("mode", value=switch_to)])[0].successful
    core.set_mode(switch_to, r / K, y, d)
    for k in range(k + 1, k + 40):
        r, y, d = inputs(k, K)
        cmd = h.sample(k, r, y, d)
        check(cmd, core.step(r / K, y, d), k)
    assert cmd.mode == switch_to


def test_the_zero_command_goes_out_before_the_warning_that_says_why(ros):
    """A log line costs a fraction of a period (its /rosout publish): the warning the
    loop makes with a command (real time, the reference gone stale: zero torque) is
    said once that command is out, not in front of it."""
    ex, nodes = ros
    h = Harness(ex, nodes, "ff_pid_dob", clock_mode="realtime")
    events = []

    class Recorded:
        def __init__(self, inner, kind):
            self._inner, self._kind = inner, kind

        def __getattr__(self, name):
            attr = getattr(self._inner, name)
            if name not in ("publish", "warn", "info", "error"):
                return attr

            def call(*args, **kwargs):
                events.append((self._kind, name, args[0]))
                return attr(*args, **kwargs)
            return call
    h.ctl._pub = Recorded(h.ctl._pub, "command")
    logger = Recorded(h.ctl.get_logger(), "log")
    h.ctl.get_logger = lambda: logger
    K = h.ctl.params.config.plant.spring_stiffness
    for k in range(20):
        r, y, d = inputs(k, K)
        h.sample(k, r, y, d)
        time.sleep(0.001)   # the state timeout is not what this is about
    events.clear()
    for k in range(20, 40):   # the reference stops: stale after reference_max_age_s
        _, y, d = inputs(k, K)
        cmd = h.sample(k, None, y, d)
        time.sleep(0.001)
        if cmd.motor_torque == 0.0:
            break
    assert cmd.motor_torque == 0.0
    said = [i for i, e in enumerate(events) if e[:2] == ("log", "warn")
            and "reference stale" in e[2]]
    sent = [i for i, e in enumerate(events) if e[:2] == ("command", "publish")
            and e[2].seq == cmd.seq]
    assert said and sent and sent[0] < said[0], events
