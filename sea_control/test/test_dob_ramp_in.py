"""The DOB's compensation entering the loop rises from zero over safety.dob_ramp_in_s
(ForceController.set_mode). The hazard it removes, on a plant: sea_sim/test/
test_force_controller.py::test_the_dob_taken_back_in_a_transient_leaves_the_spring_as_if_never_lost."""
import dataclasses

import pytest

from sea_control.force_controller import ForceController

ESTIMATE = 0.3   # N m: the DOB estimate when the DOB is taken back
AT_DROP = -0.2   # N m: the one when it was dropped (what the law took up)


def with_ramp(cfg, ramp_in_s):
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety,
                                                               dob_ramp_in_s=ramp_in_s))


def compensation_after_taking_the_dob_back(cfg, mode, steps=25):
    """(motor torque before the switch, [(motor torque, compensation) per step after]):
    ``mode`` compensating AT_DROP, dropped, then taken back with ESTIMATE."""
    ctrl = ForceController(cfg, mode)
    law_alone = {"mpc_dob": "mpc", "ff_pid_dob": "ff_pid", "pid_dob": "pid"}[mode]
    for _ in range(5):
        ctrl.step(0.0, 0.0, AT_DROP)
    ctrl.set_mode(law_alone, 0.0, 0.0, float("nan"))   # dropped: the estimate is stale
    for _ in range(5):
        before = ctrl.step(0.0, 0.0, ESTIMATE).motor_torque
    ctrl.set_mode(mode, 0.0, 0.0, ESTIMATE)
    return before, [(o.motor_torque, o.disturbance_compensation)
                    for o in (ctrl.step(0.0, 0.0, ESTIMATE) for _ in range(steps))]


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob", "pid_dob"])
def test_the_compensation_moves_from_what_the_law_took_up_to_the_estimate(cfg, mode):
    n = round(cfg.safety.dob_ramp_in_s / cfg.sample_time_s)
    assert n >= 2   # the default ramps (a test of a ramp of one step proves nothing)
    before, after = compensation_after_taking_the_dob_back(cfg, mode, steps=n + 5)
    compensation = [c for _, c in after]
    assert compensation[:n + 1] == pytest.approx(
        [AT_DROP + j / n * (ESTIMATE - AT_DROP) for j in range(n + 1)])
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
        pytest.approx([0.0, ESTIMATE / round(cfg.safety.dob_ramp_in_s / cfg.sample_time_s)])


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
