"""sea_control.control_loop driven by hand with plain numbers (no rclpy): the
pairing in either clock, the stale reference and estimate rules, the bridging of
missed states, a new run (the lockstep run equal to the in-process one is in
sea_sim/test/test_control_loop_inprocess.py, beside the simulator)."""
import dataclasses
import math

import numpy as np
import pytest

from sea_control.control_loop import ControlLoop
from sea_control.dob import DisturbanceObserver
from sea_control.dob_stream import StateObserver
from sea_control.force_controller import ForceController, SolverStatus
from sea_control.nominal_model import NominalPlant
from sea_control.safety import CommandWatchdog, Level

RUN_A, RUN_B = 0xA, 0xB


def inputs(k, stiffness):
    """(reference [rad], measured deflection [rad], d_hat [N m]) of sample k."""
    reference = (5.0 + 3.0 * math.sin(0.02 * k)) / stiffness
    measured = (5.0 + 3.0 * math.sin(0.02 * (k - 7))) / stiffness + 1e-5 * math.cos(0.4 * k)
    return reference, measured, 0.2 * math.sin(0.03 * k) + 0.1


def with_safety(cfg, **values):
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, **values))


def core(cfg, mode):
    """The core as the loop starts it: from zero torque."""
    ctl = ForceController(cfg, mode)
    ctl.hold_zero(SolverStatus.STALE_STATE)
    return ctl


def periods(cfg, seconds):
    return round(seconds / cfg.sample_time_s)


def test_lockstep_waits_for_the_reference_and_in_a_dob_mode_the_estimate(cfg):
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "mpc_dob", "lockstep")
    r, y, d = inputs(0, K)
    assert loop.offer_state(0, y, 0.0, 0, run_id=RUN_A) is None      # no reference yet
    assert loop.offer_reference(0, r, RUN_A) is None                 # no estimate yet
    assert loop.offer_estimate(1, d, RUN_A) is None                  # not sample 0's
    cmd = loop.offer_estimate(0, d, RUN_A)
    assert cmd is not None and (cmd.seq, cmd.run_id) == (0, RUN_A)
    assert cmd.motor_torque == core(cfg, "mpc_dob").step(r, y, d).motor_torque
    # without DOB the reference is enough, whichever comes first
    loop = ControlLoop(cfg, "pid", "lockstep")
    assert loop.offer_reference(0, r, RUN_A) is None
    assert loop.offer_state(0, y, 0.0, 0, run_id=RUN_A).seq == 0
    assert loop.offer_reference(1, r, RUN_A) is None
    assert loop.offer_reference(2, r, RUN_A) is None
    assert loop.offer_state(1, y, 0.0, 0, run_id=RUN_A).seq == 1    # reference 1, not 2


def test_realtime_answers_at_once_with_the_newest_reference_of_its_sample(cfg):
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "pid", "realtime")
    ref = core(cfg, "pid")
    r0, y0, _ = inputs(0, K)
    r5, y1, _ = inputs(5, K)
    loop.offer_reference(0, r0, RUN_A)
    assert loop.offer_reference(1, r5, RUN_A) is None   # real time: never waits for a state
    c0 = loop.offer_state(0, y0, 0.0, 0, run_id=RUN_A)
    # reference 1 came ahead: it waits for state 1 (no preview the in-process run lacks)
    assert c0.motor_torque == ref.step(r0, y0).motor_torque
    c1 = loop.offer_state(1, y1, c0.motor_torque, 0, run_id=RUN_A)
    assert c1.motor_torque == ref.step(r5, y1).motor_torque
    c2 = loop.offer_state(2, y1, c1.motor_torque, 1, run_id=RUN_A)  # no reference 2 yet
    assert c2.motor_torque == ref.step(r5, y1).motor_torque
    assert loop.stats.totals["old_reference"] == 1


def test_a_stale_reference_gives_zero_torque(cfg):
    """The reference source dies after reference 9, which came after state 8 (as the
    reference node sends k + 1 with state k): the command for state 8 + limit is the
    first zero, the period the plant's command watchdog would zero for a command
    that came then, so zero torque within reference_max_age_s + one period."""
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "ff_pid", "realtime")
    limit = periods(cfg, cfg.safety.reference_max_age_s)
    assert limit >= 2
    cmds = []
    for k in range(10 + limit + 5):
        r, y, _ = inputs(k, K)
        if k < 10:                                      # the reference source dies after 9
            loop.offer_reference(k, r, RUN_A)
        cmds.append(loop.offer_state(k, y, cmds[-1].motor_torque if cmds else 0.0,
                                     max(k - 1, 0), run_id=RUN_A))
    watchdog = CommandWatchdog(cfg.safety.reference_max_age_s, cfg.sample_time_s)
    watchdog.feed(0.0, 8)
    first_zero = next(s for s in range(9, 100) if watchdog.expired(0.0, s))
    assert first_zero == 8 + limit
    held = cmds[10:first_zero]                          # a late reference is used a while
    assert held and all(c.motor_torque != 0.0 and c.solver_status == SolverStatus.NONE
                        for c in held)
    assert all(c.motor_torque == 0.0 and c.solver_status == SolverStatus.INVALID_INPUT
               for c in cmds[first_zero:])
    assert loop.stats.totals["stale_reference"] == len(cmds) - first_zero
    assert loop.health()[0].name == "WARN"


