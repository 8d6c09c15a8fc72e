"""CAN driver core + simulated module (sea_control.can.driver, sea_sim.sim.can_module).

In one process over python-can ``virtual`` on a simulated clock (deterministic:
a virtual bus delivers synchronously, so ``poll(0)`` sees every answer), across
two processes over ``udp_multicast`` on loopback, and over SocketCAN on vcan0
where it exists (skipped otherwise; SEA_REQUIRE_VCAN=1 turns the skip into a
failure, for hardware CI).
"""
import dataclasses
import errno
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from sea_control.can import bus as can_bus
from sea_control.can.bus import open_bus, socketcan_available
from sea_control.can.codec import (CommandFrame, FrameKind, KinematicsFrame, SeaCodec,
                                   StatusFrame)
from sea_control.can.config import load_can_config
from sea_control.can.driver import BusState, CanDriver, StateStatus
from sea_control.params import ConfigError
from sea_sim.sim.can_lockstep import CanPort, SimClock, virtual_pair
from sea_sim.sim.inprocess import InProcessPort, run_closed_loop
from sea_sim.sim.can_module import FaultInjection, SimulatedModule
from sea_sim.sim.inprocess import simulate
from sea_sim.sim.plant import SeaPlant

ROOT = Path(__file__).resolve().parents[2]  # the repository
DT = 0.001


@pytest.fixture(scope="module")
def params():
    return load_can_config()


class Rig:
    """Driver + module on one virtual channel, stepped one period at a time."""

    def __init__(self, cfg, params=None, faults=FaultInjection(), **module_kwargs):
        self.driver, self.module, self.clock = virtual_pair(cfg, params=params, faults=faults,
                                                            **module_kwargs)
        self.spy = can.Bus(interface="virtual", channel=self.driver.params.channel,
                           ignore_config=True)   # sees every frame on the bus
        self.codec = self.driver.codec
        self.k = 0
        self.records = []
        self.module.boot()
        self.records += self.driver.poll(0.0)
        self.last = self.records[-1]

    def step(self, torque=None, n=1):
        """n periods; with ``torque`` the controller commands it each period."""
        out = []
        for _ in range(n):
            self.k += 1
            self.clock.t = self.k * DT
            if torque is not None:
                self.driver.command(self.last.seq, torque)
            self.driver.tick()
            self.module.process_pending()
            got = self.driver.poll(0.0)
            if got:
                self.last = got[-1]
            out += got
        self.records += out
        return out

    def sent_commands(self):
        frames = []
        while (msg := self.spy.recv(0.0)) is not None:
            frame = self.codec.decode(msg)
            if isinstance(frame, CommandFrame):
                frames.append(frame)
        return frames

    def close(self):
        self.driver.close()
        self.module.bus.shutdown()
        self.spy.shutdown()


@pytest.fixture
def rig(cfg):
    made = []

    def make(**kwargs):
        made.append(Rig(cfg, **kwargs))
        return made[-1]
    yield make
    for r in made:
        r.close()


# -- closed loop: the paper modes through the bus -------------------------------------------

@pytest.mark.parametrize("mode", ["mpc", "mpc_dob", "ff_pid_dob"])
def test_port_loop_reproduces_simulate_exactly(cfg, scenario, mode):
    sc = dataclasses.replace(scenario("4"), duration_s=0.3)
    ref = simulate(cfg, sc, mode)
    ours = run_closed_loop(cfg, sc, mode, InProcessPort(cfg, sc))
    np.testing.assert_array_equal(ours.spring_torque, ref.spring_torque)
    np.testing.assert_array_equal(ours.motor_torque, ref.motor_torque)


@pytest.mark.parametrize("mode", ["mpc", "mpc_dob", "ff_pid_dob"])
def test_lockstep_over_the_bus_scores_within_5_percent(cfg, scenario, params, mode):
    sc = dataclasses.replace(scenario("4"), duration_s=2.0)  # sine reference + disturbances
    ref = simulate(cfg, sc, mode)
    driver, module, clock = virtual_pair(cfg, sc, params)
    try:
        port = CanPort(driver, module, clock, cfg.sample_time_s)
        bus = run_closed_loop(cfg, sc, mode, port)
    finally:
        driver.close()
        module.bus.shutdown()
    ratio = bus.rms_error / ref.rms_error
    assert abs(ratio - 1.0) < 0.05, (bus.rms_error, ref.rms_error)
    # what is left is the DBC's quantisation (5e-5 N m of spring torque per bit):
    # far inside the bar, and it would show if the scaling got coarser
    assert abs(ratio - 1.0) < 1e-3
    assert np.max(np.abs(bus.spring_torque - ref.spring_torque)) < 0.01
    seqs = [r.seq for r in port.records]
    assert seqs == list(range(len(seqs))) and all(r.valid for r in port.records)
    assert driver.stats.counter_errors == driver.stats.malformed_frames == 0


# -- watchdog, commands --------------------------------------------------------------------

def test_watchdog_zeroes_and_disables_then_a_fresh_command_reenables(rig, cfg):
    r = rig()
    r.step(torque=0.05, n=5)
    assert r.driver.enabled and r.module.plant.applied_torque == pytest.approx(0.05)
    r.sent_commands()
    # safety.command_timeout_s, the plant node's rule (sea_control.safety): zero
    # torque from at most the timeout plus one period after the last command
    timeout_periods = int(round(cfg.safety.command_timeout_s / DT))
    r.step(n=timeout_periods - 1)      # within the timeout: the last torque is held
    held = r.sent_commands()
    assert [f.enable for f in held] == [True] * (timeout_periods - 1)
    assert all(f.motor_torque_nm == pytest.approx(0.05) for f in held)
    assert r.driver.guard.counts["held_commands"] == timeout_periods - 1
    assert not r.last.status & StateStatus.STALE_COMMAND
    got = r.step(n=3)                  # from the timeout on: zero torque, disabled, flagged
    frames = r.sent_commands()
    assert [(f.enable, f.motor_torque_nm) for f in frames] == [(False, 0.0)] * 3
    assert r.module.plant.applied_torque == 0.0
    assert all(rec.status & StateStatus.STALE_COMMAND for rec in got)
    assert all(rec.valid for rec in got)  # the measurement itself is fine
    assert r.driver.guard.counts["watchdog_trips"] == 1 and not r.driver.enabled
    d = r.driver.diagnostics()
    assert d.level == 2 and "watchdog" in d.message
    r.step(torque=0.02)
    frame = r.sent_commands()[-1]
    assert frame.enable and frame.motor_torque_nm == pytest.approx(0.02)
    assert r.driver.enabled and not r.last.status & StateStatus.STALE_COMMAND


