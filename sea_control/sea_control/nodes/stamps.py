"""Header stamps from simulated time (lockstep runs stamp with k * T_s)."""
from __future__ import annotations

__all__ = ["set_stamp"]


def set_stamp(header, t: float) -> None:
    """Set ``header.stamp`` to ``t`` seconds."""
    sec = int(t)
    header.stamp.sec = sec
    header.stamp.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
