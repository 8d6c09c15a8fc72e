"""Parameters of a CANopen CiA 402 drive (``config/cia402.yaml``, section ``cia402``).

Read when ``can.protocol`` is ``cia402``; the bus, node id, timeouts and limits
stay in the ``can`` section (config/can.yaml) and the safety values in
``safety`` (config/sea.yaml), as for the DBC driver. Every ``cia402`` value is
read at configure (read_only: the node takes a change on its next configure). The schema uses
``sea_control.params.spec``, so the YAML loader and the ROS node validate with
one set of rules.

PDO mappings are strings of object dictionary entries, ``"0x6041 0x6077:00"``
(index, optional sub-index in hex), in PDO order; their sizes and types come from the
EDS. ``layout()`` checks them against the EDS: every object exists and is PDO
mappable, a PDO holds at most 64 bits, and the objects the driver needs are
mapped (RPDO: controlword 0x6040, target torque 0x6071; TPDO: statusword
0x6041, position 0x6064, velocity 0x606C, torque 0x6077 and the second encoder).
"""
from __future__ import annotations

import configparser
import re
import struct
from dataclasses import dataclass
from pathlib import Path

import canopen

# the schema lives with the CAN driver's other one (light: no canopen import for it)
from sea_control.can.config import SECOND_ENCODER_KINDS, Cia402Params
from sea_control.params import ConfigError, config_dir, load_params_section

__all__ = ["Cia402Params", "Cia402Layout", "MappedObject", "SECOND_ENCODER_KINDS",
           "load_cia402_config", "eds_path", "parse_object", "layout", "load_od", "read_eds",
           "HOST_OBJECTS",
           "CONTROLWORD", "STATUSWORD", "TARGET_TORQUE", "TORQUE_ACTUAL", "POSITION_ACTUAL",
           "VELOCITY_ACTUAL", "MAX_TPDOS", "MAX_RPDOS"]

CONTROLWORD, STATUSWORD = (0x6040, 0), (0x6041, 0)
TARGET_TORQUE, TORQUE_ACTUAL = (0x6071, 0), (0x6077, 0)
POSITION_ACTUAL, VELOCITY_ACTUAL = (0x6064, 0), (0x606C, 0)
MAX_RPDOS, MAX_TPDOS = 1, 3     # the slots this schema has (rpdo1, tpdo1..3)
# the objects whose EDS values the host relies on (read_eds checks them): cycle period,
# consumer and producer heartbeat, the drive's reactions, torque and encoder units,
# interpolation period
HOST_OBJECTS = ((0x1006, 0), (0x1016, 1), (0x1017, 0), (0x6007, 0), (0x605A, 0), (0x6072, 0),
                (0x6076, 0), (0x608F, 1), (0x608F, 2), (0x60C2, 1), (0x60C2, 2))

# index: 0x hex (a bare 6041 would read as decimal); sub-index: hex, as CANopen documents
# write it (6041:00), 0x optional
_OBJECT = re.compile(r"^(0x[0-9A-Fa-f]{1,4})(?::(?:0x)?([0-9A-Fa-f]{1,2}))?$")


