"""The controller modes of the paper and their ablations, behind one step call.

A mode is a feedback law (MPC, FF+PID or PID) with or without DOB compensation:

    u_c = law(theta_d_ref, theta_d)          controller output [N m]
    tau = sat(u_c - d_hat)  (with DOB)       motor torque command [N m]
    tau = sat(u_c)          (without)

The DOB itself runs outside (``sea_control.dob``; its own node in ROS) and hands
its newest estimate in. With ``dob.form: current_torque`` that estimate leaves
out the q0 tau[k] part of d_hat (it depends on the torque being decided), and
this closes the loop exactly: tau = sat((u_c - estimate) / (1 - q0)). The limit
acts on tau, after the DOB term; the PID's anti-windup sees that same limit.
Entering a DOB mode from one without, the compensation moves from what the law
took up when the DOB was dropped to d_hat over ``safety.dob_ramp_in_s``; leaving
it, the law takes up the compensation low-passed over that span and the rest of
it ramps out (``set_mode``).
``ForceController`` is what the in-process runs and the controller node both use.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.ff_pid import Feedforward, PidController
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_control.params import StackConfig
from sea_control.periods import across_gap, planned_periods

__all__ = ["MODES", "ModeSpec", "SolverStatus", "ControlOutput", "ForceController",
           "check_mode"]

_NO_PLAN = np.zeros(0)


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
    disturbance_compensation: float  # d_hat for the tau sent [N m] (0 without DOB)
    saturated: bool
    solver_status: SolverStatus
    solve_time_us: float
    mode: str
    # tau [N m] for the periods after this one, as far as the law plans (MPC: its
    # M moves with this period's compensation; FF+PID: none), at most
    # plan_periods of them: what the plant or driver applies when the next
    # command is late (safety.late_command: plan)
    planned_motor_torque: np.ndarray = field(default_factory=lambda: _NO_PLAN)


class _MpcLaw:
    def __init__(self, cfg: StackConfig, nominal: NominalPlant):
        self.mpc = ModelPredictiveController(nominal, cfg.mpc, cfg.sample_time_s,
                                             cfg.plant.spring_stiffness,
                                             cfg.plant.motor_torque_limit)

    def handover(self, u_c: float, reference: float, deflection: float,
                 previous: "_MpcLaw | None" = None) -> None:
        """Start from ``u_c`` (new gains, ``take_over``): with ``previous`` (the MPC
        of the controller being replaced) on the same model, its estimator's state
        goes on (``continue_from``: new weights change the moves, not what the plant
        is doing); otherwise a cold start from steady state at ``u_c``."""
        if previous is not None and self.mpc.continue_from(previous.mpc, u_c):
            return
        self.mpc.reset(u_prev=u_c, measured_output=self.mpc.output_of(deflection))

    def restart(self, reference: float, deflection: float) -> None:
        """After a zero-torque hold: from zero torque at the measured deflection (the
        move penalty makes the return to the reference gradual), the deflection in
        the model's state (``restart_at``)."""
        self.mpc.restart_at(self.mpc.output_of(deflection), u_prev=0.0)

    def track(self, reference: float, deflection: float, u_c: float) -> None:
        self.mpc.track(deflection, u_c)

    def catch_up(self, reference: float, deflection: float, u_c: float, window=None) -> None:
        """A period this law should have run but did not: its estimator predicts
        with what was applied (no QP: the move would not be sent)."""
        self.mpc.track(deflection, u_c)

    def rebase(self, u_c: float, same_law: bool = False) -> None:
        """Make the next move start from ``u_c`` (hand-over from another law, or the
        DOB's compensation dropped or taken back: ``same_law``, which keeps the MPC's
        sampling instants) without stepping the torque."""
        self.mpc.shift_input(u_c, solve_next=not same_law)

    def step(self, reference, deflection, preview, window=None):
        # ``window``: unused, the QP keeps u_c within the limit itself
        sol = self.mpc.step(deflection, reference if preview is None else preview)
        status = SolverStatus.OK if sol.solved else SolverStatus.FALLBACK
        return sol.u, status, sol.solve_time_us

    def planned_inputs(self) -> np.ndarray:
        return self.mpc.planned_inputs()


