"""The controller's per-sample loop, in plain Python (no rclpy): pair the inputs of
a sample, supervise them, switch the law, bridge missed samples, step.

``ControlLoop`` owns the ``ForceController``, the ``DegradeSupervisor``, the
standby ``StateObserver`` and the ``RunEpoch``; the controller node
(sea_control.nodes.controller_node) only turns messages into its calls and its
``Command`` records into messages. Every sample k is answered by one ``Command``
with seq k:

* ``clock_mode="lockstep"`` - the answer to state k waits until reference k and
  (in a DOB mode) estimate k were offered, so a run is deterministic and equals
  the in-process run (sea_sim.sim.inprocess) sample for sample;
* ``clock_mode="realtime"`` - the newest reference and estimate are used at once.
  With ``reference_source="setpoint"`` the reference is an application's newest
  setpoint instead (``offer_setpoint``; sea_control.setpoint: limited, slewed,
  ramped to zero when stale, judged by arrival time), real time only.
  A reference more than ``safety.reference_max_age_s`` behind the state, or none
  for that long of plant time (its source silent: counted as the command watchdog
  counts, so zero torque within that + one period), gives zero torque (status
  INVALID_INPUT); an estimate older than
  ``safety.estimate_max_age_s`` (or invalid) is replaced by the standby
  observer's (``safety.dob_standby``: the same sea_control.dob_stream the DOB node
  runs, fed every state answered; docs/safety.md, "The DOB lost").

Per answered state: ``DegradeSupervisor.decide`` picks the mode that runs (the
DOB dropped while its estimate is stale, ``safety.timing_fallback_mode`` while
too few commands are applied on time: ``answered_command_seq + 1 >= k``; each
missed state counts as a late period); a changed mode is switched into with
``ForceController.set_mode`` (bumpless, cold into the fallback); states never
answered are bridged with ``ForceController.bridge_gap`` (caught up, or the laws
restarted from zero torque after ``safety.state_timeout_s`` worth of them); then
``ForceController.step``. An invalid state is answered with zero torque
(STALE_STATE). A state of a new run id restarts the loop from zero torque; a
state of a retired run is dropped; inputs of a run whose first state has not come
yet are kept (the last 8) until it comes.

Call convention (as every block's step: ``ForceController.step(reference,
deflection, disturbance_estimate)``, ``DisturbanceObserver.step(deflection,
applied_torque_prev)``, ``SeaPlant.step(motor_torque, ...)``; do-mpc's
``make_step``): the inputs first (the reference [rad] and the disturbance
estimate [N m], each with the sample it is for), then the measured state of the
plant (its sample, deflection [rad], the torque applied over the period before
[N m], the command it answered, valid, run id); SI units, the unit in the name.

A plain-Python caller (the in-process starvation replay, tests) calls ``step``
once per answered state, with the inputs of that state::

    loop = ControlLoop(cfg, mode)                       # lockstep
    loop.activate()                                     # from zero torque
    cmd = loop.step(reference_rad=reference[j], reference_seq=j,
                    disturbance_estimate_nm=estimate[j], estimate_seq=j,
                    seq=j, deflection_rad=deflection[j],
                    applied_torque_prev_nm=applied_before[j],
                    answered_command_seq=answered_seq[j])
    torque = cmd.motor_torque

States it skips (j jumping by more than one) are bridged as the node bridges
them, and ``answered_command_seq`` (-1: none yet) feeds the on-time monitor, so
this is sea_sim.bench.starvation's ``decide``/``set_mode``/``bridge_gap``/``step``
sequence. A node offers each message as it comes instead (``offer_reference``,
``offer_estimate``, ``offer_state``); each returns the command that became ready,
or None.

Counters (``stats``, a LoopStats: ``stats.totals`` / ``stats.window``):
old_reference, stale_reference, old_estimate, standby_estimate, degraded_switch,
timing_lost, estimate_stale, missed_states, invalid_state, duplicate_state,
stale_run_state, stale_run_input, rejected_reference, solver_fallback,
invalid_input, stale_state.
"""
from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

from sea_control.analysis import stability
from sea_control.dob_stream import StateObserver
from sea_control.force_controller import MODES, ControlOutput, ForceController, SolverStatus, \
    check_mode
