"""Stopping the node processes we start (bring-up, benchmarks, tests)."""
from __future__ import annotations

import signal
import subprocess

__all__ = ["stop_processes", "TEARDOWN_HUNG_RETURNCODE"]

# how a node process ends whose rclpy teardown hung: its watchdog's SIGALRM
# (sea_control.nodes.runner); the run's work was done and saved before
TEARDOWN_HUNG_RETURNCODE = -signal.SIGALRM


def stop_processes(procs, grace_s: float = 10.0) -> list:
    """SIGINT to every live process, then wait for each; one still alive after
    ``grace_s`` gets SIGABRT (a node's faulthandler prints where it hung), then
    SIGKILL. Returns the processes that had to be forced."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    forced = []
    for p in procs:
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            forced.append(p)
            p.send_signal(signal.SIGABRT)
            try:
                p.wait(timeout=2)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return forced
