"""The 'ff_pid' and 'pid' laws over lanes: the core's ``Feedforward`` filter and
``PidController`` gains and derivative filter of each lane, stepped as
``_PidLaw.step`` and ``PidController.step`` step them (conditional-integration
anti-windup on the window the motor torque leaves unclipped)."""
from __future__ import annotations

import numpy as np

from sea_sim.batch.filters import FilterBank

__all__ = ["BatchPid"]


class BatchPid:
    """Parameters
    ----------
    laws : list
        Each lane's ``ForceController.law('ff_pid')`` or ``law('pid')`` (its ``.pid``
        and ``.ff``, None without feedforward).
    """

    def __init__(self, laws):
        lanes = (len(laws),)
        pids = [law.pid for law in laws]
        self.kp = np.array([p.kp for p in pids])
        self.half_ki_dt = np.array([0.5 * p.ki * p.dt for p in pids])
        self.derivative = FilterBank([p.derivative_filter for p in pids], lanes)
        self.use_ff = np.array([law.ff is not None for law in laws])
        with_ff = [law.ff.filter for law in laws if law.ff is not None]
        self.ff = FilterBank([law.ff.filter if law.ff is not None else with_ff[0]
                              for law in laws], lanes) if with_ff else None
        self.integral = np.zeros(lanes)
        self.e_prev = np.zeros(lanes)

    def step(self, reference: np.ndarray, deflection: np.ndarray, low: np.ndarray,
             high: np.ndarray) -> np.ndarray:
        """theta_d_ref, theta_d [rad] and the unclipped window of u_c [N m] -> u_c [N m]."""
        u_ff = 0.0
        if self.ff is not None:
            u_ff = np.where(self.use_ff, self.ff.step(reference), 0.0)
        error = reference - deflection
        candidate = self.integral + self.half_ki_dt * (error + self.e_prev)
        p_d = self.kp * error + self.derivative.step(error)
        total = p_d + candidate + u_ff
        winding_out = ((total > high) & (error > 0)) | ((total < low) & (error < 0))
        self.integral = np.where(winding_out, self.integral, candidate)
        self.e_prev = error
        return p_d + self.integral + u_ff

    def clear(self, lanes: np.ndarray) -> None:
        self.derivative.clear(lanes)
        if self.ff is not None:
            self.ff.clear(lanes)
        self.integral[lanes] = 0.0
        self.e_prev[lanes] = 0.0
