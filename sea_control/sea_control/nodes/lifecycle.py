"""Managed (lifecycle) nodes of the stack: the generic part, shared by the CAN
driver, the plant and the controller.

Node side: ``ManagedNode``
--------------------------
A ``rclpy.lifecycle.LifecycleNode`` whose transitions are written as plain hooks:

    class MyNode(ManagedNode):
        def __init__(self, **kwargs):
            super().__init__("my_node", **kwargs)     # declares ``autostart``
            ...declare parameters, create pubs/subs...
            self.autostart_if_requested()             # LAST line of __init__

        def do_configure(self): ...   # unconfigured -> inactive (validate, open resources)
        def do_activate(self): ...    # inactive -> active (arm, enable output)
        def do_deactivate(self): ...  # active -> inactive (zero output, disarm)
        def do_cleanup(self): ...     # inactive -> unconfigured (release resources)
        def do_shutdown(self): ...    # any -> finalized (release resources)
        def do_error(self): ...       # a hook raised: make it safe, release resources

Each hook returns None, raises ``TransitionFailed(reason)`` to refuse the
transition (the node stays where it was: rclpy's FAILURE), or raises anything
else, which is logged with its traceback and handled as rclpy's ERROR: the node
runs ``do_error`` and, if that does not raise, ends up ``unconfigured`` (else
``finalized``). rclpy itself swallows exceptions of transition callbacks without
a word; here every one is logged.

Every transition logs exactly one INFO line (``lifecycle: configure
unconfigured -> inactive (3.1 ms)``, or at WARN/ERROR when refused or failed).

``autostart`` (bool parameter, read-only, default true): ``autostart_if_requested()``
runs ``start()`` from the constructor, configure + activate, so ``ros2 run`` and
the tests get a working node with no manager; a failed autostart raises
``ValueError`` with the reason, which ``sea_control.nodes.runner`` reports as a
start-up error (exit code 2, one line). Bringup sets it false and drives the
transitions itself.

Several nodes in one process (``runner.start_nodes``: the group, the composed
wirings) are built inside ``activation_deferred()``: there ``start()``
configures and leaves the activate to the caller, who runs each node's
``start_activate()`` once every node exists, in the nodes' order. So no node is
active while another is still being configured (a CAN driver's blocking
bring-up, its configure, holds the whole process's executor).

Properties: ``lifecycle_state`` (label: 'unconfigured', 'inactive', 'active',
'finalized', or a transition state while one runs), ``is_active``; and
``last_transition_error`` (the reason of the last refused/failed transition).

Client side: ``drive_transitions`` / ``get_state``
--------------------------------------------------
``drive_transitions("can_driver", ["configure", "activate"], timeout_s=5.0)``
calls ``/<node>/change_state`` (lifecycle_msgs/srv/ChangeState, by transition
label) once per transition, in order, from a plain rclpy program (``rclpy.init``
done). It waits up to ``timeout_s`` in total and returns the node's state label
afterwards; it raises ``TransitionError`` when the service does not come up in
time, a call times out, or a transition is refused (the message names which).
By default it makes its own short-lived client node and executor, so it works
whatever executor the caller spins; pass ``node=`` to reuse a node that is NOT
being spun elsewhere. ``node_name`` may carry a namespace (``/knee/can_driver``).
``get_state(node_name, timeout_s)`` returns the current label.

Transition labels (lifecycle_msgs/msg/Transition): configure, cleanup, activate,
deactivate, shutdown (the last from any primary state).
"""
from __future__ import annotations

import contextlib
import time
import traceback

from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from sea_control.node_params import LifecycleParams
from sea_control.nodes.ros_params import declare_params

__all__ = ["ManagedNode", "TransitionFailed", "TransitionError", "drive_transitions",
           "get_state", "activation_deferred", "PRIMARY_STATES"]

PRIMARY_STATES = ("unconfigured", "inactive", "active", "finalized")

# where each transition ends when its hook succeeds (for the log line)
_GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
         "cleanup": "unconfigured", "shutdown": "finalized", "error": "unconfigured"}


# the nodes whose activate waits for the caller of activation_deferred(), else None
_deferred: list | None = None


@contextlib.contextmanager
def activation_deferred():
    """Within the block ``start()`` configures a node and leaves its activate to the
    caller: yields the list those nodes join, in the order they started (the
    caller runs their ``start_activate()``). Not for threads: one process builds
    its nodes in one thread."""
    global _deferred
    outer, _deferred = _deferred, []
    try:
        yield _deferred
    finally:
        _deferred = outer


