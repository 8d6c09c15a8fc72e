"""sea_control.nodes.lifecycle: hooks, failure handling, autostart, and the
``drive_transitions`` client against a node spinning in another thread."""
import contextlib
import os
import threading
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes import lifecycle, runner  # noqa: E402
from sea_control.nodes.lifecycle import (ManagedNode, TransitionError,  # noqa: E402
                                         TransitionFailed, drive_transitions, get_state)


@pytest.fixture(scope="module")
def ros(new_domain_id):
    rclpy.init(domain_id=new_domain_id())
    yield
    rclpy.try_shutdown()


@contextlib.contextmanager
def spinning(node):
    """``node`` served by its own executor in another thread (as a node process
    would be) while the block drives it over its services; destroyed after."""
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    stop = threading.Event()
    t = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05)
                                         for _ in iter(stop.is_set, True)], daemon=True)
    t.start()
    try:
        yield node.get_fully_qualified_name()
    finally:
        stop.set()
        t.join(2.0)
        ex.shutdown()
        node.destroy_node()


_names = iter(range(10**6))


class Probe(ManagedNode):
    """Records the hooks it ran (also in ``order``, as (label, hook), when given);
    ``refuse`` / ``explode`` name a hook to fail."""

    def __init__(self, refuse="", explode="", autostart=False, slow_s=0.0, order=None,
                 label=""):
        self.calls, self.refuse, self.explode, self.slow_s = [], refuse, explode, slow_s
        self.order, self.label = order, label
        super().__init__(f"probe_{os.getpid()}_{next(_names)}", parameter_overrides=[
            Parameter("autostart", value=autostart)])
        self.autostart_if_requested()

    def close(self):
        """As the CAN driver's: the runner's stop is the shutdown transition."""
        if self.lifecycle_state in ("unconfigured", "inactive", "active"):
            self.trigger_shutdown()

    def _hook(self, name):
        self.calls.append(name)
        if self.order is not None:
            self.order.append((self.label, name))
        time.sleep(self.slow_s)
        if name == self.refuse:
            raise TransitionFailed(f"{name} refused on purpose")
        if name == self.explode:
            raise RuntimeError(f"{name} exploded")

    def do_configure(self):
        self._hook("configure")

    def do_activate(self):
        self._hook("activate")

    def do_deactivate(self):
        self._hook("deactivate")

    def do_cleanup(self):
        self._hook("cleanup")

    def do_shutdown(self):
        self._hook("shutdown")

    def do_error(self):
        self._hook("error")


def test_hooks_run_in_order_and_state_follows(ros):
    n = Probe()
    try:
        assert n.lifecycle_state == "unconfigured" and n.calls == []
        assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert n.lifecycle_state == "inactive"
        n.trigger_activate()
        assert n.is_active
        n.trigger_deactivate()
        n.trigger_cleanup()
        assert n.lifecycle_state == "unconfigured"
        assert n.calls == ["configure", "activate", "deactivate", "cleanup"]
    finally:
        n.destroy_node()


def test_refused_transition_keeps_the_state(ros):
    n = Probe(refuse="configure")
    try:
        assert n.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert n.lifecycle_state == "unconfigured"
        assert "refused on purpose" in n.last_transition_error
        assert "error" not in n.calls
    finally:
        n.destroy_node()


def test_exception_runs_the_error_hook_and_ends_unconfigured(ros):
    n = Probe(explode="activate")
    try:
        n.trigger_configure()
        assert n.trigger_activate() == TransitionCallbackReturn.ERROR
        assert n.calls == ["configure", "activate", "error"]
        assert n.lifecycle_state == "unconfigured"
        assert "exploded" in n.last_transition_error
    finally:
        n.destroy_node()


def test_autostart(ros):
    n = Probe(autostart=True)
    try:
        assert n.is_active and n.calls == ["configure", "activate"]
    finally:
        n.destroy_node()
    with pytest.raises(ValueError, match="configure failed: configure refused on purpose"):
        Probe(autostart=True, refuse="configure")


def test_nodes_started_together_are_all_configured_before_one_is_activated(ros):
    """runner.start_nodes (the group, composed): configure each node as it is made,
    then activate them in their order; a node without autostart is left alone."""
    order = []
    makes = [lambda k=k: Probe(autostart=k != "manual", order=order, label=k)
             for k in ("a", "manual", "b", "c")]
    nodes = runner.start_nodes(makes)
    try:
        assert order == [("a", "configure"), ("b", "configure"), ("c", "configure"),
                         ("a", "activate"), ("b", "activate"), ("c", "activate")]
        assert [n.lifecycle_state for n in nodes] == ["active", "unconfigured", "active",
                                                      "active"]
    finally:
        for n in nodes:
            n.destroy_node()
    # a node made alone still configures and activates in its constructor
    alone = Probe(autostart=True, order=order, label="alone")
    try:
        assert order[-2:] == [("alone", "configure"), ("alone", "activate")]
    finally:
        alone.destroy_node()


