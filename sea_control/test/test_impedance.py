"""The outer-loop laws (sea_control.impedance) against hand-computed values, and an
impedance setpoint through SetpointInput and ControlLoop."""
import math

import pytest

from sea_control.control_loop import ControlLoop
from sea_control.force_controller import ForceController, SolverStatus
from sea_control.impedance import Impedance, check
from sea_control.setpoint import SetpointInput, SetpointVerdict

DT = 1e-3


def test_the_law_by_hand():
    law = Impedance(link_angle_rad=0.2, link_velocity_rad_s=0.1, stiffness_nm_per_rad=50.0,
                    damping_nm_s_per_rad=2.0, feedforward_nm=1.0)
    # 50 (0.2 - 0.15) + 2 (0.1 - (-0.05)) + 1 = 2.5 + 0.3 + 1
    assert law.spring_torque_nm(0.15, -0.05) == pytest.approx(3.8, abs=1e-12)
    assert law.spring_torque_nm(0.2, 0.1) == pytest.approx(1.0)     # at rest: the feed-forward
    assert Impedance.transparent().spring_torque_nm(1.3, -4.0) == 0.0


def test_the_limits_name_what_is_wrong():
    assert check(Impedance(stiffness_nm_per_rad=100.0, damping_nm_s_per_rad=5.0), 100.0, 5.0) \
        is None
    assert "stiffness 100.1" in check(Impedance(stiffness_nm_per_rad=100.1), 100.0, 5.0)
    assert "stiffness -1" in check(Impedance(stiffness_nm_per_rad=-1.0), 100.0, 5.0)
    assert "damping 6" in check(Impedance(damping_nm_s_per_rad=6.0), 100.0, 5.0)
    assert "non-finite" in check(Impedance(link_angle_rad=math.nan), 100.0, 5.0)


def test_an_impedance_setpoint_is_evaluated_on_the_link_each_period(cfg):
    K = cfg.plant.spring_stiffness
    sp = SetpointInput(cfg.safety, K)
    stiff = cfg.safety.setpoint_max_stiffness_share * K
    assert sp.offer(0.0, 0.0, Impedance(stiffness_nm_per_rad=stiff * 1.01)) \
        is SetpointVerdict.REFUSED
    law = Impedance(link_angle_rad=0.1, stiffness_nm_per_rad=40.0, damping_nm_s_per_rad=1.0)
    assert sp.offer(0.0, 0.0, law) is SetpointVerdict.ACCEPTED
    n = round(cfg.safety.setpoint_start_ramp_s / DT) + 2
    for j in range(n):                                # settle past the start ramp
        tau = sp.reference_nm(j * DT, 0.05, 0.5)
    assert tau == pytest.approx(law.spring_torque_nm(0.05, 0.5))   # 2.0 - 0.5 = 1.5
    # an output beyond the torque limit is limited, period by period
    far = Impedance(link_angle_rad=10.0, stiffness_nm_per_rad=40.0)
    sp.offer(n * DT, 0.0, far)
    for j in range(n, n + 150):
        tau = sp.reference_nm(j * DT, 0.0, 0.0)
    assert tau == pytest.approx(sp.max_torque_nm) and sp.counts["limited_periods"] > 0
    # transparent: the reference goes to zero (at the slew limit)
    sp.offer((n + 150) * DT, 0.0, Impedance.transparent())
    for j in range(n + 150, n + 250):
        tau = sp.reference_nm(j * DT, 0.3, 1.0)
    assert tau == 0.0


def test_the_loop_renders_the_impedance_from_the_states_link_angle(cfg):
    clock = [0.0]
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "ff_pid", "realtime", clock=lambda: clock[0],
                       reference_source="setpoint")
    loop.activate()
    core = ForceController(cfg, "ff_pid")
    core.hold_zero(SolverStatus.STALE_STATE)
    law = Impedance(link_angle_rad=0.05, stiffness_nm_per_rad=30.0)
    loop.offer_setpoint(0.0, law)
    by_hand = SetpointInput(cfg.safety, K)
    by_hand.offer(0.0, 0.0, law)
    applied = 0.0
    for k in range(30):
        clock[0] = k * DT
        angle = 0.001 * k
        cmd = loop.offer_state(k, 0.0, applied, max(k - 1, 0), run_id=1,
                               link_angle_rad=angle, link_velocity_rad_s=0.0)
        want = core.step(by_hand.reference_nm(clock[0], angle, 0.0) / K, 0.0)
        assert cmd.motor_torque == pytest.approx(want.motor_torque, abs=1e-12)
        applied = cmd.motor_torque
    assert loop.report()["setpoint_mode"] == "impedance"
