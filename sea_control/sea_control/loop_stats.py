"""Timing statistics of a periodic loop or callback (plain Python, no ROS).

Kept as running sums over the current reporting window so a 1 kHz loop pays a
few additions per sample; the diagnostics publisher reads and resets it at 1 Hz.
"""
from __future__ import annotations

import math
import time

__all__ = ["LoopStats"]


class LoopStats:
    """Samples per window, period jitter and callback duration.

    ``tick()`` marks an event (a sample, a callback start), ``done()`` its end;
    ``count(key)`` counts named events (late, missed, rejected, fallbacks...).
    """

    def __init__(self, clock=time.perf_counter):
        self._clock = clock
        self.totals: dict[str, int] = {}
        self.reset_window()

    def reset_window(self) -> None:
        self._n = 0
        self._last = None
        self._period_sum = self._period_sq = 0.0
        self._period_max = 0.0
        self._busy_sum = self._busy_max = 0.0
        self._started = self._clock()
        self._t0 = None
        self.window: dict[str, int] = {}

    def tick(self) -> None:
        now = self._clock()
        if self._last is not None:
            dt = now - self._last
            self._period_sum += dt
            self._period_sq += dt * dt
            self._period_max = max(self._period_max, dt)
        self._last = now
        self._t0 = now
        self._n += 1

    def done(self) -> None:
        if self._t0 is not None:
            busy = self._clock() - self._t0
            self._busy_sum += busy
            self._busy_max = max(self._busy_max, busy)

    def count(self, key: str, n: int = 1) -> None:
        self.window[key] = self.window.get(key, 0) + n
        self.totals[key] = self.totals.get(key, 0) + n

    def summary(self) -> dict[str, float]:
        """Rate [Hz], period mean/std/max [us], callback mean/max [us] over the window."""
        elapsed = max(self._clock() - self._started, 1e-9)
        periods = max(self._n - 1, 1)
        mean = self._period_sum / periods
        var = max(self._period_sq / periods - mean * mean, 0.0)
        return {
            "rate_hz": self._n / elapsed,
            "period_mean_us": mean * 1e6,
            "period_jitter_us": math.sqrt(var) * 1e6,
            "period_max_us": self._period_max * 1e6,
            "callback_mean_us": self._busy_sum / max(self._n, 1) * 1e6,
            "callback_max_us": self._busy_max * 1e6,
        }
