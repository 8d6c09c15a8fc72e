"""The CAN driver core for one SEA module: plain Python, no rclpy.

Once per control period the owner calls ``tick()``, which sends one command
frame, then ``poll()``, which turns the module's answer into a ``StateRecord``
(the content of a sea_msgs/ActuatorState). ``command()`` hands in the
controller's newest torque from any thread. What a command may do and which
torque each period applies is decided by ``sea_control.actuator_guard.ActuatorGuard``
(``self.guard``), the code the plant simulator node runs too (values from the
``safety`` section of config/sea.yaml), so the rest of the stack cannot tell the
two apart; the driver adds the bus, the frames and the module's own limits:

* Runs: a new ``run_id`` when the driver is created and at every ``start_run()``
  (the node's activate); every record carries it. In-process callers (lockstep,
  benches) own the driver and pass ``run_id=None`` with their commands.
* Arming: until a valid command answered sample 0 every record goes out as seq 0
  (state 0 resent with the newest measurement, as the plant node resends it),
  zero torque, disabled, STALE_COMMAND; once armed, seq counts the run's samples.
* The guard's zero torque (watchdog, latched fault, not armed) goes out as
  ``Enable = 0``; its late torques as the frame's torque.
* Alive counters: a repeated or out-of-order status counter -> the sample is
  published with ``valid = False`` (the controller holds zero torque); lost
  frames advance ``seq`` by the gap so late data is visible as late.
* The module's limits, latched in the guard (``ActuatorGuard.latch``): a
  deflection at the DBC range, |applied torque| beyond ``torque_limit_nm``, a
  fault the module reports; the envelope is the tighter of
  ``safety.spring_torque_limit_nm`` and K ``can.deflection_limit_rad``.
  ``reset()`` is refused while the cause persists.
* Several actuators on one bus (docs/can.md): one driver per actuator, each
  holding its node id on the bus (``sea_control.can.bus_claims``: a second driver
  of this process for the same node id on the same bus is refused). What
  another process does is seen on the bus: a command frame for this node id
  that this driver did not send (another host drives the module) and a second
  answer to one command frame (a second module at this node id) latch a fault;
  ``heard_another_host`` listens for the first before anything is sent (the
  node refuses configure on it).
* Bus faults: error frames (bus-off, error-passive...), failed sends (ENOBUFS,
  ENETDOWN, can.CanOperationError) and failed receives are counted and
  reported; transmission pauses with exponential back-off and, after
  ``reopen_after_errors`` consecutive errors, the bus is reopened. Nothing
  raised by the bus leaves ``tick()`` or ``poll()``. A bus-off and a lost
  adapter (a failed send other than a full queue, a receive failing with the
  device gone: ENODEV, ENETDOWN...) latch a fault: the module's torque went
  out of the host's hands for a while, so torque comes back only by a
  ``reset()``, refused while the bus is still off; with the bus down the reset
  reopens it (in the I/O thread, before it next sends or receives), and a bus
  that will not reopen, or still fails, latches the fault again.

* Stopping: ``stop_run()`` (the node's deactivate) and ``shutdown()`` (cleanup,
  shutdown, a stop signal, a failed transition: the stop, then the bus closed)
  both leave the device disabled at zero torque: here zero-torque frames with
  ``Enable = 0``, for a CiA 402 drive its disabling sequence
  (``sea_control.can.cia402``). Bounded in time; nothing raises out of them.
  ``housekeeping()`` is what the device needs between runs (nothing here).

``diagnostics()``: ``sea_control.can.driver_report``.

Threading: ``tick``/``poll``/``handle``/``start_run``/``stop_run`` belong to one
I/O thread; ``command``, ``reset``, ``update_params`` and ``diagnostics`` may
come from another.
"""
from __future__ import annotations

import collections
import errno
import logging
import math
import threading
import time
from typing import Callable

import can
import numpy as np

from sea_control.can.bus import recv_within
from sea_control.can.bus_claims import ClaimItem, claim
from sea_control.can.codec import (AliveCounterCheck, CommandFrame, CounterVerdict, FaultFrame,
                                   FrameKind, HeartbeatFrame, KinematicsFrame, Rejected,
                                   RejectReason, SeaCodec, StatusFrame, COUNTER_MODULUS)
