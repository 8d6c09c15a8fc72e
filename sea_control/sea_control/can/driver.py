"""The CAN driver core for one SEA module: plain Python, no rclpy.

Once per control period the owner calls ``tick()``, which sends one command
frame, then ``poll()``, which turns the module's answer into a ``StateRecord``
(the content of a sea_msgs/ActuatorState). ``command()`` hands in the
controller's newest torque from any thread. What a command may do and which
torque each period applies is decided by ``sea_control.actuator_guard.ActuatorGuard``
(``self.guard``), the code the plant simulator node runs too (values from the
``safety`` section of config/sea.yaml), so the rest of the stack cannot tell the
two apart; the driver adds the bus, the frames and the module's own limits:

* Runs (``RunEpoch`` on the consumers' side): the driver draws a new
  ``run_id`` (``new_run_id``) when it is created and at every ``start_run()``
  (the node's lifecycle activate); every record carries it, and a command of
  another run id is dropped and counted (``other_run_commands``). Run id 0 is
  refused too: it cannot tell which run it answers, and a controller still
  answering a previous run is exactly what the id is for. In-process callers
  (lockstep, benches) own the driver and pass ``run_id=None``.
* Arming (``ArmingGate`` / ``SingleWriter``): no torque until a valid command
  answered sample 0 of the run. Until then every record is published as seq
  0 (state 0 resent with the newest measurement, as the plant node resends
  state 0), zero torque, disabled, STALE_COMMAND. The controller whose command
  armed the gate is followed; commands of any other ``controller_id`` are
  dropped and counted (``other_writer_commands``, diagnostics ERROR).
* Watchdog (``CommandWatchdog``, ``safety.command_timeout_s``): no valid
  command for the timeout, in wall time or in samples -> zero torque,
  ``Enable = 0``, samples flagged STALE_COMMAND, from at most the timeout plus
  one period after the last valid command; a fresh command re-enables.
  Non-finite commands are refused and counted, never sent.
* Alive counters: a repeated or out-of-order status counter -> the sample is
  published with ``valid = False`` (the controller holds zero torque); lost
  frames advance ``seq`` by the gap so late data is visible as late.
* Limits: |spring torque| K theta_d outside the envelope (``TorqueEnvelope``:
  the tighter of ``safety.spring_torque_limit_nm`` and K
  ``can.deflection_limit_rad``, the module's mechanical limit), a deflection at
  the DBC range, |applied torque| beyond ``torque_limit_nm``, or a fault
  reported by the module -> latched fault: zero torque, disabled, samples
  ``valid = False`` with STATUS_FAULT, until ``reset()`` (refused while the
  cause persists).
* Starvation (``StarvationStop``): the watchdog tripping
  ``safety.stop_watchdog_trips`` times within ``safety.stop_window_s`` (the
  torque pulsing: a controller too starved to control) -> the same latched fault
  (docs/safety.md).
* Bus faults: error frames (bus-off, error-passive...), failed sends (ENOBUFS,
  ENETDOWN, can.CanOperationError) and failed receives are counted and
  reported; transmission pauses with exponential back-off and, after
  ``reopen_after_errors`` consecutive errors, the bus is reopened. Nothing
  raised by the bus leaves ``tick()`` or ``poll()``.

``diagnostics()`` levels (over the window since its previous call): ERROR for a
latched fault, a watchdog trip, another command writer (or more than one
publisher, as the node counts them), bus-off / bus down, module lost; WARN when
degraded: late or held commands above ``safety.degraded_late_share`` of the
armed periods, rejected commands, answers later than the period's wait above
that share, an answer delay (p99) above ``can.max_delay_s``, sample loss above
``can.max_loss_share``, counter / frame / bus errors, not armed or stopped; OK
only when all of it is clean.

Threading: ``tick``/``poll``/``handle``/``start_run``/``stop_run`` belong to one
I/O thread; ``command``, ``reset``, ``update_params`` and ``diagnostics`` may
come from another.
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
from sea_control.params import SafetyParams
from sea_control.params import load_stack_config
from sea_control.actuator_guard import ActuatorGuard, Source, Verdict
from sea_control.safety import Level, new_run_id

__all__ = ["CanDriver", "check_driver_params", "StateRecord", "StateStatus", "BusState",
           "DriverStats", "Diagnostics", "ERROR_CLASSES", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED",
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
    run_id: int                   # the driver's run this sample belongs to
    valid: bool
    status: int                   # StateStatus bits
    latency_s: float              # status frame on the bus -> this record [s]
    counter_verdict: str          # CounterVerdict value, for diagnostics


@dataclass
class DriverStats:
    """Bus and frame event counters since start (never reset); the command and
    period counters are the guard's (``CanDriver.guard.counts``)."""
    tx_frames: int = 0
    rx_frames: int = 0
    states: int = 0
    late_answers: int = 0          # periods whose answer had not come when poll() returned
    runs: int = 0                  # runs started (creation + start_run)
    counter_errors: int = 0        # repeated / out-of-order status counters
    lost_samples: int = 0          # counter gaps
    kinematics_missing: int = 0    # status without its kinematics frame
    unanswered_echo: int = 0       # status echoing a command counter this run did not send
    foreign_frames: int = 0        # frames of other modules (user-space interfaces)
    own_frames: int = 0            # our own command frames seen again (multicast loopback)
    malformed_frames: int = 0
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


