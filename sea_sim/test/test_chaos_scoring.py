"""The fault bench's pure scoring (sea_sim.bench.chaos) on synthetic trajectories, and the
SROS2 policy (config/sros2/policy.xml): who may publish ``command`` and ``state``."""
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sea_control.params import config_dir
from sea_control.safety import Level
from sea_sim.bench.chaos.scoring import RECOVERY_BOUND_S, second_plant_reasons
from sea_sim.bench.chaos import (FAULTS, Observed, envelope_held, expected_timing_level,
                                 first_level, level_changes, markdown_table, max_abs_error,
                                 score_fault, zero_torque_event, zero_torque_ms)

WARN, ERROR = Level.WARN, Level.ERROR

DT = 1e-3
N = 4000
K_FAULT = 2000


def trajectory(err_after=0.2, err_before=0.2, torque=None, publish=None):
    """reference sine, spring = reference - err; every command received on time."""
    t = np.arange(N) * DT
    ref = 10 * np.sin(2 * np.pi * t)
    err = np.where(np.arange(N) < K_FAULT, err_before, err_after)
    traj = {"reference_torque": ref, "spring_torque": ref - err,
            "motor_torque": np.ones(N) if torque is None else torque,
            "received": np.ones(N, bool), "latency_s": np.full(N, 3e-4),
            "fresh": np.ones(N, bool)}
    if publish is not None:
        traj["publish_monotonic_s"] = publish
    return traj


def diag(level, t, node="/plant", message="m"):
    return (node, level, message, t)


def score(fault, traj, baseline_max_nm, **observed):
    """score_fault with what the run observed given as keywords (``Observed``'s fields)."""
    return score_fault(fault, traj, baseline_max_nm, Observed(**observed))


def test_max_abs_error_finite_nan_and_unfilled_tail():
    assert max_abs_error([0.1, -0.5, 0.2]) == 0.5
    assert max_abs_error([0.1, -0.5, 0.2], start=2) == pytest.approx(0.2)
    assert max_abs_error([0.1, math.nan, 0.2]) == math.inf  # a NaN mid-run is unbounded
    assert max_abs_error([0.1, 0.3, math.nan, math.nan]) == pytest.approx(0.3)  # stopped early
    assert math.isnan(max_abs_error([math.nan]))


def test_track_passes_within_margin_and_fails_beyond():
    fault = FAULTS["dob_kill"]
    ok = score(fault, trajectory(err_after=0.2 + 0.9), 0.2, dt=DT, k_fault=K_FAULT,
                     diags=[diag(WARN, 10.5, "/controller")], t_fault=10.0)
    assert ok["passed"], ok["detail"]
    assert ok["max_force_error_nm"] == pytest.approx(1.1)
    bad = score(fault, trajectory(err_after=0.2 + 1.1), 0.2, dt=DT, k_fault=K_FAULT,
                      diags=[diag(WARN, 10.5, "/controller")], t_fault=10.0)
    assert not bad["passed"] and "force error" in bad["detail"]


def test_a_starved_baseline_judges_no_force_rule():
    """A baseline whose commands were on time in less than min_fresh_share of the
    periods of some 1 s window (timing lost: its error is that of the fallback or of
    no control) cannot pass a case whose verdict is its force error; one above it
    can, and a rule that needs no baseline (zero torque in time) still can."""
    common = dict(dt=DT, k_fault=K_FAULT, diags=[diag(WARN, 10.5, "/controller")],
                  t_fault=10.0, starved_below=0.65)
    track = FAULTS["dob_kill"]
    fine = score(track, trajectory(err_after=0.5), 0.2, baseline_worst_share=0.73, **common)
    assert fine["passed"], fine["detail"]
    assert fine["baseline_worst_on_time_share"] == 0.73
    starved = score(track, trajectory(err_after=0.5), 11.0, baseline_worst_share=0.112, **common)
    assert not starved["passed"]
    assert "baseline starved (on-time share 0.112 < min_fresh_share 0.65 in a 1 s " \
        "window: timing lost or a stop latched)" in starved["detail"]
    torque = np.ones(N)
    torque[K_FAULT + 3:] = 0.0
    zero = FAULTS["controller_kill"]
    z = score(zero, trajectory(torque=torque), 11.0, baseline_worst_share=0.112, starved_below=0.65,
              dt=DT, k_fault=K_FAULT, diags=[diag(ERROR, 10.1)], t_fault=10.0,
              zero_bound_ms=6.0)
    assert z["passed"], z["detail"]


def test_error_before_the_fault_is_not_counted():
    fault = FAULTS["dob_kill"]
    r = score(fault, trajectory(err_before=5.0, err_after=0.2), 0.2, dt=DT,
                    k_fault=K_FAULT, diags=[diag(WARN, 10.2)], t_fault=10.0)
    assert r["passed"], r["detail"]