from sea_control.can.config import CanParams
from sea_control.can.driver_report import driver_report
from sea_control.can.records import (CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED,
                                     CRTL_ACTIVE, CRTL_PASSIVE, CRTL_WARNING, ERROR_CLASSES,
                                     RESET_FRAMES, BusState, Diagnostics, DriverStats,
                                     SentFrame, StateRecord, StateStatus, check_driver_params)
from sea_control.params import SafetyParams, load_stack_config
from sea_control.actuator_guard import ActuatorGuard, Source, Verdict
from sea_control.safety import Level, new_run_id

__all__ = ["CanDriver", "check_driver_params", "StateRecord", "StateStatus", "BusState",
           "DriverStats", "Diagnostics", "ERROR_CLASSES", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED",
           "CAN_ERR_CRTL"]

# where a driver logs unless given its own logger (the node gives each driver its own,
# so that two drivers of one process do not log under each other's name)
DRIVER_LOG = "sea_control.can.driver"

# how long heard_another_host listens, in periods: another host running at the
# same rate sends its frames every period, so a few periods see one even when
# some are lost
PROBE_PERIODS = 5
# user-space interfaces that hand a bus's own frames back to it (python-can's
# udp_multicast: the group loops back); on them an own frame is told from
# another host's by matching it against the ones sent
LOOPBACK_INTERFACES = ("udp_multicast",)


# errnos of a receive that say the device itself is gone (unplugged adapter, interface
# down), not one bad frame
_DEVICE_GONE = frozenset({errno.ENODEV, errno.ENETDOWN, errno.ENXIO, errno.EBADF})


