"""A fast CDR decoder for flat ROS 2 messages (the scorer's hot path).

``rclpy.serialization.deserialize_message`` costs ~35 us per message here,
mostly building Header and Time objects; scoring a 10 s run (20 000 states and
references) that way takes ~0.7 s. The messages the scorer reads are flat —
primitives, strings and nested flat messages (Header, Time) — so this module
compiles each type once into ``struct`` formats and decodes a message in a few
microseconds into a tuple of its leaf fields (``'header.stamp.sec'``, ``'seq'``, ...).

The layout is built from the generated Python class's field list, so it follows
the ``.msg`` files; tests compare it with rclpy's result field by field.
Sequences of primitives (MotorTorqueCommand's plan) decode to a tuple. Anything
else (fixed arrays, sequences of messages or strings, big-endian or XCDR2 data)
is refused with :class:`Unsupported` and the caller falls back to rclpy.

Encoding handled: classic CDR (XCDR1) little-endian as Fast DDS writes it:
a 4-byte encapsulation header ``00 01 00 00``, then each primitive aligned to
its own size (at most 8) counted from the end of that header, strings as a
4-aligned uint32 length that includes the NUL, then the bytes; a sequence as a
4-aligned uint32 count, then its elements, the first aligned to their size.
"""
from __future__ import annotations

import importlib
import struct

__all__ = ["Unsupported", "FlatDecoder", "flat_decoder", "sequence_element"]

_PRIMITIVES = {   # rosidl type name -> (struct code, size [bytes])
    "boolean": ("?", 1), "octet": ("B", 1), "byte": ("B", 1), "char": ("B", 1),
    "uint8": ("B", 1), "int8": ("b", 1), "uint16": ("H", 2), "int16": ("h", 2),
    "uint32": ("I", 4), "int32": ("i", 4), "uint64": ("Q", 8), "int64": ("q", 8),
    "float": ("f", 4), "double": ("d", 8),
}
_CDR_LE = b"\x00\x01"
_U32 = struct.Struct("<I")


class Unsupported(TypeError):
    """The type or the data is outside what the fast decoder handles."""


def _message_class(type_name: str):
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError, IndexError):
        raise Unsupported(f"type {type_name!r} is not importable") from None


def sequence_element(kind: str) -> str | None:
    """The primitive of a ``sequence<double>`` or ``sequence<double, 32>`` field
    type, else None."""
    if kind.startswith("sequence<") and kind.endswith(">"):
        element = kind[len("sequence<"):-1].split(",")[0].strip()
        return element if element in _PRIMITIVES else None
    return None


def is_leaf(kind: str) -> bool:
    """A field the flat codecs carry as one value (a primitive, a string, a
    sequence of primitives as a tuple)."""
    return kind in _PRIMITIVES or kind == "string" or sequence_element(kind) is not None


def _leaves(cls, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted name, primitive type, 'string' or 'sequence<primitive...>') of
    every leaf field, in wire order."""
    out = []
    for name, kind in cls.get_fields_and_field_types().items():
        if is_leaf(kind):
            out.append((prefix + name, kind))
        elif "/" in kind and "<" not in kind and "[" not in kind:
            out.extend(_leaves(_message_class(kind), f"{prefix}{name}."))
        else:
            raise Unsupported(f"field {prefix}{name} of type {kind!r} is not flat")
    return out


class _Sequence:
    """A sequence of one primitive: count, then the elements."""

    def __init__(self, kind: str):
        self.code, self.size = _PRIMITIVES[sequence_element(kind)]
        self._structs: dict[int, struct.Struct] = {}

    def of(self, n: int) -> struct.Struct:
        st = self._structs.get(n)
        if st is None:
            st = struct.Struct(f"<{n}{self.code}")
            if len(self._structs) < 64:
                self._structs[n] = st
        return st


def _plan(leaves) -> list:
    """Runs of primitives (_Segment), strings (None) and sequences (_Sequence),
    in wire order, each with the number of leaves it carries."""
    plan: list = []
    run: list[str] = []
    for _, kind in leaves:
        if kind in _PRIMITIVES:
            run.append(kind)
            continue
        if run:
            plan.append((_Segment(run), len(run)))
            run = []
        plan.append((None if kind == "string" else _Sequence(kind), 1))
    if run:
        plan.append((_Segment(run), len(run)))
    return plan


class _Segment:
    """A run of primitive fields, compiled once per start offset modulo 8."""

    def __init__(self, kinds: list[str]):
        self.kinds = kinds
        self._compiled: dict[int, tuple[struct.Struct, int]] = {}

    def at(self, pos: int) -> tuple[struct.Struct, int]:
        key = pos % 8
        hit = self._compiled.get(key)
        if hit is None:
            fmt, p = "<", key
            for kind in self.kinds:
                code, size = _PRIMITIVES[kind]
                pad = -p % size
                fmt += "x" * pad + code
                p += pad + size
            hit = self._compiled[key] = (struct.Struct(fmt), p - key)
        return hit


class FlatDecoder:
    """Decode one flat message type; call with the CDR bytes, get a tuple of leaves.

    Attributes
    ----------
    names : list of str
        Dotted leaf names in tuple order (e.g. ``'header.stamp.sec'``).
    """

    def __init__(self, type_name: str):
        leaves = _leaves(_message_class(type_name))
        self.type_name = type_name
        self.names = [n for n, _ in leaves]
        self._plan = [seg for seg, _ in _plan(leaves)]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def __call__(self, data: bytes) -> tuple:
        if data[:2] != _CDR_LE:
            raise Unsupported(f"encapsulation {bytes(data[:4])!r} is not little-endian CDR")
        try:
            return self._decode(data)
        except (struct.error, UnicodeDecodeError) as err:
            raise Unsupported(f"{self.type_name}: undecodable data ({err})") from None

    def _decode(self, data: bytes) -> tuple:
        out: list = []
        pos = 0                         # offset in the body, after the 4-byte header
        for seg in self._plan:
            if seg is None:
                pos += -pos % 4
                (n,) = _U32.unpack_from(data, 4 + pos)
                start = 4 + pos + 4
                out.append(bytes(data[start:start + max(n - 1, 0)]).decode("utf-8"))
                pos += 4 + n
            elif isinstance(seg, _Sequence):
                pos += -pos % 4
                (n,) = _U32.unpack_from(data, 4 + pos)
                pos += 4
                if n:
                    pos += -pos % seg.size
                    if 4 + pos + n * seg.size > len(data):
                        raise Unsupported("sequence longer than the message")
                    out.append(seg.of(n).unpack_from(data, 4 + pos))
                    pos += n * seg.size
                else:
                    out.append(())
            else:
                st, size = seg.at(pos)
                out.extend(st.unpack_from(data, 4 + pos))
                pos += size
        if 4 + pos > len(data):
            raise Unsupported("message shorter than its layout")
        return tuple(out)


_CACHE: dict[str, FlatDecoder | None] = {}


def flat_decoder(type_name: str) -> FlatDecoder | None:
    """The cached decoder of ``type_name``, or None if the type is not flat/importable."""
    if type_name not in _CACHE:
        try:
            _CACHE[type_name] = FlatDecoder(type_name)
        except Unsupported:
            _CACHE[type_name] = None
    return _CACHE[type_name]
