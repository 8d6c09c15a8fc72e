"""Each run of the fault bench (a baseline, a case) in a process of its own.

Why: the bench's monitor node (``monitor``) is a DDS participant in the process that
runs the case, and Fast DDS can deadlock that process while it destroys an entity
(eProsima/Fast-DDS#6502, open: the destroying thread waits for the participant's
event thread, which waits for the discovery lock); nothing in the process can end
it, not even a Python signal handler. So:

* the run's process is forked from a server that has imported the bench once
  (multiprocessing's ``forkserver``: no DDS participant exists there, so a fork is
  safe, and a run starts in milliseconds, not the seconds of a fresh interpreter);
* it sends its result before it tears anything down (the monitor only stops
  spinning: ``Monitor.destroy_on_close``), then destroys its monitors, which
  removes their shared-memory segments from /dev/shm, within ``TEARDOWN_LIMIT_S``
  (past it, faulthandler ends the process: the result is out already), and ends
  with ``os._exit``; a teardown is not where a result can be lost;
* it ends itself after ``limit_s`` with every thread's stack on stderr
  (``bounded``), and the bench kills it ``ANSWER_GRACE_S`` later if it is still
  there; the case counts as a bench error and the bench goes on with the next one.
  Its node processes end with it (``SEA_PARENT_PID``: ``processes.popen``).
"""
from __future__ import annotations

import contextlib
import faulthandler
import multiprocessing
import os
import signal
import sys
import traceback

__all__ = ["CASE_LIMIT_S", "ANSWER_GRACE_S", "TEARDOWN_LIMIT_S", "bounded", "call",
           "RunFailed"]

# the longest a case (or a baseline) may take: a case bounds its own waits (arming,
# the run, the stop) to about a minute; what it cannot bound is a hang inside the
# middleware's C code [s]
CASE_LIMIT_S = 300.0
ANSWER_GRACE_S = 15.0   # after its limit, how long the bench waits before killing it [s]
TEARDOWN_LIMIT_S = 10.0   # the monitors' destruction, once the result is out [s]

# imported once by the server every run's process is forked from
PRELOAD = ["sea_sim.bench.chaos.runner", "sea_sim.bench.chaos.monitor", "rclpy"]


class RunFailed(RuntimeError):
    """The run's process raised, ended without a result, or did not answer in time."""


@contextlib.contextmanager
def bounded(limit_s: float = CASE_LIMIT_S):
    """Past ``limit_s`` the process prints every thread's stack to stderr and exits 1
    (``faulthandler``: its own thread, which runs while the main one is stuck in C
    with the interpreter lock held)."""
    faulthandler.dump_traceback_later(limit_s, exit=True, file=sys.stderr)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


_CONTEXT = None


def _context():
    global _CONTEXT
    if _CONTEXT is None:
        _CONTEXT = multiprocessing.get_context("forkserver")
        _CONTEXT.set_forkserver_preload(PRELOAD)
    return _CONTEXT


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def _child(conn, rt: bool, limit_s: float, job, args) -> None:
    signal.signal(signal.SIGTERM, _interrupt)
    from sea_sim.bench.chaos import processes
    from sea_sim.bench.chaos.monitor import Monitor
    Monitor.destroy_on_close = False   # destroyed once the result is out (below)
    if rt:
        processes.use_rt()
    try:
        with bounded(limit_s):
            out = ("ok", job(*args))
    except BaseException as err:  # noqa: BLE001 - the bench reports it, one case only
        if not isinstance(err, KeyboardInterrupt):
            traceback.print_exc(file=sys.stderr)
        processes.stop_all()
        out = ("error", f"{type(err).__name__}: {err}")
    try:
        conn.send(out)
        conn.close()
        with bounded(TEARDOWN_LIMIT_S):
            while Monitor.deferred:
                Monitor.deferred.pop().destroy()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def call(job, *args, rt: bool = False, limit_s: float = CASE_LIMIT_S):
    """``job(*args)`` (a module-level function, picklable arguments and result) in a
    process of its own; its result, or ``RunFailed`` saying why there is none.
    ``rt``: the process plans --rt for the processes it starts (``processes.use_rt``).
    An interrupt (SIGINT, SIGTERM) of the bench stops the run's process and its
    node processes before it propagates."""
    ctx = _context()
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, rt, limit_s, job, args), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(limit_s + ANSWER_GRACE_S):
            raise RunFailed(f"no answer within {limit_s + ANSWER_GRACE_S:.0f} s "
                            "(its stacks are on stderr): killed")
        try:
            status, value = parent.recv()
        except EOFError:
            proc.join(5.0)
            raise RunFailed(f"its process ended ({proc.exitcode}) without a result "
                            "(its stacks are on stderr)") from None
        if status != "ok":
            raise RunFailed(value)
        return value
    except KeyboardInterrupt:
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGTERM)
            proc.join(10.0)
        raise
    finally:
        parent.close()
        proc.join(ANSWER_GRACE_S)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
