"""An application's setpoints (sea_control.setpoint, and ControlLoop with
reference_source 'setpoint'), driven by hand on a fake clock: zero before the
first, the start from the measured spring torque (arming, re-arm, after a stale
episode), refused and limited values, the slew limit, the stale ramp to zero judged
by arrival time."""
import dataclasses
import math

import pytest

from sea_control.control_loop import ControlLoop
from sea_control.force_controller import ForceController, SolverStatus
from sea_control.impedance import Impedance
from sea_control.params import ConfigError
from sea_control.setpoint import SetpointInput, SetpointVerdict

DT = 1e-3


def with_safety(cfg, **values):
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, **values))


def run(sp, t0, seconds):
    """References of each period from t0 over ``seconds``: [(t, tau)]."""
    n = round(seconds / DT)
    return [(t0 + j * DT, sp.reference_nm(t0 + j * DT)) for j in range(n)]


def started(sp, t0=0.0):
    """Past the start ramp of a fresh SetpointInput (from zero), from ``t0``: the time
    after it."""
    run(sp, t0, sp.start_ramp_s + DT)
    return t0 + sp.start_ramp_s + 2 * DT


def test_zero_until_the_first_setpoint_then_a_ramp_not_a_step(cfg):
    s = cfg.safety
    sp = SetpointInput(s, cfg.plant.spring_stiffness)
    assert [tau for _, tau in run(sp, 0.0, 0.05)] == [0.0] * 50
    assert sp.offer(0.05, 10.0) is SetpointVerdict.ACCEPTED
    out = run(sp, 0.05, s.setpoint_start_ramp_s + 0.02)
    steps = [b - a for (_, a), (_, b) in zip(out, out[1:])]
    assert max(steps) <= s.setpoint_max_slew_nm_per_s * DT + 1e-12   # never faster
    # the first setpoint is reached over the start ramp (or the slew limit's, if longer)
    ramp_s = max(10.0 / s.setpoint_max_slew_nm_per_s, s.setpoint_start_ramp_s)
    reached = next(t for t, tau in out if tau == 10.0)
    assert reached - 0.05 == pytest.approx(ramp_s, abs=2 * DT)
    assert max(steps) == pytest.approx(10.0 / ramp_s * DT)           # linear


def test_a_start_begins_at_the_measured_spring_torque(cfg):
    """Arming (the first period after restart) with a setpoint held: the reference
    begins where the spring is and reaches the setpoint over the start ramp, for a
    force setpoint and an impedance; a re-arm (restart) does it again."""
    s, K = cfg.safety, cfg.plant.spring_stiffness
    T = s.setpoint_start_ramp_s
    law = Impedance(link_angle_rad=0.1, stiffness_nm_per_rad=40.0)   # 4 N m at 0 rad
    for torque, impedance, target in ((6.0, None, 6.0), (0.0, law, 4.0)):
        sp = SetpointInput(s, K)
        sp.offer(0.0, torque, impedance)                  # sent before the arming
        for measured in (1.5, -2.0):                      # the arming, then a re-arm
            t0 = 1.0 + measured
            sp.restart()
            sp.offer(t0, torque, impedance)               # the application goes on
            first = sp.reference_nm(t0, 0.0, 0.0, measured)
            assert first == measured and sp.starting
            half = sp.reference_nm(t0 + T / 2, 0.0, 0.0, 99.0)   # read at the start only
            assert half == pytest.approx((measured + target) / 2, abs=1e-9)
            sp.offer(t0 + T, torque, impedance)
            assert sp.reference_nm(t0 + T, 0.0, 0.0) == pytest.approx(target)
            assert not sp.starting
    # a spring measured beyond the setpoint limit, or not at all: from the limit, or zero
    sp = SetpointInput(s, K)
    assert sp.reference_nm(0.0, 0.0, 0.0, 1e3) == sp.max_torque_nm
    sp.restart()
    assert sp.reference_nm(0.0, 0.0, 0.0, math.nan) == 0.0


