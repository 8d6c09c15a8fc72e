"""The CiA 402 backend against the simulated CANopen drive (sea_sim.sim.cia402_drive).

Over python-can's ``virtual`` bus in lockstep on a simulated clock: bring-up (NMT,
SDO, PDO mapping, CST mode), the closed loop against the in-process run, the
same safety layer as the DBC driver (arming, watchdog) and every CiA 402 fault
path: EMCY, a drive in FAULT and its reset, a lost heartbeat, an NMT state
change, late PDOs, a drive that refuses to enable, malformed frames, bring-up
failures. Across two processes over ``udp_multicast`` on loopback.
"""
from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from sea_control.can.cia402 import Cia402Driver, Cia402Error
from sea_control.can.cia402_config import load_cia402_config
from sea_control.can.cia402_state import (FAULT, OPERATION_ENABLED, QUICK_STOP,
                                          SWITCH_ON_DISABLED, SWITCHED_ON, state_of)
from sea_control.can.config import load_can_config
from sea_control.can.driver import StateStatus
from sea_control.safety import Level
from sea_sim.sim.cia402_drive import (EMCY_HEARTBEAT_LOST, EMCY_SYNC_LOST, Cia402Port,
                                      DriveFaults, main, simulate_over_cia402,
                                      virtual_cia402_pair)
from sea_sim.sim.inprocess import InProcessPort, run_closed_loop, simulate
from sea_sim.sim.plant import SeaPlant

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cia():
    return load_cia402_config()


class Rig:
    """Driver + drive on one virtual channel, stepped by hand on a simulated clock."""

    def __init__(self, cfg, faults=DriveFaults(), cia=None, params=None, prepare=None,
                 start=True):
        """``prepare(drive)``: set the drive up (its own tool's settings) before bring-up;
        ``start``: the activate after it (NMT start), else configured only."""
        self.cfg, self.dt = cfg, cfg.sample_time_s
        self.driver, self.drive, self.clock = virtual_cia402_pair(
            cfg, None, params, cia, faults=faults, bring_up=prepare is None, start=start)
        if prepare is not None:
            prepare(self.drive)
            with self.drive.serving():
                self.driver.bring_up()
                if start:
                    self.driver.start_run()
        self.k = 0
        self.last = self.driver.poll(1.0)[-1] if start else None     # sample 0

    def step(self, torque=0.02, command=True, timeout=1.0):
        """One period: command answering the newest sample, RPDO + SYNC, the drive,
        the answer. Returns the records of the period."""
        self.k += 1
        self.clock.t = self.k * self.dt
        if command:
            self.driver.command(self.last.seq, torque, run_id=self.last.run_id,
                                controller_id="test")
        self.driver.tick()
        self.drive.process_pending()
        got = self.driver.poll(timeout)
        if got:
            self.last = got[-1]
        return got

    def run(self, n, **kw):
        return [r for _ in range(n) for r in self.step(**kw)]

    def close(self):
        self.driver.close()
        self.drive.bus.shutdown()


@pytest.fixture
def rig(cfg):
    r = Rig(cfg)
    yield r
    r.close()


def _make(cfg, **faults):
    return Rig(cfg, DriveFaults(**faults))


# -- bring-up ----------------------------------------------------------------------------------

def test_bring_up_configures_the_drive_as_the_yaml_says(rig, cia):
    drive, driver = rig.drive, rig.driver
    assert drive.nmt_state == 5 and drive.mode == 10 and drive.state == SWITCHED_ON
    assert drive._sdo_value(0x1017) == cia.heartbeat_period_ms
    assert drive._sdo_value(0x1006) == round(rig.dt * 1e6)
    mapped = {cob: [key for key, _ in objects] for cob, objects in drive._tpdos}
    assert mapped == {0x181: [(0x6041, 0), (0x6077, 0), (0x6064, 0)],
                      0x281: [(0x606C, 0), (0x2001, 0)]}
    assert sorted(drive._rpdo_vars) == [(0x6040, 0), (0x6071, 0)]
    # units read from the drive, not assumed
    assert driver.units.rated_torque_nm == drive._sdo_value(0x6076) / 1000
    assert driver.units.motor_increments_per_rev == drive.motor_increments_per_rev
    assert rig.last.seq == 0 and rig.last.valid


