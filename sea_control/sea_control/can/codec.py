"""Encode and decode the SEA module frames of ``config/sea_module.dbc`` for one node id.

The DBC holds base frame IDs (node 0); a module with node id n uses base + n
(the low ``SeaNodeIdBits`` bits of the ID), so several modules share one bus.
Packing is cantools' (the DBC is the one definition of layout and scaling);
this module adds what a driver needs around it:

* typed records per frame instead of signal dictionaries;
* ``decode`` never raises: a malformed frame (unknown ID, wrong DLC, remote,
  error, extended or FD frame, undecodable payload) comes back as a
  ``Rejected`` with the reason, so a receive loop cannot be crashed by the bus;
* ``AliveCounterCheck``, the stateful 4-bit alive-counter verdict
  (lost, repeated, out of order).

Resolution (from the DBC): deflection 1e-8 rad per bit over +-0.0839 rad, so
the spring torque K theta_d is quantised in steps of K * 1e-8 = 5e-5 N m at
K = 5000 N m/rad (RMS rounding error 5e-5 / sqrt(12) = 1.4e-5 N m); motor
torque 1e-5 N m per bit over +-83.9 N m.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Union

import can
import cantools

from sea_control.params import config_dir

__all__ = [
    "FrameKind", "RejectReason", "Rejected", "CommandFrame", "StatusFrame", "KinematicsFrame",
    "FaultFrame", "HeartbeatFrame", "Frame", "SeaCodec", "CounterVerdict", "AliveCounterCheck",
    "FAULT_FLAGS", "MODULE_STATES", "COUNTER_MODULUS",
]

COUNTER_MODULUS = 16  # 4-bit alive counters


class FrameKind(enum.Enum):
    FAULT = "SEA_Fault"
    COMMAND = "SEA_Command"
    KINEMATICS = "SEA_Kinematics"
    STATUS = "SEA_Status"
    HEARTBEAT = "SEA_Heartbeat"


class RejectReason(enum.Enum):
    NOT_A_FRAME = "not_a_frame"        # object without usable CAN frame fields
    ERROR_FRAME = "error_frame"        # controller error report: the driver handles these
    REMOTE_FRAME = "remote_frame"
    EXTENDED_ID = "extended_id"        # our protocol uses 11-bit IDs only
    FD_FRAME = "fd_frame"
    FOREIGN_NODE = "foreign_node"      # one of our frame types, another node's id
    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    BAD_VALUE = "bad_value"            # decoded to a non-finite number
    DECODE_ERROR = "decode_error"      # cantools refused the payload
    BAD_COUNTER = "bad_counter"        # stale or out-of-order alive counter (AliveCounterCheck)


@dataclass(frozen=True)
class Rejected:
    """A frame that could not be used; ``reason`` says why, ``detail`` for humans."""
    reason: RejectReason
    arbitration_id: int | None = None
    dlc: int | None = None
    detail: str = ""


@dataclass(frozen=True)
class CommandFrame:
    """Host -> module, every period."""
    motor_torque_nm: float       # commanded motor torque, motor side [N m]
    enable: bool                 # False: the module applies zero torque
    fault_reset: bool            # clear latched module faults
    counter: int                 # host alive counter 0..15


@dataclass(frozen=True)
class StatusFrame:
    """Module -> host, answers a command; completes a sample."""
    deflection_rad: float        # theta_d at the end of the period [rad]
    applied_torque_nm: float     # motor torque applied over the period [N m]
    command_counter: int         # counter of the command answered
    enabled: bool
    command_timeout: bool        # module-side watchdog tripped
    fault: bool                  # module fault latched (details: FaultFrame)
    torque_limited: bool         # module clipped the torque
    counter: int                 # module alive counter 0..15
    deflection_overrange: bool   # deflection saturated at the DBC range


@dataclass(frozen=True)
class KinematicsFrame:
    """Module -> host, sent before the StatusFrame of the same sample (same counter)."""
    link_angle_rad: float
    motor_velocity_rad_s: float  # motor side
    link_velocity_rad_s: float
    counter: int


FAULT_FLAGS = ("OverCurrent", "OverTemperature", "EncoderError", "DeflectionLimit",
               "TorqueLimit", "UnderVoltage", "CommandTimeout", "Internal")
FAULT_CODES = {0: "None", **{i + 1: name for i, name in enumerate(FAULT_FLAGS)}}


@dataclass(frozen=True)
class FaultFrame:
    """Module -> host on every change of the module's fault set."""
    active: bool
    flags: frozenset             # names from FAULT_FLAGS that are set
    code: int                    # first fault (FAULT_CODES)
    counter: int

    @property
    def code_name(self) -> str:
        return FAULT_CODES.get(self.code, f"code {self.code}")


