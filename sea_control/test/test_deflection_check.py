"""The deflection check (sea_control.deflection_check) on states of the two-mass
model (sea_control.two_mass_model, stepped exactly), and through the actuator guard:
a wrong deflection found within its window, a correct one never."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as la

from sea_control.actuator_guard import ActuatorGuard, Source, Verdict
from sea_control.deflection_check import DeflectionCheck
from sea_control.params import load_stack_config
from sea_control.safety import Level
from sea_control.two_mass_model import continuous_model

CFG = load_stack_config()
DT = CFG.sample_time_s
S = CFG.safety
K, N = CFG.plant.spring_stiffness, CFG.plant.gear_ratio
WINDOW = round(S.deflection_check_window_s / DT)


def states(n: int, spring_disturbance_nm: float = 0.0, torque_nm: float = 0.08):
    """n consistent states of the nominal model driven by a 2 Hz sine motor torque and a
    link-side step (the link moves): columns motor angle, motor velocity, link angle,
    link velocity, deflection, applied torque (over the period before)."""
    a, b = continuous_model(CFG.plant)
    aug = np.zeros((7, 7))
    aug[:4, :4], aug[:4, 4:] = a, b
    e = la.expm(aug * DT)
    ad, bd = e[:4, :4], e[:4, 4:]
    x, out, applied = np.zeros(4), [], 0.0
    for k in range(n):
        out.append((*x, x[0] / N - x[2], applied))
        applied = torque_nm * math.sin(2 * math.pi * 2.0 * k * DT)
        x = ad @ x + bd @ np.array([applied, spring_disturbance_nm, 0.5 if k > n // 3 else 0.0])
    return np.array(out)


def feed(check, xs, offset_rad=0.0, scale=1.0, from_k=0, kinematic=True):
    """Every state to ``check``; the sensor's fault from ``from_k`` on. Returns the
    first sample found inconsistent (None: none)."""
    first = None
    for k, (qm, wm, ql, _wl, d, u) in enumerate(xs):
        if k >= from_k:
            d = scale * d + offset_rad
        why = check.update(k, d, wm, u, qm if kinematic else None, ql if kinematic else None)
        if why and first is None:
            first = k
    return first


def test_a_correct_state_is_consistent_with_a_spring_side_torque_below_the_tolerance():
    xs = states(3000, spring_disturbance_nm=0.5 * S.deflection_motor_side_tolerance_nm)
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    assert feed(check, xs) is None
    assert abs(check.kinematic_nm) < 1e-9
    # the motor side reads what the sensor cannot see: the spring-side torque, -D_s
    assert check.motor_side_nm == pytest.approx(-0.5 * S.deflection_motor_side_tolerance_nm,
                                                abs=0.05)


@pytest.mark.parametrize("kinematic", [True, False])
def test_an_offset_is_found_within_the_window(kinematic):
    """An offset of X N m of spring torque steps into the window's mean: found once
    the mean passes the tolerance, tolerance / X of a window later (+ the trapezoid's
    half period on the motor side)."""
    xs = states(2000)
    k0, offset_nm = 1000, 2.5 * S.deflection_motor_side_tolerance_nm
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    first = feed(check, xs, offset_rad=offset_nm / K, from_k=k0, kinematic=kinematic)
    tol = S.deflection_kinematic_tolerance_nm if kinematic \
        else S.deflection_motor_side_tolerance_nm
    assert first is not None and k0 <= first <= k0 + math.ceil(WINDOW * tol / offset_nm) + 1
    assert first - k0 < WINDOW
    assert "deflection sensor inconsistent" in check.inconsistent


def test_an_offset_below_the_motor_sides_tolerance_needs_the_encoders():
    xs = states(2000)
    small = 0.5 * S.deflection_motor_side_tolerance_nm / K
    assert S.deflection_kinematic_tolerance_nm < 0.5 * S.deflection_motor_side_tolerance_nm
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    assert feed(check, xs, offset_rad=small, from_k=500) is not None
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    assert feed(check, xs, offset_rad=small, from_k=500, kinematic=False) is None


def test_a_scale_error_shows_only_while_the_spring_is_loaded():
    xs = states(1500)
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    first = feed(check, xs, scale=0.5, from_k=0)
    assert first is not None
    # found where |(s - 1) K theta_d| over the window had passed the kinematic tolerance
    loaded = np.abs(0.5 * K * xs[:first + 1, 4])
    assert loaded[first - WINDOW + 1:first + 1].max() > S.deflection_kinematic_tolerance_nm
    assert loaded[:WINDOW].max() < S.deflection_kinematic_tolerance_nm  # not at rest


def test_a_gap_in_the_samples_restarts_the_motor_side_and_is_not_a_fault():
    xs = states(2000)
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    for k, (qm, wm, ql, _wl, d, u) in enumerate(xs):
        if 600 <= k < 700:
            continue   # 100 states lost: integrating across them would be a residual
        assert check.update(k, d, wm, u) is None
    assert check.motor_side_nm is not None


def test_off_and_non_finite():
    off = load_stack_config().with_section("safety", deflection_kinematic_tolerance_nm=0.0,
                                           deflection_motor_side_tolerance_nm=0.0).safety
    assert DeflectionCheck.from_params(CFG.plant, off, DT) is None
    check = DeflectionCheck.from_params(CFG.plant, S, DT)
    xs = states(100)
    feed(check, xs)
    assert check.update(100, math.nan, 0.0, 0.0, 0.0, 0.0) is None
    assert check.motor_side_nm is None and check.kinematic_nm is None


# -- through the guard --------------------------------------------------------------------
def guarded(reaction: str = "latch") -> ActuatorGuard:
    safety = CFG.with_section("safety", deflection_check_reaction=reaction).safety
    g = ActuatorGuard(safety, DT, run_id=7, plant=CFG.plant)
    assert g.command(0.0, 0, 0.0, run_id=7, controller_id="ctl") is Verdict.ARMED
    return g


def run(g, xs, offset_rad, from_k, to_k=None):
    sources = []
    for k, (qm, wm, ql, _wl, d, u) in enumerate(xs):
        if from_k <= k < (to_k or len(xs)):
            d += offset_rad
        g.command(k * DT, k, 0.01, run_id=7, controller_id="ctl")
        sources.append(g.period(k * DT, k).source)
        g.measured(k + 1, d, K * d, wm, u, qm, ql)
    return sources


def test_the_guard_latches_zero_torque_and_refuses_a_reset_while_it_persists():
    xs = states(1500)
    g = guarded()
    offset = 2.5 * S.deflection_motor_side_tolerance_nm / K
    sources = run(g, xs, offset, 1000)
    assert Source.FAULT not in sources[:1000]
    first = sources.index(Source.FAULT)
    assert 1000 < first <= 1000 + WINDOW and set(sources[first:]) == {Source.FAULT}
    assert "deflection sensor inconsistent" in g.fault
    assert not any("not latched" in f or "latched first" in f for f in g.faults())
    level, text = g.health(g.since({}))[0]
    assert level is Level.ERROR and "deflection" in text and "zero torque" in text
    ok, why = g.reset(K * xs[-1, 4])
    assert not ok and "deflection sensor inconsistent" in why
    # the sensor right again (the spring at rest at zero torque, as the latch leaves
    # it): once the window holds only consistent states
    ql = xs[-1, 2]
    for k in range(1600, 1600 + WINDOW):   # after a gap: the motor side refills
        g.measured(k, 0.0, 0.0, 0.0, 0.0, N * ql, ql)
        ok, why = g.reset(0.0)
        assert not ok and why.startswith("not reset")
    g.measured(1600 + WINDOW, 0.0, 0.0, 0.0, 0.0, N * ql, ql)
    assert g.reset(0.0)[0] and g.fault is None


def test_warn_only_reports_and_keeps_the_torque():
    xs = states(1500)
    g = guarded("warn")
    sources = run(g, xs, 2.5 * S.deflection_motor_side_tolerance_nm / K, 1000)
    assert Source.FAULT not in sources and g.fault is None
    assert g.counts["inconsistent_deflection"] > 0
    health = g.health(g.since({}))
    assert any(lvl is Level.WARN and "deflection sensor inconsistent" in m and "warn" in m
               for lvl, m in health)
    assert any("warned, not latched" in f for f in g.faults())


def test_a_deflection_fault_is_reported_while_another_fault_is_latched():
    """A starved loop's stop (or any fault) latched first: the torque is zero already,
    and the sensor found wrong is still said, at ERROR."""
    xs = states(1500)
    g = guarded()
    g.latch("starved: ...")
    before = dict(g.counts)
    run(g, xs, 2.5 * S.deflection_motor_side_tolerance_nm / K, 1000)
    assert g.fault == "starved: ..."
    health = g.health(g.since(before))
    assert any(lvl is Level.ERROR and "deflection sensor inconsistent" in m
               for lvl, m in health)
    assert any("another fault latched first" in f for f in g.faults())


def test_a_guard_without_the_plant_checks_the_envelope_only():
    g = ActuatorGuard(S, DT, run_id=7)
    xs = states(600)
    assert Source.FAULT not in run(g, xs, 0.004, 100)
    assert g.measured(600, 0.01, K * 0.01, 0.0, 0.0) is not None   # 50 N m: the envelope