def test_configure_leaves_the_drive_pre_operational_and_activate_starts_it(cfg, cia):
    """Bring-up (the node's configure) ends with the drive SWITCHED ON in PRE-OPERATIONAL
    and no host heartbeat sent: the drive's consumer (0x1016:01) starts at the first one
    it hears, so however long the node stays inactive (another driver's bring-up in
    the same process) it has no host to lose. Activate (start_run) sends NMT start and
    the first host heartbeat; then the drive tracks."""
    driver, drive, clock = virtual_cia402_pair(cfg, bring_up=False)
    dt = cfg.sample_time_s
    try:
        with drive.serving():
            driver.bring_up()
        assert drive.nmt_state == 127 and drive.state == SWITCHED_ON and drive.mode == 10
        assert drive._host_heard_at is None and driver.stats.host_heartbeats == 0
        # inactive for ten consumer times: the housekeeping (the inactive node's) watches
        # the drive's heartbeat and sends none of its own
        while clock.t < 10 * cia.drive_consumer_time_ms * 1e-3:
            clock.t += dt
            driver.housekeeping()
            drive.process_pending()
        assert drive._host_heard_at is None and driver.stats.host_heartbeats == 0
        assert drive.host_losses == 0 and drive.emcys == 0 and drive.state == SWITCHED_ON
        assert driver.fault is None and drive.heartbeats > 10     # (heard, in PRE-OP)
        values = driver.diagnostics().values
        assert values["nmt_state"] == "PRE-OPERATIONAL" and values["heartbeat"] == "ok"
        with drive.serving():
            driver.start_run()
        assert drive.nmt_state == 5 and drive._host_heard_at is not None
        last = driver.poll(1.0)[-1]                # the run's state 0, sent on NMT start
        assert last.seq == 0
        for _ in range(10):
            clock.t += dt
            driver.command(last.seq, 0.02, run_id=last.run_id, controller_id="test")
            driver.tick()
            drive.process_pending()
            last = driver.poll(1.0)[-1]
        assert drive.state == OPERATION_ENABLED and last.valid and last.seq == 10
        assert last.applied_motor_torque == pytest.approx(
            0.02, abs=driver.units.torque_nm_per_unit)
        assert drive.host_losses == 0 and driver.fault is None
    finally:
        driver.close()
        drive.bus.shutdown()


def test_units_come_from_the_drive(cfg):
    """A drive with another rated torque and encoder: the driver scales by what it reads."""
    driver, drive, clock = virtual_cia402_pair(cfg, bring_up=False)
    try:
        drive.node.data_store[0x6076] = {0: struct.pack("<I", 2000)}
        drive.node.data_store[0x608F] = {1: struct.pack("<I", 4096), 2: struct.pack("<I", 1)}
        with drive.serving():
            driver.bring_up()
            driver.start_run()
        assert driver.units.rated_torque_nm == 2.0
        assert driver.units.motor_increments_per_rev == 4096
        rig_last = driver.poll(1.0)[-1]
        driver.command(rig_last.seq, 0.5, run_id=rig_last.run_id, controller_id="t")
        clock.t = cfg.sample_time_s
        driver.tick()
        drive.process_pending()
        assert driver.poll(1.0)[-1].applied_motor_torque == pytest.approx(0.5)
        assert drive.plant.applied_torque == pytest.approx(0.5)
    finally:
        driver.close()
        drive.bus.shutdown()


def test_a_zero_rated_torque_is_refused_not_divided_by(cfg):
    """An SDO write of 0 to 0x6076 once ended the simulated drive in a
    ZeroDivisionError at the next SYNC; a drive refuses it (abort 0x06090032)."""
    import canopen
    driver, drive, clock = virtual_cia402_pair(cfg, bring_up=False)
    try:
        rated = drive._sdo_value(0x6076)
        # the write callback (what the drive's SDO server calls before it stores)
        with pytest.raises(canopen.SdoAbortedError):
            drive._on_write(0x6076, 0, drive.od[0x6076], struct.pack("<I", 0))
        drive._on_write(0x6076, 0, drive.od[0x6076], struct.pack("<I", 500))   # fine
        assert drive._sdo_value(0x6076) == rated and drive._measured()
    finally:
        driver.close()
        drive.bus.shutdown()