def test_non_finite_refused_and_too_large_limited(cfg):
    s = cfg.safety
    sp = SetpointInput(s, cfg.plant.spring_stiffness)
    sp.offer(0.0, 2.0)
    assert sp.offer(0.001, math.nan) is SetpointVerdict.REFUSED
    assert sp.offer(0.001, math.inf) is SetpointVerdict.REFUSED
    assert sp.target_nm == 2.0                          # the one before kept
    assert sp.offer(0.002, 1e6) is SetpointVerdict.LIMITED
    assert sp.target_nm == sp.max_torque_nm
    assert sp.offer(0.003, -1e6) is SetpointVerdict.LIMITED
    assert sp.target_nm == -sp.max_torque_nm
    assert sp.counts == {"setpoints": 3, "refused_setpoints": 2, "limited_setpoints": 2,
                         "limited_periods": 0, "stale_setpoints": 0}
    assert sp.max_torque_nm < s.spring_torque_limit_nm


def test_a_stale_setpoint_ramps_to_zero_over_the_ramp_time(cfg):
    s = cfg.safety
    sp = SetpointInput(s, cfg.plant.spring_stiffness)
    sp.offer(0.0, 8.0)
    assert s.setpoint_start_ramp_s < s.setpoint_timeout_s
    settle = run(sp, 0.0, s.setpoint_timeout_s)          # the application then goes silent
    assert settle[-1][1] == 8.0 and not sp.stale
    t0 = s.setpoint_timeout_s
    out = run(sp, t0, s.setpoint_stale_ramp_s + 0.05)
    assert sp.stale and sp.counts["stale_setpoints"] == 1
    taus = [tau for _, tau in out]
    assert all(b <= a for a, b in zip(taus, taus[1:]))  # down, monotonically
    assert max(a - b for a, b in zip(taus, taus[1:])) <= 8.0 / s.setpoint_stale_ramp_s * DT \
        + 1e-12                                          # a ramp, no step
    zero_at = next(t for t, tau in out if tau == 0.0)
    assert zero_at - t0 == pytest.approx(s.setpoint_stale_ramp_s, abs=3 * DT)
    # a new setpoint ends the episode: up again over the start ramp, from zero
    t1 = zero_at + 0.1
    sp.offer(t1, 4.0)
    assert not sp.stale
    again = run(sp, t1, s.setpoint_start_ramp_s + 0.01)
    assert again[0][1] == 0.0 and sp.counts["stale_setpoints"] == 1
    assert next(t for t, tau in again if tau == 4.0) - t1 == pytest.approx(
        s.setpoint_start_ramp_s, abs=2 * DT)
    # ... and from where the reference is when it comes in the middle of the ramp down
    sp.offer(t1 + 1.0, 4.0)    # stale from t1 + 1 + timeout on
    t2 = t1 + 1.0 + s.setpoint_timeout_s + s.setpoint_stale_ramp_s / 2
    run(sp, t1 + 1.0, t2 - t1 - 1.0)
    middle = sp.output_nm
    assert sp.stale and 0.0 < middle < 4.0
    sp.offer(t2, -4.0)
    assert sp.reference_nm(t2) == middle
    assert sp.reference_nm(t2 + s.setpoint_start_ramp_s / 2) == pytest.approx(
        (middle - 4.0) / 2)


def test_the_setpoint_limit_is_a_share_of_the_envelope(cfg):
    s = cfg.safety
    sp = SetpointInput(with_safety(cfg, spring_torque_limit_nm=10.0).safety,
                       cfg.plant.spring_stiffness)
    assert sp.max_torque_nm == pytest.approx(10.0 * s.setpoint_torque_share)
    with pytest.raises(ConfigError, match="setpoint_torque_share"):
        cfg.with_section("safety", setpoint_torque_share=1.0)


