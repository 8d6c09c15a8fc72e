"""Routes of a CAN-path run's udp_multicast group, set with ``ip route`` (root).

The group is the run's own (``processes.ChannelAllocator``: no other run or host
process uses it), so a route for it as a /32 changes nothing else on the host.

- ``Loopback``: the group routed over ``lo`` for the whole run. Without it the
  kernel sends every datagram of the simulated bus (one per CAN frame, three per
  period) out of the default route's interface as well as to the run's sockets; on
  a VM that is a transmit through the virtual NIC per frame, which about doubles
  the kernel's share of a frame's send and receive. The run's processes still meet
  on the group: the members join it where the route says, and so does the sender.
- ``unreachable``: the adapter-loss fault (``can_faults``): the group's route
  replaced by ``unreachable`` inside the block, so every send fails with
  EHOSTUNREACH (python-can's udp_multicast raises CanOperationError), then the
  route it had (the loopback one, or none) put back.
"""
from __future__ import annotations

import subprocess

__all__ = ["Loopback", "unreachable", "route_of"]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", "route", *args], check=check, capture_output=True,
                          text=True, timeout=5)


def route_of(group: str) -> str:
    """The route the host has for exactly ``group``/32 (``ip -o route show exact``),
    "" if none."""
    return subprocess.run(["ip", "-o", "route", "show", "exact", f"{group}/32"],
                          capture_output=True, text=True, timeout=5).stdout.strip()


class Loopback:
    """``add()`` routes ``group``/32 over ``lo``; returns None, or why it could not
    (no root, no ``ip``: the run goes on over the default route). ``remove()``
    takes it away again (nothing if it was never added)."""

    def __init__(self, group: str):
        self.group, self.added = group, False

    def add(self) -> str | None:
        try:
            _ip("replace", f"{self.group}/32", "dev", "lo")
        except subprocess.CalledProcessError as err:
            return (err.stderr or str(err)).strip()
        except (OSError, subprocess.SubprocessError) as err:
            return str(err)
        self.added = True
        return None

    def remove(self) -> None:
        if self.added:
            self.added = False
            try:
                _ip("del", f"{self.group}/32", "dev", "lo", check=False)
            except (OSError, subprocess.SubprocessError):
                pass


class unreachable:
    """``with unreachable(group):`` the route to the multicast ``group`` (a dotted
    IPv4 address) is ``unreachable`` inside the block; the route it had before is
    put back after it (or none)."""

    def __init__(self, group: str):
        self.group, self.before = group, ""

    def __enter__(self):
        self.before = route_of(self.group)
        _ip("replace", "unreachable", f"{self.group}/32")
        return self

    def __exit__(self, *exc):
        if self.before:
            _ip("replace", *self.before.split(), check=False)
        else:
            _ip("del", "unreachable", f"{self.group}/32", check=False)
        return False