def test_no_drive_on_the_bus_fails_bring_up_with_a_reason(cfg, cia):
    params = dataclasses.replace(load_can_config(), protocol="cia402", interface="virtual",
                                 channel=f"empty-{time.monotonic_ns()}")
    bus = can.Bus(interface="virtual", channel=params.channel, ignore_config=True)
    driver = Cia402Driver(bus, params, dataclasses.replace(cia, boot_timeout_s=0.1), 5000.0,
                          100.0, safety=cfg.safety, period_s=cfg.sample_time_s)
    try:
        with pytest.raises(Cia402Error, match="no boot-up message.*nothing heard"):
            driver.bring_up()
    finally:
        driver.close()


def test_a_drive_without_cyclic_synchronous_torque_fails_bring_up(cfg):
    driver, drive, _ = virtual_cia402_pair(cfg, bring_up=False)
    try:
        drive.node.data_store[0x6502] = {0: struct.pack("<I", 1 << 7)}   # CSP only
        with drive.serving(), pytest.raises(Cia402Error, match="0x6060:00.*Modes of operation"):
            driver.bring_up()
    finally:
        driver.close()
        drive.bus.shutdown()


def test_a_rated_torque_too_small_for_the_torque_limit_fails_bring_up(cfg):
    driver, drive, _ = virtual_cia402_pair(cfg, bring_up=False)
    try:
        drive.node.data_store[0x6076] = {0: struct.pack("<I", 100)}   # 3.3 N m at 32767 per mille
        with drive.serving(), pytest.raises(Cia402Error, match="can.torque_limit_nm"):
            driver.bring_up()
    finally:
        driver.close()
        drive.bus.shutdown()


def test_bring_up_clears_a_drive_fault(cfg):
    driver, drive, _ = virtual_cia402_pair(cfg, bring_up=False)
    try:
        drive.state = FAULT
        with drive.serving():
            driver.bring_up()
        assert drive.state == SWITCHED_ON and driver.fault is None
    finally:
        driver.close()
        drive.bus.shutdown()


# -- the closed loop -----------------------------------------------------------------------------

class QuantisedPort(InProcessPort):
    """The plant in process, with exactly the CiA 402 units in between: the torque on
    the per-mille grid of the rated torque, the deflection in encoder increments."""

    def __init__(self, cfg, scenario, torque_lsb, deflection_per_rad):
        super().__init__(cfg, scenario)
        self.lsb, self.per_rad = torque_lsb, deflection_per_rad

    def sample(self):
        return (round(self.plant.deflection * self.per_rad) / self.per_rad,
                round(self.plant.applied_torque / self.lsb) * self.lsb)

    def apply(self, k, motor_torque):
        super().apply(k, round(motor_torque / self.lsb) * self.lsb)

    def true_deflection(self):
        return self.plant.deflection


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_lockstep_through_canopen_adds_exactly_the_quantisation(cfg, scenario, mode):
    sc = dataclasses.replace(scenario("4"), duration_s=0.3)   # sine reference + disturbances
    driver, drive, clock = virtual_cia402_pair(cfg, sc)
    try:
        port = Cia402Port(driver, drive, clock, cfg.sample_time_s)
        run = run_closed_loop(cfg, sc, mode, port)
    finally:
        driver.close()
        drive.bus.shutdown()
    units = driver.units
    quantised = run_closed_loop(cfg, sc, mode, QuantisedPort(
        cfg, sc, units.torque_nm_per_unit, units.second_increments_per_rad))
    # NMT, SDO, PDOs, SYNC and the state machine add nothing but the units
    np.testing.assert_allclose(run.spring_torque, quantised.spring_torque, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.motor_torque, quantised.motor_torque, rtol=0, atol=1e-9)
    # and the units cost little against the unquantised run (the bench's 1e-3 target is
    # for the full scenario 1; this short sine with disturbances has a small RMS)
    ref = simulate(cfg, sc, mode)
    assert abs(run.rms_error / ref.rms_error - 1.0) < 1e-2, (run.rms_error, ref.rms_error)
    applied = np.array([r.applied_motor_torque for r in port.records])
    lsb = units.torque_nm_per_unit
    assert np.allclose(applied / lsb, np.round(applied / lsb), atol=1e-6)
    seqs = [r.seq for r in port.records]
    assert seqs == list(range(len(seqs))) and all(r.valid for r in port.records)
    s = driver.stats
    assert s.counter_errors == s.malformed_frames == s.duplicate_answers == 0
    assert s.sync_frames == len(seqs) - 1 and driver.fault is None