from sea_control.loop_stats import LoopStats
from sea_control.node_params import CLOCK_MODES, REFERENCE_SOURCES
from sea_control.params import StackConfig
from sea_control.safety import (DegradeSupervisor, Level, RunEpoch, malformed_state,
                                missed_periods_for)
from sea_control.impedance import Impedance
from sea_control.setpoint import SetpointInput, SetpointVerdict

__all__ = ["Command", "ControlLoop", "CLOCK_MODES", "REFERENCE_SOURCES"]


@dataclass(frozen=True)
class Command:
    """The answer to state ``seq`` of run ``run_id`` (MotorTorqueCommand's fields):
    torques [N m], the mode that ran, the solver's status and time [us]. ``tag``:
    what the caller handed in with the state (the node: its header), passed through."""
    seq: int
    run_id: int
    motor_torque: float
    planned_motor_torque: tuple[float, ...]
    controller_output: float
    disturbance_compensation: float
    mode: str
    saturated: bool
    solver_status: SolverStatus
    solve_time_us: float
    tag: Any = None


class _Input(NamedTuple):
    """An input of a run not yet seen, kept for its first state."""
    seq: int
    run_id: int
    value: float


class _State(NamedTuple):
    seq: int
    run_id: int
    deflection_rad: float
    applied_torque_prev_nm: float
    answered_command_seq: int
    valid: bool
    tag: Any
    link_angle_rad: float = 0.0       # read by an impedance setpoint only
    link_velocity_rad_s: float = 0.0


def _record(out: ControlOutput, seq: int, run_id: int, tag: Any = None) -> Command:
    return Command(seq, run_id, out.motor_torque, tuple(out.planned_motor_torque.tolist()),
                   out.controller_output, out.disturbance_compensation, out.mode,
                   out.saturated, SolverStatus(out.solver_status), out.solve_time_us, tag)


def _quiet(*_args) -> None:
    pass


