"""The DOB node driven by hand: a fixed sequence of states in, one estimate out per
state, each compared exactly (==) with the core's observer fed the same sequence
in this process (sea_control.dob): plain steps, a resent state, a short gap
(interpolated), a long gap (restart, then invalid while warming up), an invalid
state, a malformed one (dropped, its sample left open), a new run (from rest) and
a late state of the old run (dropped)."""
import math
import os
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.dob import DisturbanceObserver  # noqa: E402
from sea_control.nodes.dob_node import DobNode  # noqa: E402
from sea_control.nominal_model import NominalPlant  # noqa: E402
from sea_control.topics import DISTURBANCE, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, DisturbanceEstimate  # noqa: E402

pytestmark = pytest.mark.ros

RUN_A, RUN_B = 0xA1, 0xB2


def core_observer(cfg):
    """The core's observer for ``cfg``, built as the DOB node and the in-process run
    build it (from_params where the observer has several forms)."""
    nominal, dt = NominalPlant.from_params(cfg.plant), cfg.sample_time_s
    if hasattr(DisturbanceObserver, "from_params"):
        return DisturbanceObserver.from_params(nominal, cfg.dob, dt)
    return DisturbanceObserver(nominal, cfg.dob.q1_cutoff_hz, dt)


def deflection(k):   # [rad]: a few mrad, two tones, never constant, from rest
    return 1e-3 * math.sin(0.05 * k) + 2e-4 * math.sin(0.31 * k)


def applied(k):      # [N m], the torque applied over the period before sample k
    return 0.3 * math.sin(0.02 * k) - 0.05 * math.sin(0.007 * k)


class Harness:
    def __init__(self, ex, nodes):
        ns = f"/dob_driven_{os.getpid()}"
        self.dob = DobNode(namespace=ns, parameter_overrides=[
            Parameter("clock_mode", value="lockstep")])
        self.io = rclpy.create_node("io", namespace=ns)
        nodes += [self.dob, self.io]
        ex.add_node(self.dob)
        ex.add_node(self.io)
        self.ex = ex
        self.pub = self.io.create_publisher(ActuatorState, STATE, control_qos())
        self.got = []
        self.io.create_subscription(DisturbanceEstimate, DISTURBANCE, self.got.append,
                                    control_qos(100))
        deadline = time.monotonic() + 20
        while self.pub.get_subscription_count() < 1 or self.dob.count_publishers(STATE) < 1 \
                or self.io.count_subscribers(DISTURBANCE) < 1:
            assert time.monotonic() < deadline, "no match"
            ex.spin_once(timeout_sec=0.02)

    def send(self, k, run_id=RUN_A, valid=True, expect=1, deflection_rad=None):
        """State k in; the ``expect`` estimates it gives (0: it is dropped)."""
        n = len(self.got)
        value = deflection(k) if deflection_rad is None else deflection_rad
        self.pub.publish(ActuatorState(seq=k, run_id=run_id, valid=valid,
                                       deflection=value, applied_motor_torque=applied(k)))
        deadline = time.monotonic() + (10 if expect else 0.3)
        while len(self.got) < n + expect or not expect:
            if time.monotonic() > deadline:
                break
            self.ex.spin_once(timeout_sec=0.01)
        assert len(self.got) == n + expect, (k, len(self.got) - n)
        return self.got[n:]


def check(est, k, d_hat, valid=True, run_id=RUN_A):
    assert (est.seq, est.run_id, est.valid) == (k, run_id, valid), (k, est)
    assert est.disturbance_torque == d_hat, (k, est.disturbance_torque, d_hat)


def test_the_dob_node_gives_exactly_the_cores_estimates(ros, cfg):
    h = Harness(*ros)
    core = core_observer(cfg)
    dt = cfg.sample_time_s
    restart_gap = max(1, round(cfg.safety.dob_restart_gap_s / dt))
    warmup = round(cfg.safety.dob_warmup_s / dt)
    assert 3 < restart_gap and warmup > 0   # the gaps below are on the right sides

    k = 0
    for k in range(120):                                   # plain steps
        (est,) = h.send(k)
        check(est, k, core.step(deflection(k), applied(k)))
    assert any(abs(e.disturbance_torque) > 1e-3 for e in h.got)  # the estimate moves

    (again,) = h.send(k)                                   # a resent state: the same answer,
    check(again, k, h.got[-2].disturbance_torque)          # the observer not stepped twice
    k += 3                                                 # a short gap: 2 samples missed
    (est,) = h.send(k)
    check(est, k, core.step_over_gap(deflection(k), applied(k), 2))

    k += restart_gap + 1                                   # a long gap: restart, warm up
    (est,) = h.send(k)
    check(est, k, core.restart(deflection(k), applied(k)), valid=False)
    start = k
    for k in range(start + 1, start + warmup + 3):
        (est,) = h.send(k)
        check(est, k, core.step(deflection(k), applied(k)), valid=k >= start + warmup)

    k += 1                                                 # an invalid state
    (est,) = h.send(k, valid=False)
    check(est, k, 0.0, valid=False)
    k += 1                                                 # the observer did not step on it
    (est,) = h.send(k)
    check(est, k, core.step(deflection(k), applied(k)))

    k += 1                                                 # a malformed state (valid, NaN)
    invalid = h.dob.stats.totals.get("invalid_state", 0)   # numbered as the next sample,
    h.send(k, run_id=0xC3, deflection_rad=math.nan, expect=0)   # another run's id: no
    assert h.dob.stats.totals.get("invalid_state") == invalid + 1   # estimate, no new run
    (est,) = h.send(k)                                     # and the genuine state of that
    check(est, k, core.step(deflection(k), applied(k)))    # sample is stepped as usual

    fresh = core_observer(cfg)                             # a new run: from rest
    for j in range(30):
        (est,) = h.send(j, run_id=RUN_B)
        check(est, j, fresh.step(deflection(j), applied(j)), run_id=RUN_B)
    h.send(k + 1, run_id=RUN_A, expect=0)                  # the old run's late state: dropped
    assert h.dob.stats.totals.get("stale_run_state") == 1


def test_the_dob_node_gates_its_own_changes_as_the_controller_gates_its(ros):
    """A run-time change of dob.q1_cutoff_hz is applied exactly when the stability
    gate passes it on every loop the estimate may serve (``observer_modes``, on the
    node's own laws); a refused one is one line naming it, the observer untouched."""
    from sea_control.analysis import stability
    ex, nodes = ros
    dob = DobNode(namespace=f"/dob_gate_{os.getpid()}",
                  parameter_overrides=[Parameter("clock_mode", value="lockstep")])
    nodes.append(dob)
    refused = applied = 0
    for value in (20.0, 100.0, 400.0, 150.0):
        before, observer = dob.cfg, dob.observer
        new = before.with_section("dob", q1_cutoff_hz=value)
        verdict = stability.check(new, stability.observer_modes(new))
        (result,) = dob.set_parameters([Parameter("dob.q1_cutoff_hz", value=value)])
        assert result.successful == verdict.ok, (value, result.reason)
        if verdict.ok:
            assert dob.observer.q1_cutoff_hz == value and dob.observer is not observer
            applied += 1
        else:
            assert "\n" not in result.reason and f"dob.q1_cutoff_hz = {value:g}" in \
                result.reason and verdict.failed.mode in result.reason, result.reason
            assert dob.cfg is before and dob.observer is observer
            refused += 1
    assert refused >= 1 and applied >= 1   # both sides of the gate were met
