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
        self.lanes = n = len(laws)
        pids = [law.pid for law in laws]
        self.kp = np.array([p.kp for p in pids])
        self.half_ki_dt = np.array([0.5 * p.ki * p.dt for p in pids])
        self.use_ff = np.array([law.ff is not None for law in laws])
        self.all_ff = bool(self.use_ff.all())
        with_ff = [law.ff.filter for law in laws if law.ff is not None]
        # one bank: the derivative filters of the lanes, then (with any feedforward)
        # the feedforward filters (a lane without one: any, its output unused)
        self.has_ff = bool(with_ff)
        filters = [p.derivative_filter for p in pids]
        if self.has_ff:
            filters += [law.ff.filter if law.ff is not None else with_ff[0] for law in laws]
        self.bank = FilterBank(filters, (len(filters),))
        self._inputs = np.zeros(len(filters))
        self.integral = np.zeros(n)
        self.e_prev = np.zeros(n)

    def step(self, reference: np.ndarray, deflection: np.ndarray, low: np.ndarray,
             high: np.ndarray) -> np.ndarray:
        """theta_d_ref, theta_d [rad] and the unclipped window of u_c [N m] -> u_c [N m]."""
        n = self.lanes
        error = reference - deflection
        if self.has_ff:
            x = self._inputs
            x[:n] = error
            x[n:] = reference
            out = self.bank.step(x)
            u_ff = out[n:] if self.all_ff else np.where(self.use_ff, out[n:], 0.0)
        else:
            out = self.bank.step(error)
            u_ff = 0.0
        candidate = self.integral + self.half_ki_dt * (error + self.e_prev)
        p_d = self.kp * error + out[:n]
        total = p_d + candidate + u_ff
        winding_out = ((total > high) & (error > 0)) | ((total < low) & (error < 0))
        self.integral = np.where(winding_out, self.integral, candidate)
        self.e_prev = error
        return p_d + self.integral + u_ff

    def clear(self, lanes: np.ndarray) -> None:
        self.bank.clear(np.concatenate((lanes, lanes)) if self.has_ff else lanes)
        self.integral[lanes] = 0.0
        self.e_prev[lanes] = 0.0