class _PidLaw:
    """PID with optional feedforward (the 'ff_pid' law; 'pid' without it)."""

    def __init__(self, cfg: StackConfig, nominal: NominalPlant, use_ff: bool):
        f = cfg.ff_pid
        self.pid = PidController(f, cfg.sample_time_s, cfg.plant.motor_torque_limit)
        self.ff = Feedforward(nominal, f.q2_form, f.q2_cutoff_hz, cfg.sample_time_s) \
            if use_ff else None
        self._ff_dc = 1.0 / nominal.dc_gain
        self._last_output = 0.0

    def handover(self, u_c: float, reference: float, deflection: float,
                 previous: "_PidLaw | None" = None) -> None:
        """Start from ``u_c`` (new gains, ``take_over``): the integrator takes up
        what the feedforward, P and D terms do not give. With ``previous`` (this law
        of the controller being replaced), the feedforward and the derivative
        filter go on from where they stand when the change left their designs as
        they were; otherwise they start from steady state (the feedforward at the
        reference, the derivative at rest), which in the middle of a motion steps
        their outputs: a 1 % change of ``kp`` at a sine's peak would double the
        force error for half a second."""
        if self.ff is not None and previous is not None and previous.ff is not None \
                and self.ff.continue_from(previous.ff):
            u_ff = self.ff.last
        elif self.ff is not None:
            self.ff.reset(reference)
            u_ff = self._ff_dc * reference
        else:
            u_ff = 0.0
        if previous is None or not self.pid.continue_from(previous.pid):
            self.pid.reset()
        self.pid.integral = (u_c - u_ff - self.pid.kp * (reference - deflection)
                             - self.pid.last_derivative)
        self._last_output = u_c

    def restart(self, reference: float, deflection: float) -> None:
        """After a zero-torque hold: the law as at the start of a run, from the force
        the spring holds now. The feedforward restarts at steady state at the
        measured deflection, so it answers only the step from there to the
        reference: at a run's start (deflection 0) that is a new law exactly; after
        a short gap the spring has relaxed a little and the step is small (a
        feedforward restarted from zero answered the whole reference again after
        each gap and drove a starved loop past the envelope, sea_sim.bench.starvation).
        Not ``handover`` to zero torque: that sets the integrator to cancel the whole
        feedforward, and with K_i this small the cancellation outlived the run
        (FF+PID+DOB through the nodes, which start from a zero-torque hold, tracked
        scenario 1 at 9.9 N m RMS against 0.83 in-process)."""
        if self.ff is not None:
            self.ff.reset(deflection if math.isfinite(deflection) else 0.0)
        self.pid.reset(0.0)
        self._last_output = 0.0

    def track(self, reference: float, deflection: float, u_c: float) -> None:
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        self.pid.track(reference - deflection, u_ff, u_c)
        self._last_output = u_c

    def rebase(self, u_c: float, same_law: bool = False) -> None:
        self.pid.integral += u_c - self._last_output
        self._last_output = u_c

    def catch_up(self, reference: float, deflection: float, u_c: float, window=None) -> None:
        """A period this law should have run but did not: the feedforward and the PID
        advance as if it had (tracking the applied torque instead would cancel the
        feedforward's progress)."""
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        self.pid.step(reference - deflection, offset=u_ff, window=window)

    def step(self, reference, deflection, preview, window=None):
        """u_c = feedforward + PID [N m], not clipped: the limit acts on the motor
        torque; ``window`` (low, high) is the u_c range that stays inside it, for
        the anti-windup."""
        u_ff = self.ff.step(reference) if self.ff is not None else 0.0
        out, _ = self.pid.step(reference - deflection, offset=u_ff, window=window)
        u = out + u_ff
        self._last_output = u
        return u, SolverStatus.NONE, 0.0

    def planned_inputs(self) -> np.ndarray:
        return _NO_PLAN   # no model to plan with: a late period holds the last torque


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
        # planned torques a command carries: none with late_command hold (no cost)
        self.plan_periods = planned_periods(cfg.safety, cfg.sample_time_s)
        # q0 of the current-torque DOB (0 for the forms that need no closing here)
        self.torque_feedthrough = DisturbanceObserver.from_params(
            self.nominal, cfg.dob, cfg.sample_time_s).torque_feedthrough \
            if cfg.dob.form == "current_torque" else 0.0
        # The compensation applied is dob_base_nm + dob_share * (estimate - base):
        # the estimate itself (share 1) but while it ramps in (set_mode).
        self.dob_ramp_periods = round(cfg.safety.dob_ramp_in_s / cfg.sample_time_s)
        self.dob_share, self.dob_base_nm = 1.0, 0.0
        self._taken_up_nm = 0.0   # the compensation the law took up when the DOB was dropped
        # After a drop, the part of the compensation the law did not take up, ramping
        # out; what it takes up is the compensation low-passed over the ramp's span.
        self.dob_residual_nm, self._residual_step_nm = 0.0, 0.0
        self._compensation_lp_nm = 0.0
        self._lp_gain = 1.0 / self.dob_ramp_periods if self.dob_ramp_periods else 1.0

    def _planned_torques(self, estimate: float, q0: float) -> np.ndarray:
        """The law's planned u_c as motor torques with this period's compensation,
        clipped; none if any is not finite. Python floats: a handful of values,
        where numpy's per-call cost would dominate the 1 kHz step."""
        raw = self._law.planned_inputs()[:self.plan_periods]
        if not raw.size:
            return _NO_PLAN
        scale, lim = 1.0 / (1.0 - q0), self.limit
        values = [(u - estimate) * scale for u in raw.tolist()]
        if not all(map(math.isfinite, values)):
            return _NO_PLAN
        return np.array([min(max(v, -lim), lim) for v in values])

    @property
    def mpc(self) -> ModelPredictiveController:
        return self._laws["mpc"].mpc

    def law(self, name: str):
        """The law object behind ``MODES[...].law`` ('mpc', 'ff_pid', 'pid'): its
        ``.mpc``, or ``.pid`` and ``.ff`` (None for 'pid'), for analysis."""
        return self._laws[name]

    def set_mode(self, mode: str, reference: float, deflection: float,
                 disturbance_estimate: float = 0.0, cold: bool = False) -> None:
        """Switch law bumplessly: the new law starts from the state that reproduces
        the torque last sent, so the first new command differs from it only by what
        the new law itself asks. ``cold`` (the fallback taking over from a law that
        lost its timing): another law restarts from the measured deflection instead
        (``restart``), so it does not inherit the torque of a law that could not
        hold the loop (a starved MPC had wound the motor up to 2.3 N m, and a
        bumpless FF+PID kept it in its integrator: the spring left the envelope,
        sea_sim.bench.starvation). Unknown names raise ValueError; nothing changes."""
        spec = check_mode(mode)
        if mode == self.mode:
            return
        law = self._laws[spec.law]
        restart = cold and law is not self._law and math.isfinite(deflection)
        if self.spec.use_dob and not spec.use_dob:
            # Dropped: the law takes up the compensation low-passed, and the rest of
            # what was sent ramps out; the law took up the last compensation
            # itself, a sample of the estimate's noise included (~0.2 N m at the
            # sweep's largest deflection noise), and FF+PID's slow integrator kept
            # it: the force sagged to 6.7 N m of 10 (docs/safety.md).
            sent = self.last.disturbance_compensation
            self._taken_up_nm = self._compensation_lp_nm if self.dob_ramp_periods else sent
            self.dob_residual_nm = 0.0 if restart else sent - self._taken_up_nm
            self._residual_step_nm = self.dob_residual_nm * self._lp_gain
        if spec.use_dob and not self.spec.use_dob and self.dob_ramp_periods > 0:
            # Taken back: the law gives back what it took up at the drop, and the
            # compensation moves from that to the estimate over safety.dob_ramp_in_s.
            # Not the law shifted by the whole estimate at once: in a transient the
            # estimate is the model error's swing, and the law, shifted by it as if
            # it were a slow disturbance, ran the spring to 36-58 N m on a square
            # edge and 25-30 N m after a disturbance step where 10-12 is usual. Nor
            # the compensation ramped from zero: the law keeps what it took up, and
            # FF+PID+DOB (K_i = 0.1) compensated a steady 10 N m twice for seconds
            # (docs/safety.md, "The DOB taken back"). The ramp starts from what is
            # applied now: what the law took up plus what is left of the rest (which
            # the law must not take up either: it would keep the drop's noise).
            self.dob_share = 0.0
            self.dob_base_nm = 0.0 if restart else self._taken_up_nm + self.dob_residual_nm
            self.dob_residual_nm = 0.0
        if restart:
            law.restart(reference, deflection)
        else:
            law.rebase(self._law_output(self.last.motor_torque, disturbance_estimate,
                                        spec.use_dob), same_law=law is self._law)
        self._law, self.spec, self.mode = law, spec, mode

    def take_over(self, previous: "ForceController", reference: float, deflection: float,
                  disturbance_estimate: float = 0.0) -> None:
        """Continue from ``previous`` (e.g. after new gains were loaded): every law
        starts at steady state for the torque ``previous`` last sent."""
        self.last = previous.last
        if self.dob_ramp_periods:
            self.dob_share, self.dob_base_nm = previous.dob_share, previous.dob_base_nm
            self.dob_residual_nm = previous.dob_residual_nm
            self._residual_step_nm = previous._residual_step_nm
        self._taken_up_nm = previous._taken_up_nm
        self._compensation_lp_nm = previous._compensation_lp_nm
        u_c = self._law_output(previous.last.motor_torque, disturbance_estimate,
                               self.spec.use_dob)
        for name, law in self._laws.items():
            law.handover(u_c, reference, deflection, previous._laws.get(name))

    def bridge_gap(self, missed: int, zero_after: int, reference_before: float,
                   reference: float, deflection_before: float, deflection: float,
                   applied_torque: float, disturbance_estimate: float = 0.0) -> str:
        """Before ``step`` answers a state that follows ``missed`` states nobody saw
        (real time: the controller takes the newest only). A gap of ``zero_after``
        periods or more (as long as the plant's command watchdog: it holds zero
        torque by now) restarts the laws from zero torque; a shorter one is caught
        up (``catch_up``). Returns "zero", "caught_up" or "" (no gap)."""
        if missed >= zero_after:
            self.hold_zero(SolverStatus.STALE_STATE)
            return "zero"
        if missed > 0:
            self.catch_up(missed, reference_before, reference, deflection_before, deflection,
                          applied_torque, disturbance_estimate)
            return "caught_up"
        return ""

    def catch_up(self, missed: int, reference_before: float, reference: float,
                 deflection_before: float, deflection: float, applied_torque: float,
                 disturbance_estimate: float = 0.0) -> None:
        """Advance every law over ``missed`` periods whose states never came (real
        time on a busy host), before ``step`` answers the current one.

        Reference and deflection [rad] are interpolated between the last sample
        answered and this one; ``applied_torque`` [N m] is what the plant reports
        it held meanwhile (``periods.across_gap``). Without this, each law would step
        once over the gap and its filters and estimator fall behind the plant
        (sea_sim/test/test_catch_up.py compares both on a plant).
        """
        values = (reference_before, reference, deflection_before, deflection, applied_torque)
        if missed <= 0 or not all(math.isfinite(v) for v in values) \
                or self.last.solver_status in (SolverStatus.INVALID_INPUT,
                                               SolverStatus.STALE_STATE):
            return  # nothing to catch up, or the laws restart from zero torque anyway
        u_c = self._law_output(applied_torque, disturbance_estimate, self.spec.use_dob)
        window = self._window(*self._compensation_terms(disturbance_estimate, self.spec.use_dob))
        for ref, defl in across_gap(missed, (reference_before, deflection_before),
                                    (reference, deflection)):
            for law in self._laws.values():
                if law is self._law:
                    law.catch_up(ref, defl, u_c, window)
                else:
                    law.track(ref, defl, applied_torque)

    def _compensation_terms(self, disturbance_estimate: float, use_dob: bool
                            ) -> tuple[float, float]:
        """(estimate [N m], q0) the command is built from: without DOB what is left
        of the compensation after a drop (0 once it has ramped out), with DOB but
        without a finite estimate (0, 0)."""
        if not use_dob:
            return self.dob_residual_nm, 0.0
        if math.isfinite(disturbance_estimate):
            share = self.dob_share
            return (self.dob_base_nm + share * (disturbance_estimate - self.dob_base_nm),
                    share * self.torque_feedthrough)
        return 0.0, 0.0

    def _law_output(self, torque: float, disturbance_estimate: float, use_dob: bool) -> float:
        """The u_c [N m] that yields motor torque ``torque`` [N m] with this estimate:
        where a law starts so that the torque does not step."""
        estimate, q0 = self._compensation_terms(disturbance_estimate, use_dob)
        return (1.0 - q0) * torque + estimate

    def _window(self, estimate: float, q0: float) -> tuple[float, float]:
        """The u_c range [N m] whose motor torque stays inside the limit."""
        half = (1.0 - q0) * self.limit
        return estimate - half, estimate + half

    def hold_zero(self, status: SolverStatus) -> ControlOutput:
        """Zero torque (stale state, bad input); the laws restart bumplessly after."""
        self.last = ControlOutput(0.0, 0.0, 0.0, False, status, 0.0, self.mode)
        return self.last

    def step(self, reference: float, deflection: float, disturbance_estimate: float = 0.0,
             preview=None) -> ControlOutput:
        """One control period.

        reference : desired deflection theta_d_ref[k] [rad] (= tau_ref / K).
        deflection : measured theta_d[k] [rad].
        disturbance_estimate : the DOB's estimate [N m] (ignored without DOB; with
            ``dob.form: current_torque`` without its q0 tau[k] part).
        preview : optional r[k+1..k+P] [rad] for the MPC's reference preview.
        """
        if not (math.isfinite(reference) and math.isfinite(deflection)):
            self.invalid_inputs += 1
            return self.hold_zero(SolverStatus.INVALID_INPUT)
        if self.last.solver_status in (SolverStatus.INVALID_INPUT, SolverStatus.STALE_STATE):
            self._law.restart(reference, deflection)
            self.dob_residual_nm = 0.0   # from zero torque: nothing left to ramp out
        if self.spec.use_dob and not math.isfinite(disturbance_estimate):
            self.invalid_inputs += 1
        estimate, q0 = self._compensation_terms(disturbance_estimate, self.spec.use_dob)
        u_c, status, solve_us = self._law.step(reference, deflection, preview,
                                               self._window(estimate, q0))
        tau = (u_c - estimate) / (1.0 - q0)
        saturated = not -self.limit <= tau <= self.limit
        tau = min(max(tau, -self.limit), self.limit)
        if not math.isfinite(tau):  # belt and braces: nothing non-finite reaches a motor
            return self.hold_zero(SolverStatus.INVALID_INPUT)
        d_hat = estimate - q0 * tau
        plan = self._planned_torques(estimate, q0) if self.plan_periods else _NO_PLAN
        for law in self._laws.values():
            if law is not self._law:
                law.track(reference, deflection, tau)
        self.last = ControlOutput(tau, u_c, d_hat, saturated, status, solve_us, self.mode,
                                  plan)
        if self.spec.use_dob:
            self._compensation_lp_nm += self._lp_gain * (d_hat - self._compensation_lp_nm)
            if self.dob_share < 1.0:
                self.dob_share = min(1.0, self.dob_share + 1.0 / self.dob_ramp_periods)
        elif self.dob_residual_nm:
            # linear to zero, the last step exact (no float remainder left over)
            left = self.dob_residual_nm - self._residual_step_nm
            self.dob_residual_nm = 0.0 if left * self.dob_residual_nm <= 1e-15 else left
        return self.last