def test_simulate_over_cia402_runs_a_paper_mode(cfg, scenario):
    run, driver = simulate_over_cia402(cfg, dataclasses.replace(scenario("1"), duration_s=0.1),
                                       "mpc")
    assert len(run.spring_torque) == 100 and driver.stats.heartbeats > 0


def test_a_link_encoder_gives_the_deflection_from_the_motor_angle(cfg, cia):
    """second_encoder: link (0x2002, 2^20 increments/rev): theta_d = theta_m / N - theta_l,
    within one increment of each encoder."""
    per_rev = 2**20
    link = dataclasses.replace(cia, tpdo2_mapping="0x606C 0x2002", second_encoder="link",
                               second_encoder_object="0x2002",
                               second_encoder_increments_per_rad=per_rev / (2 * np.pi))
    r = Rig(cfg, cia=link)
    try:
        r.run(30, torque=0.05)
        s = r.drive.plant.state()
        n = cfg.plant.gear_ratio
        bound = 2 * np.pi / per_rev + 2 * np.pi / r.driver.units.motor_increments_per_rev / n
        assert r.last.link_angle == pytest.approx(s.link_angle, abs=2 * np.pi / per_rev)
        assert r.last.deflection == pytest.approx(s.deflection, abs=bound)
        assert s.deflection > 10 * bound          # the check is not vacuous
    finally:
        r.close()


# -- the shared safety layer ------------------------------------------------------------------

def test_no_torque_until_armed_then_enable_in_one_period(rig):
    got = rig.step(command=False)
    assert rig.drive.state == SWITCHED_ON and rig.drive.plant.applied_torque == 0.0
    assert got[-1].seq == 0                        # state 0 resent until armed
    rig.step(torque=0.02)
    assert rig.drive.state == OPERATION_ENABLED
    assert rig.drive.plant.applied_torque == pytest.approx(0.02, abs=rig.driver.units.
                                                           torque_nm_per_unit)


def test_the_watchdog_zeroes_and_disables_the_drive(rig, cfg):
    rig.run(5)
    assert rig.drive.state == OPERATION_ENABLED
    n = int(round(cfg.safety.command_timeout_s / rig.dt)) + 2
    got = rig.run(n, command=False)
    assert rig.drive.plant.applied_torque == 0.0 and rig.drive.state == SWITCHED_ON
    assert got[-1].status & StateStatus.STALE_COMMAND
    assert rig.driver.guard.counts["watchdog_trips"] == 1
    rig.run(3)                                     # a fresh command re-enables
    assert rig.drive.state == OPERATION_ENABLED and rig.drive.plant.applied_torque != 0.0


def test_non_finite_commands_never_reach_the_drive(rig):
    rig.run(3)
    assert not rig.driver.command(rig.last.seq, float("nan"), run_id=rig.last.run_id,
                                  controller_id="test")
    assert rig.driver.guard.counts["nonfinite_commands"] == 1
    assert np.isfinite(rig.drive.plant.applied_torque)


# -- fault paths --------------------------------------------------------------------------------

def _faulted(records):
    return [r for r in records if r.status & StateStatus.FAULT]


def test_an_emcy_latches_zero_torque_and_reset_recovers(cfg):
    r = _make(cfg, emcy_at_s=0.005, emcy_code=0x2310)
    try:
        got = r.run(15)
        assert r.driver.fault is not None and "EMCY" in r.driver.fault and "0x2310" in \
            r.driver.fault
        assert r.drive.state == FAULT and r.drive.plant.applied_torque == 0.0
        bad = _faulted(got)
        assert bad and not any(x.valid for x in bad)
        assert r.driver.diagnostics().level == Level.ERROR
        ok, msg = r.driver.reset()
        assert ok, msg
        r.run(6)
        assert r.drive.state == OPERATION_ENABLED and r.driver.fault is None
        assert r.drive.plant.applied_torque != 0.0 and r.last.valid
        assert r.drive.emcys == 1
    finally:
        r.close()


def test_a_drive_in_fault_without_emcy_latches_too(rig):
    rig.run(3)
    rig.drive.state = FAULT                        # e.g. its own protection, EMCY lost
    rig.run(2)
    assert rig.driver.fault is not None and "module reports a fault" in rig.driver.fault
    assert rig.drive.plant.applied_torque == 0.0


