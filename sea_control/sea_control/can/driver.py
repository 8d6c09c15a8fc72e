"""The CAN driver core for one SEA module: plain Python, no rclpy.

Once per control period the owner calls ``tick()``, which sends one command
frame, then ``poll()``, which turns the module's answer into a ``StateRecord``
(the content of a sea_msgs/ActuatorState). ``command()`` hands in the
controller's newest torque from any thread. The safety rules are the plant
simulator node's, so the rest of the stack cannot tell the two apart:

* Watchdog: no controller command for ``command_timeout_s`` -> zero torque,
  ``Enable = 0``, samples flagged STALE_COMMAND; a fresh command re-enables.
  Non-finite commands are refused and counted, never sent.
* Alive counters: a repeated or out-of-order status counter -> the sample is
  published with ``valid = False`` (the controller holds zero torque); lost
  frames advance ``seq`` by the gap so late data is visible as late.
* Limits: |deflection| beyond ``deflection_limit_rad`` (or at the DBC range),
  |applied torque| beyond ``torque_limit_nm``, or a fault reported by the
  module -> latched fault: zero torque, disabled, samples ``valid = False``
  with STATUS_FAULT, until ``reset()`` (refused while the cause persists).
* Bus faults: error frames (bus-off, error-passive...), failed sends (ENOBUFS,
  ENETDOWN, can.CanOperationError) and failed receives are counted and
  reported; transmission pauses with exponential back-off and, after
  ``reopen_after_errors`` consecutive errors, the bus is reopened. Nothing
  raised by the bus leaves ``tick()`` or ``poll()``.

Threading: ``tick``/``poll``/``handle`` belong to one I/O thread; ``command``,
``reset``, ``update_params`` and ``diagnostics`` may come from another.
"""
from __future__ import annotations

import collections
import enum
import errno
import logging
import math
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Callable

import can
import numpy as np

from sea_control.can.codec import (AliveCounterCheck, CommandFrame, CounterVerdict, FaultFrame,
                                   FrameKind, HeartbeatFrame, KinematicsFrame, Rejected,
                                   RejectReason, SeaCodec, StatusFrame, COUNTER_MODULUS)
from sea_control.can.config import CanParams, check_consistency

__all__ = ["CanDriver", "StateRecord", "StateStatus", "BusState", "DriverStats",
           "Diagnostics", "ERROR_CLASSES", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED",
           "CAN_ERR_CRTL"]

_log = logging.getLogger("sea_control.can.driver")


class StateStatus(enum.IntFlag):
    """The STATUS_* bits of sea_msgs/ActuatorState."""
    OK = 0
    STALE_COMMAND = 1
    FAULT = 2
    INVALID = 4


class BusState(enum.Enum):
    ACTIVE = "active"
    WARNING = "error_warning"      # controller error counters above 96
    PASSIVE = "error_passive"      # above 127
    BUS_OFF = "bus_off"            # above 255: the controller left the bus
    DOWN = "down"                  # sends or receives fail (interface down, ENETDOWN)


# Error classes of a SocketCAN error frame's ID (linux/can/error.h)
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
ERROR_CLASSES = {CAN_ERR_TX_TIMEOUT: "tx_timeout", CAN_ERR_LOSTARB: "lost_arbitration",
                 CAN_ERR_CRTL: "controller", CAN_ERR_PROT: "protocol",
                 CAN_ERR_TRX: "transceiver", CAN_ERR_ACK: "no_ack", CAN_ERR_BUSOFF: "bus_off",
                 CAN_ERR_BUSERROR: "bus_error", CAN_ERR_RESTARTED: "restarted"}
# data[1] of a CAN_ERR_CRTL frame
_CRTL_WARNING = 0x04 | 0x08
_CRTL_PASSIVE = 0x10 | 0x20
_CRTL_ACTIVE = 0x40

_RESET_FRAMES = 3  # FaultReset is repeated on this many command frames: one may be lost


