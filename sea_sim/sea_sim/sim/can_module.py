"""A simulated SEA module on a CAN bus: the core's SeaPlant behind config/sea_module.dbc.

Like a real module it answers every command frame addressed to its node id:
it applies the torque (zero when ``Enable = 0`` or a fault is latched) for one
control period, advances the plant by that period, and sends SEA_Kinematics
then SEA_Status with the new sample. So the plant advances once per command
frame: the host's command rate is the simulated clock, which keeps the
in-process lockstep exact and a 1 kHz host in real time. A SEA_Heartbeat
goes out every ``heartbeat_period_s`` of the module's clock, a SEA_Fault on
every change of its fault set. (Since the plant only moves on commands, the
module-side watchdog bit Status.CommandTimeout is never set here: a real
module sets it when it zeroes the torque on its own.)

Fault injection (``FaultInjection``, seeded, so runs repeat): drop answers,
delay them, corrupt the alive counter (stuck), go bus-off for a while (an
error frame as the kernel would report it, silence, then "restarted"), at a plant
time (``--bus-off-at``) or when the process gets SIGUSR1.

Several modules on one bus (``DeviceGroup``, ``--node-id 1,2``): one bus object,
every frame handed to each module (each takes its own node id's), each module
its own plant, as separate modules on one cable would be.

    can_module --interface udp_multicast --channel 239.74.163.2 --node-id 1 --scenario 1
    can_module --interface udp_multicast --channel 239.74.163.2 --node-id 1,2
    can_module --interface socketcan --channel vcan0 --node-id 1 --drop-probability 0.01
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import heapq
import itertools
import json
import math
import random
import signal
import sys
import threading
import time
from dataclasses import dataclass

import can

from sea_control import heap
from sea_control.can.bus import open_bus, recv_within
from sea_control.processes import realtime_from_env
from sea_control.can.codec import (CommandFrame, FaultFrame, FrameKind, HeartbeatFrame,
                                   KinematicsFrame, Rejected, SeaCodec, StatusFrame,
                                   COUNTER_MODULUS)
from sea_control.can.config import CanParams, load_can_config
from sea_control.can.driver import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from sea_control.params import ConfigError, load_stack_config
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.sim.inprocess import build_plant
from sea_sim.sim.plant import SeaPlant

__all__ = ["FaultInjection", "SimulatedModule", "DeviceGroup", "node_ids", "serving_in_thread",
           "main"]


@contextlib.contextmanager
def serving_in_thread(device, serve):
    """``with``: ``serve(stop)`` runs in a daemon thread until the block ends (then
    ``stop`` is set and the thread joined, at most 5 s); yields ``device``. The
    simulated devices serve a host's blocking calls (a bring-up, a stop) this way."""
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(stop,), daemon=True)
    thread.start()
    try:
        yield device
    finally:
        stop.set()
        thread.join(5.0)


@dataclass(frozen=True)
class FaultInjection:
    """What goes wrong, and when (probabilities per answered command)."""
    drop_probability: float = 0.0             # answer (kinematics + status) not sent
    delay_s: float = 0.0                      # answers leave this long after the command
    corrupt_counter_probability: float = 0.0  # alive counter stuck at the previous value
    bus_off_at_s: float | None = None         # plant time of a bus-off...
    bus_off_duration_s: float = 0.1           # ...lasting this long (module clock)
    seed: int = 0

    def __post_init__(self):
        for name in ("drop_probability", "corrupt_counter_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} = {getattr(self, name)} must lie in [0, 1]")
        if self.delay_s < 0 or self.bus_off_duration_s < 0:
            raise ValueError("delays and durations must not be negative")


class Outbox:
    """A simulated device's transmit queue: frames sent when due [s, the device's
    clock], in the order queued; a frame the bus refuses is counted, not raised."""

    def __init__(self, bus, clock):
        self.bus, self.clock = bus, clock
        self._heap: list = []          # (due, order, message)
        self._order = itertools.count()
        self.send_errors = 0

    def __bool__(self) -> bool:
        return bool(self._heap)

    def push(self, msg: can.Message, due: float) -> None:
        heapq.heappush(self._heap, (due, next(self._order), msg))

    def flush(self) -> None:
        """Send every queued frame that is due."""
        now = self.clock()
        while self._heap and self._heap[0][0] <= now:
            self.send_now(heapq.heappop(self._heap)[2])

    def send_now(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.01)
        except can.CanError:
            self.send_errors += 1

    def clear(self) -> None:
        self._heap.clear()

    def wait_s(self, longest_s: float = 0.001) -> float:
        """How long a serving loop may wait for frames before the next one is due."""
        if not self._heap:
            return longest_s
        return max(0.0, min(longest_s, self._heap[0][0] - self.clock()))


