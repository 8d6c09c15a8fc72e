"""The actuator guard driven by hand with a fixed period (no rclpy, no bus)."""
from __future__ import annotations

import math

import pytest

from sea_control.actuator_guard import ActuatorGuard, Source, Verdict
from sea_control.params import load_stack_config
from sea_control.safety import CommanderStandby, Level

DT = 0.001


def safety_with(**values):
    return load_stack_config().with_section("safety", **{
        "command_timeout_s": 0.005, "late_command": "hold", "stop_watchdog_trips": 3,
        "stop_window_s": 0.5, "spring_torque_limit_nm": 30.0, **values}).safety


@pytest.fixture
def safety():
    return safety_with()


def armed(safety, **kw) -> ActuatorGuard:
    g = ActuatorGuard(safety, DT, run_id=7, **kw)
    assert g.command(0.0, 0, 0.1, run_id=7, controller_id="ctl") is Verdict.ARMED
    return g


def test_nothing_moves_before_a_valid_answer_to_sample_0(safety):
    g = ActuatorGuard(safety, DT, run_id=7)
    assert g.period(0.0, 0).source is Source.DISARMED
    assert g.command(0.0, 3, 1.0, run_id=7, controller_id="ctl") is Verdict.UNARMED
    assert g.command(0.0, 0, 1.0, run_id=7, controller_id="ctl", valid=False) \
        is Verdict.UNARMED   # a zero answer for want of input arms nothing
    assert g.period(0.001, 0).torque_nm == 0.0
    assert g.command(0.001, 0, 1.0, run_id=7, controller_id="ctl") is Verdict.ARMED
    assert g.owner == "ctl" and g.period(0.001, 0).torque_nm == 1.0


def test_each_refusal_is_counted_under_its_own_name(safety):
    g = armed(safety)
    assert g.command(0.0, 1, math.nan, run_id=7, controller_id="ctl") is Verdict.NONFINITE
    assert g.command(0.0, 1, 0.2, (0.1, math.inf), run_id=7, controller_id="ctl") \
        is Verdict.NONFINITE
    assert g.command(0.0, 1, 0.2, run_id=8, controller_id="ctl") is Verdict.OTHER_RUN
    assert g.command(0.0, 1, 0.2, run_id=7, controller_id="ctl2") is Verdict.OTHER_WRITER
    assert g.command(0.0, 2, 0.2, run_id=7, controller_id="ctl") is Verdict.ACCEPTED
    assert g.command(0.0, 1, 0.2, run_id=7, controller_id="ctl") is Verdict.SUPERSEDED
    c = g.counts
    assert (c["nonfinite_commands"], c["other_run_commands"], c["other_writer_commands"],
            c["superseded_commands"], c["commands"]) == (2, 1, 1, 1, 2)
    assert g.other_writers == {"ctl2": 1}
    g.stop_run()
    assert g.command(0.0, 3, 0.2, run_id=7, controller_id="ctl") is Verdict.STOPPED


def test_fresh_then_held_then_the_watchdog_zero_within_the_timeout_plus_a_period(safety):
    g = armed(safety)
    assert g.period(0.000, 0).fresh
    torques = [g.period(k * DT, k) for k in range(1, 8)]
    # the newest command held until 5 ms after it was fed (plant time), then zero
    assert [p.torque_nm for p in torques] == [0.1] * 4 + [0.0] * 3
    assert [p.source for p in torques[3:5]] == [Source.LATE, Source.WATCHDOG]
    assert g.counts["watchdog_trips"] == 1 and g.counts["watchdog_periods"] == 3
    g.command(0.008, 8, 0.3, run_id=7, controller_id="ctl")
    assert g.period(0.008, 8).torque_nm == 0.3 and g.counts["watchdog_trips"] == 1


def test_a_late_command_applies_its_planned_moves():
    g = armed(safety_with(late_command="plan"))
    g.command(0.0, 1, 0.5, (0.6, 0.7), run_id=7, controller_id="ctl")
    assert [g.period(k * DT, k).torque_nm for k in (1, 2, 3, 4)] == [0.5, 0.6, 0.7, 0.7]


def test_torque_beyond_the_module_limit_is_clipped_with_its_plan(safety):
    g = armed(safety, torque_limit_nm=2.0)
    g.command(0.0, 1, 5.0, (-7.0,), run_id=7, controller_id="ctl")
    assert g.period(0.001, 1).torque_nm == 2.0 and g.counts["clamped_commands"] == 1


def test_the_envelope_latches_zero_torque_until_the_spring_is_back(safety):
    g = armed(safety)
    assert g.spring_torque(29.0) is None
    assert "envelope" in g.spring_torque(-31.0)
    g.command(0.001, 1, 0.2, run_id=7, controller_id="ctl")
    assert g.period(0.001, 1).source is Source.FAULT
    ok, why = g.reset(35.0)
    assert not ok and "not reset" in why and g.fault
    ok, why = g.reset(1.0)
    assert ok and g.fault is None
    g.command(0.002, 2, 0.2, run_id=7, controller_id="ctl")
    assert g.period(0.002, 2).torque_nm == 0.2


