"""The DOB's compensation entering the loop rises from zero over safety.dob_ramp_in_s
(ForceController.set_mode). The hazard it removes, on a plant: sea_sim/test/
test_force_controller.py::test_the_dob_taken_back_in_a_transient_leaves_the_spring_as_if_never_lost."""
import dataclasses

import pytest

from sea_control.force_controller import ForceController
from sea_control.safety import without_dob

ESTIMATE = 0.3   # N m: the DOB estimate when the DOB is taken back
AT_DROP = -0.2   # N m: the one when it was dropped (what the law took up)


def with_ramp(cfg, ramp_in_s):
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety,
                                                               dob_ramp_in_s=ramp_in_s))


def ramp_periods(cfg):
    return round(cfg.safety.dob_ramp_in_s / cfg.sample_time_s)


def compensation_after_taking_the_dob_back(cfg, mode, steps=25, noise=()):
    """(motor torque before the switch, [(motor torque, compensation) per step after]):
    ``mode`` compensating AT_DROP (plus ``noise``, cycled, on each estimate) long
    enough for the low-passed compensation to settle, dropped for longer than the
    ramp, then taken back with ESTIMATE."""
    ctrl = ForceController(cfg, mode)
    law_alone = without_dob(mode)
    for k in range(400):
        ctrl.step(0.0, 0.0, AT_DROP + (noise[k % len(noise)] if noise else 0.0))
    ctrl.set_mode(law_alone, 0.0, 0.0, float("nan"))   # dropped: the estimate is stale
    for _ in range(ramp_periods(cfg) + 5):
        before = ctrl.step(0.0, 0.0, ESTIMATE).motor_torque
    ctrl.set_mode(mode, 0.0, 0.0, ESTIMATE)
    return before, [(o.motor_torque, o.disturbance_compensation)
                    for o in (ctrl.step(0.0, 0.0, ESTIMATE) for _ in range(steps))]


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob", "pid_dob"])
def test_the_compensation_moves_from_what_the_law_took_up_to_the_estimate(cfg, mode):
    n = ramp_periods(cfg)
    assert n >= 2   # the default ramps (a test of a ramp of one step proves nothing)
    before, after = compensation_after_taking_the_dob_back(cfg, mode, steps=n + 5)
    compensation = [c for _, c in after]
    assert compensation[:n + 1] == pytest.approx(
        [AT_DROP + j / n * (ESTIMATE - AT_DROP) for j in range(n + 1)], abs=1e-6)
    assert compensation[n:] == pytest.approx([ESTIMATE] * 5)
    assert after[0][0] == pytest.approx(before, abs=1e-6)  # the switch itself: no step


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_without_a_ramp_the_compensation_enters_at_once_and_the_law_is_shifted(cfg, mode):
    before, after = compensation_after_taking_the_dob_back(with_ramp(cfg, 0.0), mode)
    assert [c for _, c in after] == pytest.approx([ESTIMATE] * len(after))
    assert after[0][0] == pytest.approx(before, abs=1e-6)  # bumpless all the same


def test_a_mode_never_compensated_ramps_from_zero(cfg):
    ctrl = ForceController(cfg, "mpc")
    ctrl.step(0.0, 0.0, ESTIMATE)
    ctrl.set_mode("mpc_dob", 0.0, 0.0, ESTIMATE)
    assert [ctrl.step(0.0, 0.0, ESTIMATE).disturbance_compensation for _ in range(2)] == \
        pytest.approx([0.0, ESTIMATE / ramp_periods(cfg)])


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_a_drop_takes_up_the_compensation_low_passed_and_ramps_out_the_rest(cfg, mode):
    """The estimate's noise (here +-0.2 N m, alternating: ~what the sweep's largest
    deflection noise gives) is not a disturbance: the law takes up the compensation
    low-passed, what it took up comes back at the take-back, and what was sent
    beyond it ramps out after the drop, bumplessly."""
    n = ramp_periods(cfg)
    _, after = compensation_after_taking_the_dob_back(cfg, mode, noise=(0.2, -0.2))
    assert after[0][1] == pytest.approx(AT_DROP, abs=0.02)   # not AT_DROP -0.2 (the last sent)
    ctrl = ForceController(cfg, mode)
    for k in range(400):
        ctrl.step(0.0, 0.0, AT_DROP + (0.2, -0.2)[k % 2])
    sent = ctrl.last
    ctrl.set_mode(without_dob(mode), 0.0, 0.0, float("nan"))
    outs = [ctrl.step(0.0, 0.0, float("nan")) for _ in range(n + 2)]
    residual = sent.disturbance_compensation - AT_DROP
    assert outs[0].disturbance_compensation == pytest.approx(residual, abs=0.02)
    assert [o.disturbance_compensation for o in outs[n:]] == [0.0, 0.0]
    assert abs(outs[0].motor_torque - sent.motor_torque) < 0.1 * abs(residual)


def test_a_dob_mode_from_the_start_compensates_fully(cfg):
    ctrl = ForceController(cfg, "mpc_dob")
    assert ctrl.step(0.0, 0.0, ESTIMATE).disturbance_compensation == pytest.approx(ESTIMATE)


def test_new_gains_taking_over_mid_ramp_continue_it(cfg):
    """take_over (new parameters at run time) keeps the share reached, so the
    compensation neither jumps to full nor restarts from zero."""
    old = ForceController(cfg, "ff_pid")
    old.step(0.0, 0.0, ESTIMATE)
    old.set_mode("ff_pid_dob", 0.0, 0.0, ESTIMATE)
    for _ in range(5):
        old.step(0.0, 0.0, ESTIMATE)
    new = ForceController(cfg, "ff_pid_dob")
    new.take_over(old, 0.0, 0.0, ESTIMATE)
    assert new.dob_share == pytest.approx(old.dob_share) and 0.0 < new.dob_share < 1.0
    instant = ForceController(with_ramp(cfg, 0.0), "ff_pid_dob")
    instant.take_over(old, 0.0, 0.0, ESTIMATE)
    assert instant.dob_share == 1.0   # a configuration without a ramp: full at once
