"""``main()`` of every node: init, spin on an EventsExecutor, shut down cleanly.

EventsExecutor: an inter-process hop costs less with it than with the
SingleThreadedExecutor (the runs: docs/results/history.md).

Stopping: SIGINT and SIGTERM only set a flag (rclpy's own signal handlers are not
installed: they shut the context down from another thread, in the middle of
``EventsExecutor.spin_once``, which then died with ``RuntimeError: Unable to
convert call argument '0'``); the loop sees the flag within one spin (<= 0.1 s) and
tears down in order. A stop signal at any moment (during ``rclpy.init``, the
nodes' construction or the spin) ends the node with exit status 0 and no
traceback. Before run_nodes (the node's imports) SIGTERM's default action ends
the process silently (exit -15); a SIGINT then is held when bring-up started the
process (``processes.stop_signals_held``) and delivered here.

Exit status: 0 finished or stopped on purpose; 2 a configuration error at
start-up (one line on stderr: ``<node>: error: <why>``); 1 any other error at
start-up (its traceback, then that one line last).
"""
from __future__ import annotations

import faulthandler
import math
import re
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from sea_control import heap
from sea_control.nodes import intra, lifecycle, stamps, wire
from sea_control.processes import (STOP_SIGNALS, die_with_parent, discovery_profile,
                                   ignores_local_endpoints, in_background,
                                   middleware_above_executor,
                                   realtime_from_env, slice_from_env)

__all__ = ["make_executor", "run_node", "run_nodes", "start_nodes", "StartFailed",
           "stop_signal", "startup_failure", "node_label", "CONFIG_ERROR_EXIT"]

CONFIG_ERROR_EXIT = 2

# errors of a node's start-up that mean "bad configuration", not a bug
_CONFIG_ERRORS = (ValueError, KeyError, ParameterException)

_stop_signal: int | None = None
_failure_line = ""


def stop_signal() -> int | None:
    """The stop signal (SIGINT/SIGTERM) the last ``run_nodes`` received, else None."""
    return _stop_signal


def startup_failure() -> str:
    """The one line the last ``run_nodes`` printed when a node failed to start."""
    return _failure_line


def _on_stop(signum, _frame) -> None:
    global _stop_signal
    if _stop_signal is None:
        _stop_signal = signum


def make_executor(kind: str = "events"):
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    raise ValueError(f"unknown executor {kind!r}: events, single")


def node_label(make) -> str:
    """What a start-up error calls the node: ``make.node_name``, else the class
    name without "Node" in snake case (ControllerNode -> controller)."""
    name = getattr(make, "node_name", None)
    if name:
        return str(name)
    cls = getattr(make, "__name__", "") or type(make).__name__
    cls = re.sub(r"Node$", "", cls) or "node"
    return re.sub(r"(?<!^)(?=[A-Z])", "_", cls).lower() if cls != "<lambda>" else "node"


def _one_line(err: BaseException) -> str:
    text = str(err) if not isinstance(err, KeyError) or not err.args else \
        f"missing key {err.args[0]!r}"
    return " ".join(text.split()) or type(err).__name__


def _startup_failed(label: str, err: BaseException, config: bool) -> int:
    global _failure_line
    if config:
        _failure_line = f"{label}: error: {_one_line(err)}"
    else:
        traceback.print_exception(err)
        _failure_line = f"{label}: error: {type(err).__name__}: {_one_line(err)}"
    print(_failure_line, file=sys.stderr, flush=True)
    return CONFIG_ERROR_EXIT if config else 1


def _quietly(fn) -> None:
    try:
        fn()
    except Exception:  # noqa: BLE001 - cleaning up after a failure or a stop
        pass


class StartFailed(Exception):
    """A node of ``start_nodes`` did not start: ``index`` of its factory, ``cause``
    what its construction, configure or activate raised (a stop's
    KeyboardInterrupt included)."""

    def __init__(self, index: int, cause: BaseException):
        super().__init__(f"node {index}: {cause!r}")
        self.index, self.cause = index, cause