def test_the_loop_tracks_the_setpoint_as_a_reference_of_the_nominal_plant(cfg):
    clock = [0.0]
    loop = ControlLoop(cfg, "ff_pid", "realtime", clock=lambda: clock[0],
                       reference_source="setpoint")
    loop.activate()
    core = ForceController(cfg, "ff_pid")
    core.hold_zero(SolverStatus.STALE_STATE)
    K = cfg.plant.spring_stiffness
    sp = SetpointInput(cfg.safety, cfg.plant.spring_stiffness)   # the same rules, by hand
    y, applied = 0.0, 0.0
    for k in range(40):
        clock[0] = k * DT
        if k == 5:
            assert loop.offer_setpoint(3.0) is SetpointVerdict.ACCEPTED
            sp.offer(clock[0], 3.0)
        cmd = loop.offer_state(k, y, applied, max(k - 1, 0), run_id=1)
        expected = core.step(sp.reference_nm(clock[0]) / K, y)
        assert cmd.motor_torque == pytest.approx(expected.motor_torque, abs=1e-12)
        applied, y = cmd.motor_torque, y + 1e-6
    assert loop.report()["setpoint_nm"] == 3.0
    # no setpoint source for a lockstep loop, nor an unknown one
    with pytest.raises(ValueError, match="real time only"):
        ControlLoop(cfg, "ff_pid", "lockstep", reference_source="setpoint")
    with pytest.raises(ValueError, match="reference_source"):
        ControlLoop(cfg, "ff_pid", "realtime", reference_source="topic")
    with pytest.raises(RuntimeError):
        ControlLoop(cfg, "ff_pid", "realtime").offer_setpoint(1.0)


def test_the_loop_arms_and_re_arms_from_the_measured_spring_torque(cfg):
    """Each run's first state (the arming; a re-arm is a new run id, taken once the
    old run is silent for safety.run_takeover_s and the new one has lasted as long:
    its state 0 resent) and each activation begin the
    reference at the spring torque the state measures: the law's first step sees no
    error, whatever setpoint is held."""
    clock = [0.0]
    loop = ControlLoop(cfg, "ff_pid", "realtime", clock=lambda: clock[0],
                       reference_source="setpoint")
    K, T = cfg.plant.spring_stiffness, cfg.safety.setpoint_start_ramp_s
    loop.offer_setpoint(5.0)                          # sent before the arming
    t, seq = 0.0, 0
    for run_id, y in ((1, 0.4 / K), (2, -1.0 / K), (2, 0.7 / K)):
        if run_id != loop.epoch.run_id:               # the old run silent: a re-arm
            t, seq = t + 2 * cfg.safety.run_takeover_s, 0
            if loop.epoch.run_id is not None:         # its first state 0: not yet taken
                clock[0] = t
                assert loop.offer_state(0, y, 0.0, -1, run_id=run_id) is None
                t += cfg.safety.run_takeover_s        # resent
        else:
            loop.activate()                           # a lifecycle re-activation
        clock[0] = t
        loop.offer_setpoint(5.0)
        core = ForceController(cfg, "ff_pid")
        core.hold_zero(SolverStatus.STALE_STATE)
        cmd = loop.offer_state(seq, y, 0.0, seq - 1, run_id=run_id)
        assert loop.setpoints.output_nm == pytest.approx(K * y)
        assert cmd.motor_torque == core.step(y, y).motor_torque   # the reference = y
        for k in range(1, round(T / DT) + 2):
            clock[0] = t + k * DT
            loop.offer_state(seq + k, y, 0.0, seq + k - 1, run_id=run_id)
        assert loop.setpoints.output_nm == 5.0 and not loop.setpoints.starting
        t, seq = clock[0] + DT, seq + k + 1


def test_the_loop_ramps_a_silent_application_to_zero_and_says_so(cfg):
    clock = [0.0]
    warned = []
    loop = ControlLoop(cfg, "pid", "realtime", clock=lambda: clock[0],
                       warn=lambda key, text: warned.append(key),
                       reference_source="setpoint")
    loop.activate()
    loop.offer_setpoint(6.0)
    s = cfg.safety
    n = round((s.setpoint_timeout_s + s.setpoint_stale_ramp_s + 0.05) / DT)
    for k in range(n):
        clock[0] = k * DT
        loop.offer_state(k, 0.0, 0.0, max(k - 1, 0), run_id=1)
    assert loop.setpoints.stale and loop.setpoints.output_nm == 0.0
    assert warned.count("stale_setpoint") == 1 and loop.stats.totals["stale_setpoint"] == 1
    assert loop.health()[0].name == "WARN"