class ControlLoop:
    """The controller's loop (module docstring).

    Parameters
    ----------
    cfg : StackConfig
    mode : str
        The requested mode (``MODES``; ValueError otherwise).
    clock_mode : str
        "lockstep" or "realtime".
    stats : LoopStats, optional
        Where the counters go (a new one by default).
    warn : callable(key, text), optional
        Told each warning, ``key`` naming its kind (the caller throttles per key).
    info : callable(text), optional
        Told each notice (a new run followed).
    clock : callable() -> s
        Monotonic time, for the state timeout (``check_state_timeout``).
    """

    def __init__(self, cfg: StackConfig, mode: str, clock_mode: str = "lockstep",
                 stats: LoopStats | None = None,
                 warn: Callable[[str, str], None] | None = None,
                 info: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 reference_source: str = "scenario"):
        check_mode(mode)
        if clock_mode not in CLOCK_MODES:
            raise ValueError(f"unknown clock_mode {clock_mode!r}: {', '.join(CLOCK_MODES)}")
        if reference_source not in REFERENCE_SOURCES:
            raise ValueError(f"unknown reference_source {reference_source!r}: "
                             f"{', '.join(REFERENCE_SOURCES)}")
        if reference_source == "setpoint" and clock_mode != "realtime":
            raise ValueError("reference_source 'setpoint' runs in real time only "
                             "(clock_mode: realtime): a setpoint has no sample to wait for")
        # an application's setpoints, when they are the reference
        self.setpoints = SetpointInput(cfg.safety, cfg.plant.spring_stiffness) \
            if reference_source == "setpoint" else None
        self.clock_mode, self.requested_mode = clock_mode, mode
        self.stats = stats if stats is not None else LoopStats()
        self._warn, self._info, self._clock = warn or _quiet, info or _quiet, clock
        self.epoch = RunEpoch()
        self.cfg = cfg
        self.controller = ForceController(cfg, mode)
        self._make_supervisor(cfg)
        self._references: dict[int, float] = {}   # seq -> desired deflection [rad]
        self._estimates: dict[int, float] = {}    # seq -> d_hat [N m]
        self.newest_reference: tuple[int, float] = (-1, math.nan)   # (seq, [rad])
        # real time: the last few references, so that one sent ahead (for k + 1) waits
        # for its own state
        self._recent_references: collections.deque = collections.deque(maxlen=4)
        # real time: the newest state taken (-1: none in this run) and what it was when
        # the newest reference came: the reference source's silence in plant time
        self._newest_state_seq = -1
        self._reference_heard_after = -1
        self.newest_estimate: tuple[int, float] = (-1, math.nan)    # (seq, [N m])
        self.early_inputs: collections.deque = collections.deque(maxlen=8)
        self._pending: _State | None = None
        self.last_seq = -1           # the last state answered (-1: none in this run)
        self._last_deflection = 0.0  # [rad]
        self._last_reference = 0.0   # [rad]
        self.last_command: Command | None = None
        self._last_state_time: float | None = None
        self._solve_us_sum, self._solve_n = 0.0, 0
        self._prepared: tuple | None = None   # (cfg, running mode, laws built from them)

    # -- building ----------------------------------------------------------------
    def _make_supervisor(self, cfg: StackConfig) -> None:
        s, dt = cfg.safety, cfg.sample_time_s
        self.safety = s   # what the supervisor, the standby and the input ages are built from
        self.supervisor = DegradeSupervisor.from_params(s, dt)
        self.state_timeout_s = s.state_timeout_s
        # real time: one plant followed; another run is taken once it is silent this long
        self.epoch.hold_s = s.run_takeover_s if self.clock_mode == "realtime" else 0.0
        self.zero_after_missed = missed_periods_for(s.state_timeout_s, dt)
        self._make_standby(cfg)

    def _make_standby(self, cfg: StackConfig) -> None:
        """Real time with ``safety.dob_standby``: the loop's own observer, from rest."""
        self.standby = StateObserver(cfg) \
            if cfg.safety.dob_standby and self.clock_mode == "realtime" else None

    def configure(self, cfg: StackConfig) -> None:
        """Build the laws, the supervisor and the standby afresh from ``cfg``."""
        self.controller = ForceController(cfg, self.controller.mode)
        self._make_supervisor(cfg)
        self.cfg = cfg

    def reconfigure(self, cfg: StackConfig) -> None:
        """New parameters at run time: the laws are rebuilt and take over from the
        torque last sent (``ForceController.take_over``); new safety values rebuild
        the supervisor and the standby, a new plant or DOB the standby.

        A change of what the laws are built from (``stability.gate_inputs``) first
        passes the stability gate for every mode the loop may run for the requested
        one; if it does not, ``UnstableChange`` (a ValueError, one line) is raised
        and nothing changes. Laws ``prepare`` built from ``cfg`` are taken instead of
        building them again."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared[:2] == (cfg, self.controller.mode):
            new = prepared[2]
        else:
            new = ForceController(cfg, self.controller.mode)
        if stability.gate_inputs(cfg) != stability.gate_inputs(self.cfg):
            stability.require(cfg, stability.modes_to_check(cfg, self.requested_mode), new,
                              stability.describe_change(self.cfg, cfg))
        new.take_over(self.controller, self._reference_now(), self._last_deflection,
                      self.newest_estimate[1])
        self.controller = new
        if self.setpoints is not None:
            self.setpoints.configure(cfg.safety, cfg.plant.spring_stiffness)
        if cfg.safety != self.cfg.safety:
            self._make_supervisor(cfg)
        elif self.standby is not None and (cfg.plant, cfg.dob) != (self.cfg.plant, self.cfg.dob):
            self._make_standby(cfg)
        self.cfg = cfg

    def prepare(self, cfg: StackConfig, mode: str | None = None) -> None:
        """Do ahead, on any thread, the costly part of taking ``cfg`` (and requesting
        ``mode``, default the requested one): the stability gate's verdicts (cached,
        ``stability.check``) and the laws ``reconfigure(cfg)`` would build. Reads the
        loop, changes nothing it runs with; raises what the gate or the laws raise.
        ``reconfigure`` and ``request_mode`` still judge, from the cache."""
        mode = self.requested_mode if mode is None else mode
        running = self.controller.mode
        new = ForceController(cfg, running) if cfg != self.cfg else None
        stability.check(cfg, stability.modes_to_check(cfg, mode), new)
        if new is not None:
            self._prepared = (cfg, running, new)

    def activate(self) -> None:
        """The laws start from zero torque at the next state (as after a stale state);
        a setpoint reference from the measured spring torque (``SetpointInput.restart``)."""
        self.controller.hold_zero(SolverStatus.STALE_STATE)
        self.supervisor.on_time.reset()
        if self.setpoints is not None:
            self.setpoints.restart()

    # -- the mode ----------------------------------------------------------------
    def check_mode_request(self, mode: str, cfg: StackConfig | None = None) -> None:
        """Raise ValueError if ``mode`` is unknown, or ``UnstableChange`` if a loop the
        controller may run for it fails the stability gate under ``cfg`` (default:
        the running parameters)."""
        check_mode(mode)
        cfg = self.cfg if cfg is None else cfg
        # the running controller serves as the gate's model when it was built from cfg
        ctl = self.controller if self.controller.cfg == cfg else None
        stability.require(cfg, stability.modes_to_check(cfg, mode), ctl, f"mode = {mode}")

    def request_mode(self, mode: str) -> None:
        """Run ``mode`` from the next state on, bumplessly (ValueError if unknown,
        ``UnstableChange`` if it fails the stability gate: nothing changes)."""
        self.check_mode_request(mode)
        self.requested_mode = mode
        self._switch(mode)

    def _reference_now(self) -> float:
        ref = self.newest_reference[1]
        return ref if math.isfinite(ref) else 0.0

    def _switch(self, mode: str, cold: bool = False, estimate: float | None = None) -> None:
        """``ForceController.set_mode`` with the newest reference, the last deflection
        and ``estimate`` (the newest by default)."""
        self.controller.set_mode(mode, self._reference_now(), self._last_deflection,
                                 self.newest_estimate[1] if estimate is None else estimate,
                                 cold=cold)

    # -- zero torque ---------------------------------------------------------------
    def hold_zero(self, seq: int | None = None, run_id: int | None = None) -> Command:
        """One zero-torque command (status STALE_STATE: it arms nothing and feeds no
        watchdog), for ``seq`` (default: the last answered) of ``run_id`` (default:
        the current run); the laws restart from zero torque after it."""
        out = self.controller.hold_zero(SolverStatus.STALE_STATE)
        return _record(out, max(self.last_seq, 0) if seq is None else seq,
                       (self.epoch.run_id or 0) if run_id is None else run_id)

    def check_state_timeout(self) -> Command | None:
        """No state taken for ``safety.state_timeout_s`` (and not holding zero
        already): one zero-torque command (counted stale_state); else None."""
        if self._last_state_time is None \
                or self._clock() - self._last_state_time <= self.state_timeout_s \
                or self.controller.last.solver_status == SolverStatus.STALE_STATE:
            return None
        self.stats.count("stale_state")
        self._warn("stale_state", "state stale: commanding zero torque")
        return self.hold_zero()

    # -- inputs ------------------------------------------------------------------
    def offer_reference(self, seq: int, deflection_rad: float, run_id: int = 0
                        ) -> Command | None:
        """Reference ``seq``: the desired deflection [rad]. A non-finite one is kept:
        the step commands zero torque for it (counted rejected_reference)."""
        if not self.epoch.matches(run_id):
            self._other_run_input(_Input(seq, run_id, deflection_rad), "reference")
            return None
        if not math.isfinite(deflection_rad):
            self.stats.count("rejected_reference")
            self._warn("rejected_reference", "non-finite reference: zero torque while it lasts")
        self.newest_reference = (seq, deflection_rad)
        if self.clock_mode == "lockstep":
            self._references[seq] = deflection_rad
            return self._try_answer()
        self._recent_references.append((seq, deflection_rad))
        self._reference_heard_after = self._newest_state_seq
        return None

    def offer_estimate(self, seq: int, disturbance_estimate_nm: float, run_id: int = 0,
                       valid: bool = True) -> Command | None:
        """The DOB's estimate [N m] for sample ``seq`` (``valid`` False: none)."""
        value = disturbance_estimate_nm if valid else math.nan
        if not self.epoch.matches(run_id):
            self._other_run_input(_Input(seq, run_id, value), "estimate")
            return None
        self.newest_estimate = (seq, value)
        if self.clock_mode == "lockstep":
            self._estimates[seq] = value
            return self._try_answer()
        return None

    def offer_setpoint(self, spring_torque_nm: float,
                       impedance: Impedance | None = None,
                       stamp_s: float | None = None) -> SetpointVerdict:
        """An application's setpoint as it arrives (reference_source 'setpoint'): a
        spring torque [N m], or an impedance with that feed-forward, ``stamp_s`` [s,
        the sender's clock] the time it is for when it carries one; taken at the next
        state (sea_control.setpoint)."""
        if self.setpoints is None:
            raise RuntimeError("offer_setpoint without reference_source 'setpoint'")
        verdict = self.setpoints.offer(self._clock(), spring_torque_nm, impedance, stamp_s)
        if verdict is SetpointVerdict.REFUSED:
            why = (self.setpoints.why_refused(impedance) if impedance is not None
                   else None) or "non-finite"
            self._warn("refused_setpoint", f"setpoint refused: {why}")
        elif verdict is SetpointVerdict.LIMITED:
            self._warn("limited_setpoint", f"setpoint {spring_torque_nm:g} N m limited to "
                       f"{self.setpoints.max_torque_nm:g} N m")
        return verdict

    def _other_run_input(self, item: _Input, kind: str) -> None:
        """A retired run's input is dropped; a new run's may come just before its
        first state (the plant sends references 0 and 1 ahead of state 0): kept."""
        if self.epoch.is_retired(item.run_id):
            self.stats.count("stale_run_input")
        else:
            self.early_inputs.append((item, kind))

    def offer_state(self, seq: int, deflection_rad: float, applied_torque_prev_nm: float,
                    answered_command_seq: int, valid: bool = True, run_id: int = 0,
                    tag: Any = None, link_angle_rad: float = 0.0,
                    link_velocity_rad_s: float = 0.0) -> Command | None:
        """State ``seq``: the deflection [rad], the torque applied over the period
        before it [N m], the seq of the command that torque came from. Returns its
        command once its inputs are there (lockstep) or at once (real time); for a
        state resent after it was answered, that command again (``last_command``);
        None for one dropped (a retired run's, an older one, a malformed one:
        ``safety.malformed_state``) or still waiting."""
        if malformed_state(valid, deflection_rad, applied_torque_prev_nm):
            self.stats.count("invalid_state")
            self._warn("invalid_state", "malformed state (flagged valid, not finite) dropped")
            return None
        if not self._follow(run_id):
            return None
        if seq <= self.last_seq and not self._answer_again(seq):
            self.stats.count("duplicate_state")   # a resent or reordered sample
            return self.last_command if seq == self.last_seq else None
        self._pending = _State(seq, run_id, deflection_rad, applied_torque_prev_nm,
                               answered_command_seq, valid, tag, link_angle_rad,
                               link_velocity_rad_s)
        self._last_state_time = self._clock()
        self._newest_state_seq = seq
        return self._try_answer()

    def step(self, reference_rad: float, reference_seq: int,
             disturbance_estimate_nm: float | None, estimate_seq: int | None,
             seq: int, deflection_rad: float, applied_torque_prev_nm: float,
             answered_command_seq: int, valid: bool = True, run_id: int = 0) -> Command | None:
        """The inputs of a sample, then its state, in one call (module docstring):
        ``offer_reference``, ``offer_estimate`` (skipped when
        ``disturbance_estimate_nm`` is None) and ``offer_state``, in that order, in
        the run of the state."""
        if not self._follow(run_id):
            return None
        self.offer_reference(reference_seq, reference_rad, run_id)
        if disturbance_estimate_nm is not None:
            self.offer_estimate(seq if estimate_seq is None else estimate_seq,
                                disturbance_estimate_nm, run_id)
        return self.offer_state(seq, deflection_rad, applied_torque_prev_nm,
                                answered_command_seq, valid, run_id)

    def _follow(self, run_id: int) -> bool:
        """Take the run of a state: False for a retired run's (dropped, counted
        stale_run_state) or, real time, another run's while the followed one's
        states still come (``RunEpoch.hold_s`` = ``safety.run_takeover_s``: a
        second plant, refused, counted other_run_state) or before its states have
        lasted that long (``RunEpoch``'s 'pending'); a new run restarts the loop
        (``_follow_new_run``)."""
        run = self.epoch.classify(run_id, self._clock())
        if run == "stale":
            self.stats.count("stale_run_state")
            return False
        if run == "pending":   # another run while the followed one is silent: not yet
            return False
        if run == "other":   # a second plant: the one followed is live
            self.stats.count("other_run_state")
            self._warn("other_run_state", f"state of run {run_id:08x} refused: following "
                       f"run {self.epoch.run_id:08x}, whose plant is live")
            return False
        if run == "new":
            self._follow_new_run(run_id)
        return True

    def _follow_new_run(self, run_id: int) -> None:
        """Forget the old run's samples; the laws restart from zero torque at the new
        run's first state; its inputs that came early are taken now."""
        if self.last_seq >= 0:
            self._info(f"new run {run_id:08x}: following it")
        self._references.clear()
        self._estimates.clear()
        self.newest_reference = (-1, math.nan)
        self._recent_references.clear()
        self._newest_state_seq = self._reference_heard_after = -1
        self.newest_estimate = (-1, math.nan)
        if self.setpoints is not None:   # the setpoint held stays; no step at the arming
            self.setpoints.restart()
        if self.standby is not None:
            self.standby.reset()
        self._pending = None
        self.last_seq = -1
        self.controller.hold_zero(SolverStatus.STALE_STATE)
        self.supervisor.on_time.reset()
        early = [(m, kind) for m, kind in self.early_inputs if m.run_id == run_id]
        self.early_inputs.clear()
        for m, kind in early:
            if kind == "reference":
                self.offer_reference(m.seq, m.value, m.run_id)
            else:
                self.offer_estimate(m.seq, m.value, m.run_id)

    def _answer_again(self, seq: int) -> bool:
        """Real time: a resent state answered with zero torque for want of a
        reference (the plant's arming resends state 0) is answered afresh: the
        reference may be here now, and the laws did not step for the zero answer."""
        return self.clock_mode == "realtime" and seq == self.last_seq \
            and self.last_command is not None \
            and self.last_command.solver_status == SolverStatus.INVALID_INPUT

    # -- the step ------------------------------------------------------------------
    def _try_answer(self) -> Command | None:
        st = self._pending
        if st is None:
            return None
        k = st.seq
        if self.clock_mode == "lockstep":
            if k not in self._references:
                return None
            if self.controller.spec.use_dob and k not in self._estimates:
                return None
            reference = self._references.pop(k)
            seq_e, estimate = k, self._estimates.pop(k, math.nan)
            for table in (self._references, self._estimates):
                for old in [s for s in table if s < k]:
                    del table[old]
        elif self.setpoints is not None:
            reference = self._setpoint_reference(st)
            seq_e, estimate = self.newest_estimate
            if self.controller.spec.use_dob and seq_e < k:
                self.stats.count("old_estimate")
            seq_e, estimate = self._standing_in(st, seq_e, estimate)
        else:
            seq_r, reference = self._reference_for(k)
            seq_e, estimate = self.newest_estimate
            if seq_r < k:
                self.stats.count("old_reference")
            # too far behind the state, or its source silent (whatever its numbering)
            if (k - seq_r) * self.cfg.sample_time_s > self.safety.reference_max_age_s + 1e-9 \
                    or self._reference_silent(k):
                # the reference source is gone (or this far behind): zero torque, not
                # the last reference held for ever
                reference = math.nan
                self.stats.count("stale_reference")
                self._warn("stale_reference", "reference stale: zero torque")
            if self.controller.spec.use_dob and seq_e < k:
                self.stats.count("old_estimate")
            seq_e, estimate = self._standing_in(st, seq_e, estimate)
        self._pending = None
        return self._answer(st, reference, estimate, seq_e)

    def _setpoint_reference(self, st: _State) -> float:
        """The setpoint's reference for this period as a deflection [rad] (the nominal
        plant's K); a stale setpoint's ramp to zero said once an episode."""
        was_stale = self.setpoints.stale
        K = self.cfg.plant.spring_stiffness
        torque = self.setpoints.reference_nm(self._clock(), st.link_angle_rad,
                                             st.link_velocity_rad_s, K * st.deflection_rad)
        if self.setpoints.stale and not was_stale:
            self.stats.count("stale_setpoint")
            self._warn("stale_setpoint", f"no setpoint for "
                       f"{self.setpoints.timeout_s:g} s: the reference ramps to zero")
        return torque / K

    def _reference_for(self, k: int) -> tuple[int, float]:
        """Real time: (sample, deflection [rad]) of the newest reference of sample
        ``k`` or before. One that came ahead (the reference node sends k + 1 with state
        k) waits for its own state: on time, real time pairs as lockstep does, and the
        law gets no preview the in-process run does not have. None that old: the
        oldest held."""
        recent = self._recent_references
        for entry in reversed(recent):
            if entry[0] <= k:
                return entry
        return recent[0] if recent else self.newest_reference

    def _reference_silent(self, k: int) -> bool:
        """Real time: no sign of the reference source for ``safety.reference_max_age_s``
        of plant time before state ``k``, counted as the command watchdog counts (a
        command that came after state h feeds it for sample h). Its last sign is the
        state after which the newest reference came, or later, the sample before that
        reference's own when that is not ahead of ``k`` (the reference node sends
        k + 1 with state k; one taken after states that never reached this loop is
        not old). So the command for state h + max_age / T is zero and the plant
        applies it over that period: zero torque within max_age + one period of the
        source's last reference, the command watchdog's bound. In plant time, not by
        arrival time: the plant resending state 0 while it arms (every
        ``arming_resend_s``, longer than the age) is one sample, and the reference
        that answered the last resend is not old for it."""
        heard, seq = self._reference_heard_after, self.newest_reference[0]
        alive_at = max(heard, seq - 1) if seq <= k + 1 else heard
        return (k - alive_at) * self.cfg.sample_time_s >= self.safety.reference_max_age_s - 1e-9

    def _standing_in(self, st: _State, seq_e: int, estimate: float) -> tuple[int, float]:
        """Real time: (sample, value) of the estimate to use for state ``st``: the
        DOB node's while it is fresh, else the standby observer's (if valid)."""
        if self.standby is None:
            return seq_e, estimate
        own = self.standby.feed(st.seq, st.deflection_rad, st.applied_torque_prev_nm, st.valid)
        if not self.controller.spec.use_dob and not MODES[self.requested_mode].use_dob:
            return seq_e, estimate
        if math.isfinite(estimate) and self.supervisor.estimate_age.fresh(seq_e, st.seq):
            return seq_e, estimate
        if not own.valid:
            return seq_e, estimate
        self.stats.count("standby_estimate")
        return st.seq, own.d_hat

    def _answer(self, st: _State, reference: float, estimate: float, seq_e: int) -> Command:
        """Supervise, switch, bridge and step for state ``st`` with these inputs."""
        k = st.seq
        self.stats.tick()
        ctl = self.controller
        if not st.valid:
            out = ctl.hold_zero(SolverStatus.STALE_STATE)
            self.stats.count("invalid_state")
        else:
            missed = k - self.last_seq - 1 if self.last_seq >= 0 else 0
            self._supervise(st, estimate, seq_e, missed)
            ctl = self.controller
            if ctl.bridge_gap(missed, self.zero_after_missed, self._last_reference, reference,
                              self._last_deflection, st.deflection_rad,
                              st.applied_torque_prev_nm, estimate) == "caught_up":
                self.stats.count("missed_states", missed)
            out = ctl.step(reference, st.deflection_rad, estimate)
            self._last_reference = reference
        self.last_seq = k
        self._last_deflection = st.deflection_rad
        if out.solver_status == SolverStatus.FALLBACK:
            self.stats.count("solver_fallback")
        if out.solver_status == SolverStatus.INVALID_INPUT:
            self.stats.count("invalid_input")
        self._solve_us_sum += out.solve_time_us
        self._solve_n += 1
        self.last_command = _record(out, k, st.run_id, st.tag)
        self.stats.done()
        return self.last_command

    def _supervise(self, st: _State, estimate: float, estimate_seq: int, missed: int) -> None:
        """Pick the mode that runs this period from the health of the inputs
        (``estimate_seq``: the sample of the estimate used; ``missed``: states
        before this one never answered)."""
        k = st.seq
        on_time = None if k == 0 or self.last_seq < 0 else st.answered_command_seq + 1 >= k
        health = self.supervisor.decide(
            self.requested_mode, MODES[self.requested_mode].use_dob, k,
            estimate_seq if self.clock_mode == "realtime" else k,
            math.isfinite(estimate), on_time, missed)
        if health.mode != self.controller.mode:
            self._switch(health.mode, cold=health.cold, estimate=estimate)
            self.stats.count("degraded_switch")
            if health.reason:
                self._warn("degraded_switch", f"{health.reason} ({health.mode} for "
                                              f"{self.requested_mode})")
        if health.level == Level.ERROR:
            self.stats.count("timing_lost")
        elif health.level == Level.WARN:
            self.stats.count("estimate_stale")

    # -- diagnostics ---------------------------------------------------------------
    def report(self) -> dict:
        """The diagnostics' values: the mode running and the one asked for, the mean
        solve time [us] of the steps since the last report, the run, the on-time
        share and the core's totals (estimate dropouts, QP fallbacks, invalid inputs)."""
        mean = self._solve_us_sum / self._solve_n if self._solve_n else 0.0
        self._solve_us_sum, self._solve_n = 0.0, 0
        ctl, sup = self.controller, self.supervisor
        return {"mode": ctl.mode, "requested_mode": self.requested_mode,
                "solve_time_mean_us": f"{mean:.1f}",
                "run_id": f"{self.epoch.run_id or 0:08x}",
                "on_time_share": f"{sup.on_time.share:.3f}",
                "estimate_dropouts_total": sup.estimate_dropouts,
                "qp_fallbacks_total": ctl.mpc.fallbacks,
                "invalid_inputs_total": ctl.invalid_inputs,
                **({} if self.setpoints is None else self.setpoints.report())}

    def health(self) -> tuple[Level, str]:
        """(level, message) of the loop: ERROR for states of another run refused over
        the stats window (a second plant, ``RunEpoch.hold_s``), and while timing is
        lost, judged on the loop's own periods now (``OnTimeMonitor.health``: the
        share below the bound);
        else WARN, every condition said, while timing recovers, while holding zero
        torque (stale state), without a reference, and over the stats window with a
        stale reference or estimate (the standby standing in), rejected inputs, or
        timing lost earlier in the window; OK otherwise."""
        w, ctl = self.stats.window, self.controller
        if (refused := self.epoch.refused(w.get("other_run_state", 0))) is not None:
            return refused
        timing = self.supervisor.on_time.health()
        if timing is not None and timing[0] == Level.ERROR:
            return Level.ERROR, f"{timing[1]}: running {ctl.mode}"
        warn = [f"{timing[1]}: running {ctl.mode} until then"] if timing is not None else []
        if ctl.last.solver_status == SolverStatus.STALE_STATE:
            warn.append("state stale: zero torque")
        if self.setpoints is not None:
            if self.setpoints.stale:
                warn.append("setpoint stale: the reference ramps to zero")
            elif self.last_seq >= 0 and not self.setpoints.received:
                warn.append("no setpoint yet: zero torque reference")
        elif self.last_seq >= 0 and self.newest_reference[0] < 0:
            warn.append("states but no reference yet: zero torque")
        if w.get("stale_reference"):
            warn.append(f"reference stale in {w['stale_reference']} periods: zero torque")
        if w.get("standby_estimate"):
            warn.append(f"DOB estimate stale in {w['standby_estimate']} periods: "
                        "ran on the controller's standby observer")
        if w.get("estimate_stale"):
            warn.append(f"DOB estimate stale in {w['estimate_stale']} periods: "
                        f"ran {ctl.mode} for {self.requested_mode}")
        rejected = sum(w.get(k, 0) for k in ("rejected_reference", "invalid_input",
                                             "invalid_state", "stale_state"))
        if rejected:
            warn.append(f"{rejected} rejected or invalid inputs")
        if w.get("timing_lost") and timing is None:   # an episode of the window, over
            warn.append(f"timing was lost in {w['timing_lost']} periods "
                        f"(ran {self.supervisor.fallback_mode})")
        if warn:
            return Level.WARN, "; ".join(warn)
        return Level.OK, f"running {ctl.mode}"