MODULE_STATES = {0: "Boot", 1: "Disabled", 2: "Enabled", 3: "Fault"}


@dataclass(frozen=True)
class HeartbeatFrame:
    """Module -> host at 10 Hz."""
    state: int                   # MODULE_STATES
    motor_current_a: float
    temperature_c: float
    bus_voltage_v: float
    tx_error_count: int
    rx_error_count: int
    counter: int

    @property
    def state_name(self) -> str:
        return MODULE_STATES.get(self.state, f"state {self.state}")


Frame = Union[CommandFrame, StatusFrame, KinematicsFrame, FaultFrame, HeartbeatFrame]

# record field -> DBC signal (the FaultFrame's flags are handled apart)
_SIGNALS: dict[type, dict[str, str]] = {
    CommandFrame: {"motor_torque_nm": "MotorTorqueCmd", "enable": "Enable",
                   "fault_reset": "FaultReset", "counter": "AliveCounter"},
    StatusFrame: {"deflection_rad": "Deflection", "applied_torque_nm": "AppliedTorque",
                  "command_counter": "CommandCounter", "enabled": "Enabled",
                  "command_timeout": "CommandTimeout", "fault": "Fault",
                  "torque_limited": "TorqueLimited", "counter": "AliveCounter",
                  "deflection_overrange": "DeflectionOverrange"},
    KinematicsFrame: {"link_angle_rad": "LinkAngle", "motor_velocity_rad_s": "MotorVelocity",
                      "link_velocity_rad_s": "LinkVelocity", "counter": "AliveCounter"},
    FaultFrame: {"active": "FaultActive", "code": "FaultCode", "counter": "AliveCounter"},
    HeartbeatFrame: {"state": "ModuleState", "motor_current_a": "MotorCurrent",
                     "temperature_c": "Temperature", "bus_voltage_v": "BusVoltage",
                     "tx_error_count": "TxErrorCount", "rx_error_count": "RxErrorCount",
                     "counter": "AliveCounter"},
}
_KIND_OF_RECORD = {CommandFrame: FrameKind.COMMAND, StatusFrame: FrameKind.STATUS,
                   KinematicsFrame: FrameKind.KINEMATICS, FaultFrame: FrameKind.FAULT,
                   HeartbeatFrame: FrameKind.HEARTBEAT}
_RECORD_OF_KIND = {v: k for k, v in _KIND_OF_RECORD.items()}
_FIELD_TYPES = {cls: {f.name: f.type for f in fields(cls)} for cls in _SIGNALS}


def default_dbc() -> Path:
    return config_dir() / "sea_module.dbc"