def check_driver_params(p: CanParams, safety: SafetyParams, period_s: float,
                        codec: SeaCodec) -> None:
    """Every rule across the driver's parameters (the ``can`` fields, the ``safety``
    values it applies, the period, the DBC); ValueError naming the fields."""
    check_consistency(p)
    defl_max = codec.value_range(FrameKind.STATUS, "deflection_rad")[1]
    if p.deflection_limit_rad >= defl_max:
        raise ValueError(f"'can.deflection_limit_rad' = {p.deflection_limit_rad} rad must "
                         f"lie inside the DBC deflection range +-{defl_max} rad")
    if p.response_timeout_s >= period_s:
        raise ValueError(f"'can.response_timeout_s' = {p.response_timeout_s} s must be below "
                         f"the sample time {period_s} s")
    if safety.command_timeout_s < period_s:
        raise ValueError(f"'safety.command_timeout_s' = {safety.command_timeout_s} s must be "
                         f"at least one period ({period_s} s): it would trip every sample")
    if p.max_delay_s < period_s:
        raise ValueError(f"'can.max_delay_s' = {p.max_delay_s} s must be at least one period "
                         f"({period_s} s): every answer takes part of one")


@dataclass(frozen=True)
class _Sent:
    """What a command frame carried, looked up again by the counter its answer echoes."""
    seq: int            # controller seq (the last one, for watchdog frames)
    torque: float
    timed_out: bool     # watchdog zero frame
    reset_epoch: int    # number of resets before this frame
    sent_at: float      # clock() when it went out [s], for the answer delay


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
    safety : SafetyParams, optional
        The shared safety rules' values (the ``safety`` section of sea.yaml);
        default: those of the shipped config/sea.yaml.
    period_s : float, optional
        The control period (sample_time_s); default: the shipped sea.yaml's.
    """

    def __init__(self, bus: can.BusABC, codec: SeaCodec, params: CanParams,
                 spring_stiffness: float, gear_ratio: float,
                 clock: Callable[[], float] = time.monotonic,
                 bus_factory: Callable[[], can.BusABC] | None = None, *,
                 safety: SafetyParams | None = None, period_s: float | None = None):
        if safety is None or period_s is None:
            # one source of the values even for callers that do not pass them
            shipped = load_stack_config()
            safety = safety if safety is not None else shipped.safety
            period_s = period_s if period_s is not None else shipped.sample_time_s
        self.bus, self.codec, self._clock, self._bus_factory = bus, codec, clock, bus_factory
        self._install_filters()
        self.spring_stiffness, self.gear_ratio = float(spring_stiffness), float(gear_ratio)
        self.period_s = float(period_s)
        self._torque_lsb = codec.resolution(FrameKind.STATUS, "applied_torque_nm")
        self._check_params(params, safety)
        self.params, self.safety = params, safety
        self.stats = DriverStats()
        self._lock = threading.Lock()
        now = clock()
        self.guard = ActuatorGuard(safety, self.period_s,
                                   envelope_limit_nm=self.envelope_limit_nm(params, safety),
                                   torque_limit_nm=params.torque_limit_nm)
        self._faults_logged = 0
        self.enabled = False
        self._reset_epoch, self._reset_frames = 0, 0
        # transmit side (I/O thread)
        self._tx_counter = 0
        self._sent: list[_Sent | None] = []   # by echo counter; per run (_begin_run)
        self._awaiting: int | None = None    # counter of the newest frame not yet answered
        self._sent_any = False
        self._answer_due = False             # a frame went out since the last poll()
        self._backoff = params.backoff_initial_s
        self._tx_resume_at = self._rx_resume_at = -math.inf
        self._errors_in_row = {"tx": 0, "rx": 0}
        self.bus_state = BusState.ACTIVE
        self.last_error = ""
        # receive side (I/O thread)
        self._counter = AliveCounterCheck(params.max_counter_jump)
        self._kin: KinematicsFrame | None = None
        self._last_status: StatusFrame | None = None
        self.module_lost = False
        self.heartbeat: HeartbeatFrame | None = None
        self.module_fault: FaultFrame | None = None
        self.last_record: StateRecord | None = None
        self._latencies = collections.deque(maxlen=2000)
        self._delays = collections.deque(maxlen=10_000)   # answer delays since diagnostics()
        self._begin_run(now)
        self._diag_prev = self.counters()

    def _install_filters(self) -> None:
        """Our frames only, in the kernel (SocketCAN). The user-space interfaces are
        left unfiltered: there a filter would also swallow error frames."""
        try:
            from can.interfaces.socketcan import SocketcanBus
        except ImportError:  # not Linux
            return
        if isinstance(self.bus, SocketcanBus):
            self.bus.set_filters(self.codec.receive_filters())

    # -- runs ---------------------------------------------------------------------------
    def _begin_run(self, now: float) -> None:
        """A new run: new id, disarmed, sample numbering from 0 (caller holds the
        lock or owns the driver alone)."""
        self.run_id = new_run_id()
        self.guard.start_run(self.run_id)
        self.enabled = False
        # answers to the last run's frames (its stop's zero frames) may still come:
        # they must read as unanswered (stale command), not as this run's commands
        self._sent = [None] * COUNTER_MODULUS
        # sample numbering: _raw counts samples of this run from its first record;
        # seq = _raw - _base once armed (the record state 0 was last sent as), else 0
        self._raw: int | None = None
        self._good_raw = 0
        self._bad_since_good = 0
        self._base: int | None = None
        self._counter.reset()
        self._last_status_time = now   # module-lost counts from the start of the run
        self.stats.runs += 1

    def start_run(self) -> int:
        """Open a new run (the node's activate): a new run id, disarmed until a valid
        command answers its sample 0. Returns the run id."""
        with self._lock:
            self._begin_run(self._clock())
            run_id = self.run_id
        _log.info("run %08x started: zero torque until a valid command answers state 0",
                  run_id)
        return run_id

    def stop_run(self, zero_frames: int = _RESET_FRAMES) -> int:
        """Close the run (the node's deactivate, or an error): disarm and send
        ``zero_frames`` zero-torque frames with Enable = 0 at once, so the module
        stops now rather than at its own timeout. Returns the frames sent."""
        with self._lock:
            self.guard.stop_run()
            self.enabled = False
        sent = sum(self.tick() for _ in range(zero_frames))
        _log.info("run %08x stopped: %d zero-torque frames sent, disabled", self.run_id, sent)
        return sent

    # the guard's state, as the rest of the driver and its node read it
    @property
    def armed(self) -> bool:
        return self.guard.armed

    @property
    def running(self) -> bool:
        return self.guard.running

    @property
    def fault(self) -> str | None:
        return self.guard.fault

    @property
    def gate(self):
        return self.guard.gate

    @property
    def envelope(self):
        return self.guard.envelope

    @property
    def watchdog(self):
        return self.guard.watchdog

    def counters(self) -> dict[str, int]:
        """The bus counters and the guard's, flat name -> count."""
        return {**self.stats.counters(), **self.guard.counts}

    # -- parameters -------------------------------------------------------------------

    def envelope_limit_nm(self, params: CanParams, safety: SafetyParams) -> float:
        """The spring-torque envelope: the tighter of the stack's limit and the one
        the module's deflection limit gives (K can.deflection_limit_rad)."""
        return min(safety.spring_torque_limit_nm,
                   self.spring_stiffness * params.deflection_limit_rad)

    def _check_params(self, p: CanParams, safety: SafetyParams) -> None:
        check_driver_params(p, safety, self.period_s, self.codec)

    def update_params(self, params: CanParams, safety: SafetyParams | None = None) -> None:
        """Take new run-time parameters (timeouts, limits, back-off, safety values);
        ValueError if they are inconsistent. Bus, node id and DBC need a new driver.
        A latched fault stays latched under a new envelope (reset clears it)."""
        safety = safety if safety is not None else self.safety
        self._check_params(params, safety)
        with self._lock:
            self.params, self.safety = params, safety
            self._counter.max_jump = params.max_counter_jump
            self.guard.update(safety, self.envelope_limit_nm(params, safety),
                              params.torque_limit_nm)

    # -- controller side ----------------------------------------------------------------
    def command(self, seq: int, motor_torque: float, run_id: int | None = None,
                controller_id: str = "", valid: bool = True, planned=()) -> bool:
        """The controller's newest command (seq of the state it answers, torque [N m]).

        ``run_id``: the run it answers (None: an in-process caller that owns the
        driver); ``controller_id``: the writer; ``valid``: False for the
        controller's stale-state / invalid-input answers (zero torque), which
        neither arm nor feed the watchdog; ``planned``: the torques its controller
        planned for the periods after it (``safety.late_command``). Returns False
        when the command is dropped (non-finite torque or plan, another run, another
        writer, before arming and not answering state 0, superseded, no run open);
        every drop is counted. A torque beyond ``torque_limit_nm`` is clipped, each
        planned one too.
        """
        with self._lock:
            verdict = self.guard.command(self._clock(), seq, motor_torque, planned, run_id,
                                         controller_id, valid)
            if verdict is Verdict.ARMED:
                # state 0 of the run is the record last sent as seq 0
                self._base = self._raw if self._raw is not None else 0
                _log.info("run %08x armed by %r", self.run_id, controller_id)
        return verdict.accepted

    def reset(self) -> tuple[bool, str]:
        """Clear a latched fault (the ~/reset_fault service). Refused while the
        last sample is still outside a limit; the module's own faults are cleared by
        FaultReset on the next command frames."""
        with self._lock:
            if self.fault is None:
                return True, "no fault latched"
            last = self._last_status
            cause = self._limit_violation(last) if last is not None else None
            if cause:
                ok, why = False, f"not reset: {cause}"
            else:
                ok, why = self.guard.reset(self.spring_stiffness * last.deflection_rad
                                           if last is not None else None)
            if not ok:
                self.stats.resets_refused += 1
                return False, why
            self._reset_epoch += 1
            self._reset_frames = _RESET_FRAMES
        self.stats.resets += 1
        _log.info(why)
        return True, why

    # -- one period ---------------------------------------------------------------------
    def tick(self) -> bool:
        """Send this period's command frame; True if it went out."""
        now = self._clock()
        if self.running:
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
        self._sent[counter] = _Sent(seq, torque, timed_out, epoch, now)
        self._awaiting, self._sent_any, self._answer_due = counter, True, True
        self._tx_counter = (counter + 1) % COUNTER_MODULUS
        if fault_reset:
            with self._lock:
                self._reset_frames = max(self._reset_frames - 1, 0)
        return True

    def _sample(self) -> int:
        """The run's index of the newest sample (the period this frame starts)."""
        if self._base is None or self._raw is None:
            return 0
        return self._raw - self._base

    def _choose(self, now: float) -> tuple[float, bool, int, bool]:
        """(torque, enable, seq, timed out) for this period, the guard's choice;
        caller holds _lock."""
        was_tripped = self.guard.watchdog.tripped
        decision = self.guard.period(now, self._sample())
        self.enabled = decision.enabled
        self._log_new_faults()
        if decision.source is Source.WATCHDOG and not was_tripped:
            _log.warning("no valid controller command for %.1f ms: zero torque, disabled",
                         self.guard.watchdog.timeout_s * 1e3)
        timed_out = decision.source in (Source.WATCHDOG, Source.DISARMED)
        return decision.torque_nm, decision.enabled, decision.command_seq, timed_out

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
        if self._answer_due:
            # this period's answer did not come within its wait: the module is late
            # (unlike the delay, not aliased by the 4-bit echo counter)
            self._answer_due = False
            if self._awaiting is not None and self.running:
                self.stats.late_answers += 1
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
        if self._raw is None:
            raw = 0
        elif verdict in (CounterVerdict.OK, CounterVerdict.LOST):
            # counted from the last good sample (bad ones in between do not shift
            # it), and always past the previous record: consumers drop seq <= last
            raw = max(self._good_raw + step, self._raw + 1)
        else:
            raw = self._raw + 1
        if verdict is CounterVerdict.LOST:
            # samples that did arrive, with a bad counter, are not lost
            self.stats.lost_samples += max(step - 1 - self._bad_since_good, 0)
        if usable:
            self._good_raw, self._bad_since_good = raw, 0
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
        else:
            # modulo 16 periods (the 4-bit echo): a longer delay reads shorter, but
            # then every answer also misses its period (late_answers)
            self._delays.append(now - sent.sent_at)
        if frame.command_counter == self._awaiting:
            self._awaiting = None
        spring_torque = self.spring_stiffness * frame.deflection_rad
        with self._lock:
            cause = self._limit_violation(frame)
            if cause:
                self._latch(cause)
            elif self.guard.spring_torque(spring_torque):
                self._log_new_faults()
            elif frame.fault and (sent is None or sent.reset_epoch >= self._reset_epoch):
                # (answers to frames sent before a reset may still carry the old fault)
                self._latch("module reports a fault" + (
                    f": {self.module_fault.code_name}" if self.module_fault else ""))
            faulted = self.fault is not None
            answered = sent.seq if sent is not None else self.guard.command_seq
            self._raw = raw
            # before arming every record is state 0 (resent with the newest data)
            seq = raw - self._base if self._base is not None else 0
            if self._base is None:
                answered = 0
            run_id = self.run_id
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
            seq=seq, rx_timestamp=stamp, deflection=d, spring_torque=spring_torque,
            motor_angle=self.gear_ratio * (d + link_angle), link_angle=link_angle,
            motor_velocity=kin.motor_velocity_rad_s if kin is not None else math.nan,
            link_velocity=kin.link_velocity_rad_s if kin is not None else math.nan,
            applied_motor_torque=frame.applied_torque_nm, answered_command_seq=answered,
            run_id=run_id,
            # a faulted sample is not controllable: the controller must hold zero
            valid=usable and not faulted and not frame.deflection_overrange,
            status=int(status), latency_s=(time.time() - stamp) if stamp > 0 else math.nan,
            counter_verdict=verdict.value)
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
        """Limits other than the spring-torque envelope (the sensor range, the
        applied torque); the envelope is ``self.envelope``."""
        p = self.params
        if frame.deflection_overrange:
            return (f"deflection {frame.deflection_rad:+.6f} rad at the sensor range "
                    f"(DBC), beyond the limit +-{p.deflection_limit_rad} rad")
        # one bit of slack: a command at the limit comes back rounded to the grid
        if abs(frame.applied_torque_nm) > p.torque_limit_nm + self._torque_lsb:
            return (f"applied torque {frame.applied_torque_nm:+.5f} N m beyond the limit "
                    f"+-{p.torque_limit_nm} N m")
        return None

    def _latch(self, reason: str) -> None:
        """Latch a fault the driver detected (caller may hold _lock)."""
        self.guard.latch(reason)
        self._log_new_faults()

    def _log_new_faults(self) -> None:
        """Say a fault the guard latched (the driver's or its own) once."""
        latched = self.guard.counts["faults_latched"]
        if latched > self._faults_logged:
            self._faults_logged = latched
            self.enabled = False
            _log.error("fault latched: %s (zero torque until reset)", self.guard.fault)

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

    def diagnostics(self, command_publishers: int | None = None) -> Diagnostics:
        """Level, message and key values; counters as totals and since the last call
        (the window). ``command_publishers``: publishers on the command topic, as
        the node counts them (more than one is an ERROR)."""
        now = self._clock()
        counters = self.counters()
        window = {k: v - self._diag_prev.get(k, 0) for k, v in counters.items()}
        self._diag_prev = counters
        delays = np.fromiter(self._delays, float) if self._delays else np.zeros(0)
        self._delays.clear()
        p = self.params
        # the guard's verdict (fault, watchdog, other writers, late share, arming)
        health = self.guard.health(window)
        errors = [m for lvl, m in health if lvl == Level.ERROR]
        warn = [m for lvl, m in health if lvl == Level.WARN]
        # ERROR: the motor is (or was, in the window) not under safe control
        if self.bus_state in (BusState.BUS_OFF, BusState.DOWN):
            errors.append(f"bus {self.bus_state.value}: {self.last_error}")
        if self.module_lost and self.running:
            errors.append(f"module lost: no status for {now - self._last_status_time:.3f} s")
        if command_publishers is not None and command_publishers > 1:
            errors.append(f"{command_publishers} publishers on the command topic "
                          "(one controller may drive the motor)")
        # WARN: degraded (late, lost, erroneous answers)
        armed_periods = window.get("armed_periods", 0)
        late = window.get("late_commands", 0) + window.get("held_commands", 0)
        late_share = late / armed_periods if armed_periods else 0.0
        others = self.guard.other_writers
        sent = window.get("tx_frames", 0)
        answers_late = window.get("late_answers", 0)
        answers_late_share = answers_late / sent if sent else 0.0
        if answers_late_share > self.safety.degraded_late_share:
            warn.append(f"{answers_late} of {sent} answers later than the period's wait")
        delay_p99 = float(np.percentile(delays, 99)) if delays.size else math.nan
        if delays.size and delay_p99 > p.max_delay_s:
            warn.append(f"module answers {delay_p99 * 1e3:.1f} ms late (p99; bound "
                        f"{p.max_delay_s * 1e3:g} ms)")
        lost = window.get("lost_samples", 0)
        samples = lost + window.get("states", 0)
        loss_share = lost / samples if samples else 0.0
        if loss_share > p.max_loss_share:
            warn.append(f"{lost} of {samples} samples lost ({loss_share:.1%}; bound "
                        f"{p.max_loss_share:.1%})")
        warn += [f"{name} {window[name]}" for name in (
            "counter_errors", "malformed_frames", "tx_errors", "rx_errors",
            "kinematics_missing", "error_frames") if window.get(name)]
        if self.bus_state in (BusState.WARNING, BusState.PASSIVE):
            warn.append(self.bus_state.value)
        if errors:
            level, message = Level.ERROR, "; ".join(errors)
        elif warn:
            level, message = Level.WARN, "; ".join(warn)
        else:
            level, message = Level.OK, "armed, enabled"
        p50, p99 = self.latency_percentiles()
        values = {"node_id": self.codec.node_id, "interface": p.interface,
                  "channel": p.channel, "bus_state": self.bus_state.value,
                  "run_id": f"{self.run_id:08x}", "running": self.running,
                  "armed": self.gate.armed, "following": self.gate.writer.owner or "",
                  "enabled": self.enabled, "fault": self.fault or "",
                  "envelope_nm": f"{self.envelope.limit_nm:g}",
                  "command_timeout_ms": f"{self.watchdog.timeout_s * 1e3:g}",
                  "late_share": f"{late_share:.4f}", "loss_share": f"{loss_share:.4f}",
                  "late_answer_share": f"{answers_late_share:.4f}",
                  "answer_delay_p99_ms": f"{delay_p99 * 1e3:.3f}",
                  "latency_p50_us": f"{p50 * 1e6:.1f}", "latency_p99_us": f"{p99 * 1e6:.1f}",
                  "last_error": self.last_error}
        if command_publishers is not None:
            values["command_publishers"] = command_publishers
        if others:
            values["other_writers"] = ", ".join(f"{w} ({n})" for w, n in sorted(others.items()))
        if self.heartbeat is not None:
            hb = self.heartbeat
            values.update(module_state=hb.state_name, motor_current_a=f"{hb.motor_current_a:.3f}",
                          temperature_c=f"{hb.temperature_c:.0f}",
                          bus_voltage_v=f"{hb.bus_voltage_v:.2f}",
                          module_tx_errors=hb.tx_error_count, module_rx_errors=hb.rx_error_count)
        values.update({f"{k}_total": v for k, v in counters.items()})
        values.update({f"{k}_window": v for k, v in window.items() if v})
        return Diagnostics(int(level), message, values)

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a broken bus
            pass