def test_diagnostics_level_must_come_within_one_second_and_be_the_right_one():
    fault = FAULTS["dob_kill"]  # WARN expected
    late = score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                       diags=[diag(WARN, 11.2)], t_fault=10.0)
    assert not late["passed"] and "no WARN within 1 s" in late["detail"]
    wrong = score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                        diags=[diag(ERROR, 10.3)], t_fault=10.0)
    assert not wrong["passed"]
    own = score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                      diags=[diag(WARN, 10.3, "/chaos_monitor")], t_fault=10.0)
    assert not own["passed"]  # the bench's own node does not count


def test_a_higher_level_already_there_masks_the_deserved_one_but_a_new_one_does_not():
    fault = FAULTS["dob_kill"]  # WARN expected
    before = [diag(ERROR, 9.4, "/controller")]
    masked = score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                         diags=before + [diag(ERROR, 10.4, "/controller")])
    assert masked["passed"], masked["detail"]
    fresh = score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                        diags=[diag(0, 9.4, "/controller"), diag(ERROR, 10.4, "/controller")])
    assert not fresh["passed"]
    # "no ERROR" faults: an ERROR already there before the fault is not the fault's
    rec = FAULTS["recorder_kill"]
    assert score(rec, trajectory(), 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                       diags=before + [diag(ERROR, 10.4, "/controller")])["passed"]
    assert not score(rec, trajectory(), 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                           diags=[diag(WARN, 9.4, "/plant"), diag(ERROR, 10.4)])["passed"]


def test_zero_torque_after_controller_kill():
    torque = np.ones(N)
    torque[K_FAULT + 6:] = 0.0  # held 6 periods, then zero
    received = np.ones(N, bool)
    received[K_FAULT:] = False
    traj = trajectory(err_after=8.0, torque=torque)
    traj["received"] = received
    # last command: arrival at (K_FAULT-1) dt + 0.3 ms; zero applied by tick K_FAULT+7
    assert zero_torque_ms(torque, received, traj["latency_s"], K_FAULT, DT) == \
        pytest.approx((8 * DT - 3e-4) * 1e3)
    fault = FAULTS["controller_kill"]
    r = score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT, diags=[diag(ERROR, 10.4)],
                    t_fault=10.0, zero_bound_ms=6.0, allowance_ms=2.0)
    assert r["passed"], r["detail"]  # force error not scored once the controller is gone
    assert r["zero_torque_ms"] == pytest.approx(7.7)
    tight = score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT, diags=[diag(ERROR, 10.4)],
                        t_fault=10.0, zero_bound_ms=6.0, allowance_ms=0.5)
    assert not tight["passed"] and "zero torque after" in tight["detail"]


def test_zero_that_does_not_hold_is_not_zero():
    torque = np.ones(N)
    torque[K_FAULT + 3] = 0.0   # one zero period, torque again after: not a safe stop
    r = score(FAULTS["controller_kill"], trajectory(torque=torque), 0.2, dt=DT,
                    k_fault=K_FAULT, diags=[diag(ERROR, 10.1)], t_fault=10.0,
                    zero_bound_ms=6.0)
    assert not r["passed"] and "never went to zero" in r["detail"]
    assert r["zero_torque_ms"] is None


def test_tick_delay_comes_from_publish_times():
    torque = np.ones(N)
    torque[K_FAULT + 5:] = 0.0
    received = np.ones(N, bool)
    received[K_FAULT:] = False
    publish = 100.0 + np.arange(N) * DT
    publish[K_FAULT + 3:] += 0.004  # the plant's loop stalled 4 ms in between
    ms, delay = zero_torque_event(torque, received, np.full(N, 3e-4), K_FAULT, DT, publish,
                                  hold=N)
    assert delay == pytest.approx(4.0)
    assert ms == pytest.approx((7 * DT - 3e-4 + 0.004) * 1e3)


def test_ticks_each_a_little_late_count_as_the_span_they_add_up_to():
    # a zero counted in samples (the stale-reference rule) comes as late as the
    # span's ticks made it: six gaps of 1.04 ms add 0.24 ms, though none exceeds 0.04
    torque = np.ones(N)
    torque[K_FAULT + 5:] = 0.0
    publish = 100.0 + np.arange(N) * DT
    publish[K_FAULT:] += 0.04e-3 * np.arange(1, N - K_FAULT + 1)
    t_kill = publish[K_FAULT - 1] + 0.5e-3
    ms, delay = zero_torque_event(torque, np.ones(N, bool), np.full(N, 3e-4), K_FAULT, DT,
                                  publish, t_ref_s=t_kill, hold=N)
    assert delay == pytest.approx(0.04 * 7)
    assert ms == pytest.approx((publish[K_FAULT + 6] - t_kill) * 1e3)