def test_the_level_so_far_is_read_without_closing_the_window(rig, cfg):
    """CanDriver.level_now: the node's look between reports (its level watch) sees a
    watchdog trip as ERROR at once, and the 1 s report after it still has the trip."""
    r = rig()
    r.step(torque=0.05, n=5)
    r.driver.diagnostics()                         # a report closes the window
    assert r.driver.level_now() == 0
    r.step(n=int(round(cfg.safety.command_timeout_s / DT)) + 2)
    assert r.driver.level_now() == 2
    assert r.driver.level_now() == 2               # read only
    d = r.driver.diagnostics()
    assert d.level == 2 and "watchdog" in d.message


def test_watchdog_counts_samples_too(rig, cfg):
    """Plant time: when samples come back to back (a module catching up), the
    watchdog trips on the samples answered without a command even though little
    wall time passed."""
    r = rig()
    r.step(torque=0.05, n=3)
    r.sent_commands()
    periods = int(round(cfg.safety.command_timeout_s / DT))
    t = r.clock.t
    for _ in range(periods + 1):   # samples advance, the clock does not
        r.driver.tick()
        r.module.process_pending()
        r.last = r.driver.poll(0.0)[-1]
    assert r.clock.t == t
    frames = r.sent_commands()
    assert frames[-1].enable is False and frames[-1].motor_torque_nm == 0.0
    assert [f.enable for f in frames[:periods - 1]] == [True] * (periods - 1)
    assert r.driver.guard.counts["watchdog_trips"] == 1


def test_non_finite_commands_are_refused_and_never_sent(rig):
    r = rig()
    for bad in (math.nan, math.inf, -math.inf, "x", None):
        assert r.driver.command(0, bad) is False
    r.step(n=2)
    assert r.driver.guard.counts["nonfinite_commands"] == 5
    frames = r.sent_commands()
    assert frames and all(math.isfinite(f.motor_torque_nm) and not f.enable for f in frames)


def test_commands_beyond_the_torque_limit_are_clipped(rig, params):
    r = rig()
    r.step(torque=1e3)
    assert r.sent_commands()[-1].motor_torque_nm == pytest.approx(params.torque_limit_nm)
    assert r.driver.guard.counts["clamped_commands"] == 1


def test_answered_command_seq_follows_the_controller(rig):
    r = rig()
    got = r.step(torque=0.01, n=5)
    # state k+1 answers the command that answered state k
    assert [g.answered_command_seq for g in got] == [g.seq - 1 for g in got]
    assert [g.applied_motor_torque for g in got] == pytest.approx([0.01] * 5)


class ScriptedBus(can.BusABC):
    """Delivers scripted frames; one marked "later" only to a caller that waits."""

    def __init__(self, script):
        self.script, self.sent = list(script), []
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        if not self.script or (self.script[0][0] == "later" and not timeout):
            return None, True
        return self.script.pop(0)[1], True


def test_poll_waits_for_the_answer_to_the_newest_command(cfg, params):
    codec = SeaCodec(1)

    def answer(echo, alive):
        return [codec.encode(KinematicsFrame(0.0, 0.0, 0.0, alive)),
                codec.encode(StatusFrame(0.0, 0.0, echo, True, False, False, False, alive,
                                         False))]
    late, newest = answer(0, 0), answer(1, 1)   # to command frames 0 and 1
    bus = ScriptedBus([("now", m) for m in late] + [("later", m) for m in newest])
    driver = CanDriver(bus, codec, params, cfg.plant.spring_stiffness, cfg.plant.gear_ratio,
                       clock=SimClock(), safety=cfg.safety, period_s=cfg.sample_time_s)
    assert driver.command(0, 0.0)   # armed (else every record is state 0)
    driver.tick()
    driver.tick()          # frame 1 goes out before frame 0 was answered
    got = driver.poll(0.01)
    # one late answer must not make every later period one behind: poll goes on
    # to the newest answer instead of returning with the late one
    assert [r.seq for r in got] == [0, 1]
    assert driver.poll(0.0) == []


# -- runs, arming, one writer (sea_control.safety) -------------------------------------------

def test_records_carry_the_run_id_and_state_0_repeats_until_armed(rig):
    r = rig()
    run = r.driver.run_id
    assert run != 0 and r.last.run_id == run
    got = r.step(n=3)                          # no controller yet
    assert [g.seq for g in got] == [0, 0, 0]   # state 0 resent with the newest data
    assert all(g.status & StateStatus.STALE_COMMAND and g.run_id == run for g in got)
    assert {g.controller_id for g in got} == {""}   # following nobody yet
    assert not r.driver.armed
    assert r.driver.command(1, 0.1) is False             # answers no state 0: no arming
    assert r.driver.command(0, 0.1, valid=False) is False  # an invalid answer neither
    assert r.driver.guard.counts["unarmed_commands"] == 2
    assert all(not f.enable for f in r.sent_commands())
    assert r.driver.command(0, 0.01, run_id=run, controller_id="ctl") is True
    assert r.driver.armed and r.driver.gate.writer.owner == "ctl"
    r.driver.tick()
    r.module.process_pending()
    first = r.driver.poll(0.0)
    assert [g.seq for g in first] == [1] and r.sent_commands()[-1].enable
    assert first[0].controller_id == "ctl"         # the states name who drives


def test_commands_of_another_run_are_dropped_and_a_new_run_starts_over(rig):
    r = rig()
    old = r.driver.run_id
    assert r.driver.command(0, 0.0, run_id=old, controller_id="ctl")
    r.step(n=5)
    assert r.driver.command(0, 0.0, run_id=0) is False        # no run: refused too
    assert r.driver.command(6, 0.0, run_id=old + 1) is False
    assert r.driver.guard.counts["other_run_commands"] == 2
    new = r.driver.start_run()
    assert new != old and not r.driver.armed
    got = r.step(n=2)
    assert [(g.seq, g.run_id, g.controller_id) for g in got] == [(0, new, "")] * 2
    assert r.driver.command(6, 0.01, run_id=old, controller_id="ctl") is False
    # another controller may arm the new run (the old owner was released)
    assert r.driver.command(0, 0.01, run_id=new, controller_id="ctl2")
    assert r.driver.gate.writer.owner == "ctl2"


