"""1 Hz diagnostic_msgs/DiagnosticArray from a node's LoopStats and counters, and at
once when the node's level rises."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from sea_control.loop_stats import LoopStats
from sea_control.nodes.timers import steady_timer
from sea_control.topics import DIAGNOSTICS

__all__ = ["DiagnosticsPublisher", "LEVEL_WATCH_PERIOD_S"]

# how often the level is looked at between the reports [s]: a rise (OK -> WARN,
# WARN -> ERROR) is reported this soon, not up to a report period later. Each look
# asks the graph for publisher counts, which is not free beside a 1 kHz loop in the
# same process: a few looks a second
LEVEL_WATCH_PERIOD_S = 0.25


def _as_int(level) -> int:
    return level[0] if isinstance(level, bytes) else int(level)


class DiagnosticsPublisher:
    """Publishes one DiagnosticStatus per second for ``node``, and one at once when
    the level rises above the one last published (looked at every
    LEVEL_WATCH_PERIOD_S): an ERROR is said within that, not a second later.

    ``extra()`` returns more key/values (solver time, mode...); ``level()``
    returns (level, message) so a node can report WARN/ERROR conditions; it is
    called between the reports too, so it must only read.
    """

    def __init__(self, node: Node, stats: LoopStats, extra=None, level=None,
                 period_s: float = 1.0, watch_period_s: float | None = LEVEL_WATCH_PERIOD_S):
        self.node, self.stats = node, stats
        self._extra, self._level = extra, level
        self._published_level = 0
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._timer = steady_timer(node, period_s, self.publish)
        self._watch = None
        if level is not None and watch_period_s is not None and watch_period_s < period_s:
            self._watch = steady_timer(node, watch_period_s, self._watch_level)

    def _watch_level(self) -> None:
        if _as_int(self._level()[0]) > self._published_level:
            self.publish()

    def publish(self) -> None:
        s = self.stats
        values = {k: f"{v:.1f}" for k, v in s.summary().items()}
        values.update({f"{k}_window": str(v) for k, v in s.window.items()})
        values.update({f"{k}_total": str(v) for k, v in s.totals.items()})
        if self._extra is not None:
            values.update({k: str(v) for k, v in self._extra().items()})
        level, message = self._level() if self._level is not None else (DiagnosticStatus.OK, "ok")
        self._published_level = _as_int(level)
        if isinstance(level, int):  # sea_control.safety.Level; the message field is a byte
            level = bytes([int(level)])
        status = DiagnosticStatus(level=level, name=f"{self.node.get_fully_qualified_name()}",
                                  message=message, hardware_id=self.node.get_name(),
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)
        s.reset_window()
