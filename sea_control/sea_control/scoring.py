"""Scores of a run: the paper's Table III metric and what it is compared against."""
from __future__ import annotations

import numpy as np

__all__ = ["rms_tracking_error", "ratio_to_paper"]


def rms_tracking_error(reference_torque, spring_torque) -> float:
    """RMS of tau_ref - K theta_d over the run [N m] (Table III)."""
    ref = np.asarray(reference_torque, dtype=float)
    meas = np.asarray(spring_torque, dtype=float)
    if ref.shape != meas.shape or ref.size == 0:
        raise ValueError(f"need two equal, non-empty series, got {ref.shape} and {meas.shape}")
    return float(np.sqrt(np.mean((ref - meas) ** 2)))


def ratio_to_paper(ours: float, paper: float) -> float:
    return ours / paper
