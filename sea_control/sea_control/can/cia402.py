"""The CAN driver core for a CANopen CiA 402 drive (``can.protocol: cia402``), no rclpy.

The same driver as the DBC one (``sea_control.can.driver.CanDriver``, subclassed):
the same ``command()``, runs, arming, watchdog, envelope, latched faults and
reset (the same ``sea_control.actuator_guard.ActuatorGuard``), bus-fault handling
and diagnostics. Only the frames differ (their codec and units:
``sea_control.can.cia402_codec``):

* **Bring-up** (``bring_up()``, blocking, the node's configure): NMT reset
  communication and the boot-up message, NMT enter pre-operational; over SDO
  the heartbeat producer time (0x1017), the heartbeat consumer (0x1016:01), the
  communication cycle period (0x1006) and interpolation period (0x60C2), the
  PDO mapping of config/cia402.yaml (transmission type 1: every SYNC), cyclic
  synchronous torque mode (0x6060 = 10, checked in 0x6061), the units (rated
  torque 0x6076 [mN m], encoder increments 0x608F), the reactions (0x6007,
  0x605A), a heartbeat in PRE-OPERATIONAL, the power state machine up to
  SWITCHED ON (clearing a fault first). The drive is left there: PRE-OPERATIONAL
  (no PDOs, no SYNC), no torque, and no host heartbeat sent yet.
* **Start** (``start_run()``, the node's activate, every one): NMT start, the
  drive's OPERATIONAL heartbeat (its sample sent on NMT start is the run's state
  0), then the host's heartbeat from then on.
* **Each period** (``tick()``): RPDO1 (controlword, target torque in per mille
  of the rated torque) then SYNC. The drive applies the torque and answers
  with its TPDOs (statusword, torque, position, velocity, the second encoder);
  the TPDOs received after a SYNC are that SYNC's sample. CANopen PDOs carry no
  counter, so the driver numbers the SYNCs itself (4 bits, as the DBC's alive
  counter): a period without a complete answer is a lost sample, a second
  answer in one period is dropped and counted. A TPDO that is late by more than
  a period arrives in the next period and is taken as its sample: one period
  old, undetectable without a drive-side counter (docs/can.md).
* **The CiA 402 state machine**: the controlword moves the drive one
  transition per period toward OPERATION ENABLED while the run is armed and
  commands are fresh, toward SWITCHED ON (torque off) otherwise. A drive that
  does not reach OPERATION ENABLED within ``cia402.enable_timeout_s`` latches a
  fault. ``reset()`` sends fault reset (a rising edge of bit 7) to a drive in
  FAULT.
* **Latched faults with zero torque**, besides the DBC driver's: the drive in
  FAULT, an EMCY with an error code, no heartbeat for
  ``cia402.heartbeat_timeout_s`` (heartbeat consumer), a heartbeat reporting
  any NMT state but the one the host put the drive in.
* **The host's heartbeat** (0x700 + ``cia402.host_node_id`` every
  ``cia402.host_heartbeat_period_ms``, from ``tick()`` in a run and from
  ``housekeeping()`` between runs), from the first NMT start after bring-up
  until the bus closes. The drive's heartbeat consumer (0x1016:01,
  ``cia402.drive_consumer_time_ms``, written at bring-up) starts at the first
  one it hears (CiA 301), so a driver configured but not yet activated (while
  the other drivers of its process bring theirs up) has no host for its drive to
  lose; from activate on, a host that dies without its stop (kill -9, a hung
  loop, a cut cable) is met by the drive's own reaction (0x6007), read and
  logged at bring-up with 0x605A.
* **Every stop** (``stop_run``: deactivate; ``shutdown``: cleanup, shutdown, a
  stop signal, a failed transition): RPDOs with quick stop (controlword 0x0002,
  zero torque) and SYNC until the drive reports where its 0x605A quick stop
  option code ends (SWITCH ON DISABLED, or QUICK STOP ACTIVE for codes 5..8) or
  FAULT, for at most ``cia402.disable_timeout_s``; then NMT pre-operational (no
  PDOs and no SYNC expected; not NMT stop, which is one of the events 0x6007
  reacts to). A drive not OPERATIONAL (configured, never started; or stopped
  already) ignores PDOs: its quick stop goes by SDO (controlword 0x6040, the
  statusword 0x6041 read back), bounded alike, then NMT pre-operational.

Units: torque [N m] = per mille x 0x6076 [mN m] / 1e6; motor angle [rad] =
increments x 2 pi / increments per revolution; the second encoder's
increments per rad from config/cia402.yaml. With a deflection encoder the link
angle is theta_m / N - theta_d, with a link encoder the deflection is; the
velocity of the other side is the difference quotient over the period.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

import can
import canopen
from canopen.emcy import EMCY_STRUCT, EmcyError
from canopen.nmt import NMT_STATES
from canopen.sdo.exceptions import SdoError

from sea_control.can.bus import open_bus
from sea_control.can.cia402_config import (CONTROLWORD, POSITION_ACTUAL, STATUSWORD,
                                           TARGET_TORQUE, TORQUE_ACTUAL, VELOCITY_ACTUAL,
                                           Cia402Layout, Cia402Params, eds_path, layout,
                                           load_od)
from sea_control.can.cia402_state import (ABORT_OPTIONS, CST_MODE, CW_QUICK_STOP, FAULT,
                                          FAULT_REACTION, NOT_READY, OPERATION_ENABLED,
                                          QUICK_STOP_OPTION_DEFAULT, SW_INTERNAL_LIMIT,
                                          SWITCH_ON_DISABLED, SWITCHED_ON, controlword_toward,
                                          quick_stop_end, state_of)
from sea_control.can.codec import (COUNTER_MODULUS, FrameKind, KinematicsFrame, StatusFrame)
from sea_control.can.config import CanParams
from sea_control.can.cia402_codec import (SYNC_ID, Cia402Codec, Cia402Error, Cia402Units,
                                          check_cia402_params, units_from_od, INT32_MAX)
from sea_control.can.bus_claims import ClaimItem
from sea_control.can.driver import CanDriver
from sea_control.can.records import BusState, Diagnostics, DriverStats, SentFrame, StateRecord
from sea_control.params import SafetyParams
from sea_control.safety import Level

__all__ = ["Cia402Driver", "Cia402Codec", "Cia402Units", "Cia402Stats", "Cia402Error",
           "check_cia402_params", "units_from_od", "NMT_OPERATIONAL", "SYNC_ID"]


NMT_OPERATIONAL = 5
NMT_PRE_OPERATIONAL = 127
_NMT_ENTER_PRE_OPERATIONAL = 0x80
# periods in a row with two TPDO sets after one SYNC that latch a fault
_DUPLICATE_STREAK = 3


@dataclass
class Cia402Stats(DriverStats):
    """DriverStats plus the CANopen events."""
    sync_frames: int = 0
    emcy_frames: int = 0
    heartbeats: int = 0
    heartbeat_timeouts: int = 0
    nmt_state_errors: int = 0      # a heartbeat reporting anything but OPERATIONAL
    enable_timeouts: int = 0       # OPERATION ENABLED not reached in time
    incomplete_answers: int = 0    # some TPDOs of a SYNC missing when the next went out
    sdo_frames: int = 0            # SDO answers outside bring-up (ignored)
    host_heartbeats: int = 0       # the host's own heartbeats sent
    stops: int = 0                 # disabling sequences run
    stops_incomplete: int = 0      # ...that ended at disable_timeout_s, the drive not there


class _BringUpListener(can.Listener):
    """While canopen talks to the drive (bring-up, NMT start, a stop by SDO) a
    notifier thread reads the bus: frames go to canopen (SDO answers, heartbeats);
    after NMT start the drive's PDOs and EMCYs are also kept for the driver, so the
    first sample is not lost to the thread."""

    def __init__(self, driver: "Cia402Driver"):
        self.driver = driver
        codec = driver.codec
        self._keep = set(codec.tpdo_ids) | {codec.emcy_id}

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        self.driver.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        if self.driver._keep_frames and msg.arbitration_id in self._keep:
            self.driver._early.append(msg)


class Cia402Driver(CanDriver):
    """Parameters
    ----------
    bus : can.BusABC
        An open bus; the driver owns it.
    params : CanParams
        The ``can`` section (node id, timeouts, limits).
    cia : Cia402Params
        The ``cia402`` section (EDS, PDO mapping, units, heartbeat, enable timeout).
    spring_stiffness, gear_ratio, clock, bus_factory, safety, period_s, plant
        As for ``CanDriver``.
    od : canopen.ObjectDictionary, optional
        The drive's object dictionary (default: from ``cia.eds_file``).
    """

    def __init__(self, bus: can.BusABC, params: CanParams, cia: Cia402Params,
                 spring_stiffness: float, gear_ratio: float,
                 clock: Callable[[], float] = time.monotonic,
                 bus_factory: Callable[[], can.BusABC] | None = None, *,
                 safety: SafetyParams | None = None, period_s: float | None = None, od=None,
                 plant=None, log: logging.Logger | None = None):
        self.cia = cia
        self.od = od if od is not None else load_od(cia, params.node_id)
        self.pdo_layout = layout(cia, self.od)
        self.units = units_from_od(cia, self.od)
        codec = Cia402Codec(params.node_id, self.pdo_layout, self.units, cia.second_encoder,
                            eds_path(cia), cia.host_node_id, cia.sync_cob_id)
        super().__init__(bus, codec, params, spring_stiffness, gear_ratio, clock, bus_factory,
                         safety=safety, period_s=period_s, plant=plant, log=log)
        self.stats = Cia402Stats(**dataclasses.asdict(self.stats))
        self._diag_prev = self.counters()
        self.network = canopen.Network(bus)
        self.node = canopen.RemoteNode(params.node_id, self.od)
        self.network.add_node(self.node)
        self._hb_lock = threading.Condition()
        self._hb_seen: list[int] = []      # NMT states heard during bring-up
        self.node.nmt.add_heartbeat_callback(self._bring_up_heartbeat)
        self.brought_up = False
        # drive side as last heard
        self.statusword: int | None = None
        self.drive_state = "UNKNOWN"
        self.nmt_state: int | None = None
        self._hb_time = clock()
        self.last_emcy: EmcyError | None = None
        self._enable_since: float | None = None
        self._reset_at = -math.inf
        # the SYNC windows: answers are numbered by the SYNC they follow
        self._window = 0
        self._partial: dict[int, bytes] = {}
        self._window_answered = False
        self._duplicate_window, self._duplicate_streak = -2, 0
        self._pending: list[StateRecord] = []
        self._prev_second: tuple[int, float] | None = None
        self._keep_frames = False
        self._early: list = []             # the drive's frames the bring-up listener kept
        # the host's side of the NMT: the drive OPERATIONAL (from start_run until a stop
        # put it in PRE-OPERATIONAL); the host's own heartbeat, on from the first NMT
        # start after bring-up (the drive's consumer starts at the first one it hears)
        self._operational = False
        self._host_heartbeat_on = False
        self._host_hb_due = -math.inf
        self._stopping = False
        # the drive's reactions, as read at bring-up (None: not in its EDS)
        self.abort_option: int | None = None          # 0x6007
        self.quick_stop_option = QUICK_STOP_OPTION_DEFAULT   # 0x605A

    # -- parameters -----------------------------------------------------------------------
    def _claim_items(self, params: CanParams) -> list[ClaimItem]:
        """The drive's node id, the host's, and every COB-ID either sends (the SYNC's
        among them)."""
        cob_key = {self.codec.sync_id: "cia402.sync_cob_id",
                   self.codec.host_heartbeat_id: "cia402.host_node_id"}
        return [ClaimItem("node id", self.codec.node_id, "can.node_id"),
                ClaimItem("node id", self.cia.host_node_id, "cia402.host_node_id")] + [
            ClaimItem("COB-ID", cob, cob_key.get(cob, "can.node_id"))
            for cob in self.codec.cob_ids()]

    def probe_s(self) -> float:
        """Long enough for another host's RPDO and SYNC (every period) and its heartbeat."""
        return max(super().probe_s(), 2e-3 * self.cia.host_heartbeat_period_ms)

    def _check_params(self, p: CanParams, safety: SafetyParams) -> None:
        super()._check_params(p, safety)
        check_cia402_params(p, self.cia, self.codec.units, self.period_s)

    def update_cia402(self, cia: Cia402Params) -> None:
        """Take new run-time cia402 values (heartbeat and enable timeouts); the rest
        (read_only) needs a new driver. ValueError if inconsistent."""
        check_cia402_params(self.params, cia, self.codec.units, self.period_s)
        self.cia = cia

    # -- bring-up ---------------------------------------------------------------------------
    def _bring_up_heartbeat(self, state: int) -> None:
        with self._hb_lock:
            self._hb_seen.append(state)
            self._hb_lock.notify_all()

    def _wait_heartbeat(self, states: set[int], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        with self._hb_lock:
            while not any(s in states for s in self._hb_seen):
                left = deadline - time.monotonic()
                if left <= 0:
                    heard = ", ".join(NMT_STATES.get(s, str(s)) for s in self._hb_seen)
                    raise Cia402Error(f"node {self.codec.node_id}: {what} within {timeout:g} s"
                                      + (f" (heard: {heard})" if heard else
                                         " (nothing heard: is the drive powered, on this bus, "
                                         "at this node id and bit rate?)"))
                self._hb_lock.wait(left)

    def _sdo(self, index: int, sub: int, value=None, what: str = ""):
        """One SDO upload (``value`` None) or download; Cia402Error naming the object."""
        name = self._name(index, sub) if index in self.od else what
        try:
            obj = self.node.sdo[index]
            if not isinstance(self.od[index], canopen.objectdictionary.ODVariable):
                obj = obj[sub]
            if value is None:
                return obj.raw
            obj.raw = value
            return value
        except (SdoError, KeyError, struct.error, ValueError) as err:
            verb = "reading" if value is None else f"writing {value!r} to"
            raise Cia402Error(f"node {self.codec.node_id}: SDO {verb} 0x{index:04X}:{sub:02X} "
                              f"({name}) failed: {err}") from None

    def _name(self, index: int, sub: int) -> str:
        try:
            obj = self.od[index]
            return obj.name if isinstance(obj, canopen.objectdictionary.ODVariable) \
                else f"{obj.name}: {obj[sub].name}"
        except KeyError:
            return "not in the EDS"

    @contextlib.contextmanager
    def _canopen_session(self, what: str):
        """canopen talks to the drive meanwhile (a notifier thread reads the bus);
        Cia402Error naming ``what`` for anything else canopen or the bus raises."""
        self.network.bus = self.bus         # (a reset may have reopened the bus)
        self.node.sdo.RESPONSE_TIMEOUT = self.cia.sdo_timeout_s
        notifier = None
        try:
            notifier = can.Notifier(self.bus, [_BringUpListener(self)], timeout=0.01)
            yield
        except Cia402Error:
            raise
        except Exception as err:  # noqa: BLE001 - canopen and the bus raise many kinds
            raise Cia402Error(f"node {self.codec.node_id}: {what} failed: {err}") from None
        finally:
            if notifier is not None:
                notifier.stop()
            self._keep_frames = False

    def bring_up(self) -> None:
        """Configure the drive and leave it SWITCHED ON in PRE-OPERATIONAL, with no
        host heartbeat yet (see the module docstring; ``start_run`` starts it).
        Blocking, for at most the boot, SDO and enable timeouts; Cia402Error says
        what failed."""
        cia, node_id = self.cia, self.codec.node_id
        # a new bring-up resets the drive's communication, its consumer with it: the
        # host's heartbeat waits for the next start
        self.brought_up = self._operational = self._host_heartbeat_on = False
        with self._canopen_session("bring-up"):
            with self._hb_lock:
                self._hb_seen.clear()
            if cia.reset_communication:
                self.node.nmt.state = "RESET COMMUNICATION"
                self._wait_heartbeat({0}, cia.boot_timeout_s,
                                     "no boot-up message after NMT reset communication")
            with self._hb_lock:
                self._hb_seen.clear()
            self.node.nmt.state = "PRE-OPERATIONAL"
            self._configure_sdo()
            self._configure_pdos()
            self._sdo(0x6060, 0, CST_MODE, "modes of operation")
            self._wait_sdo(0x6061, 0, lambda v: v == CST_MODE,
                           f"the drive did not take cyclic synchronous torque mode (0x6060 = "
                           f"{CST_MODE})")
            self._read_units()
            self._read_reactions()
            # (0x1017 is written: a heartbeat every period from then on, if not on the
            # command itself)
            self._wait_heartbeat({NMT_PRE_OPERATIONAL}, cia.boot_timeout_s,
                                 "no heartbeat in PRE-OPERATIONAL after NMT enter "
                                 "pre-operational")
            self._switch_on()
        self.nmt_state, self._hb_time = NMT_PRE_OPERATIONAL, self._clock()
        self.brought_up = True
        self.log.info("CiA 402 drive %d configured: PRE-OPERATIONAL, %s, cyclic synchronous "
                  "torque mode; rated torque %g N m, %d increments/rev; on host loss: %s; NMT "
                  "start and the host heartbeat at activate", node_id, self.drive_state,
                  self.units.rated_torque_nm, self.units.motor_increments_per_rev,
                  self._reaction_text())

    def _nmt_start(self) -> None:
        """NMT start and the OPERATIONAL heartbeat (in a canopen session)."""
        with self._hb_lock:
            self._hb_seen.clear()
        self._keep_frames = True     # from NMT start on, the PDOs are the driver's
        self.node.nmt.state = "OPERATIONAL"
        self._wait_heartbeat({NMT_OPERATIONAL}, self.cia.boot_timeout_s,
                             "no heartbeat in OPERATIONAL after NMT start")

    def _now_operational(self) -> None:
        """The drive is OPERATIONAL: its heartbeat fresh, the host's own from now on."""
        self.nmt_state, self._hb_time = NMT_OPERATIONAL, self._clock()
        self._operational = self._host_heartbeat_on = True
        self._host_hb_due = -math.inf
        self._produce_heartbeat(self._clock())   # the drive's consumer starts on it

    def _read_reactions(self) -> None:
        """0x6007 and 0x605A, where the EDS has them: where a stop ends, what the
        drive does on its own when the host is lost."""
        if 0x6007 in self.od:
            self.abort_option = int(self._sdo(0x6007, 0, what="abort connection option code"))
            if self.abort_option == 0:
                self.log.warning("drive %d: abort connection option code 0x6007 = 0: the drive "
                             "takes no action when it loses the host", self.codec.node_id)
        if 0x605A in self.od:
            self.quick_stop_option = int(self._sdo(0x605A, 0, what="quick stop option code"))

    def _reaction_text(self) -> str:
        consumer = (f"consumer heartbeat {self.cia.drive_consumer_time_ms} ms"
                    if self.cia.drive_consumer_time_ms and 0x1016 in self.od
                    else "no consumer heartbeat set")
        reaction = ABORT_OPTIONS.get(self.abort_option, f"vendor code {self.abort_option}") \
            if self.abort_option is not None else "0x6007 not in the EDS"
        return (f"{consumer}, {reaction}; a stop ends in "
                f"{quick_stop_end(self.quick_stop_option)} (0x605A = {self.quick_stop_option})")

    def _configure_sdo(self) -> None:
        self._sdo(0x1017, 0, self.cia.heartbeat_period_ms, "producer heartbeat time")
        sync = self.cia.sync_cob_id
        if 0x1005 in self.od:
            # bit 30 clear: the drive consumes the SYNC, it does not produce one
            self._sdo(0x1005, 0, sync, "COB-ID SYNC")
        elif sync != SYNC_ID:
            raise Cia402Error(f"node {self.codec.node_id}: 'cia402.sync_cob_id' = "
                              f"0x{sync:03X} but the EDS has no COB-ID SYNC 0x1005: the "
                              f"drive takes the SYNC on 0x{SYNC_ID:03X} only")
        if self.cia.drive_consumer_time_ms:
            if 0x1016 in self.od:
                # sub-index 1: node id in bits 16..22, time [ms] in bits 0..15 (CiA 301)
                self._sdo(0x1016, 1, (self.cia.host_node_id << 16)
                          | self.cia.drive_consumer_time_ms, "consumer heartbeat time")
            else:
                self.log.warning("drive %d has no consumer heartbeat time 0x1016 in its EDS: it "
                             "will not notice a lost host (set its own communication "
                             "monitoring with the vendor's tool)", self.codec.node_id)
        if 0x1006 in self.od:
            self._sdo(0x1006, 0, int(round(self.period_s * 1e6)), "communication cycle period")
        if 0x60C2 in self.od:
            for exponent in (-3, -4, -5, -6):
                value = self.period_s / 10.0 ** exponent
                if abs(value - round(value)) < 1e-9 and 1 <= round(value) <= 255:
                    self._sdo(0x60C2, 1, int(round(value)), "interpolation time period")
                    self._sdo(0x60C2, 2, exponent, "interpolation time index")
                    break

    def _configure_pdos(self) -> None:
        """The mapping of config/cia402.yaml, transmission type 1; other PDOs disabled."""
        for maps, wanted in ((self.node.rpdo, self.pdo_layout.rpdos),
                             (self.node.tpdo, self.pdo_layout.tpdos)):
            for number, pdo in maps.map.items():
                try:
                    pdo.read(from_od=True)
                    pdo.clear()
                    for obj in wanted.get(number, ()):
                        pdo.add_variable(obj.index, obj.subindex)
                    pdo.trans_type = 1
                    pdo.enabled = number in wanted
                    pdo.save()
                except (SdoError, KeyError) as err:
                    kind = "RPDO" if maps is self.node.rpdo else "TPDO"
                    raise Cia402Error(f"node {self.codec.node_id}: mapping {kind}{number} "
                                      f"failed: {err}") from None

    def _read_units(self) -> None:
        rated = self._sdo(0x6076, 0, what="motor rated torque")
        increments = None
        if not self.cia.motor_increments_per_rev:
            inc = self._sdo(0x608F, 1, what="position encoder resolution: increments")
            revs = self._sdo(0x608F, 2, what="position encoder resolution: revolutions") or 1
            increments = int(inc // revs)
        try:
            units = units_from_od(self.cia, self.od, rated, increments)
            check_cia402_params(self.params, self.cia, units, self.period_s)
        except ValueError as err:
            raise Cia402Error(f"node {self.codec.node_id}: {err}") from None
        self.units = self.codec.units = units
        self._torque_lsb = units.torque_nm_per_unit

    def _wait_sdo(self, index: int, sub: int, ok, what: str):
        deadline = time.monotonic() + self.cia.enable_timeout_s + self.cia.sdo_timeout_s
        while True:
            value = self._sdo(index, sub)
            if ok(value):
                return value
            if time.monotonic() > deadline:
                raise Cia402Error(f"node {self.codec.node_id}: {what}: 0x{index:04X} reads "
                                  f"{value}")
            time.sleep(0.002)

    def _switch_on(self) -> None:
        """Over SDO up to SWITCHED ON (power stage ready, no torque); a drive in FAULT
        gets a fault reset first."""
        deadline = time.monotonic() + self.cia.enable_timeout_s + self.cia.sdo_timeout_s
        previous = None
        while True:
            sw = self._sdo(0x6041, 0, what="statusword")
            state = state_of(sw)
            self.statusword, self.drive_state = sw, state
            if state == SWITCHED_ON:
                return
            if time.monotonic() > deadline:
                raise Cia402Error(f"node {self.codec.node_id}: the drive did not reach "
                                  f"SWITCHED ON within {self.cia.enable_timeout_s:g} s: "
                                  f"{state} (statusword 0x{sw:04X})")
            if state == FAULT and previous == FAULT:
                self._sdo(0x6040, 0, 0, "controlword")   # bit 7 low, for the next edge
            cw = controlword_toward(state, enable=False, fault_reset=state == FAULT)
            self._sdo(0x6040, 0, cw, "controlword")
            previous = state
            time.sleep(0.002)

    # -- one period ---------------------------------------------------------------------------
    def tick(self) -> bool:
        """This period's RPDO and SYNC (and the host's heartbeat when due); True if the
        RPDO and the SYNC went out."""
        self._drain()
        now = self._clock()
        if self.running:
            self._check_module(now)
        self._check_heartbeat(now)
        with self._lock:
            torque, enable, seq, timed_out = self._choose(now)
            fault_reset = self._reset_frames > 0
            epoch = self._reset_epoch
        self._check_enable(enable, now)
        if self.fault is not None or self._stopping:
            torque, enable = 0.0, False
        cw = CW_QUICK_STOP if self._stopping else \
            controlword_toward(self.drive_state, enable, fault_reset)
        if now < self._tx_resume_at:
            self.stats.tx_skipped_backoff += 1
            return False
        self._produce_heartbeat(now)
        units = self.codec.torque_units(torque) if enable else 0
        if not self._send(self.codec.encode_rpdo(cw, units), now):
            return False
        if not self._send(can.Message(arbitration_id=self.codec.sync_id, data=b"",
                                      is_extended_id=False), now):
            return False
        self.stats.sync_frames += 1
        if self._partial and not self._window_answered:
            self.stats.incomplete_answers += 1
        self._window += 1
        self._partial, self._window_answered = {}, False
        counter = self._window % COUNTER_MODULUS
        self._sent[counter] = SentFrame(seq, units * self.codec.units.torque_nm_per_unit,
                                    timed_out, epoch, now)
        self._awaiting, self._sent_any, self._answer_due = counter, True, True
        if fault_reset:
            with self._lock:
                self._reset_frames = max(self._reset_frames - 1, 0)
        return True

    def _produce_heartbeat(self, now: float) -> None:
        """The host's heartbeat, every cia402.host_heartbeat_period_ms from the first
        NMT start after bring-up while the bus is open (the drive's consumer 0x1016
        watches it from the first one on)."""
        if now < self._host_hb_due or not self._host_heartbeat_on:
            return
        self._host_hb_due = now + self.cia.host_heartbeat_period_ms * 1e-3
        if self._send(self.codec.encode_host_heartbeat(), now):
            self.stats.host_heartbeats += 1

    def housekeeping(self) -> float:
        """Between runs (the node inactive, the bus open): the drive's frames handled
        (its heartbeat watched; no states: no run is open) and, once a run started the
        drive, the host's heartbeat sent when due. Returns the clock time [s] of the
        next call. Never raises."""
        try:
            for _ in range(256):
                msg = self._recv(0.0)
                if msg is None:
                    break
                self.handle(msg)
            now = self._clock()
            self._check_heartbeat(now)
            if now >= self._tx_resume_at:
                self._produce_heartbeat(now)
        except Exception as err:  # noqa: BLE001 - the node's loop must go on
            self.log.error("housekeeping failed: %s", err)
        now = self._clock()
        due = self._host_hb_due if self._host_heartbeat_on else \
            now + self.cia.host_heartbeat_period_ms * 1e-3
        return max(due, now + self.period_s)

    def _stop_device(self, zero_frames: int = 0) -> int:
        """The drive's disabling sequence (the module docstring, "Every stop"):
        bounded by cia402.disable_timeout_s, then NMT pre-operational. Returns the
        RPDO + SYNC pairs sent."""
        self._device_stopped = True
        if not self.brought_up:
            return 0           # not configured by this driver: nothing to undo
        if not self._operational:
            return self._stop_by_sdo()     # PDOs would not be heard
        done = self._stopped_states()
        periods = max(2, math.ceil(self.cia.disable_timeout_s / self.period_s))
        sent, reached = 0, False
        self.stats.stops += 1
        self._stopping = True
        try:
            for _ in range(periods):
                sent += self.tick()
                answered = self.poll(self.period_s)
                if answered and self.drive_state in done:
                    reached = True
                    break
        finally:
            self._stopping = False
            self._send(self.codec.encode_nmt(_NMT_ENTER_PRE_OPERATIONAL), self._clock())
            self._operational = False
            self._pending.clear()
        if reached:
            self.log.info("run %08x stopped: drive %d %s (quick stop, %d periods), NMT "
                      "pre-operational", self.run_id, self.codec.node_id, self.drive_state, sent)
        else:
            self.stats.stops_incomplete += 1
            self.log.error("run %08x stopped: drive %d not disabled within %g ms of quick stop "
                       "(last heard: %s); NMT pre-operational sent", self.run_id,
                       self.codec.node_id, self.cia.disable_timeout_s * 1e3, self.drive_state)
        return sent

    def _stopped_states(self) -> set[str]:
        """Where a stop may end: where 0x605A's quick stop ends, or without power."""
        return {SWITCH_ON_DISABLED, FAULT, NOT_READY, quick_stop_end(self.quick_stop_option)}

    def _stop_by_sdo(self) -> int:
        """The disabling sequence for a drive that is not OPERATIONAL (configure left it
        SWITCHED ON in PRE-OPERATIONAL; or a stop or a failed start left it): it ignores
        PDOs, so quick stop as an SDO download of the controlword 0x6040, the statusword
        0x6041 read by SDO until a stopped state, for at most cia402.disable_timeout_s
        (and one SDO timeout); then NMT pre-operational. Returns 0 (no RPDO sent)."""
        done = self._stopped_states()
        self.stats.stops += 1
        reached, why = False, ""
        deadline = time.monotonic() + self.cia.disable_timeout_s
        try:
            with self._canopen_session("the stop by SDO"):
                commanded = False
                while True:
                    sw = self._sdo(0x6041, 0, what="statusword")
                    self.statusword, self.drive_state = sw, state_of(sw)
                    if self.drive_state in done:
                        reached = True
                        break
                    if time.monotonic() > deadline:
                        break
                    if not commanded:
                        self._sdo(0x6040, 0, CW_QUICK_STOP, "controlword")
                        commanded = True
                    else:
                        time.sleep(0.002)
        except Cia402Error as err:
            why = f": {err}"
        finally:
            self._send(self.codec.encode_nmt(_NMT_ENTER_PRE_OPERATIONAL), self._clock())
        if reached:
            self.log.info("run %08x stopped: drive %d %s (quick stop by SDO: not OPERATIONAL), "
                      "NMT pre-operational", self.run_id, self.codec.node_id, self.drive_state)
        else:
            self.stats.stops_incomplete += 1
            self.log.error("run %08x stopped: drive %d not disabled by SDO within %g ms of quick "
                       "stop (last heard: %s)%s; NMT pre-operational sent", self.run_id,
                       self.codec.node_id, self.cia.disable_timeout_s * 1e3, self.drive_state,
                       why)
        return 0

    def start_run(self) -> int:
        """A new run (every activate): a brought-up drive not OPERATIONAL (configure
        and every stop leave it PRE-OPERATIONAL) gets NMT start first (blocking, up to
        cia402.boot_timeout_s; Cia402Error if it does not come), then the host's
        heartbeat from now on."""
        if self.brought_up and not self._operational:
            with self._canopen_session("NMT start"):
                self._nmt_start()
            # the sample the drive sends on NMT start is the new run's state 0
            self._partial, self._window_answered, self._pending = {}, False, []
            self._sent_any, self._awaiting, self._answer_due = False, None, False
            self._prev_second = None
            self._now_operational()
            self.log.info("drive %d OPERATIONAL (NMT start); the host heartbeat from now on",
                          self.codec.node_id)
        return super().start_run()

    def _take_early(self) -> None:
        early, self._early = self._early, []
        for msg in early:
            record = self.handle(msg)
            if record is not None:
                self._pending.append(record)

    def _drain(self) -> None:
        """Frames queued since the last poll belong to the period that is closing."""
        self._take_early()
        for _ in range(256):
            msg = self._recv(0.0)
            if msg is None:
                return
            record = self.handle(msg)
            if record is not None:
                self._pending.append(record)

    def poll(self, timeout: float = 0.0, max_frames: int = 256) -> list[StateRecord]:
        self._take_early()
        records, self._pending = self._pending, []
        if records and not self._sent_any:
            return records    # state 0 (before the first SYNC) is in
        return records + super().poll(timeout, max_frames)

    def _check_heartbeat(self, now: float) -> None:
        if not self.brought_up or self.fault is not None:
            return
        age = now - self._hb_time
        if age > self.cia.heartbeat_timeout_s:
            self.stats.heartbeat_timeouts += 1
            with self._lock:
                self._latch(f"heartbeat lost: none from node {self.codec.node_id} for "
                            f"{age * 1e3:.0f} ms (consumer timeout "
                            f"{self.cia.heartbeat_timeout_s * 1e3:g} ms)")

    def _check_enable(self, enable: bool, now: float) -> None:
        """A drive asked to enable must reach OPERATION ENABLED in time."""
        if not enable or self.drive_state == OPERATION_ENABLED or self.fault is not None:
            self._enable_since = None
            return
        if self._enable_since is None:
            self._enable_since = now
        elif now - self._enable_since > self.cia.enable_timeout_s:
            self.stats.enable_timeouts += 1
            sw = f"0x{self.statusword:04X}" if self.statusword is not None else "none"
            with self._lock:
                self._latch(f"the drive did not reach OPERATION ENABLED within "
                            f"{self.cia.enable_timeout_s * 1e3:g} ms: {self.drive_state} "
                            f"(statusword {sw})")
            self._enable_since = None

    def reset(self) -> tuple[bool, str]:
        """Clear a latched fault; refused while the drive's heartbeat is missing or it is
        not in the NMT state the host put it in. A drive in FAULT gets fault reset on
        the next periods of a run."""
        if self.fault is not None:
            now = self._clock()
            if now - self._hb_time > self.cia.heartbeat_timeout_s:
                self.stats.resets_refused += 1
                return False, (f"not reset: no heartbeat from node {self.codec.node_id} for "
                               f"{(now - self._hb_time) * 1e3:.0f} ms")
            if self.nmt_state not in self._nmt_expected():
                self.stats.resets_refused += 1
                state = NMT_STATES.get(self.nmt_state, str(self.nmt_state))
                return False, (f"not reset: the drive is {state}, not {self._expected_text()} "
                               "(bring it up again: lifecycle cleanup, configure)")
        ok, message = super().reset()
        if ok:
            self._reset_at = self._clock()
        return ok, message

    # -- received frames ------------------------------------------------------------------------
    def handle(self, msg) -> StateRecord | None:
        now = self._clock()
        self.stats.rx_frames += 1
        if getattr(msg, "is_error_frame", False):
            self._on_error_frame(msg, now)
            return None
        cob = int(msg.arbitration_id)
        data = bytes(msg.data)
        if msg.is_extended_id or getattr(msg, "is_remote_frame", False):
            return self._malformed("not_classic_data_frame")
        codec = self.codec
        if cob in codec.exclusive_ids:
            self._check_sender(msg, "RPDO1" if cob == codec.rpdo_id else
                               "SYNC" if cob == codec.sync_id else "host heartbeat")
            return None
        if cob in codec.own_ids:
            self.stats.own_frames += 1
            return None
        known = cob in codec.tpdo_ids or cob in (codec.emcy_id, codec.heartbeat_id,
                                                 codec.sdo_tx_id)
        if not known:
            self.stats.foreign_frames += 1
            return None
        if self.bus_state in (BusState.BUS_OFF, BusState.DOWN):
            self._recovered("drive heard again")
        if cob in codec.tpdo_ids:
            return self._on_tpdo(codec.tpdo_ids[cob], data, msg, now)
        if cob == codec.heartbeat_id:
            return self._on_heartbeat(data, now)
        if cob == codec.emcy_id:
            return self._on_emcy(data, msg)
        self.stats.sdo_frames += 1
        return None

    def _malformed(self, reason: str) -> None:
        self.stats.malformed_frames += 1
        self.stats.malformed[reason] = self.stats.malformed.get(reason, 0) + 1
        return None

    def _on_heartbeat(self, data: bytes, now: float) -> None:
        if len(data) != 1:
            return self._malformed("heartbeat_length")
        state = data[0] & 0x7F
        self.stats.heartbeats += 1
        self._hb_time, self.nmt_state = now, state
        if self.brought_up and state not in self._nmt_expected():
            self.stats.nmt_state_errors += 1
            with self._lock:
                self._latch(f"drive not {self._expected_text()}: heartbeat reports "
                            f"{'boot-up' if state == 0 else NMT_STATES.get(state, state)}")
        return None

    def _nmt_expected(self) -> set[int]:
        """The NMT states the drive may report: OPERATIONAL in a run; PRE-OPERATIONAL
        after bring-up until the first start; after a stop PRE-OPERATIONAL (or, in a
        heartbeat sent before the command, still OPERATIONAL). Anything else (a
        boot-up: it was reset and lost its configuration) is a fault."""
        if self._operational:
            return {NMT_OPERATIONAL}
        if not self._host_heartbeat_on:       # never started since bring-up
            return {NMT_PRE_OPERATIONAL}
        return {NMT_OPERATIONAL, NMT_PRE_OPERATIONAL}

    def _expected_text(self) -> str:
        return " or ".join(NMT_STATES[s] for s in sorted(self._nmt_expected()))

    def _on_emcy(self, data: bytes, msg) -> None:
        if len(data) != 8:
            return self._malformed("emcy_length")
        code, register, extra = EMCY_STRUCT.unpack(data)
        self.stats.emcy_frames += 1
        entry = EmcyError(code, register, extra, getattr(msg, "timestamp", 0.0) or 0.0)
        self.last_emcy = entry
        if code & 0xFF00:     # 0x00xx: error reset / no error
            with self._lock:
                self._latch(f"EMCY from node {self.codec.node_id}: {entry}")
        return None

    def _on_tpdo(self, number: int, data: bytes, msg, now: float) -> StateRecord | None:
        if len(data) != self.pdo_layout.tpdo_bytes(number):
            return self._malformed("tpdo_length")
        if self._window_answered:
            self.stats.duplicate_answers += 1
            # one late TPDO set makes one duplicate; a second drive at this node id
            # makes one every period
            self._duplicate_streak = self._duplicate_streak + 1 \
                if self._duplicate_window == self._window - 1 else 1
            self._duplicate_window = self._window
            if self._duplicate_streak >= _DUPLICATE_STREAK:
                self._latch(f"two TPDO sets per SYNC from node {self.codec.node_id} in "
                            f"{self._duplicate_streak} periods in a row: a second drive at "
                            f"this node id on this bus?")
            return None
        self._partial[number] = data
        if len(self._partial) < len(self.pdo_layout.tpdos):
            return None
        self._window_answered = True
        values = {}
        for n, objects in self.pdo_layout.tpdos.items():
            for obj in objects:
                values[obj.key] = obj.decode(self._partial[n])
        return self._on_sample(values, msg, now)

    def _on_sample(self, values: dict, msg, now: float) -> StateRecord:
        units, n_gear = self.codec.units, self.gear_ratio
        sw = int(values[STATUSWORD])
        self.statusword, self.drive_state = sw, state_of(sw)
        motor_angle = values[POSITION_ACTUAL] * units.motor_rad_per_increment
        motor_velocity = values[VELOCITY_ACTUAL] * units.velocity_rad_s_per_unit
        raw_second = int(values[self.pdo_layout.second_encoder])
        second = raw_second / units.second_increments_per_rad
        if self.cia.second_encoder == "deflection":
            deflection, link_angle = second, motor_angle / n_gear - second
            overrange = abs(raw_second) >= INT32_MAX
        else:
            link_angle, deflection = second, motor_angle / n_gear - second
            overrange = False
        window = self._window
        prev, self._prev_second = self._prev_second, (window, second)
        rate = (second - prev[1]) / ((window - prev[0]) * self.period_s) \
            if prev is not None and window > prev[0] else 0.0
        link_velocity = motor_velocity / n_gear - rate \
            if self.cia.second_encoder == "deflection" else rate
        counter = window % COUNTER_MODULUS
        drive_fault = self.drive_state in (FAULT, FAULT_REACTION)
        # a drive takes a few periods to leave FAULT after the reset: not a new fault yet
        in_reset = now - self._reset_at <= self.cia.enable_timeout_s
        status = StatusFrame(
            deflection_rad=deflection,
            applied_torque_nm=values[TORQUE_ACTUAL] * units.torque_nm_per_unit,
            command_counter=counter, enabled=self.drive_state == OPERATION_ENABLED,
            command_timeout=False, fault=drive_fault and not in_reset,
            torque_limited=bool(sw & SW_INTERNAL_LIMIT), counter=counter,
            deflection_overrange=overrange)
        self._kin = KinematicsFrame(link_angle, motor_velocity, link_velocity, counter)
        return self._on_status(status, msg, now)

    # -- reporting ------------------------------------------------------------------------------
    def diagnostics(self, command_publishers: int | None = None) -> Diagnostics:
        d = super().diagnostics(command_publishers)
        values = dict(d.values)
        warn = [f"{name.replace('_', ' ')} {values[name + '_window']}" for name in
                ("duplicate_answers", "incomplete_answers") if values.get(name + "_window")]
        level, message = d.level, d.message
        if warn and level == Level.OK:
            level, message = int(Level.WARN), "; ".join(warn)
        elif warn:
            message = f"{message}; {'; '.join(warn)}"
        now = self._clock()
        nmt = NMT_STATES.get(self.nmt_state, "") if self.nmt_state is not None else ""
        # what was last heard is not what the drive is now once its heartbeat is missing
        lost = self.brought_up and now - self._hb_time > self.cia.heartbeat_timeout_s
        values.update(
            protocol="cia402", drive_state="UNKNOWN" if lost else self.drive_state,
            statusword=f"0x{self.statusword:04X}" if self.statusword is not None else "",
            nmt_state="LOST" if lost else nmt,
            heartbeat="lost" if lost else ("ok" if self.brought_up else ""),
            host_heartbeat="on" if self._host_heartbeat_on else "off",
            last_heard_drive_state=self.drive_state, last_heard_nmt_state=nmt,
            heartbeat_age_ms=f"{(now - self._hb_time) * 1e3:.1f}",
            last_emcy=str(self.last_emcy) if self.last_emcy is not None else "",
            rated_torque_nm=f"{self.units.rated_torque_nm:g}",
            torque_resolution_nm=f"{self.units.torque_nm_per_unit:g}")
        return Diagnostics(level, message, values)

    def close(self) -> None:
        self.network.bus = None
        super().close()

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def open(cls, params: CanParams, cia: Cia402Params, spring_stiffness: float,
             gear_ratio: float, *, safety: SafetyParams, period_s: float,
             plant=None, log: logging.Logger | None = None) -> "Cia402Driver":
        """Open the bus of ``params`` (receive filters on SocketCAN) and build the
        driver; not brought up yet. ValueError for bad parameters, can.CanError /
        OSError when the bus cannot be opened."""
        od = load_od(cia, params.node_id)
        codec = Cia402Codec(params.node_id, layout(cia, od), units_from_od(cia, od),
                            cia.second_encoder, eds_path(cia), cia.host_node_id,
                            cia.sync_cob_id)
        factory = lambda: open_bus(params, codec.receive_filters())  # noqa: E731
        return cls(factory(), params, cia, spring_stiffness, gear_ratio, bus_factory=factory,
                   safety=safety, period_s=period_s, od=od, plant=plant, log=log)
