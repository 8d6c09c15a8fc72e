"""Every timer of the project's nodes runs on the steady clock (nodes/timers.py): a
step of the system time (NTP, ``date -s``) must not stall a watch or fire it early."""
import re
from pathlib import Path

import rclpy
from rclpy.clock import ClockType
from rclpy.node import Node

from sea_control.nodes.timers import steady_timer

ROOT = Path(__file__).resolve().parents[2]
# timers.py makes them; runner.py wraps Node.create_timer to count callbacks
ALLOWED = {"timers.py", "runner.py"}


def test_no_node_makes_a_timer_on_the_ros_clock():
    offenders = []
    for package in (ROOT / "sea_control" / "sea_control", ROOT / "sea_sim" / "sea_sim"):
        for path in package.rglob("*.py"):
            if path.name in ALLOWED:
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if re.search(r"\bcreate_timer\(", line) and not line.lstrip().startswith("#"):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not offenders, "use sea_control.nodes.timers.steady_timer:\n" + "\n".join(offenders)


def test_a_steady_timer_is_on_the_steady_clock():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node("timers_test", context=context)
        timer = steady_timer(node, 0.5, lambda: None)
        assert timer.clock.clock_type == ClockType.STEADY_TIME
        assert node.create_timer(0.5, lambda: None).clock.clock_type != ClockType.STEADY_TIME
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