class TransitionFailed(Exception):
    """Raised by a hook to refuse its transition (the node keeps its state)."""


class TransitionError(RuntimeError):
    """A transition driven by ``drive_transitions`` did not happen."""


class ManagedNode(LifecycleNode):
    """A LifecycleNode with hooks, one log line per transition and ``autostart``."""

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self.last_transition_error = ""
        self.autostart = declare_params(self, LifecycleParams).autostart
        self._refuse_unknown_transitions()

    def _refuse_unknown_transitions(self) -> None:
        """A change_state request by transition id that the current state does not
        have (cleanup from active) is answered ``success = False``: rclpy's handler
        raises RCLError out of the service callback for it, which ended the node."""
        service = getattr(self, "_service_change_state", None)
        if service is None:
            return
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        handler = service.callback

        def change_state(request, response):
            try:
                return handler(request, response)
            except _rclpy.RCLError as err:
                self.get_logger().warn(
                    f"lifecycle: transition {request.transition.id} "
                    f"{request.transition.label!r} not possible from "
                    f"{self.lifecycle_state}: refused ({' '.join(str(err).split())[:120]})")
                response.success = False
                return response
        service.callback = change_state

    # -- hooks (override) --------------------------------------------------------------
    def do_configure(self) -> None:
        pass

    def do_activate(self) -> None:
        pass

    def do_deactivate(self) -> None:
        pass

    def do_cleanup(self) -> None:
        pass

    def do_shutdown(self) -> None:
        pass

    def do_error(self) -> None:
        pass

    # -- state -------------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    @property
    def is_active(self) -> bool:
        return self.lifecycle_state == "active"

    def autostart_if_requested(self) -> None:
        """``start()`` when ``autostart`` is true. Call it at the end of the
        subclass's ``__init__``."""
        if not self.autostart:
            self.get_logger().info("lifecycle: unconfigured, waiting for configure "
                                   "(autostart false)")
            return
        self.start()

    def start(self) -> None:
        """configure, then activate: at once, or inside ``activation_deferred()``
        when its caller runs ``start_activate()``. ValueError if either fails."""
        self._start_step("configure", self.trigger_configure)
        if _deferred is not None:
            _deferred.append(self)
        else:
            self.start_activate()

    def start_activate(self) -> None:
        """The activate of ``start()``; ValueError if it fails."""
        self._start_step("activate", self.trigger_activate)

    def _start_step(self, name: str, trigger) -> None:
        if trigger() != TransitionCallbackReturn.SUCCESS:
            raise ValueError(f"{self.get_name()}: {name} failed: "
                             f"{self.last_transition_error or 'see the log'}")

    # -- rclpy callbacks -----------------------------------------------------------------
    def _run(self, name: str, hook, previous: LifecycleState) -> TransitionCallbackReturn:
        t0 = time.perf_counter()
        log = self.get_logger()
        try:
            hook()
        except TransitionFailed as err:
            self.last_transition_error = str(err)
            log.warn(f"lifecycle: {name} refused in {previous.label}: {err}")
            return TransitionCallbackReturn.FAILURE
        except Exception as err:  # noqa: BLE001 - rclpy would swallow it silently
            self.last_transition_error = f"{type(err).__name__}: {err}"
            log.error(f"lifecycle: {name} failed in {previous.label}: "
                      f"{self.last_transition_error}\n{traceback.format_exc()}")
            return TransitionCallbackReturn.ERROR
        dt_ms = (time.perf_counter() - t0) * 1e3
        log.info(f"lifecycle: {name} {previous.label} -> {_GOAL[name]} ({dt_ms:.1f} ms)")
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("configure", self.do_configure, state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._run("activate", self.do_activate, state)
        if ret == TransitionCallbackReturn.SUCCESS:
            # lifecycle publishers (create_lifecycle_publisher) follow the state
            super().on_activate(state)
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._run("deactivate", self.do_deactivate, state)
        super().on_deactivate(state)
        return ret

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("cleanup", self.do_cleanup, state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("shutdown", self.do_shutdown, state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        # SUCCESS -> unconfigured (a configure may try again); FAILURE -> finalized
        ret = self._run("error", self.do_error, state)
        return TransitionCallbackReturn.SUCCESS if ret == TransitionCallbackReturn.SUCCESS \
            else TransitionCallbackReturn.FAILURE


# -- client side ---------------------------------------------------------------------------
def _service(node_name: str, what: str) -> str:
    name = node_name if node_name.startswith("/") else "/" + node_name
    return f"{name.rstrip('/')}/{what}"


# How long a request waits for its answer before the client looks again. A
# service can be matched for requests while its answers cannot reach this client
# yet (DDS matches the two directions separately): the answer is lost, the
# request not. Seen once in ~12 suite runs: bringup waited its whole 60 s for the
# controller's configure, the node alive; whether its request or only the answer
# was lost is not known, and only the lost answer is covered here.
ATTEMPT_S = 2.0

# where each transition leads (the states of lifecycle_msgs/State)
DESTINATION = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
               "cleanup": "unconfigured", "shutdown": "finalized"}


def _call(node, executor, client, request, deadline: float, what: str):
    """The answer to ``request``, for a read (get_state): sent again after each
    ``ATTEMPT_S`` without an answer, until ``deadline``."""
    remaining = deadline - time.monotonic()
    if not client.wait_for_service(timeout_sec=max(remaining, 0.0)):
        raise TransitionError(f"{client.srv_name} not available within the timeout ({what})")
    while True:
        future = client.call_async(request)
        left = max(deadline - time.monotonic(), 0.0)
        executor.spin_until_future_complete(future, timeout_sec=min(ATTEMPT_S, left))
        if future.done():
            return future.result()
        future.cancel()
        if time.monotonic() >= deadline:
            raise TransitionError(f"{client.srv_name}: no answer within the timeout ({what})")


def _transition(node, executor, change, get, label: str, deadline: float) -> bool:
    """Request transition ``label`` once (a transition is not sent twice: its hook
    would run again); True when it succeeded. While its answer does not come, the
    node's state is read: once it stands where the transition leads, the
    transition is done and only its answer was lost."""
    if not change.wait_for_service(timeout_sec=max(deadline - time.monotonic(), 0.0)):
        raise TransitionError(f"{change.srv_name} not available within the timeout ({label})")
    req = ChangeState.Request()
    req.transition.label = str(label)
    future = change.call_async(req)
    while True:
        left = max(deadline - time.monotonic(), 0.0)
        executor.spin_until_future_complete(future, timeout_sec=min(ATTEMPT_S, left))
        if future.done():
            return bool(future.result().success)
        if time.monotonic() >= deadline:
            future.cancel()
            raise TransitionError(f"{change.srv_name}: no answer within the timeout ({label})")
        # answered once the node is through with the transition
        state = _call(node, executor, get, GetState.Request(), deadline,
                      "get_state").current_state.label
        if future.done():
            return bool(future.result().success)
        if state == DESTINATION.get(str(label)):
            future.cancel()
            return True


class _Session:
    """A client node + executor for one call sequence (own ones unless given)."""

    def __init__(self, node=None):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.own = node is None
        self.node = node if node is not None else Node(
            f"lifecycle_client_{time.monotonic_ns() % 10**9}")
        self.executor = SingleThreadedExecutor(context=self.node.context)
        self.executor.add_node(self.node)
        self.clients = []

    def client(self, srv_type, name):
        c = self.node.create_client(srv_type, name)
        self.clients.append(c)
        return c

    def close(self):
        for c in self.clients:
            self.node.destroy_client(c)
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=0.0)
        if self.own:
            self.node.destroy_node()


def get_state(node_name: str, timeout_s: float = 5.0, *, node=None) -> str:
    """The lifecycle state label of ``node_name`` (via ``/<node>/get_state``)."""
    s = _Session(node)
    try:
        cli = s.client(GetState, _service(node_name, "get_state"))
        resp = _call(s.node, s.executor, cli, GetState.Request(),
                     time.monotonic() + timeout_s, "get_state")
        return resp.current_state.label
    finally:
        s.close()


def drive_transitions(node_name: str, transitions, timeout_s: float = 5.0, *,
                      node=None) -> str:
    """Run ``transitions`` (labels, in order) on ``node_name``; the state label after them.

    Raises TransitionError when one is refused or the service does not answer
    within ``timeout_s`` (for the whole sequence)."""
    deadline = time.monotonic() + timeout_s
    s = _Session(node)
    try:
        change = s.client(ChangeState, _service(node_name, "change_state"))
        get = s.client(GetState, _service(node_name, "get_state"))
        for label in transitions:
            if not _transition(s.node, s.executor, change, get, label, deadline):
                state = _call(s.node, s.executor, get, GetState.Request(), deadline,
                              "get_state").current_state.label
                raise TransitionError(f"{node_name}: {label} refused (now {state}; "
                                      "the node's log says why)")
        return _call(s.node, s.executor, get, GetState.Request(), deadline,
                     "get_state").current_state.label
    finally:
        s.close()

