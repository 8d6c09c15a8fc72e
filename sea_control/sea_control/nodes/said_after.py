"""Log lines of a 1 kHz period, said once the period's output is out.

An rclpy log call costs a fraction of a period (it formats the line, writes it and
publishes it on /rosout), and on a loaded host it has been seen to take 10 ms.
Said in front of what the period sends (the controller's zero command on a stale
reference, the plant's or driver's states after a watchdog trip) it makes that
late. A node holds what its period logs in ``SaidAfter`` and calls ``say()`` once
the period's messages are published.
"""
from __future__ import annotations

__all__ = ["SaidAfter"]


class SaidAfter:
    """Held log lines for ``node``'s logger; ``say()`` logs them, oldest first."""

    def __init__(self, node):
        self._node = node
        self._held: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self._held.append(("info", text))

    def warn(self, text: str) -> None:
        self._held.append(("warn", text))

    def error(self, text: str) -> None:
        self._held.append(("error", text))

    def say(self) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes
        while self._held:
            level, text = self._held.pop(0)
            if level == "error":
                self._node.get_logger().error(text)
            elif level == "warn":
                self._node.get_logger().warn(text)
            else:
                self._node.get_logger().info(text)