def test_a_reference_behind_its_state_from_a_live_source_is_stale_by_its_sample(cfg):
    """A source that keeps sending but lags: a reference more than
    reference_max_age_s behind the state gives zero torque although it just came."""
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "ff_pid", "realtime")
    limit = periods(cfg, cfg.safety.reference_max_age_s)
    cmds = []
    for k in range(20):
        r, y, _ = inputs(k, K)
        lag = 0 if k < 10 else limit + 1
        loop.offer_reference(k - lag, r, RUN_A)
        cmds.append(loop.offer_state(k, y, cmds[-1].motor_torque if cmds else 0.0,
                                     max(k - 1, 0), run_id=RUN_A))
    assert all(c.solver_status == SolverStatus.NONE for c in cmds[:10])
    assert all(c.solver_status == SolverStatus.INVALID_INPUT for c in cmds[10:])


def run_with_a_stalled_dob(cfg, stall_at=40, n=60):
    """mpc_dob in real time; the DOB's estimates stop after sample ``stall_at`` - 1.
    Returns (loop, commands, what the standby's observer gives for each state)."""
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "mpc_dob", "realtime")
    own = StateObserver(cfg)
    cmds, own_d_hat = [], []
    applied = 0.0
    for k in range(n):
        r, y, d = inputs(k, K)
        loop.offer_reference(k, r, RUN_A)
        if k < stall_at:
            loop.offer_estimate(k, d, RUN_A)
        cmds.append(loop.offer_state(k, y, applied, max(k - 1, 0), run_id=RUN_A))
        own_d_hat.append(own.feed(k, y, applied).d_hat)
        applied = cmds[-1].motor_torque
    return loop, cmds, own_d_hat


def test_a_stale_estimate_is_replaced_by_the_standby_observers(cfg):
    assert cfg.safety.dob_standby and cfg.dob.form != "current_torque"
    loop, cmds, own = run_with_a_stalled_dob(cfg)
    first = 39 + periods(cfg, cfg.safety.estimate_max_age_s) + 1  # estimate 39 too old
    assert {c.mode for c in cmds} == {"mpc_dob"}
    assert [c.disturbance_compensation for c in cmds[first:]] == \
        pytest.approx(own[first:], rel=1e-9, abs=1e-12)
    assert cmds[first - 1].disturbance_compensation == pytest.approx(inputs(39, 1.0)[2])
    assert loop.stats.totals["standby_estimate"] == len(cmds) - first
    assert "standby" in loop.health()[1]


def test_without_the_standby_a_stale_estimate_drops_the_dob(cfg):
    loop, cmds, _ = run_with_a_stalled_dob(with_safety(cfg, dob_standby=False))
    assert loop.standby is None
    first = 39 + periods(cfg, cfg.safety.estimate_max_age_s) + 1
    assert {c.mode for c in cmds[:first]} == {"mpc_dob"}
    assert {c.mode for c in cmds[first:]} == {"mpc"}
    assert loop.stats.totals["degraded_switch"] == 1
    assert loop.stats.totals["estimate_stale"] == len(cmds) - first
    assert "standby_estimate" not in loop.stats.totals


def test_missed_states_are_caught_up_before_the_step(cfg):
    K = cfg.plant.spring_stiffness
    missed = 3
    zero_after = periods(cfg, cfg.safety.state_timeout_s)
    assert 0 < missed < zero_after
    loop = ControlLoop(cfg, "ff_pid", "realtime")
    bridged, plain = core(cfg, "ff_pid"), core(cfg, "ff_pid")
    applied = 0.0
    for k in list(range(10)) + [10 + missed]:
        r, y, _ = inputs(k, K)
        loop.offer_reference(k, r, RUN_A)
        cmd = loop.offer_state(k, y, applied, max(k - 1, 0), run_id=RUN_A)
        if k < 10:
            want = bridged.step(r, y)
            plain.step(r, y)
            applied = cmd.motor_torque
        else:
            r9, y9, _ = inputs(9, K)
            assert bridged.bridge_gap(missed, zero_after, r9, r, y9, y, applied,
                                      math.nan) == "caught_up"
            want = bridged.step(r, y)
            assert plain.step(r, y).motor_torque != want.motor_torque   # the bridge matters
        assert cmd.motor_torque == want.motor_torque, k
    assert loop.stats.totals["missed_states"] == missed


