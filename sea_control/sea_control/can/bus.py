"""Opening a python-can bus from the ``can`` parameters, receiving with a timeout on
the monotonic clock (``recv_within``), and SocketCAN look-ups.

Receive filters: on SocketCAN they are installed in the kernel (frames of other
modules never wake the driver up; ``CanDriver`` installs its own) while error
frames still arrive through ``CAN_RAW_ERR_FILTER``, which python-can enables.
The user-space interfaces (virtual, udp_multicast) filter in Python, and there
a filter would also drop error frames (their IDs are error classes), so none
is set there: the codec sorts foreign frames out instead.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from time import monotonic

import can

from sea_control.can.config import CanParams

__all__ = ["open_bus", "recv_within", "socketcan_available", "socketcan_bitrate"]


def open_bus(params: CanParams, receive_filters: list[dict] | None = None) -> can.BusABC:
    """A python-can bus for ``params`` (interface, channel, bitrate, udp_port).

    ``receive_filters`` (see ``SeaCodec.receive_filters``) are applied on
    SocketCAN only. Raises ``can.CanError`` / ``OSError`` when the bus cannot be
    opened (no such device, no multicast route...).
    """
    kwargs: dict = {"interface": params.interface, "channel": params.channel,
                    "ignore_config": True}  # a ~/.canrc must not redirect a motor bus
    if params.interface == "socketcan":
        kwargs["can_filters"] = receive_filters
        # the kernel owns the bit rate (ip link ... bitrate); python-can ignores it here
    elif params.interface == "udp_multicast":
        kwargs["port"] = params.udp_port
        kwargs["fd"] = False       # classic CAN only, like the real bus
    else:
        kwargs["bitrate"] = params.bitrate
    return can.Bus(**kwargs)


def recv_within(bus: can.BusABC, timeout_s: float) -> can.Message | None:
    """``bus.recv(timeout_s)`` with the wait timed on the monotonic clock.

    python-can's ``BusABC.recv`` times its retries (after a wait that brought no
    frame, or one its filters drop) with ``time.time()``: a system clock set back
    by 10 s (NTP, ``date -s``) in the middle of a wait makes it wait up to 10 s
    more for a frame, which stalls a 1 kHz exchange. Here the same loop over the
    interface's ``_recv_internal`` keeps its deadline on the monotonic clock. A
    bus that implements ``recv`` itself is called as it is."""
    if timeout_s is None or type(bus).recv is not can.BusABC.recv:
        return bus.recv(timeout_s)
    deadline = monotonic() + timeout_s
    left = timeout_s
    while True:
        msg, filtered = bus._recv_internal(timeout=left)
        if msg is not None and (filtered or bus._matches_filters(msg)):
            return msg
        left = deadline - monotonic()
        if left <= 0:
            return None


def socketcan_available(channel: str) -> bool:
    """True if a network device ``channel`` (can0, vcan0) exists on this host."""
    return bool(channel) and Path("/sys/class/net", channel).exists()


def socketcan_bitrate(channel: str) -> int | None:
    """The bit rate the kernel has configured on ``channel`` (``ip -details``), or None
    when it cannot be read (no ``ip``, no such device, a vcan without bit timing)."""
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        out = subprocess.run([ip, "-details", "-json", "link", "show", channel],
                             capture_output=True, text=True, timeout=2.0, check=True).stdout
        info = json.loads(out)[0]
        return int(info["linkinfo"]["info_data"]["bittiming"]["bitrate"])
    except (OSError, subprocess.SubprocessError, ValueError, KeyError, IndexError, TypeError):
        return None
