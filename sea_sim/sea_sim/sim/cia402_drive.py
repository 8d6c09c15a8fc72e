"""A simulated CANopen CiA 402 drive with the core's SeaPlant behind it, and the
in-process closed loop through it.

``Cia402Drive`` is a canopen ``LocalNode`` with ``config/sea_cia402.eds``: NMT
(boot-up, reset, start, stop), an SDO server over its object dictionary, the
PDO mapping the host writes, the CiA 402 power state machine
(``sea_control.can.cia402_state``, the host's tables), cyclic synchronous
torque mode (0x6060 = 10 only: 0x6502 offers nothing else), EMCY and a
heartbeat producer (0x1017). Like the DBC module (``sea_sim.sim.can_module``) the
host's rate is its clock: on each SYNC it takes the newest RPDO (controlword,
target torque), applies the torque for one period (zero unless OPERATION
ENABLED), advances the plant by that period and sends its TPDOs with the new
sample; on entering OPERATIONAL it sends them once with the state before any
torque (sample 0). So the lockstep equals the in-process run but for the
units: torque per mille of the rated torque 0x6076, encoder increments.
A heartbeat goes out every 0x1017 ms of the drive's clock and on every NMT
state change.

Losing the host, as a real drive sees it: a heartbeat consumer (0x1016:01, the
host's node id and time; monitoring starts with the first heartbeat heard) and
a SYNC supervision while OPERATIONAL (vendor object 0x2005, SYNC loss timeout
[ms]). Either missing for longer than its time: an EMCY (0x8130 heartbeat, 0x8100
SYNC) and, while the power stage is on, the reaction of 0x6007 (fault, disable
voltage or quick stop; ``sea_control.can.cia402_state.connection_lost_state``):
zero torque from then on. A quick stop ends where 0x605A says
(``quick_stop_end``); the simulated drive has no torque slope, so its ramps
take no time: zero torque at the SYNC that brings it.

Fault injection (``DriveFaults``, seeded): an EMCY with the drive going to
FAULT at a given plant time, the heartbeat stopping, late TPDOs, a drive that
refuses to enable (stays SWITCHED ON).

    python -m sea_sim.sim.cia402_drive --interface udp_multicast --channel 239.74.163.3 --node-id 2
    python -m sea_sim.sim.cia402_drive --interface udp_multicast --node-id 2,3   # two drives
    python -m sea_sim.sim.cia402_drive --lockstep --scenario 1 --mode mpc_dob   # vs in-process
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import random
import struct
import sys
import threading
import time
from dataclasses import dataclass

import can
import canopen
from canopen.network import PeriodicMessageTask

from sea_control.can.bus import open_bus
from sea_control.can.cia402 import Cia402Driver, Cia402Error
from sea_control.can.cia402_config import (HOST_OBJECTS, Cia402Params, eds_path,
                                           load_cia402_config, read_eds)
from sea_control.can.cia402_state import (ABORT_OPTIONS, CST_MODE, FAULT, FAULT_REACTION,
                                          OPERATION_ENABLED, QUICK_STOP,
                                          QUICK_STOP_OPTION_DEFAULT, QUICK_STOP_OPTIONS,
                                          SWITCH_ON_DISABLED, connection_lost_state,
                                          drive_transition, quick_stop_end, statusword_of)
from sea_control.can.config import CanParams, load_can_config
from sea_control.params import ConfigError, StackConfig, load_stack_config
from sea_control.scenario import Scenario, load_scenario, scenario_path
from sea_sim.sim.can_lockstep import CanPort, SimClock
from sea_sim.sim.can_module import (DeviceGroup, Outbox, add_device_args, device_bus_params,
                                    device_plant, drain, node_ids, serve, serving_in_thread)
from sea_sim.sim.inprocess import RunResult, build_plant, run_closed_loop, simulate
from sea_sim.sim.plant import SeaPlant

__all__ = ["DriveFaults", "Cia402Drive", "Cia402Port", "virtual_cia402_pair",
           "virtual_cia402_bus",
           "simulate_over_cia402", "main"]

_channels = itertools.count()
_NMT_START, _NMT_STOP, _NMT_PREOP, _NMT_RESET_NODE, _NMT_RESET_COMM = 1, 2, 128, 129, 130
_OPERATIONAL, _PRE_OPERATIONAL = 5, 127
_CST_SUPPORTED = 1 << 9          # 0x6502 bit 9: cyclic synchronous torque
# the vendor objects the simulated drive reads besides the host's (read_eds checks them)
_DRIVE_OBJECTS = HOST_OBJECTS + ((0x2003, 0), (0x2004, 0), (0x2005, 0))
EMCY_HEARTBEAT_LOST = 0x8130     # CiA 301: life guard error or heartbeat error
EMCY_SYNC_LOST = 0x8100          # CiA 301: communication, generic
_ERROR_REGISTER_COMMUNICATION = 0x11   # 0x1001: generic error + communication error


@dataclass(frozen=True)
class DriveFaults:
    """What goes wrong, and when (plant time [s]; probabilities per SYNC)."""
    emcy_at_s: float | None = None         # the drive faults (FAULT) and sends an EMCY...
    emcy_code: int = 0x2310                # ...with this code (continuous over-current)
    heartbeat_lost_at_s: float | None = None  # heartbeats stop (the PDOs go on)
    late_pdo_probability: float = 0.0      # a SYNC's TPDOs leave late_pdo_delay_s later
    late_pdo_delay_s: float = 0.0
    refuse_enable: bool = False            # "enable operation" ignored: stays SWITCHED ON
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.late_pdo_probability <= 1.0:
            raise ValueError(f"late_pdo_probability = {self.late_pdo_probability} must lie "
                             "in [0, 1]")
        if self.late_pdo_delay_s < 0:
            raise ValueError("late_pdo_delay_s must not be negative")
        if not 0 <= self.emcy_code <= 0xFFFF:
            raise ValueError(f"emcy_code = {self.emcy_code:#x} must fit 16 bits")


class _NoTask:
    """send_periodic stand-in: the drive sends its heartbeat on its own clock."""

    def stop(self):
        pass

    def update(self, data):
        pass


class _DriveNetwork(canopen.Network):
    """A canopen network pumped by the drive itself (no notifier thread), without
    real-time periodic tasks (they would ignore a simulated clock)."""

    def send_periodic(self, can_id, data, period, remote=False) -> PeriodicMessageTask:
        return _NoTask()  # type: ignore[return-value]


class Cia402Drive:
    """Parameters
    ----------
    bus : can.BusABC
    node_id : int
    plant : SeaPlant
        Advanced by ``plant.dt`` per SYNC while OPERATIONAL.
    eds : path, optional
        The drive's EDS (default config/sea_cia402.eds).
    spring_disturbance, link_disturbance : float or callable of plant time
    faults : DriveFaults
    clock : callable
        Drive time [s] for heartbeats and late PDOs (tests pass simulated time).
    """

    def __init__(self, bus: can.BusABC, node_id: int, plant: SeaPlant, *, eds=None,
                 spring_disturbance=0.0, link_disturbance=0.0,
                 faults: DriveFaults = DriveFaults(), clock=time.monotonic):
        self.bus, self.plant, self.faults, self._clock = bus, plant, faults, clock
        self._ds, self._dl = spring_disturbance, link_disturbance
        path = eds if eds is not None else eds_path(load_cia402_config())
        self.od = read_eds(path, node_id, _DRIVE_OBJECTS)
        self.network = _DriveNetwork(bus)
        self.node = canopen.LocalNode(node_id, self.od)
        self.network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.network.subscribe(0, self._on_nmt)      # after the NmtSlave's own handler
        self._sync_cob: int | None = None
        self._listen_to_sync()
        self._rng = random.Random(faults.seed)
        self.state = SWITCH_ON_DISABLED     # NOT READY passes by itself at power-up
        self.mode = 0
        self._cw_prev = 0
        self._target = 0
        self.error_code = 0
        self._outbox = Outbox(bus, clock)
        self._last_due = -math.inf
        self._unit_cache: dict | None = None
        if not self._sdo_value(0x6076) or self._sdo_value(0x6076) <= 0:
            raise ValueError(f"{path}: the rated torque 0x6076 is "
                             f"{self._sdo_value(0x6076)!r}: a drive scales torque by it")
        for index, known, what in ((0x6007, ABORT_OPTIONS, "abort connection option code"),
                                   (0x605A, QUICK_STOP_OPTIONS, "quick stop option code")):
            value = self._optional(index)
            if value is not None and value not in known:
                raise ValueError(f"{path}: the {what} 0x{index:04X} is {value!r}: the "
                                 f"simulated drive models {min(known)}..{max(known)}")
        # losing the host: the consumer's last heartbeat (None: not monitoring yet), the
        # last SYNC while OPERATIONAL, and whether each loss has been reacted to
        self._host_heard_at: float | None = None
        self._sync_at: float | None = None
        self._host_lost = self._sync_lost = False
        self.host_losses = 0     # heartbeat or SYNC losses reacted to
        self._next_heartbeat = clock()
        self._rpdo_vars: dict = {}
        self._tpdos: list = []
        self._emcy_done = faults.emcy_at_s is None
        self.syncs = 0           # SYNCs answered
        self.late = 0            # TPDO sets sent late
        self.heartbeats = 0
        self.emcys = 0
        self._send_heartbeat()   # the boot-up message (state INITIALISING)
        self.node.nmt.send_command(_NMT_PREOP)

    def _listen_to_sync(self, cob_id: int | None = None) -> None:
        """Take the SYNC on ``cob_id`` (default: COB-ID SYNC 0x1005 as stored), as a
        drive does from a write of 0x1005 or a reset on."""
        if cob_id is None:
            cob_id = int(self._sdo_value(0x1005)) if 0x1005 in self.od else 0x80
        cob_id &= 0x7FF           # bits 29..31: frame format, producer, consumer flags
        if cob_id == self._sync_cob:
            return
        if self._sync_cob is not None:
            self.network.unsubscribe(self._sync_cob, self._on_sync)
        self._sync_cob = cob_id
        self.network.subscribe(cob_id, self._on_sync)

    @property
    def sync_cob_id(self) -> int:
        return self._sync_cob

    # -- object dictionary ---------------------------------------------------------------
    def _sdo_value(self, index: int, sub: int = 0):
        obj = self.od[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        try:
            return obj.decode_raw(self.node.data_store[index][sub])
        except KeyError:
            return obj.value if obj.value is not None else obj.default

    def _optional(self, index: int, sub: int = 0):
        """An object's value, None when the EDS has no such object."""
        try:
            return self._sdo_value(index, sub)
        except KeyError:
            return None

    def _units(self) -> dict:
        """The unit objects, read once after every write (a SYNC must not decode the
        object dictionary thirteen times)."""
        if self._unit_cache is None:
            v = self._sdo_value
            self._unit_cache = {
                "torque": v(0x6076) / 1e6,                 # per mille of mN m
                "increments": v(0x608F, 1) / (v(0x608F, 2) or 1),
                "deflection": v(0x2003), "link": v(0x2004), "max_torque": v(0x6072),
                "heartbeat_ms": v(0x1017), "consumer": self._optional(0x1016, 1) or 0,
                "sync_timeout_ms": self._optional(0x2005) or 0,
                "abort": self._optional(0x6007) or 0,     # none in the EDS: no action
                "quick_stop": self._optional(0x605A)}
            if self._unit_cache["quick_stop"] is None:    # none in the EDS: CiA 402's
                self._unit_cache["quick_stop"] = QUICK_STOP_OPTION_DEFAULT
        return self._unit_cache

    @property
    def torque_nm_per_unit(self) -> float:
        return self._units()["torque"]

    @property
    def motor_increments_per_rev(self) -> float:
        return self._units()["increments"]

    def _measured(self) -> dict:
        """Object -> raw value of the present sample."""
        s = self.plant.state()
        u = self._units()
        inc, lsb = u["increments"], u["torque"]
        limited = abs(self._target * lsb) > self.plant.params.motor_torque_limit
        clip = lambda v: max(-2**31 + 1, min(2**31 - 1, round(v)))  # noqa: E731
        return {
            (0x6041, 0): statusword_of(self.state, limited and self.state == OPERATION_ENABLED),
            (0x6061, 0): self.mode,
            (0x6064, 0): clip(s.motor_angle / (2 * math.pi) * inc),
            (0x606C, 0): clip(s.motor_velocity / (2 * math.pi) * inc),
            (0x6077, 0): round(self.plant.applied_torque / lsb),
            (0x2001, 0): clip(s.deflection * u["deflection"]),
            (0x2002, 0): clip(s.link_angle / (2 * math.pi) * u["link"]),
            (0x603F, 0): self.error_code,
            (0x1001, 0): 1 if self.state in (FAULT, FAULT_REACTION) else 0,
        }

    def _on_read(self, index: int, subindex: int, od):
        return self._measured().get((index, subindex))

    def _on_write(self, index: int, subindex: int, od, data: bytes):
        self._unit_cache = None      # (the value is stored after the callbacks)
        if index == 0x6076 and od.decode_raw(data) <= 0:
            raise canopen.sdo.SdoAbortedError(0x06090032)   # value written too low
        if (index == 0x6007 and od.decode_raw(data) not in ABORT_OPTIONS) or \
                (index == 0x605A and od.decode_raw(data) not in QUICK_STOP_OPTIONS):
            raise canopen.sdo.SdoAbortedError(0x06090030)   # value range exceeded
        if index == 0x1016:
            self._host_heard_at = None     # a new consumer entry: from its first heartbeat
        if index == 0x1005:
            self._listen_to_sync(od.decode_raw(data))
        if index == 0x6040:
            self._controlword(od.decode_raw(data))
        elif index == 0x6060:
            mode = od.decode_raw(data)
            if mode != CST_MODE or not self._sdo_value(0x6502) & _CST_SUPPORTED:
                raise canopen.sdo.SdoAbortedError(0x06090030)   # value range exceeded
            self.mode = mode

    # -- NMT, SYNC -------------------------------------------------------------------------
    @property
    def nmt_state(self) -> int:
        return self.node.nmt._state

    def _on_nmt(self, can_id, data, timestamp) -> None:
        if len(data) < 2 or data[1] not in (self.node.id, 0):
            return
        cmd = data[0]
        self._sync_at = None               # SYNC supervision from the first SYNC after this
        if cmd in (_NMT_RESET_NODE, _NMT_RESET_COMM):
            self._host_heard_at = None     # the consumer restarts too
            for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                del self.node.data_store[index]   # communication parameters to defaults
            self._unit_cache = None
            self._listen_to_sync()
            self._tpdos, self._rpdo_vars = [], {}
            if cmd == _NMT_RESET_NODE:
                self.state, self.mode, self.error_code = SWITCH_ON_DISABLED, 0, 0
            self.node.nmt.send_command(_NMT_RESET_COMM)   # boot-up message
            self.node.nmt.send_command(_NMT_PREOP)
        elif cmd == _NMT_START:
            self._read_pdo_config()
            self._send_tpdos(0.0)     # sample 0: the state before any torque
        self._send_heartbeat()        # on every state change

    def _read_pdo_config(self) -> None:
        self.node.rpdo.read()
        self.node.tpdo.read()
        self._rpdo_vars = {(v.index, v.subindex): (m, v) for m in self.node.rpdo.map.values()
                           if m.enabled for v in m.map}
        # (COB-ID, [(object, its OD entry)]) of each enabled TPDO, in mapping order
        self._tpdos = [(m.cob_id, [((v.index, v.subindex), v.od) for v in m.map])
                       for m in self.node.tpdo.map.values() if m.enabled and m.map]
        for m in self.node.tpdo.map.values():
            # our own TPDOs come back on a loopback bus (udp_multicast): not an input
            if m.cob_id in self.network.subscribers and \
                    m.on_message in self.network.subscribers[m.cob_id]:
                self.network.unsubscribe(m.cob_id, m.on_message)

    def _rpdo(self, key, default):
        entry = self._rpdo_vars.get(key)
        if entry is None or not entry[0].is_received:
            return default
        return entry[1].raw

    def _on_sync(self, can_id, data, timestamp) -> None:
        if self.nmt_state != _OPERATIONAL:
            return
        self._sync_at, self._sync_lost = self._clock(), False
        self._controlword(self._rpdo((0x6040, 0), self._cw_prev))
        self._target = self._rpdo((0x6071, 0), 0)
        self.plant.step(self.output_torque_nm, self._ds, self._dl)
        self.syncs += 1
        self._maybe_fault()
        f = self.faults
        delay = f.late_pdo_delay_s if f.late_pdo_probability and \
            self._rng.random() < f.late_pdo_probability else 0.0
        self.late += delay > 0
        self._send_tpdos(delay)

    @property
    def output_torque_nm(self) -> float:
        """The torque the power stage applies from now on [N m]: the target in per mille
        of the rated torque, within the drive's own limit (0x6072), while OPERATION
        ENABLED; zero in every other state. (The motor's limit is the plant's.)"""
        if self.state != OPERATION_ENABLED:
            return 0.0
        u = self._units()
        return max(-u["max_torque"], min(u["max_torque"], self._target)) * u["torque"]

    def _controlword(self, cw: int) -> None:
        new = drive_transition(self.state, cw, self._cw_prev)
        if new == QUICK_STOP and self.state != QUICK_STOP:
            new = quick_stop_end(self._units()["quick_stop"])   # (its ramp takes no time)
        self._cw_prev = cw
        if new == OPERATION_ENABLED and self.state != OPERATION_ENABLED and \
                (self.faults.refuse_enable or self.mode != CST_MODE):
            return                                # stays where it is (SWITCHED ON)
        if self.state == FAULT and new != FAULT:
            self.error_code = 0
            self.node.emcy.reset()                # EMCY "error reset"
        self.state = new

    def _maybe_fault(self) -> None:
        if self._emcy_done or self.plant.time + 1e-12 < self.faults.emcy_at_s:
            return
        self._emcy_done = True
        self.fault(self.faults.emcy_code)

    def fault(self, code: int, register: int = 0x01) -> None:
        """Go to FAULT now and send an EMCY with ``code`` (error register: generic)."""
        self.state, self.error_code = FAULT, code
        self._emcy(code, register)

    def _emcy(self, code: int, register: int) -> None:
        self.emcys += 1
        self.node.emcy.send(code, register)

    # -- losing the host -------------------------------------------------------------------
    def _consumer(self) -> tuple[int, float]:
        """(host node id, consumer time [s]) of 0x1016:01; time 0: not monitored."""
        entry = self._units()["consumer"]
        host, ms = (entry >> 16) & 0x7F, entry & 0xFFFF
        return host, (ms * 1e-3 if host else 0.0)

    def _watch_host(self, now: float) -> None:
        """The heartbeat consumer and the SYNC supervision (the drive's clock)."""
        _, consumer_s = self._consumer()
        if consumer_s and self._host_heard_at is not None and not self._host_lost and \
                now - self._host_heard_at > consumer_s:
            self._host_lost = True
            self._connection_lost(EMCY_HEARTBEAT_LOST)
        sync_s = self._units()["sync_timeout_ms"] * 1e-3
        if sync_s and self.nmt_state == _OPERATIONAL and self._sync_at is not None and \
                not self._sync_lost and now - self._sync_at > sync_s:
            self._sync_lost = True
            self._connection_lost(EMCY_SYNC_LOST)

    def _connection_lost(self, code: int) -> None:
        """The host is gone: EMCY, then 0x6007's reaction while the power stage is on."""
        self.host_losses += 1
        u = self._units()
        new = connection_lost_state(self.state, u["abort"], u["quick_stop"])
        if new == FAULT and self.state != FAULT:
            self.fault(code, _ERROR_REGISTER_COMMUNICATION)
            return
        self.state = new
        self._emcy(code, _ERROR_REGISTER_COMMUNICATION)

    # -- frames out ------------------------------------------------------------------------
    def _send_tpdos(self, delay: float) -> None:
        values = self._measured()
        # one transmit queue: a late answer holds up the ones behind it, as on a real bus
        due = max(self._clock() + delay, self._last_due)
        self._last_due = due
        for cob_id, objects in self._tpdos:
            data = b"".join(od.encode_raw(values.get(key, 0)) for key, od in objects)
            msg = can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)
            self._outbox.push(msg, due)
        self._outbox.flush()

    def _send_heartbeat(self) -> None:
        self.heartbeats += 1
        self.network.send_message(0x700 + self.node.id, [self.nmt_state])

    @property
    def send_errors(self) -> int:
        return self._outbox.send_errors

    def boot(self) -> None:
        """Nothing: the drive sent its boot-up message when it was made."""

    def wait_s(self, longest_s: float = 0.001) -> float:
        """How long a serving loop may wait for frames before the next is due [s]."""
        return self._outbox.wait_s(longest_s)

    def housekeeping(self) -> None:
        now = self._clock()
        self._watch_host(now)
        period_ms = self._units()["heartbeat_ms"]
        lost = self.faults.heartbeat_lost_at_s is not None and \
            self.plant.time + 1e-12 >= self.faults.heartbeat_lost_at_s
        if period_ms and not lost and now >= self._next_heartbeat:
            self._next_heartbeat = now + period_ms * 1e-3
            self._send_heartbeat()
        self._outbox.flush()

    # -- serving the bus -------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        host, _ = self._consumer()
        if host and msg.arbitration_id == 0x700 + host and len(msg.data) == 1:
            self._host_heard_at, self._host_lost = self._clock(), False
        self.network.notify(msg.arbitration_id, bytes(msg.data), msg.timestamp)

    def process_pending(self, timeout: float = 0.0, max_frames: int = 256) -> int:
        """Handle what is on the bus (waiting up to ``timeout`` [s] for the first
        frame), then send what is due. Returns the number of frames handled."""
        self.housekeeping()
        handled = sum(1 for _ in drain(self.bus, self.handle, timeout, max_frames))
        self.housekeeping()
        return handled

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Serve the bus in real time until ``stop`` is set or ``duration_s`` passed."""
        stop = stop or threading.Event()
        end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set() and (end is None or time.monotonic() < end):
            self.process_pending(self._outbox.wait_s())

    def serving(self):
        """Serve the bus from a thread meanwhile (for the host's blocking bring-up)."""
        return serving_in_thread(self, self._serve)

    def _serve(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.process_pending(0.001)

    def summary(self) -> dict:
        return {"node_id": self.node.id, "syncs": self.syncs, "state": self.state,
                "plant_time_s": round(self.plant.time, 6), "late_pdo_sets": self.late,
                "heartbeats": self.heartbeats, "emcys": self.emcys,
                "host_losses": self.host_losses, "nmt_state": self.nmt_state,
                "send_errors": self.send_errors}


# -- the closed loop through CANopen, in lockstep --------------------------------------------
class Cia402Port(CanPort):
    """Driver -> bus -> simulated drive, one SYNC per sample on a SimClock (the plant
    port of ``sea_sim.sim.inprocess.run_closed_loop``): CanPort with the CiA 402 driver
    and drive (which boots by itself)."""

    CONTROLLER_ID = "cia402_lockstep"
    DEVICE = "the simulated CiA 402 drive"

    def __init__(self, driver: Cia402Driver, drive: Cia402Drive, clock: SimClock, dt: float,
                 timeout: float = 1.0):
        self.drive = drive
        super().__init__(driver, drive, clock, dt, timeout)

    def _boot(self) -> None:
        pass

    def true_deflection(self) -> float:
        """What is scored: the plant's deflection, not the encoder's (as in process)."""
        return self.drive.plant.deflection


def virtual_cia402_pair(cfg: StackConfig, scenario: Scenario | None = None,
                        params: CanParams | None = None, cia: Cia402Params | None = None,
                        faults: DriveFaults = DriveFaults(), clock=None,
                        bring_up: bool = True, start: bool = True):
    """(driver, drive, clock) on a fresh python-can ``virtual`` channel, brought up
    (the node's configure: NMT, SDO, PDOs, SWITCHED ON, left PRE-OPERATIONAL) unless
    ``bring_up`` is False, then started (its activate: NMT start, OPERATIONAL, the
    host heartbeat, the run's state 0 waiting in ``poll``) unless ``start`` is False."""
    params = dataclasses.replace(params or load_can_config(), protocol="cia402",
                                 interface="virtual",
                                 channel=f"sea-cia402-{next(_channels)}-{time.monotonic_ns()}")
    cia = cia or load_cia402_config()
    clock = clock if clock is not None else SimClock()
    host_bus = can.Bus(interface="virtual", channel=params.channel, ignore_config=True)
    drive_bus = can.Bus(interface="virtual", channel=params.channel, ignore_config=True)
    if scenario is not None:
        plant = build_plant(cfg, scenario)
        ds, dl = scenario.spring_disturbance, scenario.link_disturbance
    else:
        plant, ds, dl = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator), 0.0, 0.0
    drive = Cia402Drive(drive_bus, params.node_id, plant, eds=eds_path(cia),
                        spring_disturbance=ds, link_disturbance=dl, faults=faults, clock=clock)
    driver = Cia402Driver(host_bus, params, cia, cfg.plant.spring_stiffness,
                          cfg.plant.gear_ratio, clock=clock, safety=cfg.safety,
                          period_s=cfg.sample_time_s, plant=cfg.plant)
    if bring_up:
        try:
            with drive.serving():
                driver.bring_up()
                if start:
                    driver.start_run()
        except Exception:
            driver.close()
            drive_bus.shutdown()
            raise
    return driver, drive, clock


def virtual_cia402_bus(cfg: StackConfig, actuators, params: CanParams | None = None,
                       clock=None, bring_up: bool = True):
    """Several CiA 402 drives on one fresh ``virtual`` channel: (drivers, group, clock),
    one driver per (node id, cia402 values) of ``actuators`` (each its own bus object,
    host node id and SYNC COB-ID: docs/can.md), a ``DeviceGroup`` of simulated
    drives, one per node id, each its own nominal plant, on one bus object; brought
    up one after the other, then started in the same order (as the group configures
    every node, then activates them), unless ``bring_up`` is False."""
    base = dataclasses.replace(params or load_can_config(), protocol="cia402",
                               interface="virtual",
                               channel=f"sea-cia402-{next(_channels)}-{time.monotonic_ns()}")
    clock = clock if clock is not None else SimClock()
    group_bus = can.Bus(interface="virtual", channel=base.channel, ignore_config=True)
    drivers, drives = [], []
    try:
        for node_id, cia in actuators:
            p = dataclasses.replace(base, node_id=node_id)
            drives.append(Cia402Drive(group_bus, node_id, SeaPlant(
                cfg.plant, cfg.sample_time_s, simulator=cfg.simulator), eds=eds_path(cia),
                clock=clock))
            drivers.append(Cia402Driver(
                can.Bus(interface="virtual", channel=base.channel, ignore_config=True), p, cia,
                cfg.plant.spring_stiffness, cfg.plant.gear_ratio, clock=clock,
                safety=cfg.safety, period_s=cfg.sample_time_s))
        group = DeviceGroup(group_bus, drives)
        if bring_up:
            with group.serving():
                for driver in drivers:
                    driver.bring_up()
                for driver in drivers:
                    driver.start_run()
    except Exception:
        for d in drivers:
            d.close()
        group_bus.shutdown()
        raise
    return drivers, group, clock


def simulate_over_cia402(cfg: StackConfig, scenario: Scenario, mode: str,
                         params: CanParams | None = None, cia: Cia402Params | None = None
                         ) -> tuple[RunResult, Cia402Driver]:
    """``scenario`` under ``mode`` through CiA 402 driver + virtual bus + simulated drive."""
    driver, drive, clock = virtual_cia402_pair(cfg, scenario, params, cia)
    try:
        port = Cia402Port(driver, drive, clock, cfg.sample_time_s)
        return run_closed_loop(cfg, scenario, mode, port), driver
    finally:
        driver.close()
        drive.bus.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="simulated CiA 402 drive (CANopen) with the SEA "
                                             "plant behind it")
    add_device_args(ap, "239.74.163.3", 43114)
    ap.add_argument("--eds", default=None, help="EDS (default config/sea_cia402.eds)")
    ap.add_argument("--emcy-at", type=float, default=None, help="plant time [s] of an EMCY")
    ap.add_argument("--emcy-code", type=lambda s: int(s, 0), default=0x2310)
    ap.add_argument("--heartbeat-lost-at", type=float, default=None, help="plant time [s]")
    ap.add_argument("--late-pdo-probability", type=float, default=0.0)
    ap.add_argument("--late-pdo-ms", type=float, default=0.0)
    ap.add_argument("--refuse-enable", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lockstep", action="store_true",
                    help="no bus: run --scenario under --mode through driver + virtual bus + "
                         "drive and print the RMS against the in-process run")
    ap.add_argument("--mode", default="mpc_dob")
    args = ap.parse_args(argv)
    try:
        args.node_id = node_ids(args.node_id)
        cfg = load_stack_config(args.config)
        if args.lockstep:
            scenario = load_scenario(scenario_path(args.scenario or "1"))
            ref = simulate(cfg, scenario, args.mode)
            t0 = time.perf_counter()
            run, driver = simulate_over_cia402(cfg, scenario, args.mode)
            print(json.dumps({"scenario": scenario.name, "mode": args.mode,
                              "rms_inprocess_nm": ref.rms_error, "rms_cia402_nm": run.rms_error,
                              "relative": abs(run.rms_error - ref.rms_error) / ref.rms_error,
                              "wall_s": round(time.perf_counter() - t0, 2)}))
            return 0
        faults = DriveFaults(args.emcy_at, args.emcy_code, args.heartbeat_lost_at,
                             args.late_pdo_probability, args.late_pdo_ms * 1e-3,
                             args.refuse_enable, args.seed)
        # no receive filters: the SYNC's COB-ID is what the host writes to 0x1005, and
        # the heartbeat consumer's host id what it writes to 0x1016
        bus = open_bus(device_bus_params(args))
        try:
            drives = []
            for i, node_id in enumerate(args.node_id):
                plant, ds, dl = device_plant(cfg, args.scenario, gravity=not args.no_gravity)
                drives.append(Cia402Drive(
                    bus, node_id, plant, eds=args.eds, spring_disturbance=ds,
                    link_disturbance=dl, faults=dataclasses.replace(faults, seed=faults.seed + i)))
        except BaseException:
            bus.shutdown()         # (else python-can warns at exit: a second line)
            raise
    except (ConfigError, ValueError, OSError, can.CanError, struct.error, Cia402Error) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    ids = ",".join(map(str, args.node_id))
    return serve(DeviceGroup(bus, drives), bus,
                 f"cia402_drive: node {ids} on {args.interface}:{args.channel}", args.duration)


if __name__ == "__main__":
    raise SystemExit(main())