def test_a_lost_heartbeat_latches_zero_torque_and_reset_is_refused(cfg, cia):
    r = _make(cfg, heartbeat_lost_at_s=0.01)
    try:
        n = int((0.01 + cia.heartbeat_timeout_s) / r.dt) + 30
        r.run(n)
        assert r.driver.fault is not None and "heartbeat lost" in r.driver.fault
        assert r.drive.plant.applied_torque == 0.0 and r.drive.state == SWITCHED_ON
        assert r.driver.stats.heartbeat_timeouts == 1
        ok, msg = r.driver.reset()
        assert not ok and "no heartbeat" in msg
    finally:
        r.close()


def test_the_drive_leaving_operational_latches(rig):
    rig.run(3)
    other = can.Bus(interface="virtual", channel=rig.driver.params.channel, ignore_config=True)
    try:
        other.send(can.Message(arbitration_id=0, data=bytes([0x80, 1]), is_extended_id=False))
        rig.run(2, timeout=0.01)       # pre-operational: no PDOs answer
    finally:
        other.shutdown()
    assert rig.drive.nmt_state == 127
    assert rig.driver.fault is not None and "PRE-OPERATIONAL" in rig.driver.fault
    ok, msg = rig.driver.reset()
    assert not ok and "bring it up again" in msg


def test_a_configured_drive_started_by_another_master_latches(cfg):
    """Configure leaves the drive PRE-OPERATIONAL: a heartbeat reporting OPERATIONAL
    before this host's activate means another NMT master started it."""
    r = Rig(cfg, start=False)
    other = can.Bus(interface="virtual", channel=r.driver.params.channel, ignore_config=True)
    try:
        other.send(can.Message(arbitration_id=0, data=bytes([0x01, 1]), is_extended_id=False))
        r.drive.process_pending(0.5)
        r.driver.housekeeping()
        assert r.drive.nmt_state == 5
        assert r.driver.fault is not None and \
            "not PRE-OPERATIONAL: heartbeat reports OPERATIONAL" in r.driver.fault
        ok, msg = r.driver.reset()
        assert not ok and "bring it up again" in msg
    finally:
        other.shutdown()
        r.close()


def test_late_pdos_are_counted_and_warned(cfg):
    r = _make(cfg, late_pdo_probability=0.2, late_pdo_delay_s=1.5 * cfg.sample_time_s, seed=3)
    try:
        r.driver.diagnostics()
        r.run(200, timeout=0.002)
        s = r.driver.stats
        assert r.drive.late > 10
        assert s.late_answers > 0 and s.lost_samples > 0 and s.duplicate_answers > 0
        d = r.driver.diagnostics()
        assert d.level >= Level.WARN and "later than the period" in d.message
        assert r.driver.fault is None             # late, not unsafe: no latched fault
    finally:
        r.close()


def test_a_drive_that_refuses_to_enable_latches_a_fault(cfg, cia):
    r = _make(cfg, refuse_enable=True)
    try:
        r.run(int(cia.enable_timeout_s / r.dt) + 5)
        assert r.drive.state == SWITCHED_ON and r.drive.plant.applied_torque == 0.0
        assert r.driver.fault is not None and "did not reach OPERATION ENABLED" in r.driver.fault
        assert r.driver.stats.enable_timeouts == 1
    finally:
        r.close()


def test_malformed_and_foreign_frames_are_dropped_and_counted(rig):
    rig.run(2)
    other = can.Bus(interface="virtual", channel=rig.driver.params.channel, ignore_config=True)
    try:
        for msg in (can.Message(arbitration_id=0x181, data=b"\x00\x01", is_extended_id=False),
                    can.Message(arbitration_id=0x701, data=b"\x05\x00", is_extended_id=False),
                    can.Message(arbitration_id=0x081, data=b"\x00", is_extended_id=False),
                    can.Message(arbitration_id=0x182, data=bytes(8), is_extended_id=False)):
            other.send(msg)
        rig.run(2)
    finally:
        other.shutdown()
    s = rig.driver.stats
    assert s.malformed == {"tpdo_length": 1, "heartbeat_length": 1, "emcy_length": 1}
    assert s.foreign_frames == 1 and rig.driver.fault is None and rig.last.valid


# -- stopping, and losing the host --------------------------------------------------------------

def _reported_state(drive):
    """The state the drive's statusword reports (what a host reads from its TPDO)."""
    return state_of(drive._measured()[(0x6041, 0)])