def test_answers_to_the_last_run_read_stale_in_the_next_run(rig):
    # the race CI hit: a run's last answers (to frames the driver sent but did not
    # poll for before it stopped) arrive after the next run started; they report
    # the old run's torque and must not read as answers to the new run's commands
    r = rig()
    r.step(torque=0.05, n=5)
    r.driver.command(r.last.seq, 0.05)
    r.driver.tick()
    r.module.process_pending()                 # answered, not polled
    unanswered = r.driver.stats.unanswered_echo
    r.driver.stop_run()
    new = r.driver.start_run()
    late = r.driver.poll(0.0)
    assert late[0].applied_motor_torque == pytest.approx(0.05, abs=1e-3)
    assert all(g.run_id == new and g.seq == 0 and g.answered_command_seq == 0
               and g.status & StateStatus.STALE_COMMAND for g in late)
    assert r.driver.stats.unanswered_echo == unanswered + 1


def test_stop_run_sends_zero_frames_and_drops_commands(rig):
    r = rig()
    r.step(torque=0.05, n=5)
    r.sent_commands()
    assert r.driver.stop_run() == 3
    frames = r.sent_commands()
    assert [(f.enable, f.motor_torque_nm) for f in frames] == [(False, 0.0)] * 3
    r.module.process_pending()
    assert r.module.plant.applied_torque == 0.0
    assert r.driver.command(r.last.seq, 0.05) is False
    assert r.driver.guard.counts["stopped_commands"] == 1
    d = r.driver.diagnostics()
    assert d.level == 1 and "stopped" in d.message


def test_shutdown_leaves_the_module_disabled_at_zero_torque(rig):
    """The stop that ends the driver (cleanup, shutdown, a stop signal) disables the
    module whether or not a run is open; after a deactivate's stop it adds nothing."""
    r = rig()
    r.step(torque=0.05, n=5)
    assert r.module._enabled and r.module.plant.applied_torque != 0.0
    r.sent_commands()
    assert r.driver.shutdown() == 3
    assert [(f.enable, f.motor_torque_nm) for f in r.sent_commands()] == [(False, 0.0)] * 3
    r.module.process_pending()
    assert not r.module._enabled and r.module.plant.applied_torque == 0.0
    again = rig()
    again.step(torque=0.05, n=2)
    again.driver.stop_run()
    again.sent_commands()
    assert again.driver.shutdown() == 0 and again.sent_commands() == []


def test_a_second_writer_is_ignored_and_reported_at_error(rig):
    r = rig()
    assert r.driver.command(0, 0.01, controller_id="/controller#1")
    r.step(n=2)
    r.driver.diagnostics()
    assert r.driver.command(r.last.seq, 0.5, controller_id="/controller#2") is False
    r.step(n=1)
    assert r.sent_commands()[-1].motor_torque_nm == pytest.approx(0.01)  # still the owner's
    d = r.driver.diagnostics()
    assert d.level == 2 and "/controller#2" in d.message and "other writers" in d.message
    assert r.driver.guard.counts["other_writer_commands"] == 1
    assert d.values["following"] == "/controller#1"


# -- diagnostics levels, by hand on the simulated clock -----------------------------------------

def _settled(r, periods=20):
    """Armed and running cleanly; the diagnostics window starts now."""
    r.step(torque=0.0, n=periods)
    r.driver.diagnostics()


def test_diagnostics_ok_only_when_every_input_is_fresh(rig):
    r = rig()
    assert r.driver.diagnostics().level == 1      # not armed yet: WARN
    _settled(r)
    r.step(torque=0.01, n=100)
    d = r.driver.diagnostics()
    assert (d.level, d.message) == (0, "armed, enabled")
    assert d.values["run_id"] == f"{r.driver.run_id:08x}" and d.values["armed"] is True


@pytest.mark.parametrize("every, level", [(10, 1), (25, 0)])
def test_held_commands_above_the_late_share_warn(rig, cfg, every, level):
    """safety.degraded_late_share (5 %): a command missing every 10th period is
    WARN, every 25th (4 %) is not."""
    r = rig()
    _settled(r)
    for k in range(200):
        r.step(torque=None if k % every == every - 1 else 0.01)
    d = r.driver.diagnostics()
    assert d.level == level, d.message
    assert float(d.values["late_share"]) == pytest.approx(1 / every, abs=0.01)
    if level:
        assert "late or held" in d.message


def test_rejected_commands_warn(rig):
    r = rig()
    _settled(r)
    r.driver.command(r.last.seq, math.nan)
    r.step(torque=0.0, n=5)
    d = r.driver.diagnostics()
    assert d.level == 1 and "rejected" in d.message
    r.step(torque=0.0, n=5)
    r.driver.command(r.last.seq, 0.0, run_id=r.driver.run_id ^ 1)
    d = r.driver.diagnostics()
    assert d.level == 1 and "1 commands rejected" in d.message
    r.step(torque=0.0, n=5)
    assert r.driver.diagnostics().level == 0     # clean window again


def test_a_module_answering_30_ms_late_warns(rig):
    r = rig(faults=FaultInjection(delay_s=0.030))
    r.step(torque=0.0, n=60)       # past the start-up gap (module lost, ERROR)
    assert not r.driver.module_lost
    r.driver.diagnostics()
    r.step(torque=0.0, n=100)
    d = r.driver.diagnostics()
    assert d.level == 1, d.message
    assert "answers later than the period's wait" in d.message
    assert "ms late (p99" in d.message   # measured modulo 16 periods: 14 ms here
    assert float(d.values["answer_delay_p99_ms"]) > r.driver.params.max_delay_s * 1e3


def test_losing_5_percent_of_samples_warns(rig):
    r = rig(faults=FaultInjection(drop_probability=0.05, seed=11))
    _settled(r)
    r.step(torque=0.0, n=400)
    d = r.driver.diagnostics()
    assert d.level == 1, d.message
    assert "samples lost" in d.message
    assert 0.02 < float(d.values["loss_share"]) < 0.09


def test_more_than_one_command_publisher_is_an_error(rig):
    r = rig()
    _settled(r)
    r.step(torque=0.0, n=5)
    assert r.driver.diagnostics(command_publishers=1).level == 0
    r.step(torque=0.0, n=5)
    d = r.driver.diagnostics(command_publishers=2)
    assert d.level == 2 and "2 publishers" in d.message


# -- limits and latched faults --------------------------------------------------------------