class SeaCodec:
    """Frames of one module (node id) on a shared bus.

    Parameters
    ----------
    node_id : int
        1 .. 2**SeaNodeIdBits - 1 (1..127 with the shipped DBC).
    dbc_path : path, optional
        The CAN database (default ``config/sea_module.dbc``).

    Raises
    ------
    ValueError
        Bad node id, or a DBC that lacks a frame or whose base IDs collide with
        the node-id bits.
    """

    def __init__(self, node_id: int, dbc_path: Path | str | None = None):
        path = Path(dbc_path) if dbc_path is not None else default_dbc()
        try:
            self.db = cantools.database.load_file(str(path), strict=True)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
            raise ValueError(f"{path}: cannot load the CAN database: {err}") from None
        attr = self.db.dbc.attributes.get("SeaNodeIdBits") if self.db.dbc else None
        self.node_id_bits = int(attr.value) if attr is not None else 7
        mask = (1 << self.node_id_bits) - 1
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= mask:
            raise ValueError(f"node id {node_id!r} must be an integer in 1..{mask}")
        self.node_id = node_id
        self.path = path
        self._messages = {}
        self.ids: dict[FrameKind, int] = {}
        for kind in FrameKind:
            try:
                msg = self.db.get_message_by_name(kind.value)
            except KeyError:
                raise ValueError(f"{path}: no message {kind.value}") from None
            if msg.is_extended_frame or msg.frame_id & mask:
                raise ValueError(f"{path}: {kind.value} base ID {msg.frame_id:#x} must be an "
                                 f"11-bit ID with the low {self.node_id_bits} bits clear")
            missing = set(_SIGNALS[_RECORD_OF_KIND[kind]].values()) - {s.name for s in msg.signals}
            if kind is FrameKind.FAULT:
                missing |= set(FAULT_FLAGS) - {s.name for s in msg.signals}
            if missing:
                raise ValueError(f"{path}: {kind.value} lacks signal(s) {', '.join(sorted(missing))}")
            self._messages[kind] = msg
            self.ids[kind] = msg.frame_id + node_id
        self._kind_by_base = {m.frame_id: kind for kind, m in self._messages.items()}
        self._mask = mask
        # [min, max] per signal: encode clips to it (cantools would otherwise raise)
        self._range = {(kind, s.name): (s.minimum, s.maximum)
                       for kind, m in self._messages.items() for s in m.signals}
        # per record type and per frame ID, what encode and decode look up, in flat
        # tuples: the driver encodes and decodes a few frames every period, and enum
        # keys hash in Python
        self._encode_plan = {
            cls: (kind, self._messages[kind], self.ids[kind],
                  tuple((name, sig) + self._range[(kind, sig)] for name, sig in sigs.items()))
            for cls, sigs in _SIGNALS.items() for kind in (_KIND_OF_RECORD[cls],)}
        self._decode_plan = {
            self.ids[kind]: (kind, self._messages[kind], cls,
                             tuple((name, sig, _FIELD_TYPES[cls][name])
                                   for name, sig in _SIGNALS[cls].items()))
            for cls, kind in _KIND_OF_RECORD.items()}

    # -- introspection --------------------------------------------------------------
    def resolution(self, kind: FrameKind, field: str) -> float:
        """Physical value of one bit of ``field`` of ``kind`` (e.g. rad per bit)."""
        return float(self._messages[kind].get_signal_by_name(
            _SIGNALS[_RECORD_OF_KIND[kind]][field]).scale)

    def value_range(self, kind: FrameKind, field: str) -> tuple[float, float]:
        """[min, max] a field can carry (physical units)."""
        return self._range[(kind, _SIGNALS[_RECORD_OF_KIND[kind]][field])]

    def receive_filters(self, kinds=(FrameKind.FAULT, FrameKind.KINEMATICS, FrameKind.STATUS,
                                     FrameKind.HEARTBEAT, FrameKind.COMMAND)) -> list[dict]:
        """python-can ``can_filters`` passing exactly our frames of ``kinds`` (exact
        11-bit match): on SocketCAN they run in the kernel. The host's default takes its
        node's command frames too: a socket does not get its own, so one there is
        another host's (the driver latches a fault on it)."""
        return [{"can_id": self.ids[k], "can_mask": 0x7FF, "extended": False} for k in kinds]

    # -- encode ---------------------------------------------------------------------
    def encode(self, record: Frame) -> can.Message:
        """The CAN frame carrying ``record``.

        Numbers outside a signal's range are clipped to it (the receiver sees the
        range end, the module flags deflection overrange itself). A non-finite
        number, or a counter outside 0..15, is a caller bug: ValueError.
        """
        kind, msg, frame_id, plan = self._encode_plan[type(record)]
        data = {}
        for name, signal, lo, hi in plan:
            value = getattr(record, name)
            if isinstance(value, bool):
                value = int(value)
            elif isinstance(value, float):
                if not math.isfinite(value):
                    raise ValueError(f"{kind.value}.{signal}: non-finite value {value!r}")
                value = min(max(value, lo), hi)
            elif isinstance(value, int):
                if not lo <= value <= hi:
                    raise ValueError(f"{kind.value}.{signal} = {value} outside {lo}..{hi}")
            data[signal] = value
        if kind is FrameKind.FAULT:
            unknown = set(record.flags) - set(FAULT_FLAGS)
            if unknown:
                raise ValueError(f"unknown fault flag(s) {', '.join(sorted(unknown))}")
            data.update({f: int(f in record.flags) for f in FAULT_FLAGS})
        # strict=False: ranges were enforced above, and strict costs ~4x the encode
        payload = msg.encode(data, strict=False)
        return can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False,
                           dlc=len(payload))

    # -- decode ---------------------------------------------------------------------
    def decode(self, msg) -> Frame | Rejected:
        """The record in ``msg`` (a ``can.Message``), or a ``Rejected``. Never raises."""
        try:
            return self.decode_raw(msg.arbitration_id, msg.data, dlc=msg.dlc,
                                   is_extended_id=msg.is_extended_id,
                                   is_remote_frame=msg.is_remote_frame,
                                   is_error_frame=msg.is_error_frame, is_fd=msg.is_fd)
        except Exception as err:  # noqa: BLE001 - the contract: nothing from the bus raises
            return Rejected(RejectReason.NOT_A_FRAME, detail=f"{type(err).__name__}: {err}")

    def decode_raw(self, arbitration_id, data, dlc=None, is_extended_id=False,
                   is_remote_frame=False, is_error_frame=False, is_fd=False) -> Frame | Rejected:
        """Like ``decode`` from the frame's fields. Never raises."""
        try:
            return self._decode(arbitration_id, data, dlc, is_extended_id, is_remote_frame,
                                is_error_frame, is_fd)
        except Exception as err:  # noqa: BLE001 - belt and braces around cantools
            return Rejected(RejectReason.DECODE_ERROR, detail=f"{type(err).__name__}: {err}")

    def _decode(self, arbitration_id, data, dlc, is_extended_id, is_remote_frame,
                is_error_frame, is_fd):
        if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
            return Rejected(RejectReason.NOT_A_FRAME, detail=f"arbitration id {arbitration_id!r}")
        if is_error_frame:
            return Rejected(RejectReason.ERROR_FRAME, arbitration_id)
        if is_remote_frame:
            return Rejected(RejectReason.REMOTE_FRAME, arbitration_id, dlc)
        if is_extended_id:
            return Rejected(RejectReason.EXTENDED_ID, arbitration_id, dlc)
        if is_fd:
            return Rejected(RejectReason.FD_FRAME, arbitration_id, dlc)
        plan = self._decode_plan.get(arbitration_id)
        if plan is None:
            if 0 <= arbitration_id <= 0x7FF and \
                    (arbitration_id & ~self._mask) in self._kind_by_base and \
                    arbitration_id & self._mask:
                return Rejected(RejectReason.FOREIGN_NODE, arbitration_id, dlc)
            return Rejected(RejectReason.UNKNOWN_ID, arbitration_id, dlc)
        kind, message, cls, fields_ = plan
        payload = bytes(data) if data is not None else b""
        # The DLC field and the payload must both be what the DBC says: a short
        # frame would decode from missing bytes, a long one hides a layout change.
        if len(payload) != message.length or (dlc is not None and dlc != message.length):
            return Rejected(RejectReason.WRONG_DLC, arbitration_id,
                            dlc if dlc is not None else len(payload),
                            f"{kind.value}: expected {message.length} bytes, got "
                            f"{len(payload)} (dlc {dlc})")
        values = message.decode(payload, decode_choices=False, scaling=True)
        kwargs = {}
        for name, signal, typ in fields_:
            value = values[signal]
            if typ in ("bool", bool):
                value = bool(value)
            elif typ in ("int", int):
                value = int(value)
            else:
                value = float(value)
                if not math.isfinite(value):
                    return Rejected(RejectReason.BAD_VALUE, arbitration_id, dlc,
                                    f"{kind.value}.{signal} = {value}")
            kwargs[name] = value
        if cls is FaultFrame:
            kwargs["flags"] = frozenset(f for f in FAULT_FLAGS if values[f])
        return cls(**kwargs)


