"""Durations counted in control periods, where the safety rules and the controller
must agree on the count (no rclpy; re-exported by ``sea_control.safety``), and the
one interpolation over the samples a gap skipped (``across_gap``)."""
from __future__ import annotations

import math

__all__ = ["missed_periods_for", "planned_periods", "across_gap", "MAX_PLANNED_PERIODS"]

# MotorTorqueCommand.planned_motor_torque's bound (sea_msgs/msg/MotorTorqueCommand.msg)
MAX_PLANNED_PERIODS = 32


def missed_periods_for(duration_s: float, period_s: float) -> int:
    """The fewest whole periods that last at least ``duration_s``."""
    return max(1, math.ceil(duration_s / period_s - 1e-9))


def planned_periods(safety, period_s: float) -> int:
    """How many planned torques a command carries (``safety.late_command: plan``):
    the periods a late command can still cover before the watchdog's zero, at most
    the message's bound; 0 with ``hold``."""
    if safety.late_command != "plan":
        return 0
    return min(missed_periods_for(safety.command_timeout_s, period_s), MAX_PLANNED_PERIODS)


def across_gap(missed: int, before: tuple[float, ...], now: tuple[float, ...]):
    """The inputs of the ``missed`` samples between the last one taken (values
    ``before``) and this one (``now``), linearly interpolated: for j = 1..missed,
    the tuple ``before + j / (missed + 1) * (now - before)``, element by element
    (the gap bridging of ``ForceController.catch_up`` and
    ``DisturbanceObserver.step_over_gap``). Nothing for ``missed`` <= 0."""
    n = missed + 1
    for j in range(1, n):
        f = j / n
        yield tuple(a + f * (b - a) for a, b in zip(before, now))
