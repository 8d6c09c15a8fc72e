"""A starved controller, in-process (sea_sim.bench.starvation): the shipped safety values keep
the spring inside the envelope where the previous ones let a starved MPC out of it."""
import numpy as np
import pytest

from sea_sim.bench.starvation import Starvation, answer_pattern, is_unsafe, run_starved

# safety values before the starvation sweep (commit 13b0a3d): the DOB-less fallback,
# a 0.2 s window cleared after one window, no stop, a late command's torque held
BEFORE = dict(timing_fallback_mode="without_dob", timing_window_s=0.2, timing_recover_s=0.2,
              min_fresh_share=0.8, stop_watchdog_trips=0, late_command="hold")
# one scheduled period then ~2 starved, from 0.5 s on: under the values before, MPC
# (the DOB-less fallback) left the envelope 0.97 s after the onset
BURSTS = Starvation(scheduled_share=0.3, mean_gap_periods=2, answer_delay=1, seed=0)


def test_the_pattern_is_unbroken_before_the_onset_and_starved_after(cfg):
    dt = cfg.sample_time_s
    s = Starvation(0.3, 10, answer_delay=2, seed=3, onset_s=0.1)
    a = answer_pattern(2000, s, dt)
    assert np.array_equal(a[1:101], np.arange(100))          # every state, fresh
    after = a[101:]
    answered = after[after >= 0]
    assert 0.2 < len(answered) / len(after) < 0.4             # ~ the scheduled share
    ticks = np.nonzero(after >= 0)[0] + 101
    assert np.all(after[after >= 0] == ticks - 2)            # answered 2 periods late
    assert np.array_equal(a, answer_pattern(2000, s, dt))    # deterministic


def test_an_unbroken_loop_is_the_inprocess_run(cfg, scenario):
    from sea_sim.sim.inprocess import simulate
    import dataclasses
    sc = dataclasses.replace(scenario("1"), duration_s=1.0)
    r = run_starved(cfg, sc, "mpc_dob", Starvation(1.0, 1, onset_s=1.0))
    assert r.fresh_share == 1.0 and r.zero_torque_share == 0.0
    assert r.rms_error_nm == pytest.approx(simulate(cfg, sc, "mpc_dob").rms_error, abs=1e-9)


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_a_starved_mpc_stays_inside_the_envelope(cfg, scenario, mode):
    limit = cfg.safety.spring_torque_limit_nm
    # the values of 2026-12-16, when the MPC also ran at the control period
    before = run_starved(cfg.with_section("safety", **BEFORE).with_section(
        "mpc", sample_time_s=cfg.sample_time_s), scenario("1"), mode, BURSTS, duration_s=1.6)
    assert before.envelope_fault_s is not None
    now = run_starved(cfg, scenario("1"), mode, BURSTS, duration_s=1.6)
    assert now.envelope_fault_s is None and now.max_abs_spring_torque_nm < 0.5 * limit
    assert not is_unsafe(vars(now) | {"scenario": "1"}, limit, {"1": 9.9})


def test_a_pulsing_loop_is_stopped_and_a_stall_or_a_late_loop_is_not(cfg, scenario):
    """Starved stretches of ~20 periods: the watchdog trips at each, the stop latches
    once stop_watchdog_trips of them fall in its window. One long stall is a single
    trip; answers two periods late (every state answered) are never the watchdog's."""
    s = Starvation(0.3, 20, seed=1, onset_s=0.5)
    r = run_starved(cfg, scenario("3"), "ff_pid_dob", s, duration_s=2.0)
    assert r.stop_fault_s is not None and 0.5 < r.stop_fault_s < 0.5 + cfg.safety.stop_window_s
    assert r.envelope_fault_s is None
    off = run_starved(cfg.with_section("safety", stop_watchdog_trips=0), scenario("3"),
                      "ff_pid_dob", s, duration_s=2.0)
    assert off.stop_fault_s is None and off.watchdog_trips > cfg.safety.stop_watchdog_trips
    assert off.zero_torque_share < r.zero_torque_share
    stall = run_starved(cfg, scenario("3"), "ff_pid_dob", Starvation(0.0, 1, onset_s=0.5),
                        duration_s=1.0)
    assert stall.watchdog_trips == 1 and stall.stop_fault_s is None
    late = run_starved(cfg, scenario("3"), "ff_pid_dob", Starvation(1.0, 1, answer_delay=2),
                       duration_s=1.5)
    assert late.watchdog_trips == 0 and late.stop_fault_s is None and late.rms_error_nm < 2.0
