"""How fast the host ran plain Python while a bench ran: the ``host`` key of a
bench's JSON.

A VM's speed moves from hour to hour (other tenants, CPU steal) while a bare 1 kHz
loop can still wake on time, so a bench's own on-time share does not tell a quiet
host from a slow one. ``add_loop_s`` does: 10^7 Python additions in a fresh
interpreter (about 0.5 s on a quiet hour of the 2-core VM, 1-1.8 s on a slow one).
Compare figures of one run; take a run's figures as those of a quiet host only
when its ``add_loop_s`` before and after say so.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

__all__ = ["add_loop_s", "HostSpeed"]


def add_loop_s() -> float:
    """Host-speed indicator: 10^7 Python additions, in a fresh interpreter [s]."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "s = 0\nfor i in range(10**7): s += i"], check=True)
    return round(time.perf_counter() - t0, 2)


class HostSpeed:
    """``{"add_loop_s": [...], "load_average_1min": [...]}``, one entry each time
    :meth:`sample` is called (a bench calls it before its runs and after them)."""

    def __init__(self):
        self.doc: dict = {"add_loop_s": [], "load_average_1min": []}

    def sample(self) -> dict:
        self.doc["add_loop_s"].append(add_loop_s())
        self.doc["load_average_1min"].append(round(os.getloadavg()[0], 2))
        return self.doc