def _set(drive, index, value, fmt="<h"):
    """An object of the drive set as its own tool would (before the host brings it up)."""
    drive.node.data_store[index] = {0: struct.pack(fmt, value)}
    drive._unit_cache = None


def test_stop_run_disables_the_drive_and_start_run_brings_it_back(rig):
    rig.run(5, torque=0.05)
    assert rig.drive.state == OPERATION_ENABLED and rig.drive.output_torque_nm != 0.0
    with rig.drive.serving():          # the drive answers the stop's SYNCs meanwhile
        sent = rig.driver.stop_run()
    drive = rig.drive
    # quick stop, 0x605A = 2 (the EDS): zero torque and SWITCH ON DISABLED, NMT pre-op
    assert _reported_state(drive) == SWITCH_ON_DISABLED and drive.output_torque_nm == 0.0
    # how many periods the stop took depends on when the drive's thread answered (a
    # loaded host: more); that it ended where 0x605A says, within its bound, does not
    assert drive.nmt_state == 127 and sent >= 1
    assert rig.driver.stats.stops == 1 and rig.driver.stats.stops_incomplete == 0
    # its heartbeat in PRE-OPERATIONAL is what the host asked for: no fault
    rig.k += 50
    rig.clock.t = rig.k * rig.dt
    drive.process_pending()
    rig.driver.housekeeping()
    assert rig.driver.fault is None and rig.driver.nmt_state == 127
    with drive.serving():
        rig.driver.start_run()         # NMT start again
    assert drive.nmt_state == 5
    rig.last = rig.driver.poll(1.0)[-1]       # the new run's state 0
    rig.run(5, torque=0.05)
    assert drive.state == OPERATION_ENABLED and rig.last.valid and rig.driver.fault is None


def test_shutdown_before_any_run_disables_the_drive(cfg):
    """configure then cleanup (or a stop signal) with no activate: bring-up left the
    drive SWITCHED ON, PRE-OPERATIONAL (PDOs ignored); the shutdown's quick stop goes
    by SDO and takes it to SWITCH ON DISABLED."""
    r = Rig(cfg, start=False)
    try:
        assert r.drive.state == SWITCHED_ON and r.drive.nmt_state == 127
        syncs = r.drive.syncs
        with r.drive.serving():
            assert r.driver.shutdown() == 0            # no RPDO: by SDO
        assert _reported_state(r.drive) == SWITCH_ON_DISABLED and r.drive.nmt_state == 127
        assert r.drive.output_torque_nm == 0.0 and r.drive.syncs == syncs
        s = r.driver.stats
        assert s.stops == 1 and s.stops_incomplete == 0 and s.host_heartbeats == 0
    finally:
        r.drive.bus.shutdown()


def test_a_stop_by_sdo_without_an_answer_is_bounded_and_reported(cfg, cia):
    """A configured drive that no longer answers (unplugged before activate): the
    stop gives up after its SDO timeout, counts the stop as incomplete, never raises."""
    quick = dataclasses.replace(cia, sdo_timeout_s=0.05)
    r = Rig(cfg, cia=quick, start=False)
    try:
        assert r.driver.shutdown() == 0             # the drive's thread is not serving
        s = r.driver.stats
        assert s.stops == 1 and s.stops_incomplete == 1 and s.sync_frames == 0
        assert r.drive.state == SWITCHED_ON         # (it heard nothing: nothing changed)
    finally:
        r.drive.bus.shutdown()


def test_a_quick_stop_option_5_to_8_leaves_the_drive_in_quick_stop_active(cfg):
    # quick stop ramp, then stay in QUICK STOP ACTIVE
    r = Rig(cfg, prepare=lambda drive: _set(drive, 0x605A, 6))
    try:
        assert r.driver.quick_stop_option == 6     # read at bring-up
        r.run(5, torque=0.05)
        assert r.drive.state == OPERATION_ENABLED
        with r.drive.serving():
            r.driver.shutdown()
        assert _reported_state(r.drive) == QUICK_STOP and r.drive.output_torque_nm == 0.0
        assert r.driver.stats.stops_incomplete == 0 and r.drive.nmt_state == 127
    finally:
        r.close()


def _silence(r, seconds):
    """The host gone without its stop (kill -9): no RPDO, no SYNC, no heartbeat; the
    drive's clock goes on."""
    end = r.clock.t + seconds
    while r.clock.t < end - 1e-12:
        r.clock.t += r.dt
        r.drive.process_pending()


