"""DiagnosticsPublisher: a report per period, and one at once when the level rises."""
import itertools
import os
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from sea_control.loop_stats import LoopStats  # noqa: E402
from sea_control.nodes.diagnostics import DiagnosticsPublisher  # noqa: E402
from sea_control.safety import Level  # noqa: E402
from sea_control.topics import DIAGNOSTICS  # noqa: E402

_names = itertools.count()


@pytest.fixture(scope="module")
def ros(new_domain_id):
    rclpy.init(domain_id=new_domain_id())
    yield
    rclpy.try_shutdown()


def _spin_until(ex, cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def test_a_rise_of_the_level_is_published_at_once_a_fall_at_the_report(ros):
    node = Node(f"diag_source_{os.getpid()}_{next(_names)}")
    listener = Node(f"diag_listener_{os.getpid()}_{next(_names)}")
    got = []
    listener.create_subscription(DiagnosticArray, DIAGNOSTICS,
                                 lambda m: got.extend(s for s in m.status
                                                      if s.name == node.get_fully_qualified_name()),
                                 10)
    level = [Level.OK, "ok"]
    DiagnosticsPublisher(node, LoopStats(), level=lambda: tuple(level), period_s=5.0)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(listener)
    try:
        time.sleep(0.3)   # discovery
        level[:] = [Level.ERROR, "broken"]
        # well before the 5 s report: the watch (0.25 s) says it
        assert _spin_until(ex, lambda: got, 3.0), "the ERROR was not published"
        assert got[-1].level == bytes([Level.ERROR]) and got[-1].message == "broken"
        # no rise: nothing more until the report
        level[:] = [Level.WARN, "better"]
        n = len(got)
        _spin_until(ex, lambda: len(got) > n, 0.5)
        assert len(got) == n
    finally:
        ex.shutdown()
        node.destroy_node()
        listener.destroy_node()