def test_between_setpoints_hold_or_on_along_the_last_two(cfg):
    K = cfg.plant.spring_stiffness
    hold = SetpointInput(cfg.with_section("safety", setpoint_between="hold").safety, K)
    linear = SetpointInput(cfg.with_section("safety", setpoint_between="linear").safety, K)
    for sp in (hold, linear):
        sp.offer(0.0, 0.0)
        t0 = started(sp)
        sp.offer(t0, 0.0)
        sp.offer(t0 + 0.01, 1.0)               # 100 N m/s over the last interval
        out = {round(t - t0, 4): tau for t, tau in run(sp, t0 + 0.01, 0.03)}
    assert out[0.015] == pytest.approx(1.5, abs=1e-9)   # half an interval on
    assert out[0.03] == pytest.approx(2.0, abs=1e-9)    # at most one interval ahead
    held = {round(t, 4): tau for t, tau in run(hold, t0 + 0.04, 0.01)}
    assert set(held.values()) == {1.0}


def test_senders_stamps_time_the_line_free_of_the_arrival_jitter(cfg):
    """A 100 N m/s ramp sent every 10 ms, stamped with its sending time (the sender's
    clock 1000 s ahead of this one) and arriving 0 to 2 ms late: with the stamps the
    reference between setpoints is the ramp; by arrival it errs by slope x jitter."""
    K = cfg.plant.spring_stiffness
    lin = cfg.with_section("safety", setpoint_between="linear").safety
    arrivals = [0.0, 0.0015, 0.0004, 0.002, 0.0, 0.0011, 0.0019, 0.0003, 0.0008, 0.0]
    errors = {}
    for stamped in (True, False):
        sp = SetpointInput(lin, K)
        sp.offer(0.0, 0.0)
        t0 = started(sp)
        worst = 0.0
        for i, late in enumerate(arrivals):
            sent = t0 + 0.01 * i
            sp.offer(sent + late, 1.0 * i, stamp_s=1000.0 + sent if stamped else None)
            # the periods until the next one arrives (beyond the first two: a slope)
            for t, tau in run(sp, sent + late, 0.01 + arrivals[(i + 1) % len(arrivals)] - late):
                if i >= 2:
                    worst = max(worst, abs(tau - 100.0 * (t - t0)))
        errors[stamped] = worst
    # the jitter's error went: what is left is the start of the line before its first
    # fast arrival (the least delay seen is the offset: 0 here, from the first)
    assert errors[True] < 1e-9
    assert errors[False] > 0.1     # up to 100 N m/s x 2 ms


def test_a_stamp_that_jumps_starts_the_timing_afresh():
    """The sender's clock stepped back 10 s (or on): the estimate restarts, the line
    is not extrapolated 10 s ahead."""
    from sea_control.setpoint import SenderTiming
    timing = SenderTiming(window=8, jump_s=0.25)
    for i in range(5):
        assert timing.meant(10.0 + 0.01 * i + 0.001, 500.0 + 0.01 * i) == \
            pytest.approx(10.0 + 0.01 * i + 0.001)
    # arrives 10 s "late" by the old offset: a stepped clock, not a slow network
    assert timing.meant(10.06, 490.06) == pytest.approx(10.06)
    assert timing.meant(10.07, 490.07) == pytest.approx(10.07)
    # a stamp going back restarts too
    assert timing.meant(10.08, 480.0) == pytest.approx(10.08)


def test_a_delivery_held_up_long_does_not_let_the_line_run_on(cfg):
    """One stamped setpoint 0.2 s late (the arrivals' spread 0.2 s): when the stream
    then stops, the line goes at most two intervals beyond its newest setpoint."""
    K = cfg.plant.spring_stiffness
    sp = SetpointInput(cfg.with_section("safety", setpoint_between="linear").safety, K)
    sp.offer(0.0, 0.0)
    t0 = started(sp)
    # 0..2 on time; 3, 4, 5 held up and delivered together 0.2 s after 3 was sent
    arrivals = [0.0, 0.01, 0.02, 0.23, 0.2301, 0.2302]
    for i, arrival in enumerate(arrivals):
        sp.offer(t0 + arrival, 1.0 * i, stamp_s=t0 + 0.01 * i)
    out = run(sp, t0 + 0.2303, 0.05)     # the stream stopped after 5 N m
    assert max(tau for _, tau in out) == pytest.approx(5.0 + 2 * 1.0, abs=1e-9)