def _emcy_codes(bus):
    codes = []
    while (msg := bus.recv(0.0)) is not None:
        if msg.arbitration_id == 0x81 and len(msg.data) == 8:
            codes.append(struct.unpack_from("<H", msg.data)[0])
    return codes


@pytest.mark.parametrize("abort_option, reaction", [(1, FAULT), (2, SWITCH_ON_DISABLED),
                                                    (3, SWITCH_ON_DISABLED)])
def test_a_silent_host_meets_the_drives_own_reaction(cfg, cia, abort_option, reaction):
    def prepare(drive):
        _set(drive, 0x6007, abort_option)
        _set(drive, 0x2005, 0, "<H")       # no SYNC supervision: the consumer alone
    r = Rig(cfg, prepare=prepare)
    try:
        assert r.driver.abort_option == abort_option    # read at bring-up
        consumer_s = cia.drive_consumer_time_ms * 1e-3
        assert r.drive._sdo_value(0x1016, 1) == (cia.host_node_id << 16) | \
            cia.drive_consumer_time_ms               # bring-up configured the consumer
        r.run(40, torque=0.05)
        assert r.drive.state == OPERATION_ENABLED and r.drive._host_heard_at is not None
        while r.driver.bus.recv(0.0) is not None:
            pass
        _silence(r, consumer_s / 2)
        assert r.drive.state == OPERATION_ENABLED    # not before the consumer time
        _silence(r, consumer_s / 2 + 2 * cia.host_heartbeat_period_ms * 1e-3)
        assert _reported_state(r.drive) == reaction and r.drive.output_torque_nm == 0.0
        assert r.drive.host_losses == 1
        assert _emcy_codes(r.driver.bus) == [EMCY_HEARTBEAT_LOST]
        _silence(r, consumer_s)
        assert r.drive.host_losses == 1              # one loss, one reaction
    finally:
        r.close()


def test_a_hung_loop_with_its_heartbeat_alive_meets_the_sync_supervision(cfg):
    """The host's heartbeat goes on (housekeeping) but no SYNC: the drive's SYNC loss
    timeout 0x2005 (100 ms in the EDS) ends OPERATION ENABLED all the same."""
    r = Rig(cfg)
    try:
        r.run(5, torque=0.05)
        while r.driver.bus.recv(0.0) is not None:
            pass
        timeout_s = r.drive._sdo_value(0x2005) * 1e-3
        end = r.clock.t + timeout_s + 5 * r.dt
        while r.clock.t < end:
            r.clock.t += r.dt
            r.driver.housekeeping()
            r.drive.process_pending()
        assert r.drive.state == FAULT and r.drive.output_torque_nm == 0.0
        # the host (alive here) hears the drive's EMCY and latches it
        assert r.driver.last_emcy.code == EMCY_SYNC_LOST and "EMCY" in r.driver.fault
        assert r.drive._host_heard_at is not None and not r.drive._host_lost
    finally:
        r.close()


def test_diagnostics_say_the_drive_is_unknown_while_its_heartbeat_is_missing(cfg, cia):
    r = _make(cfg, heartbeat_lost_at_s=0.01)
    try:
        r.run(5)
        values = r.driver.diagnostics().values
        assert values["nmt_state"] == "OPERATIONAL" and values["heartbeat"] == "ok"
        r.run(int((0.01 + cia.heartbeat_timeout_s) / r.dt) + 10)
        values = r.driver.diagnostics().values
        assert values["heartbeat"] == "lost"
        assert values["nmt_state"] == "LOST" and values["drive_state"] == "UNKNOWN"
        assert values["last_heard_nmt_state"] == "OPERATIONAL"
    finally:
        r.close()


