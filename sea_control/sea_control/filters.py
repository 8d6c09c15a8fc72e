"""Continuous low-pass prototypes used by the DOB (Q1) and the feedforward (Q2)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["butterworth2", "critically_damped2", "lowpass2"]


def butterworth2(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Q = wc^2 / (s^2 + sqrt(2) wc s + wc^2), eq. (12); wc = 2 pi cutoff_hz."""
    wc = 2.0 * math.pi * cutoff_hz
    return np.array([wc * wc]), np.array([1.0, math.sqrt(2.0) * wc, wc * wc])


def critically_damped2(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Q = wc^2 / (s + wc)^2: a double real pole, no overshoot."""
    wc = 2.0 * math.pi * cutoff_hz
    return np.array([wc * wc]), np.array([1.0, 2.0 * wc, wc * wc])


def lowpass2(form: str, cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        return {"butterworth": butterworth2, "critically_damped": critically_damped2}[form](
            cutoff_hz)
    except KeyError:
        raise ValueError(f"unknown low-pass form {form!r}: butterworth, critically_damped") \
            from None
