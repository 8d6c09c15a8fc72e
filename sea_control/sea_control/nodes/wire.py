"""Serialised messages on the control topics: CDR bytes in and out, no rclpy message
objects on the hot path.

rclpy's typed take builds a Python message object field by field through the
generated property setters (``deserialize_message`` of an ActuatorState: ~175 us
on this host under load, against ~13 us for ``recording.cdr.FlatDecoder``), and
its typed publish reads every field back through the getters. With the wire mode
(bring-up ``--wire raw``, i.e. ``SEA_WIRE=raw`` in a node's environment) the
control topics' subscriptions are raw (``raw=True``): the bytes are decoded by
the flat decoder into a light view with the message's attribute names (a nested
message such as ``header`` is built only when read), and their publishers send
CDR this module packs with ``struct`` from the message's fields. The nodes do not
change: ``install`` wraps rclpy's ``Node.create_subscription`` and
``Node.create_publisher`` for the control topics of this process. The bytes are
read back by rclpy as the same message (a test checks it; the alignment padding is
zeros), so
a raw node talks to a typed one and the recorder records the same.
"""
from __future__ import annotations

import operator
import os
import struct

from sea_control.recording.cdr import (FlatDecoder, Unsupported, _leaves, _message_class,
                                       _plan, _Sequence, is_leaf)
from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE

__all__ = ["WIRE_ENV", "WIRE_TOPICS", "FlatEncoder", "view_class", "Codec", "install",
           "uninstall"]

WIRE_ENV = "SEA_WIRE"
WIRE_TOPICS = (STATE, REFERENCE, COMMAND, DISTURBANCE)
_CDR_LE_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")


def _type_name(msg_class) -> str:
    module = msg_class.__module__.split(".")
    return f"{module[0]}/{module[1]}/{msg_class.__name__}"


class FlatEncoder:
    """Pack a flat message (primitives, strings, nested flat messages) into the
    little-endian CDR rclpy would publish for it."""

    def __init__(self, msg_class):
        leaves = _leaves(msg_class)
        self._get = operator.attrgetter(*[n for n, _ in leaves])
        self._plan = _plan(leaves)   # (_Segment, _Sequence or None = a string, leaves)
        self._strings: dict[str, bytes] = {}   # a string's encoding, once per value

    def __call__(self, msg) -> bytes:
        values = self._get(msg)
        out = [_CDR_LE_HEADER]
        pos = i = 0
        for seg, count in self._plan:
            if seg is None:
                text = values[i]
                data = self._strings.get(text)
                if data is None:
                    raw = text.encode("utf-8")
                    data = _U32.pack(len(raw) + 1) + raw + b"\0"
                    if len(self._strings) < 64:   # controller_id, mode, frame_id
                        self._strings[text] = data
                pad = -pos % 4
                out.append(b"\0" * pad + data)
                pos += pad + len(data)
            elif isinstance(seg, _Sequence):
                items = values[i]
                pad = -pos % 4
                out.append(b"\0" * pad + _U32.pack(len(items)))
                pos += pad + 4
                if len(items):
                    pad = -pos % seg.size
                    out.append(b"\0" * pad + seg.of(len(items)).pack(*items))
                    pos += pad + len(items) * seg.size
            else:
                st, size = seg.at(pos)
                out.append(st.pack(*values[i:i + count]))
                pos += size
            i += count
        return b"".join(out)


def _fill(obj, cls, values, i: int) -> int:
    for name, kind in cls.get_fields_and_field_types().items():
        if is_leaf(kind):
            setattr(obj, name, values[i])
            i += 1
        else:
            i = _fill(getattr(obj, name), _message_class(kind), values, i)
    return i