def start_nodes(factories, stopped=lambda: False) -> list:
    """The nodes of ``factories``, made in order. A node that starts itself
    (``ManagedNode.start``: autostart) is configured as it is made and activated,
    in the same order, only once every node exists: a driver's blocking
    configure (a CiA 402 bring-up) never runs while another node of the process
    is already active, and the executor spins right after the last activate.

    ``stopped()`` true (a stop signal): no further node is made or activated.
    Raises ``StartFailed`` once every node made so far is closed (an active
    driver's stop: zero torque, the drive disabled) and destroyed."""
    nodes, activating = [], None
    try:
        with lifecycle.activation_deferred() as waiting:
            for make in factories:
                if stopped():
                    break
                nodes.append(make())
        for activating in waiting:
            if stopped():
                break
            activating.start_activate()
    except BaseException as err:  # noqa: BLE001 - the caller reports it, or a stop
        # the factory whose node failed: the one being made, or the one activating
        index = next((i for i, n in enumerate(nodes) if n is activating), len(nodes))
        _close(nodes, quietly=True)
        for n in nodes:
            _quietly(n.destroy_node)
        raise StartFailed(index, err) from err
    return nodes


def run_nodes(factories, args=None, executor: str = "events", until=None,
              local_delivery: bool = False) -> int:
    """Create the nodes, spin until stopped (or until ``until(nodes)`` is true), destroy.

    ``local_delivery``: the process's own DDS endpoints unmatched
    (``processes.discovery_profile``), for a process of several nodes that hand their
    control messages to each other (``intra``, when on): what it publishes on DDS
    for a subscriber outside does not come back to its own readers.

    SIGINT and SIGTERM stop it cleanly (``stop_signal()`` tells which came).
    Returns 0; 2 when a node's construction refused its configuration (ValueError,
    KeyError, rclpy ParameterException; one line names the node and the cause) or
    rclpy.init refused the arguments; 1 for any other start-up error.
    """
    global _stop_signal, _failure_line
    _stop_signal, _failure_line = None, ""
    factories = list(factories)
    # where a hung node is: SIGABRT (bringup's last resort) or `kill -USR1 <pid>`
    # print every thread's Python stack
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = {}
    if main_thread:
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, _on_stop)
        # SIGINT held by bring-up while this process started: delivered now, to _on_stop
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        # started by bring-up: stopped (SIGTERM, to _on_stop) when bring-up dies
        die_with_parent()
    try:
        return _run(factories, args, executor, until, local_delivery)
    finally:
        # give back handlers a caller installed (bringup --composed); a node
        # process keeps _on_stop, so a late second Ctrl-C prints nothing
        for sig, handler in previous.items():
            if callable(handler) and handler is not signal.default_int_handler:
                signal.signal(sig, handler)


