"""sea_control.nodes.lifecycle: hooks, failure handling, autostart, and the
``drive_transitions`` client against a node spinning in another thread."""
import os
import threading

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.nodes.lifecycle import (ManagedNode, TransitionError,  # noqa: E402
                                         TransitionFailed, drive_transitions, get_state)


@pytest.fixture(scope="module")
def ros(new_domain_id):
    rclpy.init(domain_id=new_domain_id())
    yield
    rclpy.try_shutdown()


_names = iter(range(10**6))


class Probe(ManagedNode):
    """Records the hooks it ran; ``refuse`` / ``explode`` name a hook to fail."""

    def __init__(self, refuse="", explode="", autostart=False):
        self.calls, self.refuse, self.explode = [], refuse, explode
        super().__init__(f"probe_{os.getpid()}_{next(_names)}", parameter_overrides=[
            Parameter("autostart", value=autostart)])
        self.autostart_if_requested()

    def _hook(self, name):
        self.calls.append(name)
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


def test_drive_transitions_over_the_services(ros):
    n = Probe()
    ex = SingleThreadedExecutor()
    ex.add_node(n)
    stop = threading.Event()
    t = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05)
                                         for _ in iter(stop.is_set, True)], daemon=True)
    t.start()
    try:
        name = n.get_fully_qualified_name()
        assert drive_transitions(name, ["configure", "activate"], timeout_s=10.0) == "active"
        assert n.calls == ["configure", "activate"]
        assert get_state(name, 5.0) == "active"
        # not possible from active: refused, and the message names it
        with pytest.raises(TransitionError, match="cleanup refused"):
            drive_transitions(name, ["cleanup"], timeout_s=5.0)
        assert drive_transitions(name, ["deactivate", "cleanup"], 10.0) == "unconfigured"
    finally:
        stop.set()
        t.join(2.0)
        ex.shutdown()
        n.destroy_node()
    with pytest.raises(TransitionError, match="not available"):
        drive_transitions("/no_such_node_here", ["configure"], timeout_s=0.3)
