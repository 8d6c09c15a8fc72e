"""The reference node follows one plant: a second publisher of ``state`` (another run
id, while the followed run's states still come) does not move it off that run, and a
restart (the old run silent for safety.run_takeover_s) is followed from sample 0; a
malformed state (flagged valid, NaN) is neither a restart nor a sample.

In-process, on a private domain, states sent by hand from two publishers."""
import math
import os
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.reference_node import ReferenceNode, reference_message  # noqa: E402
from sea_control.safety import Level  # noqa: E402
from sea_control.topics import REFERENCE, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, ForceReference  # noqa: E402

pytestmark = pytest.mark.ros

RUN_A, RUN_B = 0x1111, 0x2222
# long enough that two states sent back to back by this test are never that far
# apart, however loaded the host: the test does not depend on timing
HOLD_S = 0.5


def spin_until(ex, cond, timeout_s=10.0):
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        ex.spin_once(timeout_sec=0.01)


def test_a_second_plant_does_not_move_the_reference_off_its_run_a_restart_does(ros):
    ex, nodes = ros
    ref = ReferenceNode(parameter_overrides=[
        Parameter("scenario", value="3"), Parameter("safety.run_takeover_s", value=HOLD_S)])
    plant_a, plant_b = rclpy.create_node("plant"), rclpy.create_node("second_plant")
    nodes += [ref, plant_a, plant_b]
    for n in nodes:
        ex.add_node(n)
    q = control_qos()
    got = {}
    plant_a.create_subscription(ForceReference, REFERENCE,
                                lambda m: got.setdefault((m.run_id, m.seq), m), q)
    pub_a = plant_a.create_publisher(ActuatorState, STATE, q)
    spin_until(ex, lambda: pub_a.get_subscription_count() >= 1
               and ref.count_subscribers(REFERENCE) >= 1)

    def want(k, run_id):
        return reference_message(ref.scenario, ref.dt, ref.spring_stiffness, k, run_id)

    def same(m, w):
        return (m.seq, m.run_id, m.spring_torque, m.deflection) == \
            (w.seq, w.run_id, w.spring_torque, w.deflection)

    for k in range(20):
        pub_a.publish(ActuatorState(seq=k, run_id=RUN_A, valid=True))
        spin_until(ex, lambda: (RUN_A, k + 1) in got)
    assert ref._diag_level()[0] == Level.OK

    pub_b = plant_b.create_publisher(ActuatorState, STATE, q)
    spin_until(ex, lambda: pub_b.get_subscription_count() >= 1)
    level, text = ref._diag_level()
    assert level == Level.ERROR and f"publishers on {STATE}" in text, text
    for i, k in enumerate(range(20, 40)):
        pub_b.publish(ActuatorState(seq=i, run_id=RUN_B, valid=True))
        pub_a.publish(ActuatorState(seq=k, run_id=RUN_A, valid=True))
        spin_until(ex, lambda: (RUN_A, k + 1) in got
                   and ref.epoch.others.get(RUN_B, 0) == i + 1)
    assert ref.epoch.run_id == RUN_A
    assert not any(run == RUN_B for run, _ in got)       # nothing for the second plant
    for k in range(41):                                  # run A's scenario, not restarted
        assert same(got[(RUN_A, k)], want(k, RUN_A)), k
    assert ref.stats.totals.get("other_run_state") == 20
    plant_b.destroy_publisher(pub_b)
    spin_until(ex, lambda: ref.count_publishers(STATE) == 1)
    # one publisher again, but another run's state while run A is live: refused, ERROR
    # (checked at once: the diagnostics' second may close between two spins)
    pub_a.publish(ActuatorState(seq=40, run_id=RUN_A, valid=True))
    pub_a.publish(ActuatorState(seq=20, run_id=RUN_B, valid=True))
    spin_until(ex, lambda: ref.epoch.others.get(RUN_B, 0) == 21)
    level, text = ref._diag_level()
    assert level == Level.ERROR and "refused" in text and f"{RUN_B:08x}" in text, text
    assert not any(run == RUN_B for run, _ in got)

    # plant A stops; once it has been silent for the hold, and the new run's states
    # have lasted as long, the new run is a restart
    time.sleep(HOLD_S)
    pub_a.publish(ActuatorState(seq=0, run_id=RUN_B, valid=True))
    spin_until(ex, lambda: ref.epoch.pending_run == RUN_B)
    assert ref.epoch.run_id == RUN_A and not any(run == RUN_B for run, _ in got)
    time.sleep(HOLD_S)
    pub_a.publish(ActuatorState(seq=0, run_id=RUN_B, valid=True))   # resent
    spin_until(ex, lambda: (RUN_B, 1) in got)
    assert ref.epoch.run_id == RUN_B
    assert same(got[(RUN_B, 0)], want(0, RUN_B)) and same(got[(RUN_B, 1)], want(1, RUN_B))
    n = len(got)
    pub_a.publish(ActuatorState(seq=41, run_id=RUN_A, valid=True))   # late, of the old run
    pub_a.publish(ActuatorState(seq=1, run_id=RUN_B, valid=True))
    spin_until(ex, lambda: (RUN_B, 2) in got)
    assert len(got) == n + 1 and ref.epoch.run_id == RUN_B


def test_a_malformed_state_restarts_nothing(ros):
    ex, nodes = ros
    ref = ReferenceNode(parameter_overrides=[
        Parameter("scenario", value="3"), Parameter("safety.run_takeover_s", value=HOLD_S)])
    plant = rclpy.create_node("plant")
    nodes += [ref, plant]
    for n in nodes:
        ex.add_node(n)
    got = {}
    plant.create_subscription(ForceReference, REFERENCE,
                              lambda m: got.setdefault((m.run_id, m.seq), m), control_qos())
    pub = plant.create_publisher(ActuatorState, STATE, control_qos())
    spin_until(ex, lambda: pub.get_subscription_count() >= 1
               and ref.count_subscribers(REFERENCE) >= 1)
    for k in range(10):
        pub.publish(ActuatorState(seq=k, run_id=RUN_A, valid=True))
        spin_until(ex, lambda: (RUN_A, k + 1) in got)
    time.sleep(HOLD_S)   # run A silent for the hold: a new run id would now be followed
    pub.publish(ActuatorState(seq=0, run_id=RUN_B, valid=True, deflection=math.nan))
    pub.publish(ActuatorState(seq=10, run_id=RUN_A, valid=True))   # after it, in order
    spin_until(ex, lambda: (RUN_A, 11) in got)
    assert ref.epoch.run_id == RUN_A and not any(run == RUN_B for run, _ in got)
    assert ref.stats.totals.get("invalid_state") == 1
    assert ref._diag_level() == (Level.WARN, "1 malformed states dropped")