@dataclass(frozen=True)
class MappedObject:
    """One object in a PDO: where it sits and how to decode it (from the EDS)."""
    index: int
    subindex: int
    bits: int
    offset_bits: int
    od: canopen.objectdictionary.ODVariable

    @property
    def key(self) -> tuple[int, int]:
        return self.index, self.subindex

    def decode(self, data: bytes) -> int:
        start = self.offset_bits // 8
        return self.od.decode_raw(bytes(data[start:start + self.bits // 8]))

    def encode(self, value: int) -> bytes:
        return self.od.encode_raw(int(value))


@dataclass(frozen=True)
class Cia402Layout:
    """The checked PDO layout: RPDO1 and the enabled TPDOs (number -> objects)."""
    rpdos: dict[int, tuple[MappedObject, ...]]
    tpdos: dict[int, tuple[MappedObject, ...]]
    second_encoder: tuple[int, int]

    def tpdo_bytes(self, number: int) -> int:
        return sum(m.bits for m in self.tpdos[number]) // 8


def parse_object(text: str, key: str) -> tuple[int, int]:
    """``"0x6041"`` / ``"0x2001:01"`` -> (index, subindex); ValueError naming ``key``."""
    m = _OBJECT.match(text.strip())
    if not m:
        raise ValueError(f"'{key}': {text!r} is not an object 'index[:sub]' (e.g. 0x6041, "
                         "0x2001:01)")
    index = int(m.group(1), 16)
    sub = int(m.group(2), 16) if m.group(2) else 0
    if not 0 < index <= 0xFFFF or sub > 0xFF:
        raise ValueError(f"'{key}': {text!r} is outside the object dictionary's range")
    return index, sub


def eds_path(p: Cia402Params) -> Path:
    if not p.eds_file:
        return config_dir() / "sea_cia402.eds"
    path = Path(p.eds_file)
    return path if path.is_absolute() else config_dir() / path


def load_od(p: Cia402Params, node_id: int) -> canopen.ObjectDictionary:
    """The drive's object dictionary from its EDS; ValueError naming the file (and the
    entry, for a bad value of an object the host uses)."""
    path = eds_path(p)
    if not path.is_file():
        raise ValueError(f"'cia402.eds_file': {path} does not exist")
    return read_eds(path, node_id)


def read_eds(path, node_id: int, objects=HOST_OBJECTS) -> canopen.ObjectDictionary:
    """The object dictionary of the EDS at ``path``, its DefaultValue of each of
    ``objects`` (index, sub) checked: canopen reads a value that is not a number as
    no value and keeps one outside the data type's range, so a heartbeat time
    "abc" would silently disable the heartbeat and -5 fail at the first SDO.
    ValueError naming the file and the entry."""
    try:
        od = canopen.import_od(str(path), node_id)
    except Exception as err:  # noqa: BLE001 - the EDS parser raises many kinds
        raise ValueError(f"'cia402.eds_file': {path} is not a readable EDS: {err}") from None
    raw = configparser.RawConfigParser(strict=False)
    raw.optionxform = str
    try:
        raw.read(str(path), encoding="utf-8")
    except (configparser.Error, UnicodeDecodeError):
        raw.read(str(path), encoding="latin-1")
    sections = {name.upper(): name for name in raw.sections()}
    for index, sub in objects:
        try:
            top = od[index]
            var = top if isinstance(top, canopen.objectdictionary.ODVariable) else top[sub]
        except KeyError:
            continue
        key = f"{index:04X}" if var is top else f"{index:04X}SUB{sub:X}"
        section = sections.get(key)
        text = raw.get(section, "DefaultValue", fallback=None) if section else None
        if text is None or not text.strip():
            continue      # no default given: the driver reads the drive's value
        where = f"{path}: [{section}] DefaultValue = {text.strip()!r} ({var.name})"
        if var.default is None:
            raise ValueError(f"{where} is not a number")
        try:
            var.encode_raw(var.default)
        except (struct.error, ValueError, TypeError, OverflowError):
            raise ValueError(f"{where} is outside its data type's range") from None
    return od


def _variable(od, index: int, sub: int, key: str):
    try:
        obj = od[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
    except KeyError:
        raise ValueError(f"'{key}': object 0x{index:04X}:{sub:02X} is not in the EDS") from None
    return obj


def _map(od, text: str, key: str) -> tuple[MappedObject, ...]:
    out, offset = [], 0
    for token in text.split():
        index, sub = parse_object(token, key)
        var = _variable(od, index, sub, key)
        if not var.pdo_mappable:
            raise ValueError(f"'{key}': 0x{index:04X}:{sub:02X} ({var.name}) is not PDO "
                             "mappable in the EDS")
        bits = len(var)
        if bits % 8:
            raise ValueError(f"'{key}': 0x{index:04X}:{sub:02X} has {bits} bits; only whole "
                             "bytes are supported")
        out.append(MappedObject(index, sub, bits, offset, var))
        offset += bits
    if offset > 64:
        raise ValueError(f"'{key}' maps {offset} bits: a PDO holds at most 64")
    return tuple(out)


def layout(p: Cia402Params, od) -> Cia402Layout:
    """The PDO layout of ``p`` checked against ``od``; ValueError naming the key."""
    rpdo = _map(od, p.rpdo1_mapping, "cia402.rpdo1_mapping")
    tpdos = {}
    for n in range(1, MAX_TPDOS + 1):
        key = f"cia402.tpdo{n}_mapping"
        mapped = _map(od, getattr(p, f"tpdo{n}_mapping"), key)
        if mapped:
            tpdos[n] = mapped
    second = parse_object(p.second_encoder_object, "cia402.second_encoder_object")
    _variable(od, *second, "cia402.second_encoder_object")
    have_r = {m.key for m in rpdo}
    for need, what in ((CONTROLWORD, "controlword"), (TARGET_TORQUE, "target torque")):
        if need not in have_r:
            raise ValueError(f"'cia402.rpdo1_mapping' must map the {what} 0x{need[0]:04X}")
    have_t = [m.key for ms in tpdos.values() for m in ms]
    for need, what in ((STATUSWORD, "statusword"), (POSITION_ACTUAL, "position actual value"),
                       (VELOCITY_ACTUAL, "velocity actual value"),
                       (TORQUE_ACTUAL, "torque actual value"), (second, "second encoder")):
        if need not in have_t:
            raise ValueError(f"the TPDOs (cia402.tpdo1..3_mapping) must map the {what} "
                             f"0x{need[0]:04X}:{need[1]:02X}")
    twice = sorted({k for k in have_t if have_t.count(k) > 1})
    if twice:
        raise ValueError("the TPDOs map " + ", ".join(f"0x{i:04X}:{s:02X}" for i, s in twice)
                         + " more than once")
    return Cia402Layout({1: rpdo}, tpdos, second)


def load_cia402_config(path: Path | str | None = None) -> Cia402Params:
    """Load and validate ``config/cia402.yaml`` (or ``path``), a ROS 2 parameter file."""
    path = Path(path) if path is not None else config_dir() / "cia402.yaml"
    p = load_params_section(path, "cia402", Cia402Params)
    try:
        layout(p, load_od(p, 1))   # the mapping against the EDS (node id only fills COB-IDs)
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from None
    return p
