"""A node's parameter services, answered off its executor thread.

rclpy answers ``SetParameters`` inside the service callback, on the thread that
spins the node; the EventsExecutor runs no coroutine service callback and no
guard condition, so an answer cannot be deferred there. A check that takes
milliseconds (the controller's stability gate) would then hold up the 1 kHz
loop for as long. ``OffLoopParameters`` serves the node's six parameter services
(the names and types of rclpy's ``ParameterService``: ``ros2 param`` and
parameter clients see no difference) from a hidden helper node in the same
context, spun on a thread of its own. For a set request it first calls
``prepare(groups)`` there: the node computes the costly, pure part of its check
ahead (the gate's verdicts, which ``sea_control.analysis.stability`` caches, and
the laws the change would build). Then the request itself, as rclpy would run
it (``ParameterService``'s callbacks: the node's ``on_set`` callbacks, the
parameters set), is handed to the node's executor thread, which takes it
``HANDOFF_S`` later (a steady timer on the node, armed for the request: no
callback while none is waiting); the helper answers once it has run. Every change of
the node and of its parameters thus still happens on the executor thread,
between two of its callbacks; what the executor thread spends on a change is
what ``prepare`` could not do ahead (validating the parameters, the take-over
of the laws).

The helper thread, while it prepares:

* runs below the executor thread: SCHED_FIFO 1 when the executor thread runs
  SCHED_FIFO (above every normal task, so it is not preempted while it holds the
  interpreter lock the loop is waiting for; below every real-time thread of the
  stack), else as a normal thread;
* sets the interpreter's switch interval to ``PREPARE_SWITCH_S``: a thread that
  waits for the interpreter lock gets it within about that, not within
  CPython's default 5 ms, unless a C call holds it longer (numpy's eigenvalue
  calls hold it for the whole call: the gate makes them on a few matrices at a
  time, ``margins.EIG_CHUNK``).

``prepare`` must only read the node: it runs beside the node's callbacks. An
exception in it is ignored (the node's own check on the executor thread then
refuses the change and says why). A request the executor thread has not taken
within ``ANSWER_TIMEOUT_S`` is answered as refused and is then never applied.
"""
from __future__ import annotations

import collections
import os
import sys
import threading
import weakref
from typing import Callable

from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import (DescribeParameters, GetParameters, GetParameterTypes,
                                ListParameters, SetParameters, SetParametersAtomically)
from rclpy.parameter import Parameter
from rclpy.parameter_service import ParameterService
from rclpy.qos import qos_profile_parameters

from sea_control.nodes.timers import steady_timer

__all__ = ["OffLoopParameters", "ParametersOffLoop", "below_executor", "HANDOFF_S",
           "PREPARE_SWITCH_S", "ANSWER_TIMEOUT_S"]

HANDOFF_S = 0.001          # the executor thread takes a handed-over request this much later [s]
PREPARE_SWITCH_S = 2e-4    # the interpreter's switch interval while a request is prepared [s]
ANSWER_TIMEOUT_S = 10.0    # a request not taken by the executor thread within this is refused [s]
_SPIN_S = 0.1              # the helper's spin timeout: how soon it sees close() [s]

# (service type, name suffix, ParameterService callback, a set request's groups or None)
_SERVICES = (
    (DescribeParameters, "describe_parameters", "_describe_parameters_callback", None),
    (GetParameters, "get_parameters", "_get_parameters_callback", None),
    (GetParameterTypes, "get_parameter_types", "_get_parameter_types_callback", None),
    (ListParameters, "list_parameters", "_list_parameters_callback", None),
    # rclpy sets a SetParameters request's parameters one by one, atomically each
    (SetParameters, "set_parameters", "_set_parameters_callback",
     lambda req: [[Parameter.from_parameter_msg(p)] for p in req.parameters]),
    (SetParametersAtomically, "set_parameters_atomically", "_set_parameters_atomically_callback",
     lambda req: [[Parameter.from_parameter_msg(p) for p in req.parameters]]),
)


class _Request:
    __slots__ = ("run", "done", "taken", "cancelled", "error")

    def __init__(self, run: Callable[[], None]):
        self.run, self.done = run, threading.Event()
        self.taken = self.cancelled = False
        self.error: Exception | None = None


_switch_lock = threading.Lock()
_switch_users = [0, 0.0]   # helpers preparing now, the interval before the first began