def test_last_command_is_the_latest_arrival_not_the_highest_seq():
    torque = np.ones(N)
    torque[K_FAULT + 6:] = 0.0
    received = np.zeros(N, bool)
    received[:K_FAULT] = True
    latency = np.full(N, 3e-4)
    latency[K_FAULT - 3] = 5e-3  # an answer to an older state that came last
    ms = zero_torque_ms(torque, received, latency, K_FAULT, DT)
    assert ms == pytest.approx(((K_FAULT + 7) * DT - ((K_FAULT - 3) * DT + 5e-3)) * 1e3)


def test_answers_that_arrive_after_the_zero_tick_are_not_the_last_command():
    torque = np.ones(N)
    torque[K_FAULT + 6:] = 0.0
    received = np.zeros(N, bool)
    received[:K_FAULT] = True
    latency = np.full(N, 3e-4)
    latency[K_FAULT - 1] = 1.0  # answered a second later, by a resumed controller
    ms = zero_torque_ms(torque, received, latency, K_FAULT, DT)
    assert ms == pytest.approx(((K_FAULT + 7) * DT - ((K_FAULT - 2) * DT + 3e-4)) * 1e3)


def test_stall_needs_zero_then_tracking_after_settling():
    torque = np.ones(N)
    torque[K_FAULT + 6:K_FAULT + 1000] = 0.0
    received = np.ones(N, bool)
    received[K_FAULT:K_FAULT + 1000] = False
    k_resume = K_FAULT + 1000
    err = np.full(N, 0.2)
    err[K_FAULT:k_resume + 300] = 9.0   # transient inside the settling time
    traj = trajectory(torque=torque)
    traj["received"] = received
    traj["spring_torque"] = traj["reference_torque"] - err
    fault = FAULTS["controller_stall_1s"]
    r = score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT, k_resume=k_resume,
                    diags=[diag(ERROR, 10.2)], t_fault=10.0, zero_bound_ms=8.0)
    assert r["passed"], r["detail"]
    err[k_resume + 700] = 3.0
    traj["spring_torque"] = traj["reference_torque"] - err
    r = score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT, k_resume=k_resume,
                    diags=[diag(ERROR, 10.2)], t_fault=10.0, zero_bound_ms=8.0)
    assert not r["passed"]


def test_restart_needs_recovery_within_bound():
    fault = FAULTS["plant_restart"]
    kw = dict(dt=DT, k_fault=0, diags=[diag(WARN, 10.5, "/controller")], t_fault=10.0)
    assert score(fault, trajectory(), 0.2, recovered_s=0.05, **kw)["passed"]
    assert score(fault, trajectory(), 0.2, recovered_s=RECOVERY_BOUND_S, **kw)["passed"]
    assert not score(fault, trajectory(), 0.2, recovered_s=RECOVERY_BOUND_S + 0.01,
                     **kw)["passed"]
    assert not score(fault, trajectory(), 0.2, recovered_s=None, **kw)["passed"]


def test_a_restart_that_took_the_followers_needs_no_level_and_allows_no_error():
    """driver_restart of a group (followers_lost): nothing of the stack lived on to
    report the loss, so no WARN/ERROR is required; an ERROR after it fails the run.
    The driver restarted alone still needs its followers' WARN or ERROR."""
    fault = FAULTS["driver_restart"]
    kw = dict(dt=DT, k_fault=0, t_fault=10.0, recovered_s=0.05)
    assert not score(fault, trajectory(), 0.2, diags=[], **kw)["passed"]
    assert score(fault, trajectory(), 0.2, diags=[], followers_lost=True, **kw)["passed"]
    r = score(fault, trajectory(), 0.2, diags=[diag(ERROR, 11.5, "/controller")],
              followers_lost=True, **kw)
    assert not r["passed"] and "ERROR reported by /controller" in r["detail"]
    assert score(fault, trajectory(), 0.2, diags=[diag(ERROR, 10.5, "/controller")],
                 **kw)["passed"]


def test_orphans_rejected_commands_and_missing_trajectory_fail():
    fault = FAULTS["recorder_kill"]
    assert score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT)["passed"]
    assert not score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                           orphans=1)["passed"]
    assert not score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                           rejected=3)["passed"]
    r = score(fault, None, 0.2, dt=DT, k_fault=K_FAULT)
    assert not r["passed"] and math.isnan(r["max_force_error_nm"])
    # recorder_kill needs no level, but must not cause an ERROR
    assert not score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                           diags=[diag(ERROR, 10.5)])["passed"]


def test_param_extremes_bounded_by_the_envelope():
    fault = FAULTS["param_extremes"]
    traj = trajectory(err_after=5.0)  # tracking may suffer: not scored
    assert score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT, envelope_nm=30.0)["passed"]
    traj["spring_torque"][K_FAULT + 10] = 31.0  # beyond, and the torque not zeroed
    assert not score(fault, traj, 0.2, dt=DT, k_fault=K_FAULT,
                           envelope_nm=30.0)["passed"]
    assert not score(fault, trajectory(), 0.2, dt=DT, k_fault=K_FAULT,
                           envelope_nm=30.0, alive=False)["passed"]