def test_a_pulsing_torque_latches_the_starvation_stop(safety):
    g = armed(safety)
    k = 0
    while g.fault is None and k < 400:
        # a command every 8 periods: the 5 ms watchdog trips once each time
        if k % 8 == 0:
            g.command(k * DT, k, 0.1, run_id=7, controller_id="ctl")
        g.period(k * DT, k)
        k += 1
    # the third trip latches the stop: a fault period, the two before watchdog periods
    assert g.fault and "starved" in g.fault and g.starved.trips == 3
    assert g.counts["watchdog_trips"] == 2
    g.command(k * DT, k, 0.1, run_id=7, controller_id="ctl")
    assert g.period(k * DT, k).source is Source.FAULT


def test_a_fault_found_while_another_is_latched_is_reported_beside_it_and_reset_with_it(safety):
    """A bus-off while the starvation stop holds zero torque is not swallowed: it is
    counted and named (``latest``, the ERROR's text, ``faults``), and the one reset
    clears both; a repeat, and more than MAX_ALSO others, add nothing."""
    from sea_control.actuator_guard import MAX_ALSO
    g = armed(safety)
    assert g.latch("starved: pulsing") and g.latest == "starved: pulsing"
    assert not g.latch("bus-off: the CAN controller left the bus")
    assert g.fault == "starved: pulsing" and g.latest.startswith("bus-off")
    assert g.counts["faults_latched"] == 2
    assert not g.latch("bus-off: the CAN controller left the bus")   # a repeat
    assert not g.latch("starved: pulsing")
    assert g.counts["faults_latched"] == 2
    level, text = g.health({})[0]
    assert level == Level.ERROR and "starved" in text and "also bus-off" in text
    assert "bus-off: the CAN controller left the bus (while latched)" in g.faults()
    for i in range(2 * MAX_ALSO):
        g.latch(f"other {i}")
    assert len(g.also) == MAX_ALSO
    g.command(0.001, 1, 0.2, run_id=7, controller_id="ctl")
    assert g.period(0.001, 1).source is Source.FAULT
    ok, why = g.reset(0.0)
    assert ok and "starved" in why and "bus-off" in why
    assert g.fault is None and g.also == []
    g.command(0.002, 2, 0.2, run_id=7, controller_id="ctl")
    assert g.period(0.002, 2).torque_nm == 0.2


def test_a_new_run_starts_disarmed_and_drops_the_old_runs_commands(safety):
    g = armed(safety)
    g.start_run(9)
    assert not g.armed and g.period(0.0, 0).source is Source.DISARMED
    assert g.command(0.0, 0, 0.1, run_id=7, controller_id="ctl") is Verdict.OTHER_RUN
    assert g.command(0.0, 0, 0.1, run_id=9, controller_id="other") is Verdict.ARMED
    assert g.owner == "other"


def test_health_names_the_fault_the_trip_and_the_other_writer(safety):
    g = armed(safety)
    before = dict(g.counts)
    g.command(0.0, 1, 0.1, run_id=7, controller_id="intruder")
    for k in range(1, 10):
        g.period(k * DT, k)
    levels = g.health(g.since(before))
    assert levels[0][0] == Level.ERROR
    text = " ".join(m for _, m in levels)
    assert "command watchdog" in text and "intruder" in text
    assert ActuatorGuard(safety, DT).health({})[0] == (Level.WARN,
                                                        "stopped: zero torque, disabled")


def test_a_standing_by_controller_takes_over_only_a_new_run_and_from_its_sample_0(safety):
    """The first controller dies: its run stays its own (the watchdog's zero torque,
    nobody else's commands); a new run is armed by the one left, not by whichever
    controller answers first while the first is still there."""
    g = armed(safety)                                   # "ctl" drives run 7
    second = CommanderStandby("ctl2")
    alive = {"ctl", "ctl2"}

    def sole():
        return alive == {"ctl2"}

    torques = []
    for k in range(1, 20):
        if k < 5:
            g.command(k * DT, k, 0.1, run_id=7, controller_id="ctl")
        if k == 5:
            alive.discard("ctl")                        # killed: silent from here on
        # each state names the guard's owner; the second answers only if it drives
        if second.drives(7, g.owner or "", sole):
            g.command(k * DT, k, 0.5, run_id=7, controller_id="ctl2")
        torques.append(g.period(k * DT, k).torque_nm)
    assert g.owner == "ctl" and second.standing_by
    assert g.counts["other_writer_commands"] == 0       # the second sent nothing
    assert 0.5 not in torques and torques[-1] == 0.0    # held, then the watchdog's zero

    alive.add("ctl")                                    # a new run while both are there
    g.start_run(9)
    assert not second.drives(9, g.owner or "", sole)   # "ctl" re-arms it
    assert g.command(0.020, 0, 0.1, run_id=9, controller_id="ctl") is Verdict.ARMED
    assert not second.drives(9, g.owner or "", sole)

    alive.discard("ctl")                                # gone for good; a new run
    g.start_run(11)
    assert g.period(0.030, 0).torque_nm == 0.0          # disarmed until sample 0 answered
    assert second.drives(11, g.owner or "", sole)
    assert g.command(0.031, 3, 0.5, run_id=11, controller_id="ctl2") is Verdict.UNARMED
    assert g.command(0.031, 0, 0.5, run_id=11, controller_id="ctl2") is Verdict.ARMED
    assert second.drives(11, g.owner or "", sole) and g.owner == "ctl2"
