"""An application's setpoints (sea_control.setpoint, and ControlLoop with
reference_source 'setpoint'), driven by hand on a fake clock: zero before the
first, refused and limited values, the slew limit, the stale ramp to zero judged
by arrival time."""
import dataclasses
import math

import pytest

from sea_control.control_loop import ControlLoop
from sea_control.force_controller import ForceController, SolverStatus
from sea_control.params import ConfigError
from sea_control.setpoint import SetpointInput, SetpointVerdict

DT = 1e-3


def with_safety(cfg, **values):
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, **values))


def run(sp, t0, seconds):
    """References of each period from t0 over ``seconds``: [(t, tau)]."""
    n = round(seconds / DT)
    return [(t0 + j * DT, sp.reference_nm(t0 + j * DT)) for j in range(n)]


def test_zero_until_the_first_setpoint_then_a_ramp_not_a_step(cfg):
    s = cfg.safety
    sp = SetpointInput(s, cfg.plant.spring_stiffness)
    assert [tau for _, tau in run(sp, 0.0, 0.05)] == [0.0] * 50
    assert sp.offer(0.05, 10.0) is SetpointVerdict.ACCEPTED
    out = run(sp, 0.05, 0.02)
    steps = [b - a for (_, a), (_, b) in zip(out, out[1:])]
    assert max(steps) <= s.setpoint_max_slew_nm_per_s * DT + 1e-12   # never faster
    ramp_s = 10.0 / s.setpoint_max_slew_nm_per_s
    reached = next(t for t, tau in out if tau == 10.0)
    assert reached - 0.05 == pytest.approx(ramp_s, abs=2 * DT)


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
    # a new setpoint ends the episode: up again at the slew limit
    sp.offer(zero_at + 0.1, 4.0)
    assert not sp.stale
    assert run(sp, zero_at + 0.1, 0.05)[-1][1] == 4.0
    assert sp.counts["stale_setpoints"] == 1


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
        sp.offer(0.01, 1.0)                    # 100 N m/s over the last interval
        out = {round(t, 4): tau for t, tau in run(sp, 0.01, 0.03)}
    assert out[0.015] == pytest.approx(1.5, abs=1e-9)   # half an interval on
    assert out[0.03] == pytest.approx(2.0, abs=1e-9)    # at most one interval ahead
    held = {round(t, 4): tau for t, tau in run(hold, 0.04, 0.01)}
    assert set(held.values()) == {1.0}