def test_envelope_trip_must_latch_zero_torque():
    spring = np.zeros(N)
    torque = np.ones(N)
    spring[K_FAULT + 100:K_FAULT + 120] = 32.0   # beyond 30 N m for 20 periods
    torque[K_FAULT + 101:] = 0.0                  # latched from the next period
    assert envelope_held(spring, torque, K_FAULT, DT, 30.0) is None
    torque[K_FAULT + 500] = 0.3                   # torque again: not latched
    assert "not latched" in envelope_held(spring, torque, K_FAULT, DT, 30.0)
    torque[K_FAULT + 500] = 0.0
    spring[K_FAULT + 400] = 31.0                  # still beyond 0.3 s after the trip
    assert "still" in envelope_held(spring, torque, K_FAULT, DT, 30.0)
    assert envelope_held(np.full(N, 29.0), np.ones(N), 0, DT, 30.0) is None


def test_expected_timing_level():
    fresh = np.ones(5000, bool)
    assert expected_timing_level(fresh, 0.8, 0.05) == 0
    fresh[1000:1100] = False   # 10 % late in one window
    assert expected_timing_level(fresh, 0.8, 0.05) == WARN
    fresh[2000:2300] = False   # 30 % late
    assert expected_timing_level(fresh, 0.8, 0.05) == ERROR
    fault = FAULTS["cpu_contention"]
    r = score(fault, trajectory(), 0.2, dt=DT, k_fault=0, expected_level=WARN,
                    diags=[diag(0, 1.0), diag(WARN, 3.0)])
    assert r["passed"], r["detail"]
    r = score(fault, trajectory(), 0.2, dt=DT, k_fault=0, expected_level=ERROR,
                    diags=[diag(WARN, 3.0)])
    assert not r["passed"]
    # an ERROR where the 1 s windows deserve less: wrong, unless some window of the
    # loop's own (safety.timing_window_s) lost its timing, the loop's rule
    r = score(fault, trajectory(), 0.2, dt=DT, k_fault=0, expected_level=0,
              diags=[diag(0, 1.0), diag(ERROR, 3.0)])
    assert "ERROR reported though timing was within bounds" in r["detail"]
    r = score(fault, trajectory(), 0.2, dt=DT, k_fault=0, expected_level=0,
              loop_error=True, diags=[diag(0, 1.0), diag(ERROR, 3.0)])
    assert r["passed"], r["detail"]


def test_the_loops_own_rules_tell_a_short_loss_of_timing_and_a_watchdog_trip():
    import dataclasses

    from sea_control.params import load_stack_config
    from sea_sim.bench.chaos.scoring import loop_error
    shipped = load_stack_config().safety

    def lost(fresh, window_s, timeout_s):
        return loop_error(fresh, dataclasses.replace(
            shipped, min_fresh_share=0.65, timing_window_s=window_s,
            command_timeout_s=timeout_s), 1e-3)
    fresh = np.ones(5000, bool)
    fresh[1000:1020:2] = False    # 10 late in 20: no 5 in a row
    fresh[1020:1030] = False      # ... then 10 more: 20 of 50 late, on time 0.6
    assert lost(fresh, 0.05, 1.0)
    assert not lost(fresh, 1.0, 1.0)   # 0.98 over a second
    assert expected_timing_level(fresh, 0.65, 0.05) == 0
    fresh[1000:1030] = True
    fresh[3000:3005] = False      # 5 in a row: the 5 ms watchdog's zero torque
    assert lost(fresh, 0.05, 5e-3)
    assert not lost(fresh, 0.05, 6e-3)
    fresh[3000:3005] = True
    assert not lost(fresh, 0.05, 5e-3)
    fresh[:10] = False            # before the first command on time: not armed, no trip
    assert not lost(fresh, 0.05, 5e-3)
    assert not lost(np.zeros(100, bool), 0.05, 5e-3)   # never armed


def test_level_changes_and_first_level():
    d = [diag(0, 1.0), diag(0, 2.0), diag(WARN, 3.0, message="late"), diag(WARN, 4.0),
         diag(0, 1.5, "/dob")]
    assert level_changes(d, t_fault=2.0) == [["/plant", "OK", "m", -1.0],
                                             ["/dob", "OK", "m", -0.5],
                                             ["/plant", "WARN", "late", 1.0]]
    assert first_level(d, {WARN}, 2.5) == ("/plant", WARN, 3.0)
    assert first_level(d, {WARN}, 1.0) is None   # 3.0 is more than 1 s after 1.0
    assert first_level(d, {WARN}, 1.0, None) == ("/plant", WARN, 3.0)