def _run(factories, args, executor, until, local_delivery=False) -> int:
    labels = [node_label(f) for f in factories]
    if _stop_signal is not None:
        return 0
    # before the nodes exist, innermost first: the timing loop's callback counter (so
    # the tracer still reads what the raw decoder leaves on its callback), the
    # tracing mode (SEA_TRACE_DIR), local delivery between this process's nodes
    # (SEA_INTRA; inside the tracer's publish stamps, outside the encoding, so it
    # hands over the typed object), then serialised messages (SEA_WIRE=raw; outside
    # the tracer's stamps, so they time its encoding)
    _count_callbacks()
    # before rclpy.init: the middleware's threads, created there, inherit it
    if (why := slice_from_env()) is not None:
        print(f"{','.join(labels)}: warning: {why}", file=sys.stderr, flush=True)
    # a process of a controller alone starts off the loop's cores, its middleware's
    # threads (created from here on) with it: its scheduling is the controller's
    # (below). Alone: two nodes could each want another (one drives, one stands by)
    deferred = len(factories) == 1 and getattr(factories[0], "realtime_once_driving", False)
    if deferred:
        in_background()
    # before rclpy.init: the participant announces itself every 0.1 s, so a node
    # that joins the running graph (a restart, an intruder) is matched within
    # tenths of a second, not Fast DDS's 3 s (processes.discovery_profile)
    try:
        delivering = intra.mode() == "on"
    except ValueError as err:
        return _startup_failed(",".join(labels), err, config=True)
    profile = discovery_profile(local_delivery=local_delivery and delivering)
    unmatched = ignores_local_endpoints(profile)
    if unmatched and not delivering and len(factories) > 1:
        return _startup_failed(",".join(labels), ValueError(
            f"{intra.INTRA_ENV}=off with the Fast DDS profile {profile}, which ignores "
            "local endpoints: the nodes of this process would not hear each other"),
            config=True)
    tracer = stamps.install()
    try:
        local = intra.install(local_matched=not unmatched)
        wire.install()
    except ValueError as err:
        return _startup_failed(",".join(labels), err, config=True)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as err:  # noqa: BLE001 - bad --ros-args, params file
        if _stop_signal is not None:
            return 0
        return _startup_failed(",".join(labels), err, config=True)
    try:
        nodes = start_nodes(factories, stopped=lambda: _stop_signal is not None)
    except StartFailed as failed:
        rclpy.try_shutdown()
        err = failed.cause
        if _stop_signal is not None or isinstance(err, KeyboardInterrupt):
            return 0
        if not isinstance(err, Exception):
            raise err from None
        return _startup_failed(labels[failed.index], err, isinstance(err, _CONFIG_ERRORS))
    ex = make_executor(executor)
    for n in nodes:
        ex.add_node(n)
    # start-up's heap frozen (sea_control.heap): no collection in the loop walks it
    heap.settle()
    # the nodes exist, their imports and configure done: the real-time scheduling this
    # process was asked for ($SEA_RT_PRIORITY, $SEA_RT_CPUS), then the middleware's
    # threads above the executor's (bringup --rt may have set this one's already).
    # A process of a controller alone leaves it to the controller: taken once it
    # drives (ControllerNode), so a controller that never drives (a second one
    # standing by) and its start (its discovery work, in threads above its executor)
    # stay off the loop's cores meanwhile
    if deferred:
        nodes[0].scheduling_owned = True
    else:
        if (why := realtime_from_env()) is not None:
            print(f"{','.join(labels)}: warning: {why}", file=sys.stderr, flush=True)
        middleware_above_executor()
    # Nodes with a real-time tick (the plant) expose next_deadline()/on_deadline():
    # this loop is their absolute-deadline timing loop.
    timed = [n for n in nodes if hasattr(n, "next_deadline")]
    quiet = _Quiet(local if timed and tracer is None else None, nodes)
    try:
        while _stop_signal is None:
            if quiet.turn(ex, timed):
                # the end of the run and a shut-down context are looked for at
                # housekeeping (every HOUSEKEEPING_S), not at every 1 kHz tick
                if quiet.housekept and (not rclpy.ok() or (until is not None and until(nodes))):
                    break
                continue
            if not rclpy.ok():
                break
            # messages between this process's nodes first (intra: FIFO, what their
            # callbacks publish included, bounded), then DDS
            if local is not None:
                local.deliver(before_each=None if tracer is None else tracer.loop_free)
            timeout, due = 0.1, math.inf
            if timed:
                due = min(n.next_deadline() for n in timed)
                timeout = min(timeout, max(0.0, due - time.monotonic()))
            if local is not None and local.pending:
                timeout = 0.0   # the bound cut a chain short: on at once
            # spin_once with a timeout: the EventsExecutor's blocking spin has been
            # seen to ignore SIGTERM; a stop signal is seen within it.
            if tracer is None:
                count = _callbacks_run
                ex.spin_once(timeout_sec=timeout)
                # a tick is due: what is here goes first. A spin that ran nothing found
                # the queue empty (it waited out its timeout), so no drain: an empty
                # spin_once costs more than the rest of the turn
                if time.monotonic() >= due and _callbacks_run != count:
                    _drain(ex)
                    if local is not None:   # and what that (or the bound) left queued
                        local.deliver()
                for n in timed:
                    n.on_deadline()
            else:
                _traced_turn(tracer, ex, timeout, timed, due, local)
            if until is not None and until(nodes):
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # the EventsExecutor's "Unable to convert call argument" when the context
        # was shut down under it: a stop; anything else stays visible
        if _stop_signal is None and rclpy.ok():
            raise
    finally:
        _teardown(nodes, ex)
        if tracer is not None:
            tracer.save(tracer.folder, "+".join(labels))
        if local is not None:
            intra.save_stats()
    return 0