def test_a_gap_as_long_as_the_state_timeout_restarts_the_laws_from_zero(cfg):
    K = cfg.plant.spring_stiffness
    zero_after = periods(cfg, cfg.safety.state_timeout_s)
    loop = ControlLoop(cfg, "ff_pid", "realtime")
    for k in range(10):
        r, y, _ = inputs(k, K)
        loop.offer_reference(k, r, RUN_A)
        loop.offer_state(k, y, 0.0, max(k - 1, 0), run_id=RUN_A)
    k = 10 + zero_after
    r, y, _ = inputs(k, K)
    loop.offer_reference(k, r, RUN_A)
    cmd = loop.offer_state(k, y, 0.0, 9, run_id=RUN_A)
    assert cmd.motor_torque == core(cfg, "ff_pid").step(r, y).motor_torque
    assert "missed_states" not in loop.stats.totals


def test_a_new_run_restarts_from_zero_torque_and_drops_the_old_runs_messages(cfg):
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "pid", "lockstep")
    continued = core(cfg, "pid")
    first = None
    for k in range(30):
        r, y, _ = inputs(k, K)
        cmd = loop.step(r, k, None, None, k, y, 0.0, max(k - 1, 0), run_id=RUN_A)
        continued.step(r, y)
        first = first or cmd
    r, y, _ = inputs(0, K)
    # run B's reference 0 comes before its first state: kept for it
    assert loop.offer_reference(0, r, RUN_B) is None and len(loop.early_inputs) == 1
    cmd = loop.offer_state(0, y, 0.0, 0, run_id=RUN_B)
    assert (cmd.seq, cmd.run_id) == (0, RUN_B) and loop.epoch.run_id == RUN_B
    assert cmd.motor_torque == first.motor_torque                   # as run A's first
    assert cmd.motor_torque != continued.step(r, y).motor_torque    # not run A continued
    # a late state and input of run A: dropped
    assert loop.offer_state(31, y, 0.0, 30, run_id=RUN_A) is None
    assert loop.offer_reference(31, r, RUN_A) is None
    assert loop.stats.totals["stale_run_state"] == 1
    assert loop.stats.totals["stale_run_input"] == 1
    assert loop.last_seq == 0


def test_real_time_follows_one_plant_and_refuses_a_second_ones_states(cfg):
    """A second plant publishing state (run B) while run A's states still come: B's
    states are refused (no command, ERROR), A's answered as if B were not there; once
    A has been silent for ``safety.run_takeover_s`` and B's states have lasted as
    long, B is a restart and followed."""
    K = cfg.plant.spring_stiffness
    clock = [0.0]
    loop = ControlLoop(cfg, "pid", "realtime", clock=lambda: clock[0])
    alone = ControlLoop(cfg, "pid", "realtime", clock=lambda: clock[0])
    for k in range(40):
        clock[0] = k * cfg.sample_time_s
        r, y, _ = inputs(k, K)
        for lp in (loop, alone):
            lp.offer_reference(k, r, RUN_A)
        if k >= 10:
            assert loop.offer_state(k, 0.5 * y, 0.0, max(k - 1, 0), run_id=RUN_B) is None
        a = loop.offer_state(k, y, 0.0, max(k - 1, 0), run_id=RUN_A)
        assert a.run_id == RUN_A
        assert a.motor_torque == alone.offer_state(k, y, 0.0, max(k - 1, 0),
                                                   run_id=RUN_A).motor_torque
    assert loop.stats.totals["other_run_state"] == 30
    level, text = loop.health()
    assert level == Level.ERROR and "second plant" in text
    clock[0] += cfg.safety.run_takeover_s               # plant A stopped
    r, y, _ = inputs(0, K)
    loop.offer_reference(0, r, RUN_B)
    assert loop.offer_state(0, y, 0.0, 0, run_id=RUN_B) is None   # B not yet taken
    clock[0] += cfg.safety.run_takeover_s               # B resends its state 0
    cmd = loop.offer_state(0, y, 0.0, 0, run_id=RUN_B)
    assert cmd is not None and cmd.run_id == RUN_B and loop.epoch.run_id == RUN_B
    assert loop.stats.totals["other_run_state"] == 30   # B's first state was no refusal