class OffLoopParameters(ParameterService):
    """Serve ``node``'s parameter services from a helper thread (module docstring).

    ``node`` must be created with ``start_parameter_services=False`` and call
    ``close()`` before it is destroyed. ``prepare(groups)``: called on the helper
    thread before a set request is handed over, with the request's parameters
    grouped as rclpy applies them (one group per atomic step)."""

    def __init__(self, node, prepare: Callable[[list[list[Parameter]]], None] | None = None):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self._node_weak_ref = weakref.ref(node)   # what ParameterService's callbacks read
        self._prepare = prepare
        self._queue: collections.deque[_Request] = collections.deque()
        self._lock = threading.Lock()   # a request is taken or cancelled, not both
        self._closed = threading.Event()
        self._executor_tid = threading.get_native_id()   # the thread that spins the node
        name = node.get_name()
        # nothing of its own beyond the node's services (an SROS2 enclave's policy
        # names the node's: config/sros2/policy.xml), hence no type description service
        self._helper = Node(f"_{name}_parameters", namespace=node.get_namespace(),
                            context=node.context, use_global_arguments=False,
                            enable_rosout=False, start_parameter_services=False,
                            parameter_overrides=[Parameter(
                                "start_type_description_service", value=False)])
        for srv_type, suffix, callback, groups in _SERVICES:
            self._helper.create_service(srv_type, f"{name}/{suffix}",
                                        self._serve(getattr(self, callback), groups),
                                        qos_profile=qos_profile_parameters)
        # armed by each request handed over (rclpy timers may be reset from any thread)
        self._timer = steady_timer(node, HANDOFF_S, self.run_pending)
        self._timer.cancel()
        self._spinner = SingleThreadedExecutor(context=node.context)
        self._spinner.add_node(self._helper)
        self._thread = threading.Thread(target=self._spin, name=f"{name} parameters",
                                        daemon=True)
        self._thread.start()

    # -- the helper thread -------------------------------------------------------------
    def _spin(self) -> None:
        while not self._closed.is_set():
            try:
                self._spinner.spin_once(timeout_sec=_SPIN_S)
            except Exception:  # noqa: BLE001 - the context shut down under it: done
                if self._closed.is_set() or not self._helper.context.ok():
                    return
                raise

    def _serve(self, callback, groups):
        def handler(request, response):
            if groups is not None and self._prepare is not None:
                self._prepared(groups(request))
            req = self._on_executor(lambda: callback(request, response))
            if req.cancelled:
                return _refused(request, response, "not applied: the node's executor did not "
                                f"take the request within {ANSWER_TIMEOUT_S:g} s (stalled or "
                                "stopping)")
            if req.error is not None:
                return _refused(request, response,
                                f"{type(req.error).__name__}: {req.error}")
            return response
        return handler

    def _prepared(self, groups) -> None:
        below_executor(self._executor_tid)
        with _switch_lock:
            if _switch_users[0] == 0:
                _switch_users[1] = sys.getswitchinterval()
                sys.setswitchinterval(PREPARE_SWITCH_S)
            _switch_users[0] += 1
        try:
            self._prepare(groups)
        except Exception:  # noqa: BLE001 - the executor thread's own check says why
            pass
        finally:
            with _switch_lock:
                _switch_users[0] -= 1
                if _switch_users[0] == 0:
                    sys.setswitchinterval(_switch_users[1])

    def _on_executor(self, run: Callable[[], None]) -> _Request:
        """Hand ``run`` to the executor thread and wait for it to run; the request is
        returned ``cancelled`` if it was not taken within ANSWER_TIMEOUT_S (or the
        service closed): it then never runs."""
        req = _Request(run)
        self._queue.append(req)
        self._timer.reset()
        if req.done.wait(ANSWER_TIMEOUT_S) and req.taken:
            return req
        with self._lock:
            if not req.taken:
                req.cancelled = True
                return req
        req.done.wait()   # taken just now: let it finish
        return req

    # -- the executor thread ------------------------------------------------------------
    def run_pending(self) -> None:
        """Run the requests handed over (the node's timer, armed for them, calls this)."""
        # disarmed first: a request handed over from now on arms it again
        self._timer.cancel()
        while self._queue:
            req = self._queue.popleft()
            with self._lock:
                if req.cancelled:
                    continue
                req.taken = True
            try:
                req.run()
            except Exception as err:  # noqa: BLE001 - answered as refused, the node runs on
                req.error = err
            finally:
                req.done.set()

    def close(self) -> None:
        """Stop the helper thread and destroy its node; waiting requests are refused."""
        if self._closed.is_set():
            return
        self._closed.set()
        with self._lock:
            for req in self._queue:
                if not req.taken:
                    req.cancelled = True
                    req.done.set()
            self._queue.clear()
        self._thread.join(timeout=2 * _SPIN_S + ANSWER_TIMEOUT_S)
        node = self._node_weak_ref()
        if node is not None:
            node.destroy_timer(self._timer)
        self._spinner.shutdown(timeout_sec=0.0)
        self._helper.destroy_node()


def _refused(request, response, reason: str):
    """A set request's answer, every parameter refused with ``reason``; any other
    request's answer as it stands (empty)."""
    result = SetParametersResult(successful=False, reason=reason)
    if isinstance(request, SetParameters.Request):   # one result per parameter
        response.results = [result for _ in request.parameters]
    elif isinstance(request, SetParametersAtomically.Request):
        response.result = result
    return response


def below_executor(executor_tid: int) -> None:
    """Put the calling thread below the executor thread ``executor_tid``: SCHED_FIFO 1
    when that thread runs SCHED_FIFO, else a normal thread (module docstring).
    Nothing when the system refuses."""
    try:
        if os.sched_getscheduler(executor_tid) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        elif os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


class ParametersOffLoop:
    """Mixin of a node whose parameter services are ``OffLoopParameters``': create the
    node with ``start_parameter_services=False`` and call ``serve_parameters`` once
    its parameters are declared; ``destroy_node`` closes them first."""

    _parameters_off_loop: OffLoopParameters | None = None

    def serve_parameters(self, prepare=None) -> None:
        self._parameters_off_loop = OffLoopParameters(self, prepare)

    def destroy_node(self):
        if self._parameters_off_loop is not None:
            self._parameters_off_loop.close()
            self._parameters_off_loop = None
        return super().destroy_node()