def test_spring_torque_envelope_latches_a_fault_until_reset(rig, cfg):
    r = rig()
    # the tighter of the stack's limit and K times the module's deflection limit
    assert r.driver.envelope.limit_nm == min(
        cfg.safety.spring_torque_limit_nm,
        cfg.plant.spring_stiffness * r.driver.params.deflection_limit_rad)
    for _ in range(1000):              # 1 N m of motor torque winds the spring up
        r.step(torque=1.0)
        if r.driver.fault:
            break
    assert r.driver.fault and "spring torque" in r.driver.fault
    assert abs(r.last.spring_torque) > r.driver.envelope.limit_nm
    assert r.last.status & StateStatus.FAULT and not r.last.valid
    r.sent_commands()
    r.step(torque=1.0, n=3)            # the controller keeps asking: refused
    assert all(not f.enable and f.motor_torque_nm == 0.0 for f in r.sent_commands())
    assert r.module.plant.applied_torque == 0.0
    for _ in range(2000):              # zero torque: the spring unwinds
        r.step(torque=0.0)
        if abs(r.last.spring_torque) < 0.5 * r.driver.envelope.limit_nm:
            break
    ok, why = r.driver.reset()
    assert ok and "cleared" in why and r.driver.fault is None
    r.step(torque=0.0, n=3)
    frames = r.sent_commands()[-3:]
    assert [f.fault_reset for f in frames] == [True, True, True] and all(f.enable for f in frames)
    assert r.last.valid and not r.last.status & StateStatus.FAULT
    assert r.driver.guard.counts["faults_latched"] == 1 and r.driver.stats.resets == 1


def test_applied_torque_beyond_the_limit_latches_a_fault(rig, params):
    r = rig()
    r.step(torque=0.0)
    # a drive that applies more than it was told (echoing a command it has not
    # answered yet: a second answer to one would be taken for a second module)
    bad = StatusFrame(0.0, params.torque_limit_nm + 0.5, 15, True, False, False, False,
                      (r.module._alive) % 16, False)
    r.spy.send(r.codec.encode(bad))
    got = r.driver.poll(0.0)
    assert got and r.driver.fault and "applied torque" in r.driver.fault
    assert got[-1].status & StateStatus.FAULT and not got[-1].valid
    assert r.driver.diagnostics().level == 2
    ok, why = r.driver.reset()         # the newest sample still breaks the limit: refused
    assert not ok and "not reset" in why and r.driver.fault
    r.step(torque=0.0)                 # a sound sample from the module
    assert r.driver.fault and r.last.status & StateStatus.FAULT   # still latched...
    assert r.driver.reset()[0]         # ...until reset
    assert r.driver.stats.resets_refused == 1 and r.driver.stats.resets == 1


def test_a_fault_reported_by_the_module_latches_and_reset_clears_it_there(rig, cfg):
    r = rig(deflection_limit_rad=0.002)  # the module's own protection trips first
    for _ in range(1000):
        r.step(torque=1.0)
        if r.driver.fault:
            break
    assert r.module.fault_flags == {"DeflectionLimit"}
    assert "DeflectionLimit" in r.driver.fault
    for _ in range(2000):
        r.step(torque=0.0)
        if abs(r.last.deflection) < 0.001:
            break
    assert r.driver.reset()[0]
    r.step(torque=0.0, n=2)
    assert r.module.fault_flags == frozenset()   # FaultReset reached the module
    assert r.driver.fault is None and r.last.valid and r.driver.enabled


# -- malformed frames, counters ----------------------------------------------------------------

def test_malformed_and_foreign_frames_are_dropped_and_counted(rig):
    r = rig()
    r.step(torque=0.0)
    sid = r.codec.ids[FrameKind.STATUS]
    good = r.codec.encode(StatusFrame(0.0, 0.0, 0, True, False, False, False, 0, False)).data
    junk = [can.Message(arbitration_id=sid, data=good[:5], is_extended_id=False),   # short
            can.Message(arbitration_id=0x555, data=good, is_extended_id=False),     # unknown
            can.Message(arbitration_id=sid, data=good, is_extended_id=True),        # extended
            can.Message(arbitration_id=sid, is_remote_frame=True, dlc=8, is_extended_id=False),
            SeaCodec(2).encode(StatusFrame(0.0, 0.0, 0, True, False, False, False, 0, False))]
    for msg in junk:
        r.spy.send(msg)
    assert r.driver.poll(0.0) == []
    s = r.driver.stats
    assert s.malformed == {"wrong_dlc": 1, "unknown_id": 1, "extended_id": 1, "remote_frame": 1}
    assert s.foreign_frames == 1 and s.malformed_frames == 4
    assert r.driver.diagnostics().level == 1
    assert len(r.step(torque=0.0)) == 1  # and the loop goes on


def test_stuck_counters_mark_their_samples_invalid(rig):
    r = rig(faults=FaultInjection(corrupt_counter_probability=0.2, seed=3))
    got = r.step(torque=0.0, n=400)
    invalid = {g.seq for g in got if not g.valid}
    stuck = set(r.module.corrupted_samples)
    assert len(stuck) > 40
    assert stuck <= invalid                  # no stale sample passes as valid
    assert all(g.status & StateStatus.INVALID for g in got if g.seq in stuck)
    # at this rate stuck runs interleave and a resync occasionally costs a good
    # sample or two (a 4-bit counter cannot tell), but no more
    assert len(invalid - stuck) <= 0.1 * len(stuck)
    assert len(invalid) == r.driver.stats.counter_errors
    assert r.driver.stats.lost_samples == 0  # nothing was lost: all arrived
    assert [g.seq for g in got] == list(range(1, 401))   # seq stays the sample index


def _runs(indices):
    """Lengths of the runs of consecutive integers in sorted ``indices``."""
    runs, prev = [], None
    for i in indices:
        if prev is not None and i == prev + 1:
            runs[-1] += 1
        else:
            runs.append(1)
        prev = i
    return runs


def test_short_stuck_runs_cost_only_their_own_samples(rig, params):
    r = rig(faults=FaultInjection(corrupt_counter_probability=0.03, seed=1))
    got = r.step(torque=0.0, n=1000)
    stuck = r.module.corrupted_samples
    runs = _runs(stuck)
    assert len(stuck) > 15 and 2 in runs and max(runs) < params.max_counter_jump
    assert {g.seq for g in got if not g.valid} == set(stuck)


def test_dropped_answers_advance_seq_by_the_gap(rig, params):
    r = rig(params=dataclasses.replace(params, max_counter_jump=14),
            faults=FaultInjection(drop_probability=0.2, seed=5))
    got = r.step(torque=0.0, n=300)
    assert r.module.dropped > 20 and r.driver.stats.lost_samples == r.module.dropped
    assert all(g.valid for g in got)
    assert got[-1].seq == 300  # the sample index, gaps included


def test_delayed_answers_arrive_late_and_a_long_delay_reports_the_module_lost(rig):
    r = rig(faults=FaultInjection(delay_s=0.003))
    r.step(torque=0.0, n=10)
    got = r.step(torque=0.0, n=20)
    # state k answers the command computed from state k - 4: one period for the
    # controller (which answers the newest state it has) plus the three of delay
    assert len(got) == 20 and all(g.seq - g.answered_command_seq == 4 for g in got)
    assert not r.driver.module_lost
    slow = rig(faults=FaultInjection(delay_s=0.030))
    slow.step(torque=0.0, n=25)
    assert slow.driver.module_lost and slow.driver.diagnostics().level == 2
    slow.step(torque=0.0, n=10)
    assert not slow.driver.module_lost and slow.driver.stats.status_timeouts == 1


