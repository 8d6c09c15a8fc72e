"""clock_jump's step of the system clock: CLOCK_REALTIME moved for a block and put
back after it, whatever ends the block (an error, Ctrl-C, the bench's SIGTERM).

It moves the host's clock under every process on it, not only the run's (another
test run, a build deciding on file times, a timing run elsewhere): the fault is
opt-in (``Fault.opt_in``), and needs root (CAP_SYS_TIME). A SIGKILL of the bench
inside the block leaves the clock moved: ``date -s`` or the NTP daemon then.
"""
from __future__ import annotations

import contextlib
import signal
import time

__all__ = ["clock_stepped"]


@contextlib.contextmanager
def clock_stepped(offset_s: float, gettime=time.clock_gettime, settime=time.clock_settime):
    """CLOCK_REALTIME ``offset_s`` [s] ahead (behind: negative) inside the block.

    Put back from the monotonic clock and the offset the two had before the step,
    so the time that passed inside the block is kept; SIGINT and SIGTERM are held
    off while it is put back. ``gettime`` / ``settime``: ``time.clock_gettime`` /
    ``time.clock_settime`` (a test passes its own clocks). PermissionError without
    CAP_SYS_TIME, before anything moved."""
    real, mono = time.CLOCK_REALTIME, time.CLOCK_MONOTONIC
    offset = gettime(real) - gettime(mono)
    settime(real, gettime(real) + offset_s)
    try:
        yield
    finally:
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            settime(real, gettime(mono) + offset)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
