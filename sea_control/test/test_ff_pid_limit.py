"""The torque limit acts after the DOB term, and the PID's anti-windup sees the
torque that is actually applied. Values computed by hand."""
import dataclasses

import pytest

from sea_control.ff_pid import PidController
from sea_control.force_controller import ForceController
from sea_control.params import FfPidParams


def pid(kp=2.0, ki=100.0):
    params = FfPidParams(kp=kp, ki=ki, kd=0.0, derivative_filter_hz=100.0, q2_cutoff_hz=10.0,
                         q2_form="critically_damped")
    return PidController(params, dt=0.01, torque_limit=1.0)


def test_anti_windup_holds_and_releases_at_the_shifted_window():
    """window (-0.7, 1.3): a limit of 1 N m with 0.3 N m of DOB compensation."""
    p = pid()
    # e = 1: candidate integral 0.5 ki dt (1 + 0) = 0.5; P = 2; 2 + 0.5 + 0.5 = 3 > 1.3
    out, total = p.step(1.0, offset=0.5, window=(-0.7, 1.3))
    assert (out, total, p.integral) == (2.0, 1.3, 0.0)
    # e = 0.1: candidate 0.5 (0.1 + 1) = 0.55; 0.2 + 0.55 + 0.5 = 1.25 < 1.3: integrates
    out, total = p.step(0.1, offset=0.5, window=(-0.7, 1.3))
    assert p.integral == pytest.approx(0.55)
    assert out == pytest.approx(0.75) and total == pytest.approx(1.25)


def test_the_same_steps_against_the_unshifted_limit_hold_the_integrator():
    """What the old clip at +-limit before the DOB term did: 1.25 > 1 holds it."""
    p = pid()
    p.step(1.0, offset=0.5)
    out, total = p.step(0.1, offset=0.5)
    assert p.integral == 0.0 and out == pytest.approx(0.2) and total == pytest.approx(0.7)


def test_winding_back_in_is_never_held():
    p = pid()
    p.step(1.0, offset=0.5, window=(-0.7, 1.3))
    # e = -1 with the total above the window: the error drives it back in
    p.step(-1.0, offset=5.0, window=(-0.7, 1.3))
    assert p.integral == pytest.approx(0.5 * 100.0 * 0.01 * (-1.0 + 1.0))


@pytest.fixture
def pid_dob_cfg(cfg):
    """PID with DOB, no feedforward: u_c = kp e exactly (ki = kd = 0)."""
    return cfg.with_section("ff_pid", kp=1000.0, ki=0.0, kd=0.0) \
        .with_section("dob", form="previous_torque")


def test_the_limit_is_applied_after_the_dob_term(pid_dob_cfg):
    limit = pid_dob_cfg.plant.motor_torque_limit
    e = (limit + 2.0) / 1000.0          # u_c = limit + 2 N m
    ctrl = ForceController(pid_dob_cfg, "pid_dob")
    out = ctrl.step(e, 0.0, 3.0)        # d_hat = 3 N m
    assert out.controller_output == pytest.approx(limit + 2.0)
    assert out.motor_torque == pytest.approx(limit - 1.0)   # not sat(u_c) - 3 = limit - 3
    assert not out.saturated and out.disturbance_compensation == 3.0
    out = ctrl.step(e, 0.0, 1.0)        # limit + 1: now the motor limit
    assert out.motor_torque == limit and out.saturated


def test_current_torque_form_closes_the_feedthrough_and_its_limit(cfg):
    cfg = cfg.with_section("ff_pid", kp=1000.0, ki=0.0, kd=0.0) \
        .with_section("dob", form="current_torque")
    ctrl = ForceController(cfg, "pid_dob")
    q0, limit = ctrl.torque_feedthrough, cfg.plant.motor_torque_limit
    assert 0.0 < q0 < 1.0
    out = ctrl.step(0.002, 0.0, 0.5)    # u_c = 2, estimate 0.5
    tau = (2.0 - 0.5) / (1.0 - q0)
    assert out.motor_torque == pytest.approx(tau)
    assert out.disturbance_compensation == pytest.approx(0.5 - q0 * tau)
    # tau = u_c - d_hat holds for the whole estimate
    assert out.controller_output - out.disturbance_compensation == pytest.approx(tau)
    out = ctrl.step(0.02, 0.0, 0.5)     # u_c = 20: saturated
    assert out.motor_torque == limit and out.saturated
    assert out.disturbance_compensation == pytest.approx(0.5 - q0 * limit)


def test_a_ki_pid_with_dob_integrates_while_the_applied_torque_is_inside_the_limit(cfg):
    """u_c beyond the limit but u_c - d_hat inside it: the integrator keeps working
    (before, clipping u_c first held it, and the motor saw limit - d_hat)."""
    cfg = cfg.with_section("ff_pid", kp=1000.0, ki=1000.0, kd=0.0) \
        .with_section("dob", form="previous_torque")
    limit, dt = cfg.plant.motor_torque_limit, cfg.sample_time_s
    ctrl = ForceController(cfg, "pid_dob")
    e = (limit + 1.0) / 1000.0
    ctrl.step(e, 0.0, 3.0)
    ctrl.step(e, 0.0, 3.0)
    integral = ctrl.law("pid").pid.integral
    assert integral == pytest.approx(0.5 * 1000.0 * dt * (e + 0.0) + 0.5 * 1000.0 * dt * 2 * e)
    # without the DOB term the same u_c is beyond the limit: held at 0
    plain = ForceController(cfg, "pid")
    plain.step(e, 0.0)
    plain.step(e, 0.0)
    assert plain.law("pid").pid.integral == 0.0
    assert dataclasses.asdict(plain.last)["saturated"]