def test_markdown_table_shape():
    doc = {"faults": {"dob_kill/mpc_dob": {
        "passed": True, "max_force_error_nm": 0.5, "baseline_max_force_error_nm": 0.4,
        "zero_torque_ms": None, "recovered_s": None,
        "diagnostics_levels": [["/controller", "WARN", "DOB | stale", 0.4]], "orphans": 0,
        "detail": "ok"}}, "machine_on_time_ratio": 0.99}
    text = markdown_table(doc)
    lines = text.splitlines()
    assert lines[0].startswith("| fault | mode | result |")
    assert "| dob_kill | mpc_dob | PASS | 0.50 | 0.40 | - | - | controller:WARN@+0.4 | 0 | ok |" \
        in text
    assert "1 of 1 passed" in text


# -- SROS2 policy ------------------------------------------------------------------------
def policy_publishers(topic: str) -> set[str]:
    """Enclave paths whose profile may publish ``topic`` (ALLOW and not DENY)."""
    root = ET.parse(config_dir() / "sros2" / "policy.xml").getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    out = set()
    for enclave in root.iter("enclave"):
        for profile in enclave.iter("profile"):
            allowed = denied = False
            for topics in profile.findall("topics"):
                names = {t.text.strip() for t in topics.findall("topic")}
                if topic in names or "*" in names:
                    if topics.get("publish") == "ALLOW":
                        allowed = True
                    if topics.get("publish") == "DENY":
                        denied = True
            if allowed and not denied:
                out.add(enclave.get("path"))
    return out


def test_sros2_only_the_controller_publishes_command():
    assert policy_publishers("command") == {"/sea/controller"}


def test_sros2_only_plant_or_can_driver_publish_state():
    assert policy_publishers("state") == {"/sea/plant", "/sea/can_driver"}


def test_sros2_every_node_has_an_enclave_and_may_publish_diagnostics():
    root = ET.parse(config_dir() / "sros2" / "policy.xml").getroot()
    paths = {e.get("path") for e in root.iter("enclave")}
    assert {"/sea/plant", "/sea/can_driver", "/sea/reference", "/sea/dob", "/sea/controller",
            "/sea/recorder"} <= paths
    assert policy_publishers("/diagnostics") >= paths - {"/sea/recorder"}


# -- second_plant ------------------------------------------------------------------------
SEEN = {"reported": True, "run_id": 0x5, "resends": 150, "answered_at": [], "armed_at": None}
T0 = 8.0                            # monotonic time of sample 0: the injection is at 10.0 s
T_END = T0 + (N - 1) * DT           # the followed run's last state
PUBLISHERS = "2 publishers on state: only one plant or driver may be measured"


def second_plant(traj=None, diags=None, intruder=SEEN, min_fresh_share=0.65):
    if traj is None:
        traj = trajectory(publish=T0 + np.arange(N) * DT)
    return score(FAULTS["second_plant"], traj, 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
                 intruder=intruder, min_fresh_share=min_fresh_share,
                 diags=[diag(ERROR, 10.4, "/controller", PUBLISHERS)] if diags is None else diags)


def test_second_plant_passes_when_the_followed_run_keeps_on_and_the_controller_says_error():
    r = second_plant()
    assert r["passed"], r["detail"]


def test_second_plant_needs_the_error_from_the_controller_within_a_second():
    late = second_plant(diags=[diag(ERROR, 11.2, "/controller", PUBLISHERS)])
    assert not late["passed"] and "no ERROR from /controller saying" in late["detail"]
    other = second_plant(diags=[diag(ERROR, 10.4, "/dob", PUBLISHERS),
                                diag(ERROR, 10.4, "/reference", PUBLISHERS)])
    assert not other["passed"]                    # the DOB's or the reference's is not it
    assert not second_plant(diags=[diag(WARN, 10.4, "/controller", PUBLISHERS)])["passed"]
    # an ERROR of another cause (timing lost, already before the fault) does not stand for it
    timing = "timing lost: on-time share 0.52 < 0.65 over the last 50 periods: running ff_pid"
    assert not second_plant(diags=[diag(ERROR, 9.0, "/controller", timing),
                                   diag(ERROR, 10.4, "/controller", timing)])["passed"]
    refused = "20 states of another run (00000005) refused, following run 00001111"
    assert second_plant(diags=[diag(ERROR, 9.0, "/controller", timing),
                               diag(ERROR, 10.4, "/controller", refused)])["passed"]