def test_a_stalled_plant_keeps_its_loop_from_a_second_plants_states(cfg):
    """The followed plant silent for 30 state timeouts (a stall on a loaded host),
    while a second plant resends its state 0 every 20 ms (arming): the second plant's
    states stay refused, none is answered, and A's next state is answered in A's run.
    (With the hold at the state timeout, two of B's resends 20 ms apart took the loop.)"""
    K = cfg.plant.spring_stiffness
    dt, stall_s = cfg.sample_time_s, 30 * cfg.safety.state_timeout_s
    assert stall_s < cfg.safety.run_takeover_s
    clock = [0.0]
    loop = ControlLoop(cfg, "pid", "realtime", clock=lambda: clock[0])
    for k in range(20):
        clock[0] = k * dt
        r, y, _ = inputs(k, K)
        loop.offer_reference(k, r, RUN_A)
        assert loop.offer_state(k, y, 0.0, max(k - 1, 0), run_id=RUN_A).run_id == RUN_A
    last_a = clock[0]
    r0, y0, _ = inputs(0, K)
    t = last_a
    while t + 0.02 < last_a + stall_s:
        t += 0.02
        clock[0] = t
        assert loop.offer_state(0, 0.3 * y0, 0.0, 0, run_id=RUN_B) is None
    clock[0] = last_a + stall_s
    r, y, _ = inputs(20, K)
    loop.offer_reference(20, r, RUN_A)
    cmd = loop.offer_state(20, y, 0.0, 19, run_id=RUN_A)
    assert cmd is not None and cmd.run_id == RUN_A and loop.epoch.run_id == RUN_A
    assert loop.epoch.changes == 0


def test_a_resent_state_gets_the_same_answer_and_the_laws_do_not_step_twice(cfg):
    K = cfg.plant.spring_stiffness
    loop = ControlLoop(cfg, "pid", "lockstep")
    r, y, _ = inputs(0, K)
    cmd = loop.step(r, 0, None, None, 0, y, 0.0, 0, run_id=RUN_A)
    assert loop.offer_state(0, y, 0.0, 0, run_id=RUN_A) is cmd
    assert loop.stats.totals["duplicate_state"] == 1
    r1, y1, _ = inputs(1, K)
    want = core(cfg, "pid")
    want.step(r, y)
    assert loop.step(r1, 1, None, None, 1, y1, 0.0, 0, run_id=RUN_A).motor_torque == \
        want.step(r1, y1).motor_torque


def test_a_malformed_state_takes_no_sample_and_starts_no_run(cfg):
    """A state flagged valid with a NaN deflection (another writer's, numbered as
    the next sample, or with a new run id) is dropped before it takes the number:
    the genuine state of that sample gets the answer a loop that never saw it
    gives, and the DOB stays in, with no period of zero torque."""
    K = cfg.plant.spring_stiffness
    seen, clean = ControlLoop(cfg, "mpc_dob", "realtime"), ControlLoop(cfg, "mpc_dob", "realtime")
    applied = 0.0
    for k in range(40):
        r, y, d = inputs(k, K)
        if k in (10, 20):
            assert seen.offer_state(k, math.nan, applied, k - 1, run_id=RUN_A) is None
        if k == 30:   # a new run id on a malformed state: not followed
            assert seen.offer_state(k, y, math.inf, k - 1, run_id=RUN_B) is None
        outs = []
        for loop in (seen, clean):
            loop.offer_reference(k, r, RUN_A)
            loop.offer_estimate(k, d, RUN_A)
            outs.append(loop.offer_state(k, y, applied, k - 1, run_id=RUN_A))
        a, b = outs
        assert (a.seq, a.mode, a.motor_torque) == (b.seq, b.mode, b.motor_torque), k
        applied = a.motor_torque
    assert seen.stats.totals["invalid_state"] == 3
    assert "duplicate_state" not in seen.stats.totals
    assert seen.epoch.run_id == RUN_A
    assert seen.health()[0] == Level.WARN and "invalid" in seen.health()[1]


def test_a_requested_mode_is_checked_and_switched_bumplessly(cfg):
    K = cfg.plant.spring_stiffness
    loop, ref = ControlLoop(cfg, "mpc_dob"), core(cfg, "mpc_dob")
    for k in range(20):
        r, y, d = inputs(k, K)
        loop.step(r, k, d, k, k, y, 0.0, max(k - 1, 0), run_id=RUN_A)
        ref.step(r, y, d)
    with pytest.raises(ValueError, match="valid modes"):
        loop.request_mode("nope")
    assert loop.requested_mode == "mpc_dob"
    loop.request_mode("ff_pid_dob")
    ref.set_mode("ff_pid_dob", r, y, d)
    for k in range(20, 30):
        r, y, d = inputs(k, K)
        cmd = loop.step(r, k, d, k, k, y, 0.0, k - 1, run_id=RUN_A)
        assert cmd.motor_torque == ref.step(r, y, d).motor_torque
    assert cmd.mode == "ff_pid_dob"


