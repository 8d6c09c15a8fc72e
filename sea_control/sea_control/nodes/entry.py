"""The console scripts' entry points (``ros2 run sea_control controller``...).

A node's module imports rclpy, numpy, scipy.linalg, scipy.sparse and osqp (not
scipy.signal, which brings scipy.stats and scipy.optimize: ``sea_control.lti_convert``):
under a second, more on a busy host.
A Ctrl-C during that time would end the process with a KeyboardInterrupt
traceback; here it ends it quietly with exit status 0, as a stop signal does at
any later moment (``sea_control.nodes.runner``). This module imports nothing
heavy so that the handler is in place before the node's imports start, and so that
``OPENBLAS_NUM_THREADS`` (one thread, unless set) is in place before numpy loads.
"""
from __future__ import annotations

import importlib
import os
import sys

# numpy's OpenBLAS on one thread unless the user chose otherwise: the matrices of a
# node are tiny, and OpenBLAS's extra threads (one per core) only spin beside the
# 1 kHz loop. Set before the node's imports load numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["run_main"]


def run_main(module: str) -> int:
    """Import ``module`` and return its ``main()``; a Ctrl-C during the import exits 0."""
    try:
        main = importlib.import_module(module).main
    except KeyboardInterrupt:
        print(f"{module.rsplit('.', 1)[-1]}: stopped (SIGINT) while starting", file=sys.stderr)
        return 0
    return main()


def controller() -> int:
    return run_main("sea_control.nodes.controller_node")


def dob() -> int:
    return run_main("sea_control.nodes.dob_node")


def can_driver() -> int:
    return run_main("sea_control.nodes.can_driver_node")


def reference() -> int:
    return run_main("sea_control.nodes.reference_node")


def recorder() -> int:
    return run_main("sea_control.nodes.recorder_node")


def group() -> int:
    return run_main("sea_control.nodes.group")
