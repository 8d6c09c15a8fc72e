"""The safety rules (sea_control.safety) driven by hand with a fixed period."""
import pytest

from sea_control.safety import (ArmingGate, CommanderStandby, CommandWatchdog,
                                DegradeSupervisor,
                                StarvationStop, InputAge, Level, OnTimeMonitor, RunEpoch,
                                SingleWriter, TorqueEnvelope, missed_periods_for, new_run_id,
                                without_dob, writer_identity)

DT = 0.001


def test_watchdog_zeroes_within_timeout_plus_one_period_in_plant_time():
    wd = CommandWatchdog(0.005, DT)
    assert wd.expired(0.0, 0)  # never fed: no torque
    wd.feed(0.0, 10)  # the command for period 10
    # the plant holds it while the periods after it are within the timeout ...
    held = [k for k in range(11, 30) if not wd.expired(0.0, k)]
    assert held == [11, 12, 13, 14]
    # ... and zero torque starts 5 periods (= the timeout) after the command's period
    assert wd.expired(0.0, 15) and wd.trips == 1
    wd.expired(0.0, 16)
    assert wd.trips == 1  # one trip per outage
    wd.feed(0.0, 20)
    assert not wd.expired(0.0, 21) and not wd.tripped


def test_watchdog_zeroes_in_wall_time_when_the_plant_clock_stalls():
    wd = CommandWatchdog(0.005, DT)
    wd.feed(1.000, 10)
    assert not wd.expired(1.004, 11)
    assert wd.expired(1.005, 11)  # same period in plant time, but 5 ms of wall time


def test_arming_gate_adopts_the_writer_that_answered_sample_0():
    gate = ArmingGate()
    assert not gate.offer(3, True, "/a#1")       # not an answer to sample 0
    assert not gate.offer(0, False, "/a#1")      # a zero-torque (invalid) answer
    assert gate.offer(0, True, "/a#1") and gate.armed
    assert not gate.offer(0, True, "/b#2")       # armed once
    assert gate.writer.accept("/a#1")
    assert not gate.writer.accept("/b#2") and not gate.writer.accept("/b#2")
    assert gate.writer.others == {"/b#2": 2}
    gate.disarm()
    assert gate.writer.owner is None and gate.writer.accept("/b#2")


def test_single_writer_accepts_anyone_before_an_owner_is_chosen():
    w = SingleWriter()
    assert w.accept("/x#1") and w.accept("/y#2") and w.others == {}


def test_a_controller_stands_by_while_its_states_name_another():
    asked = []

    def sole(answer):
        return lambda: asked.append(answer) or answer

    me = CommanderStandby("/controller2#b")
    assert me.drives(7, "", sole(False))                  # arming: anyone may answer
    assert not me.standing_by and me.health() is None
    assert not me.drives(7, "/controller#a", sole(True))  # the actuator follows another
    assert me.standing_by and me.followed == "/controller#a"
    level, text = me.health()
    assert level == Level.ERROR and "/controller#a" in text and "standing by" in text
    assert not me.drives(7, "", sole(True))               # that run closed: still standing by
    assert asked == []
    assert not me.drives(9, "", sole(False))              # a new run, the other still there
    level, text = me.health()
    assert level == Level.ERROR and "00000009, not armed yet" in text, text
    assert me.drives(9, "", sole(True))                   # ... and gone: it answers
    assert asked == [False, True] and not me.standing_by
    assert me.drives(9, "/controller2#b", sole(False))    # armed with it
    assert not me.drives(11, "/controller#a", sole(True)) # a later run armed by another


def test_run_epoch_follows_a_restart_and_drops_the_old_run():
    e = RunEpoch()
    assert e.classify(11) == "new" and e.classify(11) == "same"
    assert e.classify(22) == "new" and e.changes == 1
    assert e.classify(11) == "stale" and e.stale == 1  # a late message of the dead plant
    assert e.matches(22) and e.matches(0) and not e.matches(11)


def test_a_run_epoch_with_a_hold_follows_one_plant():
    """Real time: another run is taken only once the followed one is silent for the
    hold (a restart); while it is live, the other run's states are refused."""
    e = RunEpoch(hold_s=0.005)
    assert e.classify(11, 0.0) == "new"
    assert e.classify(11, 0.001) == "same"
    assert e.classify(22, 0.002) == "other" and e.run_id == 11   # a second plant
    assert e.classify(11, 0.003) == "same"
    assert e.classify(22, 0.0079) == "other" and e.others == {22: 2}
    assert e.classify(22, 0.008) == "pending" and e.run_id == 11  # 11 silent for 5 ms
    assert e.classify(22, 0.0129) == "pending"                    # 22 seen for < 5 ms
    assert e.classify(22, 0.013) == "new" and e.run_id == 22      # ... and it lasted
    assert e.classify(11, 0.014) == "stale"
    assert e.others == {22: 2}                                    # pending is no refusal
    assert RunEpoch().classify(11, 0.0) == "new"                  # no hold: at once


