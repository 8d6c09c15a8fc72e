"""The controller modes of the paper and their ablations, behind one step call.

A mode is a feedback law (MPC, FF+PID or PID) with or without DOB compensation:

    u_c = law(theta_d_ref, theta_d)          controller output [N m]
    tau = sat(u_c - d_hat)  (with DOB)       motor torque command [N m]
    tau = sat(u_c)          (without)

The DOB itself runs outside (``sea_control.dob``; its own node in ROS) and hands
its newest estimate in. ``ForceController`` is what the in-process runs and the
controller node both use.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sea_control.ff_pid import Feedforward, PidController
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_control.params import StackConfig

__all__ = ["MODES", "ModeSpec", "SolverStatus", "ControlOutput", "ForceController",
           "check_mode"]


class SolverStatus(enum.IntEnum):
    """Mirrors the SOLVER_* constants of sea_msgs/MotorTorqueCommand."""
    NONE = 0           # the law has no solver
    OK = 1
    FALLBACK = 2       # OSQP failed or hit its cap; the exact active-set move used
    STALE_STATE = 3    # no fresh state: zero torque
    INVALID_INPUT = 4  # non-finite reference or measurement: zero torque


@dataclass(frozen=True)
class ModeSpec:
    law: str        # 'mpc' | 'ff_pid' | 'pid'
    use_dob: bool
    description: str


MODES: dict[str, ModeSpec] = {
    "mpc": ModeSpec("mpc", False, "MPC (Controller 1)"),
    "mpc_dob": ModeSpec("mpc", True, "MPC with DOB (Controller 2)"),
    "ff_pid_dob": ModeSpec("ff_pid", True, "feedforward + PID with DOB (Controller 3)"),
    "pid": ModeSpec("pid", False, "PID alone (ablation)"),
    "ff_pid": ModeSpec("ff_pid", False, "feedforward + PID without DOB (ablation)"),
    "pid_dob": ModeSpec("pid", True, "PID with DOB, no feedforward (ablation)"),
}
PAPER_MODES = ("mpc", "mpc_dob", "ff_pid_dob")


def check_mode(mode: str) -> ModeSpec:
    """The spec of ``mode``; an unknown name raises ValueError listing the valid ones."""
    try:
        return MODES[mode]
    except (KeyError, TypeError):
        raise ValueError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}") from None


@dataclass
class ControlOutput:
    motor_torque: float              # tau, what goes to the motor [N m]
    controller_output: float         # u_c [N m]
    disturbance_compensation: float  # d_hat subtracted [N m] (0 without DOB)
    saturated: bool
    solver_status: SolverStatus
    solve_time_us: float
    mode: str


class _MpcLaw:
    def __init__(self, cfg: StackConfig, nominal: NominalPlant):
        self.mpc = ModelPredictiveController(nominal, cfg.mpc, cfg.sample_time_s,
                                             cfg.plant.spring_stiffness,
                                             cfg.plant.motor_torque_limit)

    def handover(self, u_c: float, reference: float, deflection: float) -> None:
        """Cold start from steady state (after a zero-torque hold)."""
        self.mpc.reset(u_prev=u_c, measured_output=self.mpc.output_of(deflection))

    def track(self, reference: float, deflection: float, u_c: float) -> None:
        self.mpc.track(deflection, u_c)

    def catch_up(self, reference: float, deflection: float, u_c: float) -> None:
        """A period this law should have run but did not: its estimator predicts
        with what was applied (no QP: the move would not be sent)."""
        self.mpc.track(deflection, u_c)

    def rebase(self, u_c: float) -> None:
        """Make the next move start from ``u_c`` (hand-over from another law, or the
        DOB's compensation dropped or taken back) without stepping the torque."""
        self.mpc.shift_input(u_c)

    def step(self, reference, deflection, preview):
        sol = self.mpc.step(deflection, reference if preview is None else preview)
        status = SolverStatus.OK if sol.solved else SolverStatus.FALLBACK
        return sol.u, status, sol.solve_time_us


class _PidLaw:
    """PID with optional feedforward (the 'ff_pid' law; 'pid' without it)."""

    def __init__(self, cfg: StackConfig, nominal: NominalPlant, use_ff: bool):
        f = cfg.ff_pid
        self.pid = PidController(f, cfg.sample_time_s, cfg.plant.motor_torque_limit)
        self.ff = Feedforward(nominal, f.q2_form, f.q2_cutoff_hz, cfg.sample_time_s) \
            if use_ff else None
        self._ff_dc = 1.0 / nominal.dc_gain
        self._last_output = 0.0

    def handover(self, u_c: float, reference: float, deflection: float) -> None:
        """Cold start from steady state (after a zero-torque hold)."""
        u_ff = 0.0
        if self.ff is not None:
            self.ff.reset(reference)
            u_ff = self._ff_dc * reference
        self.pid.reset(integral_torque=u_c - u_ff - self.pid.kp * (reference - deflection))
        self._last_output = u_c

    def track(self, reference: float, deflection: float, u_c: float) -> None:
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        self.pid.track(reference - deflection, u_ff, u_c)
        self._last_output = u_c

    def rebase(self, u_c: float) -> None:
        self.pid.integral += u_c - self._last_output
        self._last_output = u_c

    def catch_up(self, reference: float, deflection: float, u_c: float) -> None:
        """A period this law should have run but did not: the feedforward and the PID
        advance as if it had (tracking the applied torque instead would cancel the
        feedforward's progress)."""
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        self.pid.step(reference - deflection, offset=u_ff)

    def step(self, reference, deflection, preview):
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        _, u = self.pid.step(reference - deflection, offset=u_ff)
        self._last_output = u
        return u, SolverStatus.NONE, 0.0


class ForceController:
    """One mode's control law plus DOB compensation and the motor torque limit.

    Parameters
    ----------
    cfg : StackConfig
    mode : str
        One of ``MODES``.
    """

    def __init__(self, cfg: StackConfig, mode: str):
        self.cfg = cfg
        self.nominal = NominalPlant.from_params(cfg.plant)
        self.limit = cfg.plant.motor_torque_limit
        self.spec = check_mode(mode)
        self.mode = mode
        self.last = ControlOutput(0.0, 0.0, 0.0, False, SolverStatus.NONE, 0.0, mode)
        self.invalid_inputs = 0
        # Every law exists from the start and the idle ones track the plant (their
        # estimator and filters stay current), so any switch is bumpless.
        self._laws = {"mpc": _MpcLaw(cfg, self.nominal),
                      "ff_pid": _PidLaw(cfg, self.nominal, use_ff=True),
                      "pid": _PidLaw(cfg, self.nominal, use_ff=False)}
        self._law = self._laws[self.spec.law]

    @property
    def mpc(self) -> ModelPredictiveController:
        return self._laws["mpc"].mpc

    def law(self, name: str):
        """The law object behind ``MODES[...].law`` ('mpc', 'ff_pid', 'pid'): its
        ``.mpc``, or ``.pid`` and ``.ff`` (None for 'pid'), for analysis."""
        return self._laws[name]

    def set_mode(self, mode: str, reference: float, deflection: float,
                 disturbance_estimate: float = 0.0) -> None:
        """Switch law bumplessly: the new law starts from the state that reproduces
        the torque last sent, so the first new command differs from it only by what
        the new law itself asks. Unknown names raise ValueError; nothing changes."""
        spec = check_mode(mode)
        if mode == self.mode:
            return
        law = self._laws[spec.law]
        d_hat = disturbance_estimate if (spec.use_dob and math.isfinite(disturbance_estimate)) \
            else 0.0
        law.rebase(self.last.motor_torque + d_hat)
        self._law, self.spec, self.mode = law, spec, mode

    def take_over(self, previous: "ForceController", reference: float, deflection: float,
                  disturbance_estimate: float = 0.0) -> None:
        """Continue from ``previous`` (e.g. after new gains were loaded): every law
        starts at steady state for the torque ``previous`` last sent."""
        self.last = previous.last
        d_hat = disturbance_estimate if (self.spec.use_dob and math.isfinite(disturbance_estimate)) \
            else 0.0
        for law in self._laws.values():
            law.handover(previous.last.motor_torque + d_hat, reference, deflection)

    def catch_up(self, missed: int, reference_before: float, reference: float,
                 deflection_before: float, deflection: float, applied_torque: float,
                 disturbance_estimate: float = 0.0) -> None:
        """Advance every law over ``missed`` periods whose states never came (real
        time on a busy host), before ``step`` answers the current one.

        Reference and deflection [rad] are interpolated between the last sample
        answered and this one; ``applied_torque`` [N m] is what the plant reports
        it held meanwhile. Without this, each law steps once over the gap and its
        filters and estimator fall behind the plant: in 2 s of scenario 3 with 3
        states in every 10 missed, MPC+DOB went from 0.055 to 1.35 N m RMS (caught
        up: 0.056), FF+PID+DOB from 0.45 to 1.91 (0.48); tests/test_catch_up.py.
        """
        values = (reference_before, reference, deflection_before, deflection, applied_torque)
        if missed <= 0 or not all(math.isfinite(v) for v in values) \
                or self.last.solver_status in (SolverStatus.INVALID_INPUT,
                                               SolverStatus.STALE_STATE):
            return  # nothing to catch up, or the laws restart from zero torque anyway
        d_hat = disturbance_estimate if self.spec.use_dob \
            and math.isfinite(disturbance_estimate) else 0.0
        n = missed + 1
        for j in range(1, n):
            f = j / n
            ref = reference_before + f * (reference - reference_before)
            defl = deflection_before + f * (deflection - deflection_before)
            for law in self._laws.values():
                if law is self._law:
                    law.catch_up(ref, defl, applied_torque + d_hat)
                else:
                    law.track(ref, defl, applied_torque)

    def hold_zero(self, status: SolverStatus) -> ControlOutput:
        """Zero torque (stale state, bad input); the laws restart bumplessly after."""
        self.last = ControlOutput(0.0, 0.0, 0.0, False, status, 0.0, self.mode)
        return self.last

    def step(self, reference: float, deflection: float, disturbance_estimate: float = 0.0,
             preview=None) -> ControlOutput:
        """One control period.

        reference : desired deflection theta_d_ref[k] [rad] (= tau_ref / K).
        deflection : measured theta_d[k] [rad].
        disturbance_estimate : d_hat [N m] from the DOB (ignored without DOB).
        preview : optional r[k+1..k+P] [rad] for the MPC's reference preview.
        """
        if not (math.isfinite(reference) and math.isfinite(deflection)):
            self.invalid_inputs += 1
            return self.hold_zero(SolverStatus.INVALID_INPUT)
        if self.last.solver_status in (SolverStatus.INVALID_INPUT, SolverStatus.STALE_STATE):
            self._law.handover(0.0, reference, deflection)
        u_c, status, solve_us = self._law.step(reference, deflection, preview)
        d_hat = 0.0
        if self.spec.use_dob:
            if math.isfinite(disturbance_estimate):
                d_hat = disturbance_estimate
            else:
                self.invalid_inputs += 1
        tau = u_c - d_hat
        saturated = not -self.limit <= tau <= self.limit
        tau = min(max(tau, -self.limit), self.limit)
        if not math.isfinite(tau):  # belt and braces: nothing non-finite reaches a motor
            return self.hold_zero(SolverStatus.INVALID_INPUT)
        for law in self._laws.values():
            if law is not self._law:
                law.track(reference, deflection, tau)
        self.last = ControlOutput(tau, u_c, d_hat, saturated, status, solve_us, self.mode)
        return self.last