def test_a_failed_start_stops_every_node_already_started_and_names_its_own(ros):
    order = []
    makes = [lambda: Probe(autostart=True, order=order, label="a"),
             lambda: Probe(autostart=True, order=order, label="b"),
             lambda: Probe(autostart=True, order=order, label="c", explode="activate")]
    with pytest.raises(runner.StartFailed) as failed:
        runner.start_nodes(makes)
    assert failed.value.index == 2      # the factory whose node failed: c
    assert isinstance(failed.value.cause, ValueError)
    assert "activate failed: RuntimeError: activate exploded" in str(failed.value.cause)
    # a and b were active: each closed (its stop) before the error went up
    assert order == [("a", "configure"), ("b", "configure"), ("c", "configure"),
                     ("a", "activate"), ("b", "activate"), ("c", "activate"), ("c", "error"),
                     ("a", "shutdown"), ("b", "shutdown"), ("c", "shutdown")]
    # a configure that fails: the node being made is named, the ones before are closed
    order.clear()
    with pytest.raises(runner.StartFailed) as failed:
        runner.start_nodes([makes[0], lambda: Probe(autostart=True, refuse="configure")])
    assert failed.value.index == 1
    assert "configure failed: configure refused on purpose" in str(failed.value.cause)
    assert order == [("a", "configure"), ("a", "shutdown")]


def test_drive_transitions_over_the_services(ros):
    n = Probe()
    with spinning(n) as name:
        assert drive_transitions(name, ["configure", "activate"], timeout_s=10.0) == "active"
        assert n.calls == ["configure", "activate"]
        assert get_state(name, 5.0) == "active"
        # not possible from active: refused, and the message names it
        with pytest.raises(TransitionError, match="cleanup refused"):
            drive_transitions(name, ["cleanup"], timeout_s=5.0)
        assert drive_transitions(name, ["deactivate", "cleanup"], 10.0) == "unconfigured"
    with pytest.raises(TransitionError, match="not available"):
        drive_transitions("/no_such_node_here", ["configure"], timeout_s=0.3)


class _Future:
    def __init__(self, result=None):
        self._result = result

    def done(self):
        return self._result is not None

    def result(self):
        return self._result

    def cancel(self):
        pass


class _Client:
    """A service client whose answers are lost (``answer``: None) or given."""

    def __init__(self, name, answer):
        self.srv_name, self.answer, self.requests = name, answer, []

    def wait_for_service(self, timeout_sec):
        return True

    def call_async(self, request):
        self.requests.append(request)
        return _Future(self.answer(request) if self.answer else None)


class _Executor:
    def spin_until_future_complete(self, future, timeout_sec):
        pass


def test_a_transition_whose_answer_is_lost_is_done_once_the_node_is_there(monkeypatch):
    """The answer to change_state never comes: the transition is sent once (its
    hook must not run twice) and counts as done when get_state shows the node
    where it leads; a node still where it was is waited for until the deadline."""
    monkeypatch.setattr(lifecycle, "ATTEMPT_S", 0.01)
    change = _Client("/n/change_state", None)

    def state(label):
        def answer(_req):
            resp = GetState.Response()
            resp.current_state.label = label
            return resp
        return answer
    there = _Client("/n/get_state", state("inactive"))
    assert lifecycle._transition(None, _Executor(), change, there, "configure",
                                 time.monotonic() + 5.0)
    assert len(change.requests) == 1 and len(there.requests) == 1
    not_yet = _Client("/n/get_state", state("unconfigured"))
    with pytest.raises(TransitionError, match="no answer within the timeout"):
        lifecycle._transition(None, _Executor(), change, not_yet, "configure",
                              time.monotonic() + 0.2)
    assert len(change.requests) == 2 and len(not_yet.requests) > 1   # read again, not resent


def test_a_slow_transition_is_waited_for_not_sent_again(ros, monkeypatch):
    """Slower than one attempt: the client reads the state meanwhile and the hook
    runs once; a hook that refuses still fails with its refusal."""
    monkeypatch.setattr(lifecycle, "ATTEMPT_S", 0.2)
    for refuse, expect in (("", "active"), ("configure", None)):
        n = Probe(slow_s=0.5, refuse=refuse)
        with spinning(n) as name:
            if expect:
                assert drive_transitions(name, ["configure", "activate"], 10.0) == expect
                assert n.calls == ["configure", "activate"]   # each ran once
            else:
                with pytest.raises(TransitionError, match="configure refused"):
                    drive_transitions(name, ["configure"], 10.0)
                assert n.calls == ["configure"]


def test_a_transition_id_the_state_does_not_have_is_refused_and_the_node_lives(ros):
    """cleanup requested by id from active (a tool that sends ids): rclpy's handler
    raised RCLError out of the service and the node died; now it answers False."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    n = Probe()
    with spinning(n) as name:
        assert drive_transitions(name, ["configure", "activate"], timeout_s=10.0) == "active"
        client_node = rclpy.create_node(f"tool_{os.getpid()}")
        try:
            cli = client_node.create_client(ChangeState, f"{name}/change_state")
            assert cli.wait_for_service(timeout_sec=10.0)
            req = ChangeState.Request()
            req.transition.id = Transition.TRANSITION_CLEANUP   # no label: by id only
            future = cli.call_async(req)
            rclpy.spin_until_future_complete(client_node, future, timeout_sec=10.0)
            assert future.done() and future.result().success is False
        finally:
            client_node.destroy_node()
        assert get_state(name, 5.0) == "active"             # still there, still active
        assert drive_transitions(name, ["deactivate", "cleanup"], 10.0) == "unconfigured"