def test_a_held_up_follower_keeps_its_run_through_the_burst_of_queued_states():
    """A follower held up for longer than the hold takes the states queued meanwhile
    at once: another run's first, the followed plant's right behind it. The other
    run is not taken on that silence, which was the follower's own."""
    e = RunEpoch(hold_s=0.005)
    assert e.classify(11, 0.0) == "new"
    assert all(e.classify(11, k * 1e-3) == "same" for k in range(1, 100))
    # held up from 0.0995 to 0.107; queued: 22's state 0 (resent), then 11's states
    assert e.classify(22, 0.1070) == "pending"
    for t in (0.1071, 0.1072, 0.1073):
        assert e.classify(11, t) == "same"
    assert all(e.classify(11, k * 1e-3) == "same" for k in range(108, 127))
    assert e.classify(22, 0.1271) == "other" and e.run_id == 11   # its next resend
    # a plant that stops: the other run is taken at its first state 5 ms after its
    # first one, the restarted plant's resends every 20 ms: at the second
    assert e.classify(22, 0.150) == "pending" and e.classify(22, 0.170) == "new"


def test_refused_states_of_another_run_are_an_error_naming_both_runs():
    e = RunEpoch(hold_s=0.005)
    e.classify(0x11, 0.0)
    assert e.refused(0) is None
    e.classify(0x22, 0.001)
    level, text = e.refused(1)
    assert level == Level.ERROR and "00000022" in text and "following run 00000011" in text


def test_new_run_ids_are_nonzero_and_differ():
    ids = {new_run_id() for _ in range(100)}
    assert len(ids) == 100 and 0 not in ids and max(ids) < 2**32


def test_writer_identity_differs_between_instances_of_one_name():
    a, b = writer_identity("/controller"), writer_identity("/controller")
    assert a != b and a.startswith("/controller#")


@pytest.mark.parametrize("max_age_s, ok_ages", [(0.0, [0]), (0.003, [0, 1, 2, 3])])
def test_input_age(max_age_s, ok_ages):
    age = InputAge(max_age_s, DT)
    assert [a for a in range(6) if age.fresh(100 - a, 100)] == ok_ages
    assert not age.fresh(-1, 0)       # nothing received yet
    assert not age.fresh(101, 100)    # from the future: another run


def test_on_time_monitor_loses_and_regains_with_a_window_of_hysteresis():
    m = OnTimeMonitor(10, 0.8)
    for _ in range(10):
        assert not m.update(True)
    assert not m.update(False) and not m.update(False)  # 8 of 10: at the bound
    assert m.update(False) and m.losses == 1            # 7 of 10: lost
    for i in range(9):
        assert m.update(True), i  # the share is back, but not for a whole window yet
    assert not m.update(True)
    assert m.losses == 1


def test_on_time_monitor_reports_on_its_own_periods_now():
    """ERROR only while the share of its window is below the bound: lost but with
    the window on time again (recovering) it is a WARN, never an ERROR at 1.00."""
    m = OnTimeMonitor(10, 0.8, recover=25)
    for _ in range(10):
        m.update(True)
    assert m.health() is None
    for _ in range(3):
        m.update(False)
    level, text = m.health()
    assert level == Level.ERROR and "0.70 < 0.8" in text
    for _ in range(10):
        m.update(True)
    assert m.lost and m.share == 1.0
    level, text = m.health()
    assert level == Level.WARN and "recovering" in text and "1.00" in text
    for _ in range(15):
        m.update(True)
    assert not m.lost and m.health() is None


def test_on_time_monitor_takes_the_requested_law_back_only_after_recover_periods():
    m = OnTimeMonitor(10, 0.8, recover=25)
    for _ in range(10):
        m.update(True)
    for _ in range(3):
        m.update(False)
    assert m.lost
    for i in range(24):
        assert m.update(True), i   # a good window is not enough: 25 in a row
    assert not m.update(True)
    m.update(False)
    m.update(False)
    m.update(False)
    assert m.lost and m.losses == 2
    for _ in range(20):
        m.update(True)
    m.update(False)                 # one late period restarts the count
    assert all(m.update(True) for _ in range(24)) and not m.update(True)


def test_starvation_stop_counts_watchdog_trips_in_its_window_and_latches_until_reset():
    f = StarvationStop(20, 3)
    pulses = [True, True, False, False] * 2          # two trips in 8 periods
    assert not any(f.update(x) for x in pulses)
    assert not any(f.update(False) for _ in range(50))   # one long stall: no new trip
    assert not any(f.update(True) for _ in range(30))    # the two trips left the window
    assert f.trips == 0
    for x in [True, False] * 2:
        assert not f.update(x)
    assert f.update(True) is False and f.update(False) and f.trips == 3
    assert "tripped 3x within 20 periods" in f.fault
    assert all(f.update(True) for _ in range(40))        # latched: live again is not enough
    f.reset()
    assert f.fault is None and f.trips == 0
    never = StarvationStop(20, 0)
    assert not any(never.update(k % 2 == 0) for k in range(200))


def test_missed_periods_for_rounds_up_to_whole_periods():
    assert missed_periods_for(0.005, DT) == 5
    assert missed_periods_for(0.0045, DT) == 5
    assert missed_periods_for(0.0001, DT) == 1