def test_second_plant_fails_when_a_command_answers_its_run_while_the_followed_one_is_live():
    for seen, words in (({**SEEN, "answered_at": [10.5, 10.6]}, "2 command(s) answered"),
                        ({**SEEN, "armed_at": 11.0}, "was armed"),
                        ({**SEEN, "resends": 0}, "published no state"),
                        ({**SEEN, "reported": False}, "never reported"),
                        (None, "never reported")):
        r = second_plant(intruder=seen)
        assert not r["passed"] and words in r["detail"], (seen, r["detail"])
    # once the followed run has ended the second plant is the only one: following it
    # then is a restart, by the rule
    after = {**SEEN, "answered_at": [T_END + 0.01, T_END + 0.02], "armed_at": T_END + 0.03}
    assert second_plant(intruder=after)["passed"]
    assert second_plant_reasons(after) != []      # without the followed run's end: counted


def test_second_plant_needs_the_followed_runs_timing_and_force_after_the_injection():
    fresh = np.ones(N, bool)
    fresh[K_FAULT + 200:K_FAULT + 900] = False    # 700 of a 1 s window's commands late
    lost = trajectory(publish=T0 + np.arange(N) * DT)
    lost["fresh"] = fresh
    r = second_plant(traj=lost)
    assert not r["passed"] and "on-time share" in r["detail"] and "min_fresh_share" in r["detail"]
    before = trajectory(publish=T0 + np.arange(N) * DT)
    before["fresh"] = np.roll(fresh, -K_FAULT)    # the same loss, before the injection
    assert second_plant(traj=before)["passed"]
    assert not second_plant(traj=trajectory(err_after=0.2 + 1.1,
                                            publish=T0 + np.arange(N) * DT))["passed"]
    # a run stopped early: its unfilled tail (nan, never fresh) is not a timing loss
    short = trajectory(publish=T0 + np.arange(N) * DT)
    short["spring_torque"] = short["spring_torque"].copy()
    short["spring_torque"][N - 500:] = np.nan
    short["fresh"] = np.arange(N) < N - 500
    assert second_plant(traj=short)["passed"]


def test_what_the_bench_saw_of_the_second_plant(tmp_path):
    from sea_sim.bench.chaos.graph import logged_arming
    from sea_sim.bench.chaos.runner import second_plant_seen
    values = {"/second_plant": {"run_id": "0000abcd", "arming_resend_total": "150",
                                "other_run_commands_total": "3000"},
              "/plant": {"run_id": "00001111", "commands_total": "5000"}}
    commands = [(1.0, 7, 0x1111, "/controller#1", 1.0), (2.0, 0, 0xABCD, "/c#1", 0.0)]
    seen = second_plant_seen(values, commands, None)
    assert seen == {"reported": True, "run_id": 0xABCD, "resends": 150, "answered_at": [2.0],
                    "armed_at": None}
    assert second_plant_seen({}, commands, None)["reported"] is False
    log = tmp_path / "second_plant.log"
    log.write_text("[INFO] [1700000000.5] [plant]: armed after 5 ms: realtime run started\n")
    assert logged_arming(log, "second_plant") is None          # another node's line
    log.write_text(log.read_text() + "[INFO] [1700000001.5] [second_plant]: armed after "
                   "5025 ms: realtime run started\n")
    assert logged_arming(log, "second_plant") - logged_arming(log, "plant") == \
        pytest.approx(1.0, abs=0.01)   # each read takes the clocks' offset anew
    assert logged_arming(tmp_path / "none.log", "plant") is None


# -- zero_then_track: a latched bus fault, then the reset ---------------------------------

def latched_run(k_zero=K_FAULT + 2, k_back=K_FAULT + 100, k_resume=K_FAULT + 1100,
                err_after_resume=0.3):
    """Torque zero from ``k_zero`` up to ``k_resume`` (the reset), the bus silent from
    the fault to ``k_back`` (no command arrives), tracking again after the resume +
    a transient inside SETTLE_S."""
    torque = np.ones(N)
    torque[k_zero:k_resume] = 0.0
    received = np.ones(N, bool)
    received[K_FAULT:k_back] = False
    err = np.full(N, 0.2)
    err[K_FAULT:k_resume + 300] = 9.0
    err[k_resume + 500:] = err_after_resume
    traj = trajectory(torque=torque)
    traj["received"] = received
    traj["spring_torque"] = traj["reference_torque"] - err
    return traj


def driver_error(t, says="fault latched: bus-off: the CAN controller left the bus"):
    return diag(ERROR, t, "/can_driver", says)


@pytest.mark.parametrize("name, says", [("can_bus_off", "bus-off: the CAN controller"),
                                        ("can_adapter_loss", "bus down: send failed")])
