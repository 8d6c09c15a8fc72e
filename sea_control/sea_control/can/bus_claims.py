"""Several actuators on one CAN bus: what each driver holds on it, and the rule.

One driver per actuator (docs/can.md, "Several actuators on one bus"). Each
driver holds, on its bus, the CAN node ids it speaks for (its module's or
drive's ``can.node_id``; a CiA 402 driver also its own ``cia402.host_node_id``)
and the COB-IDs its device and it send (a CiA 402 driver's SYNC,
``cia402.sync_cob_id``, among them). Two drivers holding the same on one bus
would command one device twice, or make a drive take another host's heartbeat
or SYNC for its own.

``claim`` enforces the rule among the drivers of one process (nodes composed on
one executor, the lockstep benches): a second claim of the same node id or
COB-ID on the same bus is refused with a ValueError naming both holders. A
driver in another process is not in this registry; what a driver sees of it on
the bus is its own affair (``CanDriver``: another host's command frames for its
node id, a second answer to one command).
"""
from __future__ import annotations

import gc
import threading
import weakref
from dataclasses import dataclass

from sea_control.can.config import CanParams

__all__ = ["BusClaim", "ClaimItem", "bus_name", "claim"]

_lock = threading.Lock()
# (bus, kind, value) -> (holder's weak reference, holder's description, key)
_held: dict[tuple, tuple] = {}


@dataclass(frozen=True)
class ClaimItem:
    """One thing a driver holds on its bus: ``kind`` (``node id``, ``COB-ID``),
    its ``value``, and the parameter that set it (for the message)."""
    kind: str
    value: int
    key: str

    def __str__(self) -> str:
        value = f"0x{self.value:03X}" if self.kind == "COB-ID" else str(self.value)
        return f"{self.kind} {value}"


def bus_key(p: CanParams) -> tuple:
    """What makes two parameter sets the same bus: interface and channel (and the
    UDP port of a multicast group)."""
    port = p.udp_port if p.interface == "udp_multicast" else None
    return p.interface, p.channel, port


def bus_name(p: CanParams) -> str:
    port = f":{p.udp_port}" if p.interface == "udp_multicast" else ""
    return f"{p.interface}:{p.channel}{port}"


class BusClaim:
    """The items one driver holds; ``release()`` (idempotent) frees them."""

    def __init__(self, keys: list[tuple]):
        self._keys = keys

    def release(self) -> None:
        with _lock:
            for key in self._keys:
                _held.pop(key, None)
        self._keys = []


def claim(p: CanParams, items: list[ClaimItem], holder: object, description: str
          ) -> BusClaim:
    """Hold ``items`` on the bus of ``p`` for ``holder`` (held until released or
    ``holder`` is garbage). ValueError, naming the bus, both parameters and the
    other holder, if this process already holds one of them there, or if two
    of ``items`` are the same."""
    try:
        return _claim(p, items, holder, description)
    except ValueError:
        # a driver dropped without close() may only be waiting for the collector
        gc.collect()
        return _claim(p, items, holder, description)


def _claim(p: CanParams, items: list[ClaimItem], holder: object, description: str
           ) -> BusClaim:
    bus = bus_key(p)
    keys = []
    with _lock:
        for item in items:
            key = (bus, item.kind, item.value)
            other = _held.get(key)
            if other is not None and other[0]() is None:
                other = None                  # its driver is gone without closing
            mine = next((i for i in items[:items.index(item)]
                         if (i.kind, i.value) == (item.kind, item.value)), None)
            if mine is not None:
                raise ValueError(f"'{item.key}' and '{mine.key}' both give {item} on "
                                 f"{bus_name(p)}: each needs its own")
            if other is not None:
                raise ValueError(
                    f"'{item.key}': {item} on {bus_name(p)} is already held by {other[1]} "
                    f"('{other[2]}') in this process: each actuator on a bus needs its "
                    f"own node id (and a CiA 402 driver its own host node id and SYNC)")
            keys.append(key)
        ref = weakref.ref(holder)
        for key, item in zip(keys, items):
            _held[key] = (ref, description, item.key)
    return BusClaim(keys)