# -- bus faults -----------------------------------------------------------------------------

def test_bus_off_latches_zero_torque_until_a_reset_after_the_bus_is_back(rig):
    r = rig(faults=FaultInjection(bus_off_at_s=0.010, bus_off_duration_s=0.050))
    r.step(torque=0.01, n=10)
    assert r.driver.bus_state is BusState.BUS_OFF
    assert r.driver.stats.bus_off_events == 1
    assert "bus-off" in r.driver.fault
    assert r.driver.diagnostics().level == 2
    during = r.step(torque=0.01, n=45)
    assert during == [] and r.driver.stats.tx_skipped_backoff > 0
    ok, why = r.driver.reset()
    assert not ok and "bus-off" in why     # the cause persists: the bus is not back
    after = r.step(torque=0.01, n=20)
    assert r.driver.bus_state is BusState.ACTIVE and r.driver.stats.bus_recoveries == 1
    assert r.driver.stats.error_classes == {"bus_off": 1, "restarted": 1}
    # the bus is back, the fault stays latched: zero torque, disabled, not controllable
    assert after and not any(a.valid for a in after)
    assert r.module.plant.applied_torque == 0.0 and not r.sent_commands()[-1].enable
    r.driver.diagnostics()
    r.step(torque=0.01, n=5)
    assert r.driver.diagnostics().level == 2
    assert r.driver.reset()[0]
    r.step(torque=0.01, n=20)
    assert r.last.valid and r.module.plant.applied_torque == pytest.approx(0.01)
    r.driver.diagnostics()
    r.step(torque=0.01, n=5)
    assert r.driver.diagnostics().level == 0


def test_a_requested_bus_off_comes_at_the_next_housekeeping(rig):
    r = rig()
    r.step(torque=0.01, n=5)
    r.module.request_bus_off(0.020)     # what the module's SIGUSR1 handler does
    assert r.driver.bus_state is BusState.ACTIVE
    r.step(torque=0.01, n=2)
    assert r.driver.stats.bus_off_events == 1 and "bus-off" in r.driver.fault
    r.step(torque=0.01, n=40)
    assert r.driver.bus_state is BusState.ACTIVE and r.module.ignored > 0


def test_a_bus_off_in_the_window_is_an_error_though_the_bus_is_back_and_a_fault_was_latched(rig):
    r = rig()
    r.step(torque=0.01, n=5)
    with r.driver._lock:
        r.driver._latch("an earlier fault")     # the guard holds one fault: this one
    r.driver.diagnostics()
    r.module.request_bus_off(0.010)
    r.step(torque=0.01, n=40)
    assert r.driver.bus_state is BusState.ACTIVE and r.driver.fault == "an earlier fault"
    d = r.driver.diagnostics()
    assert d.level == 2 and "bus-off 1x" in d.message


class FlakyBus(can.BusABC):
    """A bus whose send/recv fail on demand (ENOBUFS by default), else pass through."""

    def __init__(self, inner, send_failures=0, recv_failures=0, error=None):
        self.inner, self.send_failures, self.recv_failures = inner, send_failures, recv_failures
        self.error = error or can.CanOperationError(
            "Failed to transmit: [Errno 105] No buffer space available", errno.ENOBUFS)
        self.attempts = []
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        self.attempts.append(self.clock())
        if self.send_failures:
            self.send_failures -= 1
            raise self.error
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        if self.recv_failures:
            self.recv_failures -= 1
            raise can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)
        return self.inner.recv(timeout), True

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_enobufs_is_counted_and_retried_with_exponential_back_off(rig, params):
    r = rig()
    flaky = FlakyBus(r.driver.bus, send_failures=3)
    flaky.clock = r.clock
    r.driver.bus = flaky
    r.step(torque=0.01, n=100)
    s = r.driver.stats
    assert s.tx_errors == s.tx_queue_full == 3
    gaps = np.diff(flaky.attempts[:4])
    np.testing.assert_allclose(gaps, [params.backoff_initial_s, 2 * params.backoff_initial_s,
                                      4 * params.backoff_initial_s], atol=DT + 1e-9)
    assert r.driver.bus_state is BusState.ACTIVE  # a full queue is not a dead bus
    assert r.last.valid and r.last.seq > 0


def test_any_exception_from_the_bus_is_contained(rig):
    r = rig()
    flaky = FlakyBus(r.driver.bus, send_failures=2, error=RuntimeError("driver bug"))
    flaky.clock = r.clock
    r.driver.bus = flaky
    r.step(torque=0.0, n=60)
    assert r.driver.stats.tx_errors == 2 and "driver bug" in r.driver.last_error
    assert r.driver.bus_state is BusState.ACTIVE  # heard from the module again


@pytest.mark.parametrize("error", [
    can.CanOperationError("Failed to transmit: [Errno 19] No such device", errno.ENODEV),
    can.CanOperationError("Failed to transmit: [Errno 100] Network is down", errno.ENETDOWN),
    can.CanOperationError("failed to send via socket")])   # udp_multicast, route gone
def test_adapter_loss_latches_is_reported_and_a_reset_reconnects(cfg, params, error):
    # reopen_after_errors 0: the driver never reopens on its own, only the reset does
    p = dataclasses.replace(params, reopen_after_errors=0, backoff_initial_s=0.001)
    driver, module, clock = virtual_pair(cfg, params=p)
    channel = driver.params.channel
    opened = []

    def replugged():
        opened.append(can.Bus(interface="virtual", channel=channel, ignore_config=True))
        return opened[-1]
    driver._bus_factory = replugged
    seq = [0]

    def period(k, torque):
        clock.t = k * DT
        driver.command(seq[0], torque)
        driver.tick()
        module.process_pending()
        got = driver.poll(0.0)
        if got:
            seq[0] = got[-1].seq
        return got
    try:
        module.boot()
        driver.poll(0.0)
        for k in range(1, 20):
            period(k, 0.01)
        assert module.plant.applied_torque == pytest.approx(0.01)
        unplugged = FlakyBus(driver.bus, send_failures=10**6, recv_failures=0, error=error)
        unplugged.clock = clock
        driver.bus = unplugged
        heard = module.commands
        for k in range(20, 200):     # nothing raises out of tick/poll
            period(k, 0.01)
        assert module.commands == heard   # nothing reached the module
        assert driver.fault is not None and "send failed" in driver.fault
        assert driver.bus_state is BusState.DOWN
        d = driver.diagnostics()
        assert d.level == 2 and "bus down" in d.message
        assert driver.stats.tx_errors > 1 and driver.stats.bus_reopens == 0
        ok, why = driver.reset()
        assert ok and "reopen" in why
        for k in range(200, 230):
            period(k, 0.01)
        assert driver.bus is opened[-1] and driver.stats.bus_reopens == 1
        assert driver.fault is None and driver.bus_state is BusState.ACTIVE
        assert driver.last_record.valid
        assert module.plant.applied_torque == pytest.approx(0.01)
    finally:
        driver.close()
        module.bus.shutdown()


