"""``main()`` of every node: init, spin on an EventsExecutor, shut down cleanly.

EventsExecutor: on this 2-core VM one inter-process hop costs ~0.3 ms with it
against ~0.4 ms with the SingleThreadedExecutor (issue #3 measurements).
"""
from __future__ import annotations

import faulthandler
import signal
import sys
import time

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

__all__ = ["make_executor", "run_node", "run_nodes"]


def make_executor(kind: str = "events"):
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    raise ValueError(f"unknown executor {kind!r}: events, single")


def run_nodes(factories, args=None, executor: str = "events", until=None) -> int:
    """Create the nodes, spin until shutdown (or until ``until(nodes)`` is true), destroy.

    SIGTERM is turned into a clean shutdown like SIGINT. Returns 0, or 1 when a
    node raised during construction (a bad start-up parameter: the message says why).
    """
    # where a hung node is: SIGABRT (bringup's last resort) or `kill -USR1 <pid>`
    # print every thread's Python stack
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    nodes = []
    try:
        for make in factories:
            nodes.append(make())
    except (ValueError, KeyError, ParameterException) as err:
        print(f"error: {err}", file=sys.stderr)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
        return 1
    ex = make_executor(executor)
    for n in nodes:
        ex.add_node(n)
    # Nodes with a real-time tick (the plant) expose next_deadline()/on_deadline():
    # this loop is their absolute-deadline timing loop.
    timed = [n for n in nodes if hasattr(n, "next_deadline")]
    try:
        while rclpy.ok():
            timeout = 0.1
            if timed:
                due = min(n.next_deadline() for n in timed)
                timeout = min(timeout, max(0.0, due - time.monotonic()))
            # spin_once with a timeout: the EventsExecutor's blocking spin has been
            # seen to ignore SIGTERM (issue #3).
            ex.spin_once(timeout_sec=timeout)
            for n in timed:
                n.on_deadline()
            if until is not None and until(nodes):
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _teardown(nodes, ex)
    return 0


TEARDOWN_LIMIT_S = 5


def _teardown(nodes, ex) -> None:
    """Close the nodes, shut the executor down, destroy the nodes, shut rclpy down.

    The executor goes first, while every entity is still alive. Even so, teardown
    was seen to hang (3 times in ~2400 node exits here) inside rclpy's C code
    (the EventsExecutor's shutdown, or destroy_node) with the GIL held, so no
    Python thread could end it. The watchdog is therefore the C level's: after
    TEARDOWN_LIMIT_S faulthandler prints every thread's stack, and a second later
    SIGALRM ends the process (``processes.TEARDOWN_HUNG_RETURNCODE``). The run's
    work is done and saved by then.
    """
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT_S)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(TEARDOWN_LIMIT_S + 1)
    for n in nodes:
        close = getattr(n, "close", None)
        if close is not None:
            close()
    ex.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    signal.alarm(0)
    faulthandler.cancel_dump_traceback_later()


def run_node(cls, args=None) -> int:
    return run_nodes([cls], args)
