"""The cyclic garbage collector and a 1 kHz loop.

A node process, once started, holds some 80 to 100 thousand objects the collector
tracks (rclpy, numpy, scipy, cantools' database, the laws' matrices), and its loop
frees none of them. The loop itself allocates little that survives, so a full
collection during a run is rare (none came in the fault bench's runs). When one
comes, it walks every one of those objects in the loop's thread: about 60 ms on the
project's 2-core VM, sixty periods at 1 kHz.

``settle()``, once start-up is done and before the loop runs at real-time priority:
``gc.freeze()`` moves every object tracked so far to the permanent generation, which
no later collection walks. Collection stays on: what the run allocates and leaves in
cycles is still found, in walks of the run's own objects only. No collection at
freeze time (it would walk the whole start-up heap once, on every start and restart):
start-up's few garbage cycles stay frozen, a bounded amount of memory.

Plain Python (no rclpy): the node runner and the simulated CAN devices call it.
"""
from __future__ import annotations

import gc

__all__ = ["settle"]


def settle() -> int:
    """Freeze what the collector tracks now (``gc.freeze``): later collections walk
    only what is allocated after this call. Returns ``gc.get_freeze_count()``."""
    gc.freeze()
    return gc.get_freeze_count()
