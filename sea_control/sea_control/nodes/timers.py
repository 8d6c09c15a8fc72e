"""The nodes' timers, on the steady clock.

rclpy's default timer clock is the node's ROS clock: the system time outside a
simulation, which an NTP step or an operator's ``date -s`` moves. A timer on it
stalls for as long as the clock was set back (the controller's state watch, the
plant's arming, diagnostics) or fires at once when it was set forward. Every
timer of this project's nodes is made here, on the steady (monotonic) clock; time
that goes into a message (a header stamp) stays the ROS clock's.
"""
from __future__ import annotations

from rclpy.clock import Clock, ClockType

__all__ = ["steady_timer"]


def steady_timer(node, period_s: float, callback):
    """``node.create_timer(period_s, callback)`` on the steady clock."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