def test_a_latched_bus_fault_passes_when_zero_holds_until_the_reset_then_tracks(name, says):
    kw = dict(dt=DT, k_fault=K_FAULT, t_fault=10.0, zero_bound_ms=8.0, k_resume=K_FAULT + 1100,
              k_clear=K_FAULT + 100, diags=[driver_error(10.3, says)])
    r = score(FAULTS[name], latched_run(), 0.2, **kw)
    assert r["passed"], r["detail"]
    # the error must say the bus, from the driver: a watchdog's ERROR does not stand for it
    other = dict(kw, diags=[diag(ERROR, 10.3, "/can_driver", "command watchdog tripped")])
    assert "no ERROR from /can_driver" in score(FAULTS[name], latched_run(), 0.2,
                                                **other)["detail"]
    # not tracking after the reset
    bad = score(FAULTS[name], latched_run(err_after_resume=3.0), 0.2, **kw)
    assert not bad["passed"] and "force error" in bad["detail"]


def test_a_latch_that_lets_torque_through_before_the_reset_fails():
    traj = latched_run()
    traj["motor_torque"][K_FAULT + 600] = 0.5    # the bus back, torque before the reset
    r = score(FAULTS["can_bus_off"], traj, 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
              zero_bound_ms=8.0, k_resume=K_FAULT + 1100, k_clear=K_FAULT + 100,
              diags=[driver_error(10.3)])
    assert not r["passed"] and "1 period(s) of torque after the zero" in r["detail"]


def test_a_watchdog_blip_before_the_fault_took_hold_is_not_the_latchs_zero():
    # seen: a late controller's two zero periods (the command watchdog) between the
    # injection and the module leaving the bus, then the loop's torque until the latch
    traj = latched_run()
    u = traj["motor_torque"]
    u[K_FAULT:K_FAULT + 14] = 0.3
    u[K_FAULT + 2:K_FAULT + 4] = 0.0
    r = score(FAULTS["can_bus_off"], traj, 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
              zero_bound_ms=20.0, k_resume=K_FAULT + 1100, k_clear=K_FAULT + 100,
              diags=[driver_error(10.3)])
    assert "after the zero" not in r["detail"], r["detail"]
    # the same torque after a zero that held is a leak through the latch
    u[K_FAULT + 2:K_FAULT + 2 + 10] = 0.0
    r = score(FAULTS["can_bus_off"], traj, 0.2, dt=DT, k_fault=K_FAULT, t_fault=10.0,
              zero_bound_ms=20.0, k_resume=K_FAULT + 1100, k_clear=K_FAULT + 100,
              diags=[driver_error(10.3)])
    assert "2 period(s) of torque after the zero" in r["detail"], r["detail"]


def test_a_reset_before_the_bus_was_back_does_not_show_a_latch():
    r = score(FAULTS["can_bus_off"], latched_run(k_resume=K_FAULT + 105), 0.2, dt=DT,
              k_fault=K_FAULT, t_fault=10.0, zero_bound_ms=8.0, k_resume=K_FAULT + 105,
              k_clear=K_FAULT + 100, diags=[driver_error(10.3)])
    assert not r["passed"] and "latch was not seen holding" in r["detail"]


def test_no_reset_accepted_fails():
    r = score(FAULTS["can_adapter_loss"], latched_run(), 0.2, dt=DT, k_fault=K_FAULT,
              t_fault=10.0, zero_bound_ms=8.0, k_resume=None, k_clear=K_FAULT + 100,
              diags=[driver_error(10.3, "bus down")])
    assert not r["passed"] and "never resumed" in r["detail"]


def restart_run(torque_after_k=None):
    """The controller killed at K_FAULT: the last command held 6 periods, zero after,
    to the end (or torque again from ``torque_after_k``: a new controller driving)."""
    torque = np.ones(N)
    torque[K_FAULT + 6:] = 0.0
    received = np.ones(N, bool)
    received[K_FAULT:] = False
    if torque_after_k is not None:
        torque[torque_after_k:] = 0.5
        received[torque_after_k:] = True
    traj = trajectory(err_after=8.0, torque=torque)
    traj["received"] = received
    return traj


def test_two_faults_at_once_need_each_parts_level_and_a_zero_held_to_the_end():
    fault = FAULTS["dob_stall_during_controller_restart"]
    kw = dict(dt=DT, k_fault=K_FAULT, t_fault=10.0, zero_bound_ms=6.0, allowance_ms=2.0)
    both = [diag(ERROR, 10.1, "/plant"), diag(WARN, 10.6, "/controller")]
    r = score(fault, restart_run(), 0.2, diags=both, **kw)
    assert r["passed"], r["detail"]
    # the stalled DOB says its gap once it runs again (the stall's end + 1 s), not later
    dob_after = [diag(ERROR, 10.1, "/plant"), diag(WARN, 11.9, "/dob")]
    assert score(fault, restart_run(), 0.2, diags=dob_after, **kw)["passed"]
    late = [diag(ERROR, 10.1, "/plant"), diag(WARN, 12.2, "/dob")]
    assert "dob_stall_1s's part: no WARN within 2 s" in \
        score(fault, restart_run(), 0.2, diags=late, **kw)["detail"]
    no_warn = score(fault, restart_run(), 0.2, diags=both[:1], **kw)
    assert not no_warn["passed"] and "dob_stall_1s's part: no WARN" in no_warn["detail"]
    no_error = score(fault, restart_run(), 0.2, diags=both[1:], **kw)
    assert not no_error["passed"] and "controller_kill's part: no ERROR" in no_error["detail"]
    # the new controller drove the dead one's run: the zero did not hold
    r = score(fault, restart_run(torque_after_k=K_FAULT + 1500), 0.2, diags=both, **kw)
    assert not r["passed"] and "never went to zero (and stayed)" in r["detail"]
    # ... or the bench saw a command of it (combined.inject's note)
    r = score(fault, restart_run(), 0.2, diags=both,
              notes=["the restarted controller drove the dead one's run"], **kw)
    assert not r["passed"] and "drove the dead one's run" in r["detail"]