def test_a_reset_reopens_the_bus_before_the_next_receive_not_only_the_next_send(cfg, params):
    # the I/O thread may poll before it sends again (the send side still backing
    # off): that receive must already use the new bus, or the old, unplugged one
    # latches the fault the reset just cleared
    p = dataclasses.replace(params, reopen_after_errors=0)
    driver, module, clock = virtual_pair(cfg, params=p)
    channel = driver.params.channel
    driver._bus_factory = lambda: can.Bus(interface="virtual", channel=channel,
                                          ignore_config=True)
    gone = can.CanOperationError("No such device", errno.ENODEV)
    try:
        module.boot()
        driver.poll(0.0)
        unplugged = FlakyBus(driver.bus, send_failures=10**6, recv_failures=10**6, error=gone)
        unplugged.clock = clock
        unplugged._recv_internal = lambda timeout: (_ for _ in ()).throw(gone)
        driver.bus = unplugged
        for k in range(1, 30):
            clock.t = k * DT
            driver.tick()
            driver.poll(0.0)
        assert driver.fault is not None and driver.bus_state is BusState.DOWN
        assert driver.reset()[0]
        clock.t += 1.0
        driver.poll(0.0)                     # before any send
        assert driver.bus is not unplugged and driver.stats.bus_reopens == 1
        assert driver.fault is None, driver.fault
        for k in range(1, 30):
            clock.t += DT
            driver.command(0, 0.0)
            driver.tick()
            module.process_pending()
            driver.poll(0.0)
        assert driver.fault is None and driver.bus_state is BusState.ACTIVE
    finally:
        driver.close()
        module.bus.shutdown()


def test_answers_held_up_beyond_the_echos_16_periods_are_no_second_module(cfg, params):
    # the module's answers to 20 frames arrive at once (a stall of the bus or of this
    # host's receive side): frames 16..19 echo the counters of frames 0..3, but each
    # answer carries the module's next alive counter, so it is the one module, late
    driver, module, clock = virtual_pair(cfg, params=params)
    try:
        module.boot()
        driver.poll(0.0)
        for k in range(1, 6):
            clock.t = k * DT
            driver.command(0, 0.0)
            driver.tick()
            module.process_pending()
            driver.poll(0.0)
        for k in range(6, 26):        # 20 frames out, none answered yet
            clock.t = k * DT
            driver.tick()
            driver.poll(0.0)
        module.process_pending()
        got = driver.poll(0.005)
        assert len(got) >= 16
        assert driver.fault is None, driver.fault
        assert driver.stats.duplicate_answers == 0 and driver.stats.aliased_answers >= 1
    finally:
        driver.close()
        module.bus.shutdown()


def test_a_reset_while_the_adapter_is_still_gone_latches_again(cfg, params):
    p = dataclasses.replace(params, reopen_after_errors=0, backoff_initial_s=0.001)
    driver, module, clock = virtual_pair(cfg, params=p)

    def still_gone():
        raise can.CanInitializationError("No such device: can0")
    driver._bus_factory = still_gone
    try:
        module.boot()
        driver.poll(0.0)
        unplugged = FlakyBus(driver.bus, send_failures=10**6,
                             error=can.CanOperationError("No such device", errno.ENODEV))
        unplugged.clock = clock
        driver.bus = unplugged
        for k in range(1, 50):
            clock.t = k * DT
            driver.tick()
            module.process_pending()
            driver.poll(0.0)
        assert driver.fault is not None
        assert driver.reset()[0]
        for k in range(50, 100):
            clock.t = k * DT
            driver.tick()
            driver.poll(0.0)
        assert driver.stats.bus_reopen_failures == 1 and driver.fault is not None
        assert driver.diagnostics().level == 2
    finally:
        driver.close()
        module.bus.shutdown()


def test_repeated_receive_errors_reopen_the_bus(cfg, params):
    p = dataclasses.replace(params, reopen_after_errors=3, backoff_initial_s=0.001)
    driver, module, clock = virtual_pair(cfg, params=p)
    channel = driver.params.channel
    broken = FlakyBus(driver.bus, recv_failures=10**6)
    broken.clock = clock
    driver.bus = broken
    driver._bus_factory = lambda: can.Bus(interface="virtual", channel=channel,
                                          ignore_config=True)
    try:
        for k in range(1, 40):
            clock.t = k * DT
            driver.tick()
            module.process_pending()
            driver.poll(0.0)
        assert driver.stats.rx_errors == 3 and driver.stats.bus_reopens == 1
        assert driver.bus is not broken
        clock.t += DT
        driver.command(driver.last_record.seq if driver.last_record else 0, 0.0)
        driver.tick()
        module.process_pending()
        assert driver.poll(0.0)
    finally:
        driver.close()
        module.bus.shutdown()


class WaitingBus(can.BusABC):
    """A bus with no frame for a while: each receive waits out its timeout (on a
    simulated monotonic clock), the third brings one."""

    def __init__(self, mono):
        self.mono, self.waits = mono, []
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        self.waits.append(timeout)
        if len(self.waits) >= 3:
            return can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False), True
        self.mono.t += timeout
        return None, False


def test_a_wall_clock_set_back_does_not_stretch_a_receive_wait(cfg, params, monkeypatch):
    # python-can's BusABC.recv times its retries with time.time(): the wall clock is
    # set back 10 s during the wait (injected into python-can, not the system's)
    wall = iter([1000.0] + [990.0] * 10)
    monkeypatch.setattr(can.bus, "time", lambda: next(wall))
    mono = SimClock()
    bus = WaitingBus(mono)
    monkeypatch.setattr(can_bus, "monotonic", mono, raising=False)
    driver = CanDriver(bus, SeaCodec(params.node_id), params, cfg.plant.spring_stiffness,
                       cfg.plant.gear_ratio, clock=mono)
    try:
        assert driver._recv(0.0008) is None
        assert max(bus.waits) <= 0.0008     # no wait of the 10 s the clock went back
    finally:
        driver.close()