# -- a process whose loop needs no DDS: spin for the rest at a slower rate ----------
# spin_once costs tens of microseconds even when nothing is ready, and the loop makes
# at least two per period (wait, then drain). When every subscription of this
# process's nodes is a control input whose publisher is in this process (local
# delivery: the robot layout, composed), the period needs no DDS: the loop sleeps to
# the tick, ticks, delivers, and every HOUSEKEEPING_S spins for what DDS still carries
# (timers, parameter and lifecycle services, diagnostics, an outside publisher
# appearing). The spin comes after the tick, and not while the next tick is already
# due: a process that was not scheduled for a while ticks first, so a timer judging
# an input's age (the controller's state watch) sees this tick's input, not the gap
# the whole process slept through.
HOUSEKEEPING_S = 0.01
HOUSEKEEPING_SPINS = 4   # events per housekeeping at most (spin_once runs one)
HOUSEKEEPING_LATE_S = 0.1   # a process behind for this long spins all the same


class _Quiet:
    """The loop's quiet turns: only with local delivery, a real-time tick and no
    tracing. ``turn`` runs one and returns True, or returns False: a plain turn is due
    (something of the process comes over DDS)."""

    def __init__(self, local, nodes):
        self.local, self.nodes = local, nodes
        self.dds_inputs = True
        self.next_look = 0.0
        self.housekept = False   # the last quiet turn spun for DDS

    def turn(self, ex, timed) -> bool:
        local = self.local
        if local is None:
            return False
        if self.dds_inputs:
            now = time.monotonic()
            if now >= self.next_look:
                self.next_look = now + HOUSEKEEPING_S
                self.dds_inputs = local.dds_inputs(self.nodes)
            return False
        self.housekept = False
        local.deliver()
        if local.pending:
            return True   # the bound cut a chain short (lockstep): on at once
        due = min(n.next_deadline() for n in timed)
        wait = min(due, self.next_look) - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        if time.monotonic() >= due:
            for n in timed:
                n.on_deadline()
            local.deliver()
        now = time.monotonic()
        # not while a tick is due (the process fell behind): that tick first, unless
        # housekeeping has waited HOUSEKEEPING_LATE_S for it
        behind = now >= min(n.next_deadline() for n in timed)
        if now >= self.next_look and (not behind or
                                      now >= self.next_look + HOUSEKEEPING_LATE_S):
            self.housekept = True
            self.next_look = now + HOUSEKEEPING_S
            for _ in range(HOUSEKEEPING_SPINS):
                count = _callbacks_run
                ex.spin_once(timeout_sec=0.0)
                local.deliver()
                if _callbacks_run == count:
                    break   # nothing was ready (an empty spin_once costs tens of us)
                if time.monotonic() >= min(n.next_deadline() for n in timed):
                    break   # a tick came due meanwhile: it goes first
            self.dds_inputs = local.dds_inputs(self.nodes)
        return True