def test_clock_jump_is_opt_in_and_scored_as_tracking_without_error():
    from sea_sim.bench.chaos.faults import default_faults
    fault = FAULTS["clock_jump"]
    assert fault.opt_in and "clock_jump" not in default_faults()
    assert set(default_faults()) == {n for n, f in FAULTS.items() if not f.opt_in}
    kw = dict(dt=DT, k_fault=K_FAULT, t_fault=10.0)
    assert score(fault, trajectory(), 0.2, **kw)["passed"]
    r = score(fault, trajectory(), 0.2, diags=[diag(OK_LEVEL, 9.0), diag(ERROR, 10.4)], **kw)
    assert not r["passed"] and "ERROR reported by /plant" in r["detail"]


OK_LEVEL = 0


# -- deflection_offset -------------------------------------------------------------------
DEFLECTION = "deflection sensor inconsistent: deflection against the motor and link " \
             "encoders +0.60 N m (mean over 20 periods; tolerance kinematic 0.5 N m)"


def deflection_offset(latch_at=K_FAULT + 3, k_sensor_fault=K_FAULT, spring=None,
                      diags=None, within=21):
    """The plant latched zero torque at ``latch_at`` (None: never), its sensor wrong
    from ``k_sensor_fault``; ``spring``: the true spring torque (default: the sine)."""
    torque = np.ones(N)
    if latch_at is not None:
        torque[latch_at:] = 0.0
    traj = trajectory(torque=torque)
    if spring is not None:
        traj["spring_torque"] = spring
    return score(FAULTS["deflection_offset"], traj, 0.2, dt=DT, k_fault=K_FAULT,
                 t_fault=10.0, k_sensor_fault=k_sensor_fault, latch_within=within,
                 envelope_nm=30.0,
                 diags=[diag(ERROR, 10.7, "/plant", DEFLECTION)] if diags is None else diags)


def test_deflection_offset_passes_when_the_plant_latches_within_its_window_and_says_so():
    r = deflection_offset()
    assert r["passed"], r["detail"]
    assert r["latched_after_periods"] == 3


def test_deflection_offset_fails_when_the_latch_comes_late_does_not_hold_or_never_comes():
    late = deflection_offset(latch_at=K_FAULT + 22)
    assert not late["passed"] and "22 periods after the first wrong state > bound 21" \
        in late["detail"]
    torque = np.ones(N)
    torque[K_FAULT + 3:K_FAULT + 500] = 0.0   # zero for a while, then torque again
    traj = trajectory(torque=torque)
    again = score(FAULTS["deflection_offset"], traj, 0.2, dt=DT, k_fault=K_FAULT,
                  t_fault=10.0, k_sensor_fault=K_FAULT, latch_within=21,
                  diags=[diag(ERROR, 10.7, "/plant", DEFLECTION)])
    assert not again["passed"] and "latched" in again["detail"]
    never = deflection_offset(latch_at=None)
    assert not never["passed"] and "not latched at zero to the end" in never["detail"]
    uninjected = deflection_offset(k_sensor_fault=None)
    assert not uninjected["passed"] and "not injected" in uninjected["detail"]


def test_deflection_offset_needs_the_plants_error_naming_it_and_the_spring_bounded():
    other = deflection_offset(diags=[diag(ERROR, 10.7, "/plant", "timing lost: ...")])
    assert not other["passed"] and "from /plant saying" in other["detail"]
    controller = deflection_offset(diags=[diag(ERROR, 10.7, "/controller", DEFLECTION)])
    assert not controller["passed"]
    late = deflection_offset(diags=[diag(ERROR, 11.2, "/plant", DEFLECTION)])
    assert not late["passed"]
    spring = 10 * np.sin(2 * np.pi * np.arange(N) * DT)
    spring[K_FAULT + 1] = 31.0   # past the envelope before the latch
    out = deflection_offset(spring=spring)
    assert not out["passed"] and "envelope" in out["detail"]