def view_class(msg_class):
    """A class whose instances, made from the flat decoder's tuple, read like
    ``msg_class``: primitives are attributes, a nested message is the real
    message type, built at its first read."""
    plain, nested = [], []
    i = 0
    for name, kind in msg_class.get_fields_and_field_types().items():
        if is_leaf(kind):
            plain.append((name, i))
            i += 1
        else:
            sub = _message_class(kind)
            nested.append((name, sub, i))
            i += len(_leaves(sub))
    body = "\n".join([f"    self.{n} = v[{k}]" for n, k in plain] or ["    pass"])
    scope: dict = {}
    exec(f"def __init__(self, v):\n    self._v = v\n{body}\n", scope)  # noqa: S102
    ns = {"__slots__": ("_v",) + tuple(n for n, _ in plain) + tuple(f"_{n}" for n, *_ in nested),
          "__init__": scope["__init__"], "__repr__":
          lambda self: f"{msg_class.__name__}View({', '.join(f'{n}={getattr(self, n)!r}' for n, _ in plain)})"}
    for name, sub, start in nested:
        ns[name] = property(_lazy(name, sub, start))
    return type(f"{msg_class.__name__}View", (), ns)


def _lazy(name: str, sub, start: int):
    slot = f"_{name}"

    def get(self):
        try:
            return getattr(self, slot)
        except AttributeError:
            obj = sub()
            _fill(obj, sub, self._v, start)
            setattr(self, slot, obj)
            return obj
    return get


class Codec:
    """Encoder, decoder and view of one message type (None parts: not flat)."""

    def __init__(self, msg_class):
        self.encode = FlatEncoder(msg_class)
        self.decode = FlatDecoder(_type_name(msg_class))
        self.view = view_class(msg_class)

    def take(self, data):
        return self.view(self.decode(data))


class _Decoding:
    """A raw subscription's callback: bytes -> view -> the node's callback."""

    def __init__(self, codec: Codec, callback):
        self.codec, self.callback, self.last_seq = codec, callback, -1

    def __call__(self, data):
        msg = self.codec.take(data)
        self.last_seq = getattr(msg, "seq", -1)
        self.callback(msg)


_INSTALLED = None


def install(mode: str | None = None):
    """Serialised messages on this process's control topics when ``mode`` (default:
    the ``SEA_WIRE`` environment variable) is ``raw``; True if installed.
    ValueError for a mode other than raw or typed."""
    global _INSTALLED
    mode = mode or os.environ.get(WIRE_ENV) or "typed"
    if mode not in ("raw", "typed"):
        raise ValueError(f"{WIRE_ENV}={mode!r}: raw or typed")
    if mode == "typed":
        return False
    if _INSTALLED is not None:
        return True
    from rclpy.node import Node
    from rclpy.publisher import Publisher
    create_publisher, create_subscription = Node.create_publisher, Node.create_subscription
    codecs: dict = {}

    def codec(msg_type):
        if msg_type not in codecs:
            try:
                codecs[msg_type] = Codec(msg_type)
            except Unsupported:
                codecs[msg_type] = None
        return codecs[msg_type]

    def raw_publisher(self, msg_type, topic, qos_profile, **kw):
        c = codec(msg_type) if topic in WIRE_TOPICS else None
        if c is not None:
            encode = c.encode

            class RawPublisher(kw.get("publisher_class", Publisher)):
                def publish(self, msg):
                    super().publish(msg if isinstance(msg, bytes) else encode(msg))
            kw["publisher_class"] = RawPublisher
        return create_publisher(self, msg_type, topic, qos_profile, **kw)

    def raw_subscription(self, msg_type, topic, callback, qos_profile, **kw):
        c = codec(msg_type) if topic in WIRE_TOPICS and not kw.get("raw") else None
        if c is not None:
            callback, kw["raw"] = _Decoding(c, callback), True
        return create_subscription(self, msg_type, topic, callback, qos_profile, **kw)

    Node.create_publisher, Node.create_subscription = raw_publisher, raw_subscription
    _INSTALLED = (create_publisher, create_subscription)
    return True


def uninstall() -> None:
    """Back to typed messages for nodes created from now on (tests)."""
    global _INSTALLED
    if _INSTALLED is not None:
        from rclpy.node import Node
        Node.create_publisher, Node.create_subscription = _INSTALLED
        _INSTALLED = None