class CounterVerdict(enum.Enum):
    FIRST = "first"              # nothing to compare with yet
    OK = "ok"                    # +1
    LOST = "lost"                # +2 .. +max_jump: frames lost in between, sample usable
    RESYNC = "resync"            # +1 after an error: the sender's new sequence accepted
    REPEATED = "repeated"        # +0: stale data (a stuck sender) -> sample invalid
    OUT_OF_ORDER = "out_of_order"  # any other step -> sample invalid

    @property
    def usable(self) -> bool:
        return self in (CounterVerdict.FIRST, CounterVerdict.OK, CounterVerdict.LOST,
                        CounterVerdict.RESYNC)


class AliveCounterCheck:
    """Verdicts on a 4-bit alive counter, in the manner of AUTOSAR E2E profile 1.

    A bad counter does not move the reference, so a single corrupted frame
    invalidates only itself; a sender that restarted its sequence is followed
    again after two consecutive counters (the RESYNC verdict).

    Parameters
    ----------
    max_jump : int
        Largest step (mod 16) still taken as lost frames.
    """

    def __init__(self, max_jump: int = 3):
        if not 1 <= max_jump < COUNTER_MODULUS - 1:
            raise ValueError(f"max_jump {max_jump} must be in 1..{COUNTER_MODULUS - 2}")
        self.max_jump = max_jump
        self.reset()

    def reset(self) -> None:
        self._last: int | None = None
        self._candidate: int | None = None

    def follows(self, counter: int) -> bool:
        """True if ``counter`` is the one after the last good one (nothing changed)."""
        return self._last is not None and (counter - self._last) % COUNTER_MODULUS == 1

    def check(self, counter: int) -> tuple[CounterVerdict, int]:
        """Verdict and step (1 for OK, the jump for LOST, 0 otherwise)."""
        if self._last is None:
            self._last = counter
            return CounterVerdict.FIRST, 0
        step = (counter - self._last) % COUNTER_MODULUS
        if 1 <= step <= self.max_jump:
            self._last, self._candidate = counter, None
            return (CounterVerdict.OK, 1) if step == 1 else (CounterVerdict.LOST, step)
        if self._candidate is not None and (counter - self._candidate) % COUNTER_MODULUS == 1:
            self._last, self._candidate = counter, None
            return CounterVerdict.RESYNC, 0
        self._candidate = counter
        return (CounterVerdict.REPEATED if step == 0 else CounterVerdict.OUT_OF_ORDER), 0
