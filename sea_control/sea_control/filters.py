"""Continuous low-pass prototypes used by the DOB (Q1) and the feedforward (Q2)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["butterworth2", "critically_damped2", "lowpass2"]


def _omega(cutoff_hz: float) -> float:
    """2 pi cutoff_hz [rad/s]; a cut-off that is not positive and finite is refused
    here, not turned into a filter with NaN coefficients."""
    if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
        raise ValueError(f"low-pass cut-off must be a positive finite frequency, "
                         f"got {cutoff_hz!r} Hz")
    return 2.0 * math.pi * cutoff_hz


def butterworth2(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Q = wc^2 / (s^2 + sqrt(2) wc s + wc^2), eq. (12); wc = 2 pi cutoff_hz."""
    wc = _omega(cutoff_hz)
    return np.array([wc * wc]), np.array([1.0, math.sqrt(2.0) * wc, wc * wc])


def critically_damped2(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Q = wc^2 / (s + wc)^2: a double real pole, no overshoot."""
    wc = _omega(cutoff_hz)
    return np.array([wc * wc]), np.array([1.0, 2.0 * wc, wc * wc])


def lowpass2(form: str, cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        return {"butterworth": butterworth2, "critically_damped": critically_damped2}[form](
            cutoff_hz)
    except KeyError:
        raise ValueError(f"unknown low-pass form {form!r}: butterworth, critically_damped") \
            from None
