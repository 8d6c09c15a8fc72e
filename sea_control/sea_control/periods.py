"""Durations counted in control periods, where the safety rules and the controller
must agree on the count (no rclpy; re-exported by ``sea_control.safety``)."""
from __future__ import annotations

import math

__all__ = ["missed_periods_for", "planned_periods", "MAX_PLANNED_PERIODS"]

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