@dataclass(frozen=True)
class StateRecord:
    """One sample, field for field a sea_msgs/ActuatorState (SI units)."""
    seq: int                      # sample index k
    rx_timestamp: float           # bus timestamp of the status frame [s, epoch]
    deflection: float             # theta_d [rad]
    spring_torque: float          # K theta_d [N m]
    motor_angle: float            # motor side [rad], N (theta_d + theta_l)
    motor_velocity: float         # motor side [rad/s]
    link_angle: float             # [rad]
    link_velocity: float          # [rad/s]
    applied_motor_torque: float   # applied over the period that ended at this sample [N m]
    answered_command_seq: int     # seq of the controller command that produced it
    valid: bool
    status: int                   # StateStatus bits
    latency_s: float              # status frame on the bus -> this record [s]
    counter_verdict: str          # CounterVerdict value, for diagnostics


@dataclass
class DriverStats:
    """Event counters since start (never reset)."""
    tx_frames: int = 0
    rx_frames: int = 0
    states: int = 0
    commands: int = 0
    nonfinite_commands: int = 0
    clamped_commands: int = 0
    held_commands: int = 0         # period without a new command: previous torque resent
    watchdog_trips: int = 0        # enabled -> no command within the timeout
    watchdog_frames: int = 0       # zero-torque frames sent by the watchdog
    counter_errors: int = 0        # repeated / out-of-order status counters
    lost_samples: int = 0          # counter gaps
    kinematics_missing: int = 0    # status without its kinematics frame
    unanswered_echo: int = 0       # status echoing a command counter we did not send
    foreign_frames: int = 0        # frames of other modules (user-space interfaces)
    own_frames: int = 0            # our own command frames seen again (multicast loopback)
    malformed_frames: int = 0
    faults_latched: int = 0
    resets: int = 0
    resets_refused: int = 0
    status_timeouts: int = 0
    error_frames: int = 0
    bus_off_events: int = 0
    bus_recoveries: int = 0
    tx_errors: int = 0
    tx_queue_full: int = 0         # ENOBUFS / transmit buffer full
    tx_skipped_backoff: int = 0    # periods not sent while backing off
    rx_errors: int = 0
    bus_reopens: int = 0
    bus_reopen_failures: int = 0
    malformed: dict = field(default_factory=dict)      # reason -> count
    error_classes: dict = field(default_factory=dict)  # error class -> count

    def counters(self) -> dict[str, int]:
        """Flat name -> count (the per-reason dictionaries prefixed)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if isinstance(getattr(self, f.name), int)}
        out.update({f"malformed_{k}": v for k, v in self.malformed.items()})
        out.update({f"error_{k}": v for k, v in self.error_classes.items()})
        return out


@dataclass(frozen=True)
class Diagnostics:
    """Level (0 OK, 1 WARN, 2 ERROR: diagnostic_msgs/DiagnosticStatus), message, values."""
    level: int
    message: str
    values: dict


@dataclass(frozen=True)
class _Sent:
    """What a command frame carried, looked up again by the counter its answer echoes."""
    seq: int            # controller seq (the last one, for watchdog frames)
    torque: float
    timed_out: bool     # watchdog zero frame
    reset_epoch: int    # number of resets before this frame


class CanDriver:
    """Parameters
    ----------
    bus : can.BusABC
        An open bus (see ``sea_control.can.bus.open_bus``); the driver owns it.
    codec : SeaCodec
        Frames of this module's node id.
    params : CanParams
    spring_stiffness : float
        K [N m/rad] for ``spring_torque`` (plant.spring_stiffness of sea.yaml).
    gear_ratio : float
        N for the motor angle N (theta_d + theta_l).
    clock : callable
        Monotonic time [s] for the watchdog, timeouts and back-off (a test
        passes simulated time).
    bus_factory : callable, optional
        Opens a new bus; used to reopen after repeated errors.
    """

    def __init__(self, bus: can.BusABC, codec: SeaCodec, params: CanParams,
                 spring_stiffness: float, gear_ratio: float,
                 clock: Callable[[], float] = time.monotonic,
                 bus_factory: Callable[[], can.BusABC] | None = None):
        self.bus, self.codec, self._clock, self._bus_factory = bus, codec, clock, bus_factory
        self._install_filters()
        self.spring_stiffness, self.gear_ratio = float(spring_stiffness), float(gear_ratio)
        self._defl_max = codec.value_range(FrameKind.STATUS, "deflection_rad")[1]
        self._torque_lsb = codec.resolution(FrameKind.STATUS, "applied_torque_nm")
        self._check_params(params)
        self.params = params
        self.stats = DriverStats()
        self._lock = threading.Lock()
        now = clock()
        # controller command (guarded by _lock)
        self._cmd_seq, self._cmd_torque, self._cmd_time, self._cmd_new = 0, 0.0, None, False
        self.enabled = False
        self.fault: str | None = None
        self._reset_epoch, self._reset_frames = 0, 0
        # transmit side (I/O thread)
        self._tx_counter = 0
        self._sent: list[_Sent | None] = [None] * COUNTER_MODULUS
        self._awaiting: int | None = None    # counter of the newest frame not yet answered
        self._sent_any = False
        self._backoff = params.backoff_initial_s
        self._tx_resume_at = self._rx_resume_at = -math.inf
        self._errors_in_row = {"tx": 0, "rx": 0}
        self.bus_state = BusState.ACTIVE
        self.last_error = ""
        # receive side (I/O thread)
        self._counter = AliveCounterCheck(params.max_counter_jump)
        self._seq: int | None = None
        self._good_seq = 0
        self._bad_since_good = 0
        self._kin: KinematicsFrame | None = None
        self._last_status: StatusFrame | None = None
        self._last_status_time = now
        self.module_lost = False
        self.heartbeat: HeartbeatFrame | None = None
        self.module_fault: FaultFrame | None = None
        self.last_record: StateRecord | None = None
        self._latencies = collections.deque(maxlen=2000)
        self._diag_prev = self.stats.counters()

    def _install_filters(self) -> None:
        """Our frames only, in the kernel (SocketCAN). The user-space interfaces are
        left unfiltered: there a filter would also swallow error frames."""
        try:
            from can.interfaces.socketcan import SocketcanBus
        except ImportError:  # not Linux
            return
        if isinstance(self.bus, SocketcanBus):
            self.bus.set_filters(self.codec.receive_filters())

    # -- parameters -------------------------------------------------------------------
    def _check_params(self, p: CanParams) -> None:
        check_consistency(p)
        if p.deflection_limit_rad >= self._defl_max:
            raise ValueError(f"'can.deflection_limit_rad' = {p.deflection_limit_rad} rad must "
                             f"lie inside the DBC deflection range +-{self._defl_max} rad")

    def update_params(self, params: CanParams) -> None:
        """Take new run-time parameters (timeouts, limits, back-off); ValueError if
        they are inconsistent. Bus, node id and DBC need a new driver."""
        self._check_params(params)
        with self._lock:
            self.params = params
            self._counter.max_jump = params.max_counter_jump

    # -- controller side ----------------------------------------------------------------
    def command(self, seq: int, motor_torque: float) -> bool:
        """The controller's newest command (seq of the state it answers, torque [N m]).

        Returns False for a non-finite torque: refused and counted, and it does
        not feed the watchdog. A torque beyond ``torque_limit_nm`` is clipped.
        """
        try:
            torque = float(motor_torque)
        except (TypeError, ValueError):
            torque = math.nan
        if not math.isfinite(torque):
            self.stats.nonfinite_commands += 1
            return False
        lim = self.params.torque_limit_nm
        if not -lim <= torque <= lim:
            self.stats.clamped_commands += 1
            torque = min(max(torque, -lim), lim)
        with self._lock:
            self._cmd_seq, self._cmd_torque = int(seq), torque
            self._cmd_time, self._cmd_new = self._clock(), True
        self.stats.commands += 1
        return True

    def reset(self) -> tuple[bool, str]:
        """Clear a latched fault (the ~/reset_fault service). Refused while the
        last sample still breaks a limit; the module's own faults are cleared by
        FaultReset on the next command frames."""
        with self._lock:
            if self.fault is None:
                return True, "no fault latched"
            cause = self._limit_violation(self._last_status) if self._last_status else None
            if cause:
                self.stats.resets_refused += 1
                return False, f"not reset: {cause}"
            reason, self.fault = self.fault, None
            self._reset_epoch += 1
            self._reset_frames = _RESET_FRAMES
        self.stats.resets += 1
        _log.info("fault reset (was: %s)", reason)
        return True, f"fault cleared (was: {reason})"

    # -- one period ---------------------------------------------------------------------
    def tick(self) -> bool:
        """Send this period's command frame; True if it went out."""
        now = self._clock()
        self._check_module(now)
        with self._lock:
            torque, enable, seq, timed_out = self._choose(now)
            fault_reset = self._reset_frames > 0
            epoch = self._reset_epoch
        if now < self._tx_resume_at:
            self.stats.tx_skipped_backoff += 1
            return False
        counter = self._tx_counter
        msg = self.codec.encode(CommandFrame(torque, enable, fault_reset, counter))
        if not self._send(msg, now):
            return False
        self._sent[counter] = _Sent(seq, torque, timed_out, epoch)
        self._awaiting, self._sent_any = counter, True
        self._tx_counter = (counter + 1) % COUNTER_MODULUS
        if fault_reset:
            with self._lock:
                self._reset_frames = max(self._reset_frames - 1, 0)
        return True

    def _choose(self, now: float) -> tuple[float, bool, int, bool]:
        """(torque, enable, seq, timed out) for this period; caller holds _lock."""
        if self.fault is not None:
            self.enabled = False
            return 0.0, False, self._cmd_seq, False
        if self._cmd_time is None or now - self._cmd_time > self.params.command_timeout_s:
            if self.enabled:
                self.stats.watchdog_trips += 1
                _log.warning("no controller command for %.1f ms: zero torque, disabled",
                             self.params.command_timeout_s * 1e3)
            self.enabled = False
            self.stats.watchdog_frames += 1
            return 0.0, False, self._cmd_seq, True
        if not self._cmd_new:
            self.stats.held_commands += 1
        self._cmd_new = False
        self.enabled = True
        return self._cmd_torque, True, self._cmd_seq, False

    def poll(self, timeout: float = 0.0, max_frames: int = 256) -> list[StateRecord]:
        """Handle received frames: wait up to ``timeout`` [s, wall time] for the
        answer to the newest command frame (before any is sent: for a sample),
        returning it with any late answers to earlier frames; then take whatever
        else is queued (at most ``max_frames`` frames)."""
        records: list[StateRecord] = []
        if self._clock() < self._rx_resume_at:
            return records
        deadline = time.monotonic() + timeout
        for _ in range(max_frames):
            # waiting for "a record" would let one late answer put every later
            # period one behind; waiting for this period's answer catches up
            done = self._awaiting is None if self._sent_any else bool(records)
            wait = 0.0 if done else max(0.0, deadline - time.monotonic())
            msg = self._recv(wait)
            if msg is None:
                break
            record = self.handle(msg)
            if record is not None:
                records.append(record)
        return records

    # -- bus I/O ---------------------------------------------------------------------------
    def _send(self, msg: can.Message, now: float) -> bool:
        try:
            # timeout 0: a full queue must cost this period, not block the next ones
            self.bus.send(msg, timeout=0.0)
        except Exception as err:  # noqa: BLE001 - whatever the bus raises, the loop goes on
            self.stats.tx_errors += 1
            code = getattr(err, "error_code", None) or getattr(err, "errno", None)
            if code == errno.ENOBUFS or "buffer full" in str(err).lower():
                self.stats.tx_queue_full += 1   # queue full: transient, not a dead bus
            elif self.bus_state is not BusState.BUS_OFF:
                self.bus_state = BusState.DOWN
            self._bus_error(f"send failed: {err}", now, "tx")
            return False
        self.stats.tx_frames += 1
        self._errors_in_row["tx"] = 0
        self._backoff = self.params.backoff_initial_s
        return True

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            msg = self.bus.recv(timeout)
        except Exception as err:  # noqa: BLE001 - a receive error must not end the loop
            self.stats.rx_errors += 1
            if self.bus_state is not BusState.BUS_OFF:
                self.bus_state = BusState.DOWN
            now = self._clock()
            self._bus_error(f"receive failed: {err}", now, "rx")
            self._rx_resume_at = self._tx_resume_at
            return None
        self._errors_in_row["rx"] = 0
        return msg

    def _bus_error(self, text: str, now: float, direction: str) -> None:
        """Back off (exponentially) and, after many errors in a row in one
        direction, reopen the bus (a socket can fail one way only)."""
        if text != self.last_error:
            _log.warning("%s (backing off %.0f ms)", text, self._backoff * 1e3)
        self.last_error = text
        self._errors_in_row[direction] += 1
        self._pause_tx(now)
        n = self.params.reopen_after_errors
        if n and self._bus_factory is not None and self._errors_in_row[direction] >= n:
            self._reopen()

    def _pause_tx(self, now: float) -> None:
        self._tx_resume_at = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.params.backoff_max_s)

    def _reopen(self) -> None:
        self._errors_in_row = {"tx": 0, "rx": 0}
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - a broken bus may fail to close too
            pass
        try:
            self.bus = self._bus_factory()
        except Exception as err:  # noqa: BLE001
            self.stats.bus_reopen_failures += 1
            self.last_error = f"reopen failed: {err}"
            _log.error("reopening the bus failed: %s", err)
            return
        self.stats.bus_reopens += 1
        try:
            self._install_filters()
        except Exception as err:  # noqa: BLE001 - filters are an optimisation
            _log.warning("receive filters not installed: %s", err)
        _log.warning("bus reopened")

    # -- received frames ----------------------------------------------------------------------
    def handle(self, msg) -> StateRecord | None:
        """Process one received frame; a StateRecord when it completed a sample."""
        now = self._clock()
        self.stats.rx_frames += 1
        if getattr(msg, "is_error_frame", False):
            self._on_error_frame(msg, now)
            return None
        frame = self.codec.decode(msg)
        if isinstance(frame, Rejected):
            if frame.reason is RejectReason.FOREIGN_NODE:
                self.stats.foreign_frames += 1
            else:
                self.stats.malformed_frames += 1
                key = frame.reason.value
                self.stats.malformed[key] = self.stats.malformed.get(key, 0) + 1
            return None
        if self.bus_state in (BusState.BUS_OFF, BusState.DOWN) and \
                not isinstance(frame, CommandFrame):
            self._recovered("module heard again")
        if isinstance(frame, StatusFrame):
            return self._on_status(frame, msg, now)
        if isinstance(frame, KinematicsFrame):
            self._kin = frame
        elif isinstance(frame, CommandFrame):
            self.stats.own_frames += 1
        elif isinstance(frame, HeartbeatFrame):
            self.heartbeat = frame
        elif isinstance(frame, FaultFrame):
            self.module_fault = frame
            if frame.active:
                self._latch(f"module fault {frame.code_name} "
                            f"({', '.join(sorted(frame.flags)) or 'no flags'})")
        return None

    def _on_status(self, frame: StatusFrame, msg, now: float) -> StateRecord:
        verdict, step = self._counter.check(frame.counter)
        usable = verdict.usable
        if self._seq is None:
            seq = 0
        elif verdict in (CounterVerdict.OK, CounterVerdict.LOST):
            # counted from the last good sample (bad ones in between do not shift
            # it), and always past the previous record: consumers drop seq <= last
            seq = max(self._good_seq + step, self._seq + 1)
        else:
            seq = self._seq + 1
        if verdict is CounterVerdict.LOST:
            # samples that did arrive, with a bad counter, are not lost
            self.stats.lost_samples += max(step - 1 - self._bad_since_good, 0)
        if usable:
            self._good_seq, self._bad_since_good = seq, 0
        else:
            self.stats.counter_errors += 1
            self._bad_since_good += 1
        kin = self._kin if self._kin is not None and self._kin.counter == frame.counter else None
        if kin is None:
            self.stats.kinematics_missing += 1
            kin = self._kin  # the newest we have: position data one sample old
        sent = self._sent[frame.command_counter]
        if sent is None:
            self.stats.unanswered_echo += 1
        if frame.command_counter == self._awaiting:
            self._awaiting = None
        with self._lock:
            cause = self._limit_violation(frame)
            if cause:
                self._latch(cause)
            elif frame.fault and (sent is None or sent.reset_epoch >= self._reset_epoch):
                # (answers to frames sent before a reset may still carry the old fault)
                self._latch("module reports a fault" + (
                    f": {self.module_fault.code_name}" if self.module_fault else ""))
            faulted = self.fault is not None
            answered = sent.seq if sent is not None else self._cmd_seq
        status = StateStatus.OK
        if (sent is None or sent.timed_out) or frame.command_timeout:
            status |= StateStatus.STALE_COMMAND
        if faulted:
            status |= StateStatus.FAULT
        if not usable or frame.deflection_overrange:
            status |= StateStatus.INVALID
        link_angle = kin.link_angle_rad if kin is not None else math.nan
        d = frame.deflection_rad
        stamp = getattr(msg, "timestamp", 0.0) or 0.0
        record = StateRecord(
            seq=seq, rx_timestamp=stamp, deflection=d, spring_torque=self.spring_stiffness * d,
            motor_angle=self.gear_ratio * (d + link_angle), link_angle=link_angle,
            motor_velocity=kin.motor_velocity_rad_s if kin is not None else math.nan,
            link_velocity=kin.link_velocity_rad_s if kin is not None else math.nan,
            applied_motor_torque=frame.applied_torque_nm, answered_command_seq=answered,
            # a faulted sample is not controllable: the controller must hold zero
            valid=usable and not faulted and not frame.deflection_overrange,
            status=int(status), latency_s=(time.time() - stamp) if stamp > 0 else math.nan,
            counter_verdict=verdict.value)
        self._seq = seq
        self._last_status, self._last_status_time = frame, now
        if self.module_lost:
            self.module_lost = False
            _log.info("module answering again")
        self.last_record = record
        self.stats.states += 1
        if math.isfinite(record.latency_s):
            self._latencies.append(record.latency_s)
        return record

    def _limit_violation(self, frame: StatusFrame) -> str | None:
        p = self.params
        if frame.deflection_overrange or abs(frame.deflection_rad) > p.deflection_limit_rad:
            return (f"deflection {frame.deflection_rad:+.6f} rad beyond the limit "
                    f"+-{p.deflection_limit_rad} rad"
                    + (" (sensor range)" if frame.deflection_overrange else ""))
        # one bit of slack: a command at the limit comes back rounded to the grid
        if abs(frame.applied_torque_nm) > p.torque_limit_nm + self._torque_lsb:
            return (f"applied torque {frame.applied_torque_nm:+.5f} N m beyond the limit "
                    f"+-{p.torque_limit_nm} N m")
        return None

    def _latch(self, reason: str) -> None:
        """Latch a fault (caller may hold _lock: only plain assignments here)."""
        if self.fault is None:
            self.fault = reason
            self.enabled = False
            self.stats.faults_latched += 1
            _log.error("fault latched: %s (zero torque until reset)", reason)

    def _on_error_frame(self, msg, now: float) -> None:
        self.stats.error_frames += 1
        classes = int(getattr(msg, "arbitration_id", 0) or 0)
        for bit, name in ERROR_CLASSES.items():
            if classes & bit:
                self.stats.error_classes[name] = self.stats.error_classes.get(name, 0) + 1
        data = bytes(getattr(msg, "data", b"") or b"")
        if classes & CAN_ERR_CRTL and len(data) > 1:
            if data[1] & _CRTL_PASSIVE:
                self.bus_state = BusState.PASSIVE
            elif data[1] & _CRTL_WARNING:
                self.bus_state = BusState.WARNING
            elif data[1] & _CRTL_ACTIVE:
                self.bus_state = BusState.ACTIVE
        if classes & CAN_ERR_BUSOFF:
            self.stats.bus_off_events += 1
            self.bus_state = BusState.BUS_OFF
            self._bus_error("bus-off", now, "tx")
        if classes & CAN_ERR_RESTARTED:
            self._recovered("controller restarted after bus-off")

    def _recovered(self, why: str) -> None:
        self.bus_state = BusState.ACTIVE
        self.stats.bus_recoveries += 1
        self._backoff = self.params.backoff_initial_s
        self._tx_resume_at = self._rx_resume_at = -math.inf
        self._errors_in_row = {"tx": 0, "rx": 0}
        _log.info("bus recovered: %s", why)

    def _check_module(self, now: float) -> None:
        if not self.module_lost and now - self._last_status_time > self.params.status_timeout_s:
            self.module_lost = True
            self.stats.status_timeouts += 1
            _log.error("no status frame from node %d for %.0f ms", self.codec.node_id,
                       (now - self._last_status_time) * 1e3)

    # -- reporting ----------------------------------------------------------------------------
    def latency_percentiles(self) -> tuple[float, float]:
        """p50, p99 of status frame -> record over the last 2000 samples [s]."""
        if not self._latencies:
            return math.nan, math.nan
        p50, p99 = np.percentile(np.fromiter(self._latencies, float), [50, 99])
        return float(p50), float(p99)

    def diagnostics(self) -> Diagnostics:
        """Level, message and key values; counters as totals and since the last call."""
        now = self._clock()
        counters = self.stats.counters()
        window = {k: v - self._diag_prev.get(k, 0) for k, v in counters.items()}
        self._diag_prev = counters
        level, message = 0, "enabled" if self.enabled else "disabled"
        warn = [name for name in ("counter_errors", "malformed_frames", "tx_errors", "rx_errors",
                                  "kinematics_missing", "error_frames", "nonfinite_commands")
                if window.get(name)]
        if self.bus_state in (BusState.WARNING, BusState.PASSIVE):
            warn.append(self.bus_state.value)
        if not self.enabled and self.fault is None:
            warn.append("no controller command: zero torque")
        if warn:
            level, message = 1, "; ".join(warn)
        errors = []
        if self.fault is not None:
            errors.append(f"fault latched: {self.fault}")
        if self.bus_state in (BusState.BUS_OFF, BusState.DOWN):
            errors.append(f"bus {self.bus_state.value}: {self.last_error}")
        if self.module_lost:
            errors.append(f"module lost: no status for {now - self._last_status_time:.3f} s")
        if errors:
            level, message = 2, "; ".join(errors)
        p50, p99 = self.latency_percentiles()
        values = {"node_id": self.codec.node_id, "interface": self.params.interface,
                  "channel": self.params.channel, "bus_state": self.bus_state.value,
                  "enabled": self.enabled, "fault": self.fault or "",
                  "latency_p50_us": f"{p50 * 1e6:.1f}", "latency_p99_us": f"{p99 * 1e6:.1f}",
                  "last_error": self.last_error}
        if self.heartbeat is not None:
            hb = self.heartbeat
            values.update(module_state=hb.state_name, motor_current_a=f"{hb.motor_current_a:.3f}",
                          temperature_c=f"{hb.temperature_c:.0f}",
                          bus_voltage_v=f"{hb.bus_voltage_v:.2f}",
                          module_tx_errors=hb.tx_error_count, module_rx_errors=hb.rx_error_count)
        values.update({f"{k}_total": v for k, v in counters.items()})
        values.update({f"{k}_window": v for k, v in window.items() if v})
        return Diagnostics(level, message, values)

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a broken bus
            pass