def test_two_modules_share_a_bus(cfg, params):
    channel = f"shared-{time.monotonic_ns()}"
    rigs = []
    for node in (1, 2):
        p = dataclasses.replace(params, interface="virtual", channel=channel, node_id=node)
        codec = SeaCodec(node)
        clock = SimClock()
        drv = CanDriver(can.Bus(interface="virtual", channel=channel, ignore_config=True), codec,
                        p, cfg.plant.spring_stiffness, cfg.plant.gear_ratio, clock=clock)
        mod = SimulatedModule(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                              codec, SeaPlant(cfg.plant, DT, simulator=cfg.simulator),
                              clock=clock)
        rigs.append((drv, mod, clock))
    try:
        for drv, mod, _ in rigs:
            mod.boot()
        for k in range(1, 51):
            for node, (drv, mod, clock) in enumerate(rigs, start=1):
                clock.t = k * DT
                drv.command(k - 1, 0.01 * node)
                drv.tick()
            for drv, mod, _ in rigs:
                mod.process_pending()
            for drv, mod, _ in rigs:
                drv.poll(0.0)
        (d1, m1, _), (d2, m2, _) = rigs
        assert m1.commands == m2.commands == 50
        assert m1.plant.applied_torque == pytest.approx(0.01)
        assert m2.plant.applied_torque == pytest.approx(0.02)
        assert d1.last_record.seq == d2.last_record.seq == 50
        assert d1.stats.foreign_frames > 0 and d1.stats.malformed_frames == 0
    finally:
        for drv, mod, _ in rigs:
            drv.close()
            mod.bus.shutdown()


# -- parameters -------------------------------------------------------------------------------

def test_shipped_can_yaml_is_valid(params):
    assert (params.interface, params.channel, params.bitrate) == ("socketcan", "can0", 1_000_000)
    assert (params.max_delay_s, params.max_loss_share) == (0.005, 0.01)
    assert not hasattr(params, "command_timeout_s")   # one source: safety.command_timeout_s


def test_the_watchdog_timeout_lives_in_the_safety_section_only(tmp_path):
    text = (ROOT / "config" / "can.yaml").read_text()
    path = tmp_path / "can.yaml"
    path.write_text(text.replace("      node_id: 1 ", "      command_timeout_s: 0.005\n"
                                                    "      node_id: 1 "))
    with pytest.raises(ConfigError, match=r"'can.command_timeout_s' was replaced by "
                                          r"'safety.command_timeout_s'"):
        load_can_config(path)


def test_a_tighter_deflection_limit_sets_the_envelope(cfg, params):
    p = dataclasses.replace(params, deflection_limit_rad=0.002)   # 10 N m at K = 5000
    driver, module, _ = virtual_pair(cfg, params=p)
    try:
        assert driver.envelope.limit_nm == pytest.approx(cfg.plant.spring_stiffness * 0.002)
        driver.update_params(p, dataclasses.replace(cfg.safety, spring_torque_limit_nm=5.0))
        assert driver.envelope.limit_nm == 5.0
    finally:
        driver.close()
        module.bus.shutdown()


def test_bad_parameters_are_refused_with_a_reason(tmp_path, cfg, params):
    text = (ROOT / "config" / "can.yaml").read_text()
    for bad, why in (("node_id: 1 ", "node_id: 0 "), ("interface: socketcan", "interface: vcan"),
                     ("backoff_max_s: 0.5", "backoff_max_s: 0.001")):
        path = tmp_path / "can.yaml"
        path.write_text(text.replace(bad, why))
        with pytest.raises(ConfigError, match=r"can\.(node_id|interface|backoff)"):
            load_can_config(path)
    driver, module, _ = virtual_pair(cfg, params=params)
    try:
        with pytest.raises(ValueError, match="DBC deflection range"):
            driver.update_params(dataclasses.replace(params, deflection_limit_rad=0.1))
        with pytest.raises(ValueError, match="safety.command_timeout_s"):
            driver.update_params(params, dataclasses.replace(cfg.safety,
                                                             command_timeout_s=0.0005))
        with pytest.raises(ValueError, match="response_timeout_s"):
            driver.update_params(dataclasses.replace(params, response_timeout_s=0.002))
        driver.update_params(params, dataclasses.replace(cfg.safety, command_timeout_s=0.05))
        assert driver.watchdog.timeout_s == 0.05
    finally:
        driver.close()
        module.bus.shutdown()


# -- across processes: udp_multicast on loopback ------------------------------------------------

GROUP = "239.74.163.2"


def _multicast_works(port):
    try:
        a = can.Bus(interface="udp_multicast", channel=GROUP, port=port, ignore_config=True)
        b = can.Bus(interface="udp_multicast", channel=GROUP, port=port, ignore_config=True)
    except (can.CanError, OSError) as err:
        return f"cannot open a multicast socket: {err}"
    try:
        a.send(can.Message(arbitration_id=0x7FF, data=b"x", is_extended_id=False))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            msg = b.recv(0.2)
            if msg is not None and msg.arbitration_id == 0x7FF:
                return None
        return "a multicast datagram sent on loopback did not arrive"
    finally:
        a.shutdown()
        b.shutdown()