@pytest.mark.parametrize("entry, bad, key", [
    ("[1017]\nParameterName=Producer heartbeat time\nObjectType=0x7\nDataType=0x0006\n"
     "AccessType=rw\nDefaultValue=0", "-20", "[1017]"),
    ("[1017]\nParameterName=Producer heartbeat time\nObjectType=0x7\nDataType=0x0006\n"
     "AccessType=rw\nDefaultValue=0", "twenty", "[1017]"),
    ("DefaultValue=0x007F0064", None, "[1016sub1]"),
    ("[6007]\nParameterName=Abort connection option code\nObjectType=0x7\n"
     "DataType=0x0003\nAccessType=rw\nDefaultValue=1", "9", "0x6007"),
])
def test_the_drive_refuses_a_bad_eds_value_in_one_line(tmp_path, capsys, entry, bad, key):
    text = (ROOT / "config" / "sea_cia402.eds").read_text()
    assert entry in text
    changed = entry.rsplit("=", 1)[0] + "=" + bad if bad is not None else "DefaultValue=-1"
    eds = tmp_path / "bad.eds"
    eds.write_text(text.replace(entry, changed))
    assert main(["--interface", "virtual", "--channel", f"bad-eds-{time.monotonic_ns()}",
                 "--eds", str(eds), "--duration", "0"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(eds) in err and key in err, err


def test_the_drive_process_says_a_bad_eds_value_in_one_line_and_nothing_more(tmp_path):
    """As a process: the bus it opened is shut down, so python-can adds no warning at
    exit (a second line)."""
    text = (ROOT / "config" / "sea_cia402.eds").read_text()
    eds = tmp_path / "bad.eds"
    eds.write_text(text.replace("DefaultValue=0x007F0064", "DefaultValue=-1"))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT / "sea_control"), str(ROOT / "sea_sim"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "sea_sim.sim.cia402_drive", "--interface",
                           "virtual", "--eds", str(eds), "--duration", "0"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and \
        "[1016sub1]" in proc.stderr, proc.stderr


# -- across processes: udp_multicast on loopback ------------------------------------------------

GROUP = "239.74.163.3"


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


@pytest.mark.slow  # the drive process imports scipy (via the stack) first: ~15 s on 2 loaded cores
def test_udp_multicast_across_two_processes(cfg, cia):
    port = 44000 + random.Random(os.getpid()).randrange(700)
    why = _multicast_works(port)
    if why:
        pytest.skip(f"udp_multicast unusable here: {why}")
    node = 6
    params = dataclasses.replace(load_can_config(), protocol="cia402", interface="udp_multicast",
                                 channel=GROUP, udp_port=port, node_id=node)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT / "sea_control"), str(ROOT / "sea_sim"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "sea_sim.sim.cia402_drive", "--interface",
                             "udp_multicast", "--channel", GROUP, "--port", str(port),
                             "--node-id", str(node), "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    # generous timeouts: this checks the exchange across processes, not a loaded host's timing
    slack = dataclasses.replace(cia, boot_timeout_s=20.0, heartbeat_timeout_s=10.0,
                                enable_timeout_s=10.0)
    driver = Cia402Driver.open(params, slack,
                               cfg.plant.spring_stiffness, cfg.plant.gear_ratio,
                               safety=cfg.safety, period_s=cfg.sample_time_s)
    try:
        # the drive process needs a moment to import and open its socket
        deadline = time.monotonic() + 30.0
        while proc.stdout.readline().find("cia402_drive: node") < 0:
            assert proc.poll() is None, proc.communicate()   # ended: its output
            assert time.monotonic() < deadline, "the drive process never said it was up"
        driver.bring_up()
        driver.start_run()
        local = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
        last = driver.poll(2.0)[-1]
        torques = 0.05 * np.sin(np.arange(200) * 0.05)
        for tau in torques:
            driver.command(last.seq, float(tau), run_id=last.run_id, controller_id="test")
            driver.tick()
            got = driver.poll(0.5)
            assert got, "no answer from the drive process"
            last = got[-1]
            local.step(last.applied_motor_torque)   # the torque as the PDO carried it
            assert last.deflection == pytest.approx(local.deflection, abs=1e-8)
        assert last.seq == 200 and driver.drive_state == OPERATION_ENABLED
        assert driver.stats.counter_errors == 0 and driver.fault is None
        assert driver.stats.own_frames >= 400      # multicast loops our RPDO + SYNC back
    finally:
        driver.stop_run()
        driver.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    # the stop: quick stop from the next SYNC (201; a later one when the drive process
    # answered late) takes the drive to SWITCH ON DISABLED (0x605A = 2), then NMT
    # pre-operational
    assert summary["syncs"] >= 201 and summary["state"] == "SWITCH ON DISABLED", out
    assert summary["nmt_state"] == 127 and summary["host_losses"] == 0, out


@pytest.mark.parametrize("argv, message", [(["--node-id", "200"], "--node-id 200"),
                                           (["--config", "/nonexistent.yaml"], "cannot read")])
def test_the_drive_command_refuses_bad_arguments_in_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