class SimulatedModule:
    """Parameters
    ----------
    bus : can.BusABC
    codec : SeaCodec
        The module's node id and DBC.
    plant : SeaPlant
        Advanced by ``plant.dt`` per command frame.
    spring_disturbance, link_disturbance : float or callable of plant time
        D_s, D_l [N m] as in ``SeaPlant.step``.
    faults : FaultInjection
    clock : callable
        Module time [s] for heartbeats, delays and bus-off (tests pass simulated time).
    torque_constant : float
        k_t [N m/A] for the reported motor current.
    deflection_limit_rad : float
        The module's own protection: beyond it a DeflectionLimit fault latches
        until FaultReset (default: none).
    heartbeat_period_s : float
    """

    def __init__(self, bus: can.BusABC, codec: SeaCodec, plant: SeaPlant, *,
                 spring_disturbance=0.0, link_disturbance=0.0,
                 faults: FaultInjection = FaultInjection(), clock=time.monotonic,
                 torque_constant: float = 0.5, deflection_limit_rad: float = math.inf,
                 heartbeat_period_s: float = 0.1):
        self.bus, self.codec, self.plant, self.faults = bus, codec, plant, faults
        # looked up once: a frame of another ID (our own answers, looped back on a
        # udp_multicast bus, two a period) is dropped before it is decoded
        self._command_id = codec.ids[FrameKind.COMMAND]
        self._deflection_range = codec.value_range(FrameKind.STATUS, "deflection_rad")
        self._ds, self._dl = spring_disturbance, link_disturbance
        self._clock = clock
        self.torque_constant = torque_constant
        self.deflection_limit_rad = deflection_limit_rad
        self.heartbeat_period_s = heartbeat_period_s
        self._rng = random.Random(faults.seed)
        self._alive = 0
        self._sent_counter = COUNTER_MODULUS - 1   # "before" sample 0
        self._fault_counter = 0
        self._hb_counter = 0
        self.fault_flags: frozenset = frozenset()
        self.fault_code = 0
        self._last_command_counter = 0
        self._enabled = False
        self._torque_limited = False
        self._next_heartbeat = clock()
        self._outbox = Outbox(bus, clock)
        self._silent_until: float | None = None
        self._bus_off_done = faults.bus_off_at_s is None
        self._bus_off_request: float | None = None   # request_bus_off's, for housekeeping
        self.commands = 0                # command frames applied
        self.ignored = 0                 # commands not heard (bus-off)
        self.dropped = 0
        self.corrupted = 0
        self.corrupted_samples: list[int] = []   # sample indices sent with a stuck counter

    # -- frames out ----------------------------------------------------------------------
    def _queue(self, record_or_msg, delay: float = 0.0) -> None:
        msg = record_or_msg if isinstance(record_or_msg, can.Message) \
            else self.codec.encode(record_or_msg)
        self._outbox.push(msg, self._clock() + delay)

    def flush(self) -> None:
        """Send every queued frame that is due."""
        self._outbox.flush()

    @property
    def send_errors(self) -> int:
        return self._outbox.send_errors

    def _sample_frames(self, command_counter: int) -> tuple[KinematicsFrame, StatusFrame]:
        s = self.plant.state()
        lo, hi = self._deflection_range
        counter = self._alive
        if self.faults.corrupt_counter_probability and \
                self._rng.random() < self.faults.corrupt_counter_probability:
            # the classic failure: a stalled firmware task, its counter stuck at the
            # last value sent (a constant offset instead would look like a restart)
            counter = self._sent_counter
            self.corrupted += 1
            self.corrupted_samples.append(self.commands)
        self._sent_counter = counter
        kin = KinematicsFrame(s.link_angle, s.motor_velocity, s.link_velocity, counter)
        status = StatusFrame(
            deflection_rad=s.deflection, applied_torque_nm=self.plant.applied_torque,
            command_counter=command_counter, enabled=self._enabled, command_timeout=False,
            fault=bool(self.fault_flags), torque_limited=self._torque_limited, counter=counter,
            deflection_overrange=not lo <= s.deflection <= hi)
        return kin, status

    def boot(self) -> None:
        """Announce the module: a boot heartbeat and sample 0 (the state before any
        command), so a host has a first state to answer."""
        self._send_heartbeat(state=0)
        kin, status = self._sample_frames(0)
        self._queue(kin)
        self._queue(status)
        self._alive = (self._alive + 1) % COUNTER_MODULUS
        self.flush()

    def _send_heartbeat(self, state: int | None = None) -> None:
        if state is None:
            state = 3 if self.fault_flags else 2 if self._enabled else 1
        current = self.plant.applied_torque / self.torque_constant
        self._queue(HeartbeatFrame(state, current, 35.0, 48.0, 0, 0, self._hb_counter))
        self._hb_counter = (self._hb_counter + 1) % COUNTER_MODULUS

    def _send_fault(self) -> None:
        self._queue(FaultFrame(bool(self.fault_flags), self.fault_flags, self.fault_code,
                               self._fault_counter))
        self._fault_counter = (self._fault_counter + 1) % COUNTER_MODULUS

    # -- frames in -----------------------------------------------------------------------
    def handle(self, msg: can.Message) -> bool:
        """Process one received frame; True if it was a command that was applied."""
        if getattr(msg, "arbitration_id", None) != self._command_id:
            return False   # others' frames, our own answers (multicast loopback), junk
        frame = self.codec.decode(msg)
        if isinstance(frame, Rejected) or not isinstance(frame, CommandFrame):
            return False   # others' frames, our own answers (multicast loopback), junk
        if self._silent_until is not None:
            self.ignored += 1  # bus-off: the module hears nothing
            return False
        if frame.fault_reset and self.fault_flags:
            self.fault_flags, self.fault_code = frozenset(), 0
            self._send_fault()
        self._enabled = frame.enable and not self.fault_flags
        torque = frame.motor_torque_nm if self._enabled else 0.0
        self._torque_limited = abs(torque) > self.plant.params.motor_torque_limit
        self.plant.step(torque, self._ds, self._dl)
        self.commands += 1
        if abs(self.plant.deflection) > self.deflection_limit_rad and not self.fault_flags:
            self.fault_flags, self.fault_code = frozenset({"DeflectionLimit"}), 4
            self._enabled = False
            self._send_fault()
        self._answer(frame.counter)
        self._maybe_bus_off()
        return True

    def _answer(self, command_counter: int) -> None:
        kin, status = self._sample_frames(command_counter)
        self._alive = (self._alive + 1) % COUNTER_MODULUS
        if self.faults.drop_probability and self._rng.random() < self.faults.drop_probability:
            self.dropped += 1
            return
        self._queue(kin, self.faults.delay_s)
        self._queue(status, self.faults.delay_s)

    def _maybe_bus_off(self) -> None:
        if self._bus_off_done or self.plant.time + 1e-12 < self.faults.bus_off_at_s:
            return
        self._bus_off_done = True
        self.go_bus_off(self.faults.bus_off_duration_s)

    def go_bus_off(self, duration_s: float) -> None:
        """Leave the bus now for ``duration_s``: the host sees a bus-off error frame,
        then nothing, then a "restarted" error frame."""
        self.flush()
        self._outbox.clear()
        self._send_now(_error_frame(CAN_ERR_BUSOFF))
        self._silent_until = self._clock() + duration_s

    def request_bus_off(self, duration_s: float) -> None:
        """Go bus-off for ``duration_s`` at the next housekeeping (safe from a signal
        handler: only a flag is set here)."""
        self._bus_off_request = float(duration_s)

    def _send_now(self, msg: can.Message) -> None:
        self._outbox.send_now(msg)

    def wait_s(self, longest_s: float = 0.001) -> float:
        """How long a serving loop may wait for frames before the next is due [s]."""
        return self._outbox.wait_s(longest_s)

    def housekeeping(self) -> None:
        """What is due without a frame: the end of a bus-off, the heartbeat, the
        outbox."""
        if self._bus_off_request is not None and self._silent_until is None:
            duration, self._bus_off_request = self._bus_off_request, None
            self.go_bus_off(duration)
        now = self._clock()
        if self._silent_until is not None and now >= self._silent_until:
            self._silent_until = None
            self._send_now(_error_frame(CAN_ERR_RESTARTED))
        if self._silent_until is None and now >= self._next_heartbeat:
            self._next_heartbeat = now + self.heartbeat_period_s
            self._send_heartbeat()
            if self.fault_flags:
                self._send_fault()  # repeated while active, as the DBC says
        self.flush()

    def process_pending(self, timeout: float = 0.0, max_frames: int = 256) -> int:
        """Handle what is on the bus (waiting up to ``timeout`` [s] for the first
        frame), then send what is due. Returns the number of commands applied."""
        self.housekeeping()
        applied = sum(drain(self.bus, self.handle, timeout, max_frames))
        self.housekeeping()
        return applied

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Serve the bus in real time until ``stop`` is set or ``duration_s`` passed."""
        stop = stop or threading.Event()
        end = None if duration_s is None else time.monotonic() + duration_s
        self.boot()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            self.process_pending(self._outbox.wait_s())

    def summary(self) -> dict:
        return {"node_id": self.codec.node_id, "commands": self.commands,
                "plant_time_s": round(self.plant.time, 6), "dropped": self.dropped,
                "corrupted": self.corrupted, "ignored_bus_off": self.ignored,
                "send_errors": self.send_errors, "fault": sorted(self.fault_flags)}


def _error_frame(error_class: int) -> can.Message:
    return can.Message(arbitration_id=error_class, is_error_frame=True, is_extended_id=False,
                       dlc=8, data=bytes(8))


def add_device_args(ap, channel: str, port: int) -> None:
    """The arguments of every simulated device on a bus (this module, the CiA 402
    drive): the bus, the node id, the stack file, the scenario, how long."""
    ap.add_argument("--interface", default="udp_multicast",
                    choices=("socketcan", "virtual", "udp_multicast"))
    ap.add_argument("--channel", default=channel)
    ap.add_argument("--port", type=int, default=port, help="udp_multicast port")
    ap.add_argument("--node-id", default="1",
                    help="node id, or several (1,2): one simulated device each, its own "
                         "plant, on one bus")
    ap.add_argument("--config", default=None, help="sea.yaml (default config/sea.yaml)")
    ap.add_argument("--scenario", default=None,
                    help="Table III row: its disturbances and plant variation (default: none)")
    ap.add_argument("--duration", type=float, default=None, help="exit after [s] wall time")
    ap.add_argument("--no-gravity", action="store_true",
                    help="no link gravity (identification, a link on a horizontal axis)")


def node_ids(text: str) -> list[int]:
    """``--node-id``: ``1`` or ``1,2``: distinct node ids 1..127 (ValueError saying so)."""
    try:
        ids = [int(x) for x in text.split(",")]
    except ValueError:
        ids = []
    if not ids or any(not 1 <= i <= 127 for i in ids) or len(set(ids)) != len(ids):
        raise ValueError(f"--node-id {text}: distinct node ids 1..127, comma-separated")
    return ids


class DeviceGroup:
    """Several simulated devices (``SimulatedModule``, ``Cia402Drive``) on one bus
    object: each frame is handed to every device (each takes its own node id's),
    each does its own housekeeping. ``run`` / ``summary`` as one device's, for
    ``serve``."""

    def __init__(self, bus, devices):
        self.bus, self.devices = bus, list(devices)

    def handle(self, msg) -> int:
        return sum(bool(d.handle(msg)) for d in self.devices)

    def process_pending(self, timeout: float = 0.0, max_frames: int = 256) -> int:
        """As a device's: what is on the bus to every device, then what is due."""
        for d in self.devices:
            d.housekeeping()
        handled = sum(drain(self.bus, self.handle, timeout, max_frames))
        for d in self.devices:
            d.housekeeping()
        return handled

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        stop = stop or threading.Event()
        end = None if duration_s is None else time.monotonic() + duration_s
        for d in self.devices:
            d.boot()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            self.process_pending(min(d.wait_s() for d in self.devices))

    def serving(self):
        """Serve the bus in real time from a thread meanwhile (``run``)."""
        return serving_in_thread(self, self.run)

    def summary(self) -> dict:
        if len(self.devices) == 1:
            return self.devices[0].summary()
        return {"devices": [d.summary() for d in self.devices]}


def device_plant(cfg, scenario: str | None, gravity: bool = True):
    """(plant, spring disturbance, link disturbance) of a simulated device: the
    scenario's plant variation and disturbances, or the nominal plant and none;
    without link gravity if not ``gravity``."""
    if scenario is None:
        return SeaPlant(cfg.plant, cfg.sample_time_s, gravity_on=gravity,
                        simulator=cfg.simulator), 0.0, 0.0
    sc = load_scenario(scenario_path(scenario))
    if not gravity:
        sc = dataclasses.replace(sc, gravity=False)
    return build_plant(cfg, sc), sc.spring_disturbance, sc.link_disturbance


def device_bus_params(args) -> CanParams:
    """config/can.yaml with the device's --interface, --channel and --port."""
    return dataclasses.replace(load_can_config(), interface=args.interface,
                               channel=args.channel, udp_port=args.port)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="simulated SEA module on a CAN bus")
    add_device_args(ap, "239.74.163.2", 43113)
    ap.add_argument("--dbc", default=None, help="CAN database (default config/sea_module.dbc)")
    ap.add_argument("--deflection-limit", type=float, default=math.inf,
                    help="module-side protection [rad]")
    ap.add_argument("--drop-probability", type=float, default=0.0)
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--corrupt-counter-probability", type=float, default=0.0)
    ap.add_argument("--bus-off-at", type=float, default=None, help="plant time [s]")
    ap.add_argument("--bus-off-duration", type=float, default=0.1, help="[s]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        cfg = load_stack_config(args.config)
        faults = FaultInjection(args.drop_probability, args.delay_ms * 1e-3,
                                args.corrupt_counter_probability, args.bus_off_at,
                                args.bus_off_duration, args.seed)
        args.node_id = node_ids(args.node_id)
        codecs = [SeaCodec(n, args.dbc) for n in args.node_id]
        plants = [device_plant(cfg, args.scenario, gravity=not args.no_gravity)
                  for _ in codecs]
        bus = open_bus(device_bus_params(args), [
            f for c in codecs for f in c.receive_filters([FrameKind.COMMAND])])
    except (ConfigError, ValueError, OSError, can.CanError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    # the fault injection's seed per module, so two modules do not drop the same answers
    modules = [SimulatedModule(bus, codec, plant, spring_disturbance=ds, link_disturbance=dl,
                               faults=dataclasses.replace(faults, seed=faults.seed + i),
                               deflection_limit_rad=args.deflection_limit)
               for i, (codec, (plant, ds, dl)) in enumerate(zip(codecs, plants))]
    ids = ",".join(map(str, args.node_id))
    # SIGUSR1: every module goes bus-off now, for --bus-off-duration (the fault bench)
    signal.signal(signal.SIGUSR1, lambda *_: [m.request_bus_off(args.bus_off_duration)
                                              for m in modules])
    return serve(DeviceGroup(bus, modules), bus,
                 f"can_module: node {ids} on {args.interface}:{args.channel}", args.duration)


def drain(bus, handle, timeout: float, max_frames: int):
    """Yield ``handle(frame)`` for each frame on ``bus``: the first waited for up to
    ``timeout`` [s], the rest only while already queued; at most ``max_frames``."""
    wait = timeout
    for _ in range(max_frames):
        try:
            msg = recv_within(bus, wait)
        except can.CanError:
            return
        if msg is None:
            return
        yield handle(msg)
        wait = 0.0


def serve(device, bus, banner: str, duration_s: float | None) -> int:
    """Run a simulated device (``run(stop, duration_s)``, ``summary()``) on ``bus``
    until SIGINT/SIGTERM or ``duration_s``; print ``banner`` first and the summary
    (JSON) last; the bus is shut down in every case."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(banner, flush=True)
    # now that the imports are done: start-up's heap frozen (sea_control.heap), then
    # the scheduling asked for ($SEA_RT_PRIORITY, as a node process takes it)
    heap.settle()
    if (why := realtime_from_env()) is not None:
        print(f"warning: {why}", file=sys.stderr, flush=True)
    try:
        device.run(stop, duration_s)
    finally:
        bus.shutdown()
        print(json.dumps(device.summary()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
