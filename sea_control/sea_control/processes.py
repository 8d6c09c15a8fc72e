"""The node processes we start (bring-up, benchmarks, tests): their limits, their
start with the stop signals held, their real-time scheduling, their stop.

Plain Python (no rclpy): the plant node may import ``check_duration`` from here.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess

__all__ = ["stop_processes", "TEARDOWN_HUNG_RETURNCODE", "STOP_SIGNALS",
           "check_duration", "max_duration_s", "MAX_DURATION_S", "MIN_PERIODS",
           "PLANT_BYTES_PER_SAMPLE", "stop_signals_held", "set_realtime",
           "middleware_above_executor"]

# how a node process ends whose rclpy teardown hung: its watchdog's SIGALRM
# (sea_control.nodes.runner); the run's work was done and saved before
TEARDOWN_HUNG_RETURNCODE = -signal.SIGALRM

# the signals that stop a node or bring-up on purpose (Ctrl-C, kill, systemd)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

# -- how long a run may be ----------------------------------------------------------
MIN_PERIODS = 10          # shorter than this is no run (the plant needs samples to index)
MAX_DURATION_S = 3600.0   # documented cap: one hour (3.6 M samples at 1 kHz)
# what the plant preallocates per sample (plant_node: 4 x float64 trajectory,
# float64 latency, float64 publish time, 2 x bool), rounded up for the recorder
# and Python's overhead
PLANT_BYTES_PER_SAMPLE = 64
_MEMORY_SHARE = 0.25      # of MemAvailable the plant's arrays may take


def _mem_available_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def max_duration_s(sample_time_s: float) -> float:
    """The longest run [s]: ``MAX_DURATION_S``, less when the plant's per-sample
    arrays would not fit in a quarter of the available memory."""
    mem = _mem_available_bytes()
    if mem is None:
        return MAX_DURATION_S
    return min(MAX_DURATION_S, _MEMORY_SHARE * mem / PLANT_BYTES_PER_SAMPLE * sample_time_s)


def check_duration(duration_s, sample_time_s: float, name: str = "duration_s") -> int:
    """Raise ValueError (the message names ``name``) unless ``duration_s`` is a
    finite run of at least ``MIN_PERIODS`` sample periods and at most
    ``max_duration_s(sample_time_s)``; returns the number of samples."""
    try:
        d = float(duration_s)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of seconds, got {duration_s!r}") from None
    if not math.isfinite(d) or d <= 0.0:
        raise ValueError(f"{name} must be > 0 s, got {duration_s!r}")
    if d < MIN_PERIODS * sample_time_s * (1 - 1e-9):
        raise ValueError(f"{name} {d:g} s is shorter than {MIN_PERIODS} sample periods "
                         f"({MIN_PERIODS * sample_time_s:g} s)")
    limit = max_duration_s(sample_time_s)
    if d > limit:
        why = "the cap" if limit >= MAX_DURATION_S else \
            f"what the plant's {PLANT_BYTES_PER_SAMPLE} B/sample arrays fit in memory"
        raise ValueError(f"{name} {d:g} s is longer than {limit:g} s ({why})")
    return int(round(d / sample_time_s))


# -- start ----------------------------------------------------------------------------
@contextlib.contextmanager
def stop_signals_held(signals=(signal.SIGINT,)):
    """Block ``signals`` (SIGINT) in this thread while children are started inside it.

    A child inherits the blocked mask across exec: a SIGINT sent while it is still
    importing (Python's default handler would print a KeyboardInterrupt traceback)
    stays pending until ``sea_control.nodes.runner`` has installed its handlers and
    unblocks it, then stops the node cleanly. (SIGTERM needs no holding: until the
    runner's handler is installed its default action ends the process silently.)
    Signals sent to this process meanwhile are delivered when the block ends.
    Only for children that unblock them (those whose main is runner.run_nodes).
    """
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def set_realtime(pid: int, priority: int | None = None, cpus=None) -> None:
    """SCHED_FIFO at ``priority`` and/or CPU affinity ``cpus`` for every thread of
    ``pid`` (0: this process); threads it creates later inherit both.
    Raises OSError (PermissionError when not permitted)."""
    pid = pid or os.getpid()
    for tid in _threads(pid):
        try:
            if priority is not None:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            if cpus is not None:
                os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # a thread that ended meanwhile
            if tid == pid:
                raise


def middleware_above_executor() -> int | None:
    """In a process whose main thread (the executor) runs SCHED_FIFO at p, put every
    other thread (the middleware's: Fast DDS receive, event and watchdog threads)
    at p + 1; returns p + 1, or None when the process is not real time.

    At one priority on one core, SCHED_FIFO never preempts: a message from another
    process waited until the executor thread blocked, and a process that had fallen
    behind (so never blocked) stopped hearing the reference for seconds
    (docs/real-time.md). The middleware's threads do little and must not wait."""
    pid = os.getpid()
    try:
        if os.sched_getscheduler(pid) != os.SCHED_FIFO:
            return None
        above = min(os.sched_getparam(pid).sched_priority + 1,
                    os.sched_get_priority_max(os.SCHED_FIFO))
    except OSError:
        return None
    for tid in _threads(pid):
        if tid != pid:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(above))
            except OSError:  # ended meanwhile, or not permitted: it stays as it was
                pass
    return above


# -- stop ----------------------------------------------------------------------------
def stop_processes(procs, grace_s: float = 10.0, sig: int = signal.SIGINT) -> list:
    """``sig`` (SIGINT) to every live process, then wait for each; one still alive
    after ``grace_s`` gets SIGABRT (a node's faulthandler prints where it hung), then
    SIGKILL. Returns the processes that had to be forced.

    bringup sends SIGTERM: a node still importing ends at once and silently (exit
    -15), a running one stops cleanly (exit 0) like on SIGINT."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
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
