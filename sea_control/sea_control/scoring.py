"""Scores of a run: the paper's Table III metric and what it is compared against,
and :class:`RunResult`, one run's trajectory (an in-process simulation's, or one
read back from a recording by ``sea_control.recording.score``)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["RunResult", "rms_tracking_error", "ratio_to_paper"]


def rms_tracking_error(reference_torque, spring_torque) -> float:
    """RMS of tau_ref - K theta_d over the run [N m] (Table III)."""
    ref = np.asarray(reference_torque, dtype=float)
    meas = np.asarray(spring_torque, dtype=float)
    if ref.shape != meas.shape or ref.size == 0:
        raise ValueError(f"need two equal, non-empty series, got {ref.shape} and {meas.shape}")
    return float(np.sqrt(np.mean((ref - meas) ** 2)))


def ratio_to_paper(ours: float, paper: float) -> float:
    return ours / paper


@dataclass
class RunResult:
    """One scenario under one mode, sample by sample."""
    scenario: str
    mode: str
    time_s: np.ndarray
    reference_torque: np.ndarray       # tau_ref [N m]
    spring_torque: np.ndarray          # K theta_d [N m]
    motor_torque: np.ndarray           # tau [N m]
    controller_output: np.ndarray      # u_c [N m]
    disturbance_estimate: np.ndarray   # d_hat [N m]
    fallbacks: int = 0
    saturated_steps: int = 0
    diverged: bool = False               # stopped early (see sea_sim.sim.inprocess.run_closed_loop)
    step_time_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solve_time_us: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def rms_error(self) -> float:
        return rms_tracking_error(self.reference_torque, self.spring_torque)