def _traced_turn(tracer, ex, timeout, timed, due, local=None) -> None:
    """One turn of the loop with the tracing mode's stamps: when the loop was free,
    and each real-time tick that published (a tick of the plant)."""
    tracer.loop_free()
    ex.spin_once(timeout_sec=timeout)
    if time.monotonic() >= due:
        _drain(ex, tracer.loop_free)
        if local is not None:
            local.deliver(before_each=tracer.loop_free)
    for n in timed:
        tracer.loop_free()
        entry, before = time.monotonic_ns(), len(tracer.pubs)
        n.on_deadline()
        if len(tracer.pubs) > before:
            tracer.tick(n.get_name(), tracer.pubs[-1][2], entry)


# -- the timing loop's order: every message already here before the next tick ------
# A process that holds a real-time tick (plant or driver) and the nodes answering it
# (composed, the robot layout) must run the answers to tick k before tick k + 1.
# spin_once runs at most one event, and a tick makes several (state to controller
# and DOB, their command and estimate): one event per tick, as the loop had it, let
# the queue grow as soon as the process fell behind once, until the watchdog stopped
# the run (robot layout at SCHED_FIFO beside two busy processes, docs/real-time.md).
# Only once a tick is due: lockstep has no deadline (its messages drive it), and
# a drain there would only add an empty spin per message.
DRAIN_LIMIT = 32  # events per turn at most: a flood cannot hold the tick back for long

_callbacks_run = 0


def _counted(callback):
    def counted(*args):
        global _callbacks_run
        _callbacks_run += 1
        return callback(*args)
    counted.__wrapped__ = callback  # rclpy reads the signature (message_info or not)
    return counted


def _count_callbacks() -> None:
    """Count every subscription, timer and service callback of this process
    (``_callbacks_run``): the only way to tell that ``spin_once(0)`` found nothing
    ready, which rclpy does not say. Installed once per process, before the nodes
    exist (their parameter services included)."""
    from rclpy.node import Node
    if getattr(Node.create_subscription, "counts_callbacks", False):
        return
    create_subscription, create_timer, create_service = \
        Node.create_subscription, Node.create_timer, Node.create_service

    def subscription(self, msg_type, topic, callback, qos_profile, **kw):
        return create_subscription(self, msg_type, topic, _counted(callback), qos_profile, **kw)

    def timer(self, timer_period_sec, callback, *args, **kw):
        return create_timer(self, timer_period_sec, _counted(callback), *args, **kw)

    def service(self, srv_type, srv_name, callback, *args, **kw):
        return create_service(self, srv_type, srv_name, _counted(callback), *args, **kw)
    subscription.counts_callbacks = True
    Node.create_subscription, Node.create_timer, Node.create_service = \
        subscription, timer, service


def _drain(ex, before_each=None) -> int:
    """Run the messages that are ready now, up to DRAIN_LIMIT; how many ran."""
    for n in range(DRAIN_LIMIT):
        if before_each is not None:
            before_each()
        count = _callbacks_run
        ex.spin_once(timeout_sec=0.0)
        if _callbacks_run == count:
            return n
    return DRAIN_LIMIT


TEARDOWN_LIMIT_S = 5


def _teardown(nodes, ex) -> None:
    """Close the nodes, shut the executor down, destroy the nodes, shut rclpy down.

    The executor goes first, while every entity is still alive. Even so, teardown
    can hang inside rclpy's C code (the EventsExecutor's shutdown, or destroy_node)
    with the GIL held, where no Python thread can end it. The watchdog is therefore the C level's: after
    TEARDOWN_LIMIT_S faulthandler prints every thread's stack, and a second later
    SIGALRM ends the process (``processes.TEARDOWN_HUNG_RETURNCODE``). The run's
    work is done and saved by then.
    """
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT_S)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(TEARDOWN_LIMIT_S + 1)
    _close(nodes)
    ex.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    signal.alarm(0)
    faulthandler.cancel_dump_traceback_later()


def _close(nodes, quietly: bool = False) -> None:
    """Each node's ``close`` where it has one (a driver's stop, the plant's result)."""
    for n in nodes:
        close = getattr(n, "close", None)
        if close is None:
            continue
        if quietly:
            _quietly(close)
        else:
            close()


def run_node(cls, args=None) -> int:
    return run_nodes([cls], args)