def _device_gone(err: BaseException) -> bool:
    """True when a bus error (python-can's, or the OSError it wraps) says the device
    is gone."""
    for e in (err, err.__cause__):
        if e is not None and (getattr(e, "error_code", None) in _DEVICE_GONE
                              or getattr(e, "errno", None) in _DEVICE_GONE):
            return True
    return False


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
    plant : PlantParams, optional
        The nominal model (``plant.*``): each sample's deflection is checked against
        the motor side (``ActuatorGuard.measured``; the DBC carries no motor angle, the
        host derives it, so there is no kinematic check); None: the envelope alone.
    """

    def __init__(self, bus: can.BusABC, codec: SeaCodec, params: CanParams,
                 spring_stiffness: float, gear_ratio: float,
                 clock: Callable[[], float] = time.monotonic,
                 bus_factory: Callable[[], can.BusABC] | None = None, *,
                 safety: SafetyParams | None = None, period_s: float | None = None,
                 plant=None, log: logging.Logger | None = None):
        self.log = log if log is not None else logging.getLogger(DRIVER_LOG)
        if safety is None or period_s is None:
            # one source of the values even for callers that do not pass them
            shipped = load_stack_config()
            safety = safety if safety is not None else shipped.safety
            period_s = period_s if period_s is not None else shipped.sample_time_s
        self.bus, self.codec, self._clock, self._bus_factory = bus, codec, clock, bus_factory
        try:
            self._claim = claim(params, self._claim_items(params), self,
                                f"the driver of node {codec.node_id}")
        except ValueError:
            bus.shutdown()    # the driver owns the bus, also when it refuses it
            raise
        self._loopback = params.interface in LOOPBACK_INTERFACES
        self.other_host: str | None = None   # the last frame of another host, said
        self._echoes: collections.deque = collections.deque(maxlen=4 * COUNTER_MODULUS)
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
                                   torque_limit_nm=params.torque_limit_nm, plant=plant)
        self._faults_logged = 0
        self.enabled = False
        self._reset_epoch, self._reset_frames = 0, 0
        # transmit side (I/O thread)
        self._tx_counter = 0
        self._sent: list[SentFrame | None] = []   # by echo counter; per run (_begin_run)
        self._answered: list[bool] = []            # ...and whether it was answered
        self._awaiting: int | None = None    # counter of the newest frame not yet answered
        self._sent_any = False
        self._answer_due = False             # a frame went out since the last poll()
        self._backoff = params.backoff_initial_s
        self._tx_resume_at = self._rx_resume_at = -math.inf
        self._errors_in_row = {"tx": 0, "rx": 0}
        self.bus_state = BusState.ACTIVE
        self.last_error = ""
        self._reopen_due = False             # a reset asked for the bus to be reopened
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
        self._device_stopped = False         # the device was disabled since the last run
        self._begin_run(now)
        self._diag_prev = self.counters()

    def _claim_items(self, params: CanParams) -> list[ClaimItem]:
        """What this driver holds on its bus (``sea_control.can.bus_claims``)."""
        return [ClaimItem("node id", self.codec.node_id, "can.node_id")] + [
            ClaimItem("COB-ID", cob, "can.node_id") for cob in sorted(self.codec.ids.values())]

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
        self._answered = [False] * COUNTER_MODULUS
        self._duplicates_in_run = 0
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
        self._device_stopped = False
        self.log.info("run %08x started: zero torque until a valid command answers state 0",
                  run_id)
        return run_id

    def stop_run(self, zero_frames: int = RESET_FRAMES) -> int:
        """Close the run (the node's deactivate): disarm and disable the device at
        once (``_stop_device``), so it stops now rather than at its own timeout.
        Returns the frames sent. Never raises."""
        with self._lock:
            self.guard.stop_run()
            self.enabled = False
        try:
            return self._stop_device(zero_frames)
        except Exception as err:  # noqa: BLE001 - a stop must not fail half-way
            self.log.error("stopping the device failed: %s", err)
            return 0

    def shutdown(self) -> int:
        """The stop that ends the driver (cleanup, shutdown, a stop signal, a failed
        transition): the run closed and the device disabled as ``stop_run`` does,
        whether or not a run was open (unless this driver already disabled it since
        its last run), then the bus closed. Bounded in time; never raises. Returns
        the frames sent."""
        sent = 0
        try:
            if self.running or not self._device_stopped:
                sent = self.stop_run()
        finally:
            self.close()
        return sent

    def _stop_device(self, zero_frames: int = RESET_FRAMES) -> int:
        """Disable the module: ``zero_frames`` zero-torque frames with Enable = 0 (the
        guard is stopped, so ``tick`` sends nothing else)."""
        sent = sum(self.tick() for _ in range(zero_frames))
        self._device_stopped = True
        self.log.info("run %08x stopped: %d zero-torque frames sent, disabled", self.run_id, sent)
        return sent

    def housekeeping(self) -> float:
        """Between runs with the bus open (the node inactive): what the device needs
        from the host meanwhile. Returns the clock time [s] of the next call (inf:
        none needed, as for the DBC module)."""
        return math.inf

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
                self.log.info("run %08x armed by %r", self.run_id, controller_id)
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
            if self.bus_state is BusState.BUS_OFF:
                cause = f"bus-off ({self.last_error}): the CAN controller is not back " \
                        "on the bus"
            if cause:
                ok, why = False, f"not reset: {cause}"
            else:
                ok, why = self.guard.reset(self.spring_stiffness * last.deflection_rad
                                           if last is not None else None)
            if not ok:
                self.stats.resets_refused += 1
                return False, why
            self._reset_epoch += 1
            self._reset_frames = RESET_FRAMES
            if self.bus_state is BusState.DOWN and self._bus_factory is not None:
                self._reopen_due = True
                why += "; the bus is reopened"
        self.stats.resets += 1
        self.log.info(why)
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
        self._reopen_if_due()
        if now < self._tx_resume_at:
            self.stats.tx_skipped_backoff += 1
            return False
        counter = self._tx_counter
        msg = self.codec.encode(CommandFrame(torque, enable, fault_reset, counter))
        if not self._send(msg, now):
            return False
        self._sent[counter] = SentFrame(seq, torque, timed_out, epoch, now)
        self._answered[counter] = False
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
            self.log.warning("no valid controller command for %.1f ms: zero torque, disabled",
                         self.guard.watchdog.timeout_s * 1e3)
        timed_out = decision.source in (Source.WATCHDOG, Source.DISARMED)
        return decision.torque_nm, decision.enabled, decision.command_seq, timed_out

    def poll(self, timeout: float = 0.0, max_frames: int = 256) -> list[StateRecord]:
        """Handle received frames: wait up to ``timeout`` [s, wall time] for the
        answer to the newest command frame (before any is sent: for a sample),
        returning it with any late answers to earlier frames; then take whatever
        else is queued (at most ``max_frames`` frames)."""
        records: list[StateRecord] = []
        self._reopen_if_due()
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
    def _reopen_if_due(self) -> None:
        """Reopen the bus a reset asked for (from another thread), before this I/O
        thread touches the bus again in either direction: a receive on the old
        socket while the send side is still backing off would latch the lost
        adapter again. The old bus's back-off does not apply to the new one."""
        if not self._reopen_due:
            return
        self._reopen_due = False
        if self._reopen():
            self._backoff = self.params.backoff_initial_s
            self._tx_resume_at = self._rx_resume_at = -math.inf
        else:   # the adapter is still gone: the reset changed nothing
            self._latch_bus(f"bus down: {self.last_error}")

    def _send(self, msg: can.Message, now: float) -> bool:
        try:
            # timeout 0: a full queue must cost this period, not block the next ones
            self.bus.send(msg, timeout=0.0)
        except Exception as err:  # noqa: BLE001 - whatever the bus raises, the loop goes on
            self.stats.tx_errors += 1
            code = getattr(err, "error_code", None) or getattr(err, "errno", None)
            if code == errno.ENOBUFS or "buffer full" in str(err).lower():
                self.stats.tx_queue_full += 1   # queue full: transient, not a dead bus
            else:
                if self.bus_state is not BusState.BUS_OFF:
                    self.bus_state = BusState.DOWN
                self._latch_bus(f"bus down: send failed: {err}")
            self._bus_error(f"send failed: {err}", now, "tx")
            return False
        self.stats.tx_frames += 1
        if self._loopback:
            self._echoes.append((msg.arbitration_id, bytes(msg.data)))
        self._errors_in_row["tx"] = 0
        self._backoff = self.params.backoff_initial_s
        return True

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            msg = recv_within(self.bus, timeout)
        except Exception as err:  # noqa: BLE001 - a receive error must not end the loop
            self.stats.rx_errors += 1
            if self.bus_state is not BusState.BUS_OFF:
                self.bus_state = BusState.DOWN
            if _device_gone(err):
                self._latch_bus(f"bus down: receive failed: {err}")
            now = self._clock()
            self._bus_error(f"receive failed: {err}", now, "rx")
            self._rx_resume_at = self._tx_resume_at
            return None
        self._errors_in_row["rx"] = 0
        return msg

    def _latch_bus(self, reason: str) -> None:
        """A bus fault that took the module out of the host's hands (bus-off, the
        adapter gone): latched like a limit, zero torque until ``reset``."""
        with self._lock:
            self._latch(reason)

    def _bus_error(self, text: str, now: float, direction: str) -> None:
        """Back off (exponentially) and, after many errors in a row in one
        direction, reopen the bus (a socket can fail one way only)."""
        if text != self.last_error:
            self.log.warning("%s (backing off %.0f ms)", text, self._backoff * 1e3)
        self.last_error = text
        self._errors_in_row[direction] += 1
        self._pause_tx(now)
        n = self.params.reopen_after_errors
        if n and self._bus_factory is not None and self._errors_in_row[direction] >= n:
            self._reopen()

    def _pause_tx(self, now: float) -> None:
        self._tx_resume_at = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.params.backoff_max_s)

    def _reopen(self) -> bool:
        """Close the bus and open a new one; False if the new one would not open."""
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
            self.log.error("reopening the bus failed: %s", err)
            return False
        self.stats.bus_reopens += 1
        try:
            self._install_filters()
        except Exception as err:  # noqa: BLE001 - filters are an optimisation
            self.log.warning("receive filters not installed: %s", err)
        self.log.warning("bus reopened")
        return True

    # -- received frames ----------------------------------------------------------------------
    def handle(self, msg) -> StateRecord | None:
        """Process one received frame; a StateRecord when it completed a sample."""
        now = self._clock()
        self.stats.rx_frames += 1
        if getattr(msg, "is_error_frame", False):
            self._on_error_frame(msg, now)
            return None
        if self._own_echo(msg):   # our command, looped back: one a period, not decoded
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
            if self._second_answer(frame):
                return None
            return self._on_status(frame, msg, now)
        if isinstance(frame, KinematicsFrame):
            self._kin = frame
        elif isinstance(frame, CommandFrame):
            self._check_sender(msg, "command frame")
        elif isinstance(frame, HeartbeatFrame):
            self.heartbeat = frame
        elif isinstance(frame, FaultFrame):
            self.module_fault = frame
            if frame.active:
                self._latch(f"module fault {frame.code_name} "
                            f"({', '.join(sorted(frame.flags)) or 'no flags'})")
        return None

    # -- another host, a second device (several actuators on one bus) -------------------------
    def _check_sender(self, msg, what: str) -> None:
        """A frame that only this driver may send (its node's command frame, for a CiA 402
        drive its RPDO, SYNC and the host's heartbeat): our own, looped back by the
        interface, or another host's, which latches a fault."""
        if self._own_echo(msg):
            return
        self.stats.other_host_frames += 1
        self.other_host = (f"another host sends {what} 0x{msg.arbitration_id:03X} of node "
                           f"{self.codec.node_id}: a second driver for this actuator on "
                           f"this bus (each actuator needs its own node id)?")
        self._latch(self.other_host)

    def _own_echo(self, msg) -> bool:
        """True (counted ``own_frames``, forgotten) for a frame this driver sent, as a
        loopback interface (udp_multicast, virtual) hands it back."""
        if not self._loopback or not self._echoes:
            return False
        key = (msg.arbitration_id, bytes(msg.data))
        if key not in self._echoes:
            return False
        self._echoes.remove(key)
        self.stats.own_frames += 1
        return True

    def _second_answer(self, frame: StatusFrame) -> bool:
        """True for a second status answering the same command frame, which is dropped: a
        module answers each once. The second time in a run, a fault latches: a second
        module at this node id answers every frame. (Once is not enough: a module that
        boots just after the run's first frame went out sends its sample 0, echoing
        counter 0, as the frame's answer comes.) An answer that carries the module's
        next alive counter is no second answer: it is the same module answering the
        frame 16 periods after the one this echo first matched, its answers that late
        (a stall of the bus or of the host's receive side, caught up at once), where
        the 4-bit echo wraps; a second module's own counter does not go on the first
        one's."""
        echo = frame.command_counter
        if self._sent[echo] is None:
            return False
        if not self._answered[echo]:
            self._answered[echo] = True
            return False
        if self._counter.follows(frame.counter):
            self.stats.aliased_answers += 1
            return False
        self.stats.duplicate_answers += 1
        self._duplicates_in_run += 1
        if self._duplicates_in_run >= 2:
                self._latch(f"two answers to one command frame (counter {echo}) from node "
                        f"{self.codec.node_id}, {self._duplicates_in_run} times: a second "
                        f"module at this node id on this bus?")
        return True

    def probe_s(self) -> float:
        """How long ``heard_another_host`` listens [s]."""
        return PROBE_PERIODS * self.period_s

    def heard_another_host(self, listen_s: float | None = None) -> str | None:
        """Listen for ``listen_s`` [s, wall time; default ``probe_s()``] before this
        driver sends anything: the latched reason if another host sends what only
        this driver may (another driver already runs this actuator), else None. The
        frames heard meanwhile are handled as usual and their samples dropped."""
        before = self.stats.other_host_frames
        end = time.monotonic() + (self.probe_s() if listen_s is None else listen_s)
        while (left := end - time.monotonic()) > 0:
            msg = self._recv(left)
            if msg is None:
                break
            self.handle(msg)
        return self.other_host if self.stats.other_host_frames > before else None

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
            elif self.guard.measured(
                    raw, frame.deflection_rad, spring_torque,
                    # kinematics one sample old say nothing about this one's dynamics
                    kin.motor_velocity_rad_s if kin is not None
                    and kin.counter == frame.counter else math.nan,
                    frame.applied_torque_nm):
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
            followed = self.guard.owner or ""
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
            status=int(status), controller_id=followed,
            latency_s=(time.time() - stamp) if stamp > 0 else math.nan,
            counter_verdict=verdict.value)
        self._last_status, self._last_status_time = frame, now
        if self.module_lost:
            self.module_lost = False
            self.log.info("module answering again")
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
            self.log.error("fault latched: %s (zero torque until reset)", self.guard.latest)

    def _on_error_frame(self, msg, now: float) -> None:
        self.stats.error_frames += 1
        classes = int(getattr(msg, "arbitration_id", 0) or 0)
        for bit, name in ERROR_CLASSES.items():
            if classes & bit:
                self.stats.error_classes[name] = self.stats.error_classes.get(name, 0) + 1
        data = bytes(getattr(msg, "data", b"") or b"")
        if classes & CAN_ERR_CRTL and len(data) > 1:
            if data[1] & CRTL_PASSIVE:
                self.bus_state = BusState.PASSIVE
            elif data[1] & CRTL_WARNING:
                self.bus_state = BusState.WARNING
            elif data[1] & CRTL_ACTIVE:
                self.bus_state = BusState.ACTIVE
        if classes & CAN_ERR_BUSOFF:
            self.stats.bus_off_events += 1
            self.bus_state = BusState.BUS_OFF
            self._latch_bus("bus-off: the CAN controller left the bus")
            self._bus_error("bus-off", now, "tx")
        if classes & CAN_ERR_RESTARTED:
            self._recovered("controller restarted after bus-off")

    def _recovered(self, why: str) -> None:
        self.bus_state = BusState.ACTIVE
        self.stats.bus_recoveries += 1
        self._backoff = self.params.backoff_initial_s
        self._tx_resume_at = self._rx_resume_at = -math.inf
        self._errors_in_row = {"tx": 0, "rx": 0}
        self.log.info("bus recovered: %s", why)

    def _check_module(self, now: float) -> None:
        if not self.module_lost and now - self._last_status_time > self.params.status_timeout_s:
            self.module_lost = True
            self.stats.status_timeouts += 1
            self.log.error("no status frame from node %d for %.0f ms", self.codec.node_id,
                       (now - self._last_status_time) * 1e3)

    # -- reporting ----------------------------------------------------------------------------
    def latency_percentiles(self) -> tuple[float, float]:
        """p50, p99 of status frame -> record over the last 2000 samples [s]."""
        if not self._latencies:
            return math.nan, math.nan
        p50, p99 = np.percentile(np.fromiter(self._latencies, float), [50, 99])
        return float(p50), float(p99)

    def level_now(self) -> int:
        """The most severe level of the guard's verdict (``ActuatorGuard.health``) over
        the diagnostics window so far, read only (the window is not closed): the node
        looks at it between its 1 s reports to say a rise at once."""
        _, window = self.window_so_far()
        return max((int(level) for level, _ in self.guard.health(window)),
                   default=int(Level.OK))

    def window_so_far(self) -> tuple[dict, dict]:
        """(the counters' totals, their counts since the last diagnostics report)."""
        counters = self.counters()
        return counters, {k: v - self._diag_prev.get(k, 0) for k, v in counters.items()}

    def diagnostics(self, command_publishers: int | None = None) -> Diagnostics:
        """Level, message and key values over the window since the previous call
        (``sea_control.can.driver_report``). ``command_publishers``: publishers on
        the command topic, as the node counts them (more than one is an ERROR)."""
        return driver_report(self, command_publishers)

    def close(self) -> None:
        """Close the bus (no frames: ``shutdown`` stops the device first) and free what
        the driver held on it."""
        self._claim.release()
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a broken bus
            pass