def test_a_reference_numbered_ahead_goes_stale_when_its_source_is_silent(cfg):
    """An application that numbered its reference 2**63 and then exited left the
    actuator holding its last reference: a reference ahead of the state is judged by
    its source's silence, in plant time."""
    K = cfg.plant.spring_stiffness
    clock = [0.0]
    dt = cfg.sample_time_s
    limit = periods(cfg, cfg.safety.reference_max_age_s)
    for renewed in (False, True):
        loop = ControlLoop(cfg, "ff_pid", "realtime", clock=lambda: clock[0])
        cmds = []
        for k in range(limit + 10):
            clock[0] = k * dt
            r, y, _ = inputs(k, K)
            if k == 0 or renewed:
                loop.offer_reference(2**63, r, RUN_A)
            cmds.append(loop.offer_state(k, y, cmds[-1].motor_torque if cmds else 0.0,
                                         max(k - 1, 0), run_id=RUN_A))
        stale = [c.solver_status == SolverStatus.INVALID_INPUT for c in cmds]
        if renewed:
            assert not any(stale)
        else:
            # it came before state 0: silent for limit periods at state limit - 1
            assert not any(stale[:limit - 1]) and all(stale[limit - 1:]), stale


def test_the_arming_resend_is_answered_from_the_reference_that_answered_the_last(cfg):
    """Real time, the plant arming: it resends state 0 every arming_resend_s (longer
    than reference_max_age_s) until a valid command answers it. Delivered in one
    process, the controller takes each resend before the reference node answers it
    with references 0 and 1, of which a depth-1 reader keeps 1. The next resend must
    be answered from that reference, not judged stale for its age: the run arms."""
    K = cfg.plant.spring_stiffness
    resend_s = 4 * cfg.safety.reference_max_age_s
    clock = [0.0]
    loop = ControlLoop(cfg, "mpc_dob", "realtime", clock=lambda: clock[0])
    r, y, d = inputs(0, K)
    first = loop.offer_state(0, y, 0.0, -1, run_id=RUN_A)
    assert first.solver_status == SolverStatus.INVALID_INPUT      # no reference yet
    clock[0] += 1e-4
    loop.offer_reference(1, inputs(1, K)[0], RUN_A)
    loop.offer_estimate(0, d, RUN_A)
    clock[0] += resend_s
    armed = loop.offer_state(0, y, 0.0, -1, run_id=RUN_A)
    assert armed.solver_status != SolverStatus.INVALID_INPUT, armed
    # a source that then goes silent is still judged stale by its age
    for k in range(1, periods(cfg, cfg.safety.reference_max_age_s) + 3):
        clock[0] += cfg.sample_time_s
        last = loop.offer_state(k, y, armed.motor_torque, k - 1, run_id=RUN_A)
    assert last.solver_status == SolverStatus.INVALID_INPUT


def test_the_dob_lost_after_timing_came_back_is_a_warn_not_the_windows_old_error(cfg):
    """Timing is judged on the loop's own periods now: lost earlier in the same
    diagnostics window and on time again since, the loop reports no ERROR, and the
    DOB's death with the standby standing in is a WARN that says so."""
    K = cfg.plant.spring_stiffness
    window = periods(cfg, cfg.safety.timing_window_s)
    loop = ControlLoop(cfg, "mpc_dob", "realtime")
    applied, late_from, late_to = 0.0, 2 * window, 3 * window
    dob_dies = 5 * window
    for k in range(6 * window):
        r, y, d = inputs(k, K)
        loop.offer_reference(k, r, RUN_A)
        if k < dob_dies:
            loop.offer_estimate(k, d, RUN_A)
        answered = k - 3 if late_from <= k < late_to else k - 1
        cmd = loop.offer_state(k, y, applied, max(answered, 0), run_id=RUN_A)
        applied = cmd.motor_torque
        if k == late_to - 1:
            assert loop.health()[0] == Level.ERROR     # lost, the share below the bound
    assert loop.stats.window.get("timing_lost")       # in this diagnostics window
    assert loop.supervisor.on_time.share == 1.0
    level, text = loop.health()
    assert level == Level.WARN, text
    assert "standby" in text and "timing" in text