def test_udp_multicast_across_two_processes(cfg, params):
    port = 43200 + random.Random(os.getpid()).randrange(700)
    why = _multicast_works(port)
    if why:
        pytest.skip(f"udp_multicast unusable here: {why}")
    node = 5
    p = dataclasses.replace(params, interface="udp_multicast", channel=GROUP, udp_port=port,
                            node_id=node)
    codec = SeaCodec(node)
    bus = open_bus(p)
    driver = CanDriver(bus, codec, p, cfg.plant.spring_stiffness, cfg.plant.gear_ratio)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT / "sea_control"), str(ROOT / "sea_sim"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "sea_sim.sim.can_module", "--interface",
                             "udp_multicast", "--channel", GROUP, "--port", str(port),
                             "--node-id", str(node), "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 20.0
        while driver.heartbeat is None and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            driver.poll(0.1)
        assert driver.heartbeat is not None, "no heartbeat from the module process"
        # what the module should compute
        local = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
        torques = 0.05 * np.sin(np.arange(300) * 0.05)
        answered = 0
        for tau in torques:
            last = driver.last_record
            driver.command(last.seq if last else 0, float(tau))
            driver.tick()
            got = driver.poll(0.5)
            assert got, "no answer from the module process"
            rec = got[-1]
            assert rec.applied_motor_torque == pytest.approx(tau, abs=0.5e-5)
            local.step(rec.applied_motor_torque)  # the torque as the DBC carried it
            answered += 1
            assert rec.deflection == pytest.approx(local.deflection, abs=0.5e-8 + 1e-15)
        assert answered == 300 and driver.stats.counter_errors == 0
        assert driver.stats.own_frames == 300   # multicast loops our commands back
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        driver.close()
    assert proc.returncode == 0, err
    assert '"commands": 300' in out


# -- SocketCAN on vcan0 ------------------------------------------------------------------------

def _need_vcan(channel="vcan0"):
    if socketcan_available(channel):
        return
    why = (f"no {channel} here (create it: ip link add dev {channel} type vcan; "
           f"ip link set up {channel})")
    if os.environ.get("SEA_REQUIRE_VCAN") == "1":
        pytest.fail(f"SEA_REQUIRE_VCAN=1 but {why}")
    pytest.skip(why)


def test_vcan_closed_loop_with_kernel_filters(cfg, scenario, params):
    _need_vcan()
    p = dataclasses.replace(params, interface="socketcan", channel="vcan0", node_id=7)
    codec = SeaCodec(7)
    sc = dataclasses.replace(scenario("4"), duration_s=1.0)
    clock = SimClock()
    driver = CanDriver(open_bus(p, codec.receive_filters()), codec, p,
                       cfg.plant.spring_stiffness, cfg.plant.gear_ratio, clock=clock)
    from sea_sim.sim.inprocess import build_plant
    module = SimulatedModule(open_bus(p, codec.receive_filters([FrameKind.COMMAND])), codec,
                             build_plant(cfg, sc), spring_disturbance=sc.spring_disturbance,
                             link_disturbance=sc.link_disturbance, clock=clock)
    try:
        # frames of another node never reach the driver: filtered in the kernel
        module.bus.send(SeaCodec(8).encode(StatusFrame(0.0, 0.0, 0, True, False, False, False,
                                                       0, False)))
        port = CanPort(driver, module, clock, cfg.sample_time_s)
        bus = run_closed_loop(cfg, sc, "mpc_dob", port)
        ref = simulate(cfg, sc, "mpc_dob")
        assert abs(bus.rms_error / ref.rms_error - 1.0) < 0.05
        assert driver.stats.foreign_frames == 0 and driver.stats.malformed_frames == 0
    finally:
        driver.close()
        module.bus.shutdown()


def test_a_starved_controller_latches_a_fault_until_reset(rig, cfg):
    """safety.stop_watchdog_trips: a controller whose command comes in one period of
    ten makes the watchdog trip once per command (the torque pulsing); that many
    trips within stop_window_s latch zero torque, disabled, until reset. A controller
    that misses every tenth period (never a trip), one whose every command is two
    periods late (live, late) and one long silence (one trip) do not."""
    s = cfg.safety
    assert round(s.command_timeout_s / DT) < 10 and s.stop_watchdog_trips >= 2
    window = round(s.stop_window_s / DT)
    r = rig()
    _settled(r)
    for k in range(300):
        r.step(torque=None if k % 10 == 9 else 0.01)
    for k in range(300):                # every command two periods late: live, late
        r.k += 1
        r.clock.t = r.k * DT
        r.driver.command(r.last.seq - 2, 0.01)
        r.driver.tick()
        r.module.process_pending()
        r.last = (r.driver.poll(0.0) or [r.last])[-1]
    assert r.driver.guard.counts["late_commands"] >= 290
    r.step(torque=None, n=200)          # one long silence
    r.step(torque=0.01, n=window)       # ... and back, until it left the window
    assert r.driver.fault is None and r.driver.guard.counts["watchdog_trips"] == 1
    for k in range(20 * s.stop_watchdog_trips):
        r.step(torque=0.01 if k % 10 == 0 else None)
        if r.driver.fault:
            break
    assert r.driver.fault and "starved" in r.driver.fault, r.driver.fault
    # the stall, then the pulses up to the one the stop latched on instead
    assert r.driver.guard.counts["watchdog_trips"] == s.stop_watchdog_trips
    r.sent_commands()
    r.step(torque=0.01, n=3)        # the controller is back: still latched
    assert all(not f.enable and f.motor_torque_nm == 0.0 for f in r.sent_commands())
    ok, why = r.driver.reset()
    assert ok and "starved" in why and r.driver.fault is None
    r.step(torque=0.01, n=3)
    assert all(f.enable for f in r.sent_commands()[-2:])


def test_a_simulated_device_can_run_without_link_gravity(cfg):
    """Identification wants the link's gravity off (a horizontal axis)."""
    from sea_sim.sim.can_module import device_plant
    with_g, _, _ = device_plant(cfg, None)
    without, _, _ = device_plant(cfg, None, gravity=False)
    row, _, _ = device_plant(cfg, "1", gravity=False)
    for p in (with_g, without, row):
        p.x[2] = 0.3                 # the link tilted, at rest, the spring relaxed
        p.x[0] = 0.3 * cfg.plant.gear_ratio
    with_g.step(0.0)
    without.step(0.0)
    row.step(0.0)
    assert with_g.x[3] < -1e-3                          # gravity pulls it down
    assert abs(without.x[3]) < 1e-12 and abs(row.x[3]) < 1e-12


def test_each_driver_of_a_process_logs_under_its_own_node(cfg, params):
    """Two drivers in one process (several actuators): each one's messages go to its
    own node's ROS logger (can_driver_node.driver_log), not all to the last one's."""
    from sea_control.nodes.can_driver_node import driver_log

    class Node:
        def __init__(self, name):
            self.name, self.lines = name, []

        def get_fully_qualified_name(self):
            return self.name

        def get_logger(self):
            node = self

            class Log:
                def info(self, text):
                    node.lines.append(text)
                warn = error = info
            return Log()
    knee, hip = Node("/legs/knee/can_driver"), Node("/legs/hip/can_driver")
    logs = {n.name: driver_log(n) for n in (knee, hip)}
    channel = f"logs-{time.monotonic_ns()}"
    drivers = [CanDriver(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                         SeaCodec(node_id), dataclasses.replace(params, node_id=node_id),
                         cfg.plant.spring_stiffness, cfg.plant.gear_ratio, clock=SimClock(),
                         log=logs[node.name])
               for node_id, node in ((1, knee), (2, hip))]
    try:
        run_knee = drivers[0].start_run()
        run_hip = drivers[1].start_run()
    finally:
        for d in drivers:
            d.close()
    assert [ln for ln in knee.lines if "started" in ln] == [
        f"run {run_knee:08x} started: zero torque until a valid command answers state 0"]
    assert [ln for ln in hip.lines if "started" in ln] == [
        f"run {run_hip:08x} started: zero torque until a valid command answers state 0"]