def test_torque_envelope_latches_until_reset_inside():
    env = TorqueEnvelope(30.0)
    assert env.check(29.9) is None and env.check(-30.0) is None
    assert "31.00" in env.check(31.0)
    assert env.check(0.0) is not None  # latched
    assert not env.reset(40.0) and env.reset(1.0) and env.check(1.0) is None
    assert env.check(float("nan")) is not None  # a non-finite measurement is a fault


def test_without_dob():
    assert [without_dob(m) for m in ("mpc_dob", "ff_pid_dob", "pid_dob", "mpc", "ff_pid")] \
        == ["mpc", "ff_pid", "pid", "mpc", "ff_pid"]


def supervisor(take_back=3):
    return DegradeSupervisor(InputAge(0.002, DT), OnTimeMonitor(10, 0.8), "ff_pid",
                             take_back_samples=take_back)


def test_stale_estimate_drops_the_dob_and_takes_it_back_after_a_fresh_run():
    sup = supervisor()
    h = sup.decide("mpc_dob", True, 100, 99, True, True)
    assert (h.mode, h.level) == ("mpc_dob", Level.OK)
    h = sup.decide("mpc_dob", True, 101, 98, True, True)  # 3 samples old > 2
    assert (h.mode, h.level) == ("mpc", Level.WARN) and sup.estimate_dropouts == 1
    modes = [sup.decide("mpc_dob", True, k, k - 1, True, True).mode for k in range(102, 106)]
    assert modes == ["mpc", "mpc", "mpc_dob", "mpc_dob"]  # back after 3 fresh in a row
    assert sup.decide("ff_pid_dob", True, 106, 106, False, True).mode == "ff_pid"  # invalid


def test_a_resent_state_counts_once_towards_taking_the_dob_back():
    """While the plant arms it resends state 0, and the DOB answers each with its
    estimate for 0: counted per call, 17 resends took the DOB back 3 samples into
    the first square edge, and the spring reached 30 N m (robot layout, real time)."""
    sup = supervisor(take_back=5)
    assert sup.decide("mpc_dob", True, 0, -1, True, None).mode == "mpc"  # nothing yet
    for _ in range(20):
        assert sup.decide("mpc_dob", True, 0, 0, True, None).mode == "mpc"
    modes = [sup.decide("mpc_dob", True, k, k, True, True).mode for k in range(1, 7)]
    assert modes == ["mpc"] * 3 + ["mpc_dob"] * 3  # samples 0..4 fresh: back at 4


def test_lost_timing_runs_the_fallback_at_error_and_recovers():
    sup = supervisor()
    for k in range(10):
        sup.decide("mpc_dob", True, k, k, True, True)
    levels = [sup.decide("mpc_dob", True, k, k, True, False) for k in range(10, 13)]
    assert [h.mode for h in levels] == ["mpc_dob", "mpc_dob", "ff_pid"]
    assert levels[-1].level == Level.ERROR
    for k in range(13, 23):
        h = sup.decide("mpc_dob", True, k, k, True, True)
    assert (h.mode, h.level) == ("mpc_dob", Level.OK)


def test_states_never_answered_count_as_late_periods():
    """A controller answering one state in five, each on time: judged per answer its
    timing looked perfect; per period (the four missed count) it is lost within the
    window."""
    sup = supervisor()
    for k in range(10):
        sup.decide("mpc_dob", True, k, k, True, True)
    modes = [sup.decide("mpc_dob", True, k, k, True, True, missed=4).mode
             for k in range(15, 40, 5)]
    assert modes[0] == "ff_pid" and sup.on_time.losses == 1


def test_supervisor_from_params_takes_every_value_from_the_safety_section(cfg):
    s, dt = cfg.safety, cfg.sample_time_s
    sup = DegradeSupervisor.from_params(s, dt)
    assert sup.on_time.window == round(s.timing_window_s / dt)
    assert sup.on_time.recover == round(s.timing_recover_s / dt)
    assert sup.on_time.min_share == s.min_fresh_share
    assert sup.fallback_mode == s.timing_fallback_mode
    assert sup.estimate_age.max_age_samples == round(s.estimate_max_age_s / dt)


def test_fallback_mode_with_dob_loses_it_when_the_estimate_is_stale():
    sup = DegradeSupervisor(InputAge(0.0, DT), OnTimeMonitor(1, 1.0), "ff_pid_dob")
    h = sup.decide("mpc", False, 5, 3, True, False)
    assert (h.mode, h.level) == ("ff_pid", Level.ERROR)


def test_the_without_dob_fallback_keeps_the_requested_law():
    sup = DegradeSupervisor(InputAge(0.0, DT), OnTimeMonitor(1, 1.0), "without_dob")
    assert sup.decide("ff_pid_dob", True, 5, 5, True, False).mode == "ff_pid"
    assert sup.decide("mpc", False, 6, 6, True, False).mode == "mpc"


def test_zero_torque_answers_are_not_valid_answers():
    from sea_control.force_controller import SolverStatus
    from sea_control.safety import is_valid_answer
    assert [s.name for s in SolverStatus if not is_valid_answer(s)] == \
        ["STALE_STATE", "INVALID_INPUT"]
