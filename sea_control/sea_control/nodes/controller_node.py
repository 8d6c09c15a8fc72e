"""Force controller node: a thin adapter around sea_control.force_controller.

Event-driven: every ActuatorState sample k is answered by one MotorTorqueCommand
with seq k. The reference and the DOB estimate come on their own topics:

* ``clock_mode: lockstep`` — the answer to k waits until reference k and (in a
  DOB mode) estimate k have arrived, so a run is deterministic and equals the
  in-process run sample for sample.
* ``clock_mode: realtime`` — the newest reference and estimate are used at
  once (the DOB stays off the critical path); older-than-k inputs are counted.

``mode`` may change at run time (``ros2 param set /controller mode ff_pid_dob``);
the switch is bumpless and an unknown mode is refused with the list of valid ones.

Safety (the rules are sea_control.safety's; docs/safety.md): the controller
follows the run id of the states (a restarted plant or driver is followed, the
old run's messages dropped), signs every command with its identity, replaces a
stale DOB estimate by its standby observer's (real time, ``safety.dob_standby``;
sea_control.dob_stream, the DOB node's own code, on the states it answers) or,
without one, runs a DOB mode without the DOB, and runs
``safety.timing_fallback_mode`` while the plant reports too few of its commands
applied on time. ``mode`` is what was asked for; each command's ``mode`` is what ran.

A lifecycle node (sea_control.nodes.lifecycle.ManagedNode): configure builds the
laws (the QP) from the validated parameters; only while ``active`` does it
drive the motor. Outside ``active`` every state is answered with zero torque
(status STALE_STATE, which arms nothing and feeds no watchdog); activate starts
the laws from zero torque. ``autostart`` (default true) configures and activates
at start, as ``ros2 run`` expects; bringup sets it false and drives the transitions.
"""
from __future__ import annotations

import collections
import math
import time

from sea_control.force_controller import MODES, ForceController, SolverStatus, check_mode
from sea_control.loop_stats import LoopStats
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.nodes.lifecycle import ManagedNode
from sea_control.node_params import ControllerNodeParams
from sea_control.nodes.ros_params import StackParameters, declare_params
from sea_control.nodes.runner import run_node
from sea_control.dob_stream import StateObserver
from sea_control.safety import (DegradeSupervisor, Level, RunEpoch,
                                missed_periods_for, writer_identity)
from sea_control.topics import (COMMAND, DISTURBANCE, REFERENCE, STATE, control_qos,
                                 input_qos)
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, ForceReference, MotorTorqueCommand

__all__ = ["ControllerNode", "main"]


class ControllerNode(ManagedNode):
    node_name = "controller"   # what sea_control.nodes.runner calls it in errors

    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        self.params = StackParameters(self, on_change=self._on_stack_change,
                                      unused=(
                                          "safety.command_timeout_s",
                                          "safety.degraded_late_share",
                                          "safety.spring_torque_limit_nm"))
        local = declare_params(self, ControllerNodeParams)
        self.clock_mode = local.clock_mode
        mode = local.mode
        check_mode(mode)  # a bad start-up mode is fatal: nothing sensible to run
        self.requested_mode = mode
        self.controller = ForceController(self.params.config, mode)
        self.controller_id = writer_identity(self.get_fully_qualified_name())
        self.epoch = RunEpoch()
        self._make_supervisor(self.params.config)
        self.params.add_check(self._check_mode_param)
        self.add_post_set_parameters_callback(self._apply_mode)

        self._pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        qos = input_qos(self.clock_mode)
        subs = [self.create_subscription(ActuatorState, STATE, self._on_state, qos)]
        self._reference_sub = self.create_subscription(ForceReference, REFERENCE,
                                                       self._on_reference, qos)
        subs += [self._reference_sub,
                 self.create_subscription(DisturbanceEstimate, DISTURBANCE, self._on_estimate,
                                          qos)]
        # a silent input is said (the estimate only while a DOB mode is asked for)
        self._inputs = watch_inputs(self, subs)
        self._heard = self._inputs.heard
        self._state_topic, self._reference_topic, self._estimate_topic = self._inputs.names
        self._inputs.need(self._estimate_topic, MODES[mode].use_dob)
        self._references: dict[int, float] = {}   # seq -> desired deflection [rad]
        self._estimates: dict[int, float] = {}    # seq -> d_hat [N m]
        self._newest_reference = (-1, math.nan)
        self._newest_estimate = (-1, math.nan)
        self._early_inputs = collections.deque(maxlen=8)  # inputs of a run not yet seen
        self._pending: ActuatorState | None = None
        self._last_seq = -1
        self._last_deflection = 0.0
        self._last_reference = 0.0
        self._last_state_time = None
        self._msg = MotorTorqueCommand()
        self.stats = LoopStats()
        self._solve_us_sum = 0.0
        self._solve_n = 0
        DiagnosticsPublisher(self, self.stats, extra=self._diag_extra, level=self._diag_level)
        self._state_timer = None
        self._arm_state_watch(self.params.config)
        cfg = self.params.config
        announce(self, self.clock_mode, subs, [self._pub], mode=mode,
                 sample_time_s=cfg.sample_time_s,
                 **{"mpc.prediction_horizon": cfg.mpc.prediction_horizon,
                    "mpc.control_horizon": cfg.mpc.control_horizon,
                    "ff_pid.kp": cfg.ff_pid.kp, "autostart": self.autostart})
        self.autostart_if_requested()

    # -- lifecycle ----------------------------------------------------------------
    def do_configure(self) -> None:
        # the laws (and the MPC's QP) from the parameters as they are now
        self.controller = ForceController(self.params.config, self.controller.mode)
        self._make_supervisor(self.params.config)

    def do_activate(self) -> None:
        # the laws start from zero torque at the next state (as after a stale state)
        self.controller.hold_zero(SolverStatus.STALE_STATE)
        self.supervisor.on_time.reset()

    def do_deactivate(self) -> None:
        self._publish_zero()

    def do_error(self) -> None:
        self._publish_zero()

    def _make_supervisor(self, cfg) -> None:
        s, dt = cfg.safety, cfg.sample_time_s
        self.safety = s  # what the supervisor and the input ages are built from
        self.supervisor = DegradeSupervisor.from_params(s, dt)
        self._make_standby(cfg)

    def _make_standby(self, cfg) -> None:
        """Real time: the controller's own observer, fed every state it answers, whose
        estimate stands in while the DOB node's is stale (``safety.dob_standby``):
        dropping the DOB 3-6 samples into a square edge ran the spring to 34-42 N m
        with MPC+DOB (docs/safety.md, "The DOB lost"). From rest, as the DOB node's
        observer is after new parameters."""
        self.standby = StateObserver(cfg) \
            if cfg.safety.dob_standby and self.clock_mode == "realtime" else None

    def _arm_state_watch(self, cfg) -> None:
        """Real time: check every state_timeout_s for a missing state."""
        self.state_timeout_s = cfg.safety.state_timeout_s
        self._zero_after_missed = missed_periods_for(cfg.safety.state_timeout_s,
                                                     cfg.sample_time_s)
        if self.clock_mode != "realtime":
            return
        if self._state_timer is not None:
            self.destroy_timer(self._state_timer)
        self._state_timer = self.create_timer(self.state_timeout_s, self._watch_state)

    # -- parameters -----------------------------------------------------------
    def _check_mode_param(self, params) -> str | None:
        for p in params:
            if p.name == "mode":
                try:
                    check_mode(p.value)
                except ValueError as err:
                    return str(err)
        return None

    def _apply_mode(self, params) -> None:
        for p in params:
            if p.name == "mode":
                old = self.requested_mode
                self.requested_mode = p.value
                self._inputs.need(self._estimate_topic, MODES[p.value].use_dob)
                self._switch(p.value)
                self.get_logger().info(f"mode {old} -> {p.value}")

    def _switch(self, mode: str, cold: bool = False, estimate: float | None = None) -> None:
        """Run ``mode`` from the next step on, bumplessly (``cold``: ForceController.set_mode;
        ``estimate``: the one this period uses, the newest by default)."""
        ref = self._newest_reference[1]
        self.controller.set_mode(mode, ref if math.isfinite(ref) else 0.0,
                                 self._last_deflection,
                                 self._newest_estimate[1] if estimate is None else estimate,
                                 cold=cold)

    def _on_stack_change(self, cfg) -> None:
        # Gains and weights define the laws' matrices: rebuild, then take over
        # from the torque last sent.
        ref = self._newest_reference[1]
        new = ForceController(cfg, self.controller.mode)
        new.take_over(self.controller, ref if math.isfinite(ref) else 0.0,
                      self._last_deflection, self._newest_estimate[1])
        self.controller = new
        if cfg.safety != self.params.config.safety:
            self._make_supervisor(cfg)   # and the standby observer
            if cfg.safety.state_timeout_s != self.state_timeout_s:
                self._arm_state_watch(cfg)
        elif self.standby is not None and (cfg.plant, cfg.dob) != \
                (self.params.config.plant, self.params.config.dob):
            self._make_standby(cfg)

    # -- inputs -----------------------------------------------------------------
    def _on_reference(self, msg: ForceReference) -> None:
        self._heard(self._reference_topic)
        if not self.epoch.matches(msg.run_id):
            self._other_run_input(msg, self._on_reference)
            return
        if not math.isfinite(msg.deflection):
            # kept, not dropped: the step then commands zero torque for this sample
            self.stats.count("rejected_reference")
            self.get_logger().warn("non-finite reference: zero torque while it lasts",
                                   throttle_duration_sec=1.0)
        self._newest_reference = (msg.seq, msg.deflection)
        if self.clock_mode == "lockstep":
            self._references[msg.seq] = msg.deflection
            self._try_answer()

    def _on_estimate(self, msg: DisturbanceEstimate) -> None:
        self._heard(self._estimate_topic)
        if not self.epoch.matches(msg.run_id):
            self._other_run_input(msg, self._on_estimate)
            return
        value = msg.disturbance_torque if msg.valid else math.nan
        self._newest_estimate = (msg.seq, value)
        if self.clock_mode == "lockstep":
            self._estimates[msg.seq] = value
            self._try_answer()

    def _other_run_input(self, msg, handler) -> None:
        """An input of another run: a retired run's is dropped; a new run's may come
        just before its first state (the plant sends reference 0 and 1 ahead of
        state 0), so the last few are kept for when that state comes."""
        if self.epoch.is_retired(msg.run_id):
            self.stats.count("stale_run_input")
        else:
            self._early_inputs.append((msg, handler))

    def _on_state(self, msg: ActuatorState) -> None:
        self._heard(self._state_topic)
        if not self.is_active:
            self.stats.count("inactive_state")
            self._publish_zero(msg.seq, msg.run_id)
            return
        run = self.epoch.classify(msg.run_id)
        if run == "stale":
            self.stats.count("stale_run_state")  # a late message of a run that ended
            return
        if run == "new":
            self._follow_new_run(msg.run_id)
        if msg.seq <= self._last_seq and not self._answer_again(msg):
            self.stats.count("duplicate_state")  # a resent or reordered sample
            if msg.seq == self._last_seq:  # our answer may have been lost: send it again
                self._pub.publish(self._msg)
            return
        self._pending = msg
        self._last_state_time = time.monotonic()
        self._try_answer()

    def _follow_new_run(self, run_id: int) -> None:
        """A (re)started plant or driver: forget the old run's samples; the laws
        restart from zero torque (as after a stale state) at its first sample."""
        if self._last_seq >= 0:
            self.get_logger().info(f"new run {run_id:08x}: following it")
        self._references.clear()
        self._estimates.clear()
        self._newest_reference = (-1, math.nan)
        self._newest_estimate = (-1, math.nan)
        if self.standby is not None:
            self.standby.reset()
        self._pending = None
        self._last_seq = -1
        self.controller.hold_zero(SolverStatus.STALE_STATE)
        self.supervisor.on_time.reset()
        early = [(m, h) for m, h in self._early_inputs if m.run_id == run_id]
        self._early_inputs.clear()
        for m, handler in early:
            handler(m)

    def _answer_again(self, msg: ActuatorState) -> bool:
        """Real time: a resent sample answered with zero torque for want of a
        reference (the plant's arming resends state 0) is answered afresh: the
        reference may be here now, and the laws did not step for the zero answer."""
        return self.clock_mode == "realtime" and msg.seq == self._last_seq \
            and self._msg.solver_status == int(SolverStatus.INVALID_INPUT)

    # -- the step ---------------------------------------------------------------
    def _try_answer(self) -> None:
        msg = self._pending
        if msg is None:
            return
        k = msg.seq
        if self.clock_mode == "lockstep":
            if k not in self._references:
                return
            if self.controller.spec.use_dob and k not in self._estimates:
                return
            reference = self._references.pop(k)
            seq_e, estimate = k, self._estimates.pop(k, math.nan)
            for table in (self._references, self._estimates):
                for old in [s for s in table if s < k]:
                    del table[old]
        else:
            seq_r, reference = self._newest_reference
            seq_e, estimate = self._newest_estimate
            if seq_r < k:
                self.stats.count("old_reference")
            cfg = self.params.config
            if (k - seq_r) * cfg.sample_time_s > cfg.safety.reference_max_age_s + 1e-9:
                # the reference source is gone (or this far behind): zero torque, not
                # the last reference held for ever
                reference = math.nan
                self.stats.count("stale_reference")
                self.get_logger().warn("reference stale: zero torque",
                                       throttle_duration_sec=1.0)
            if self.controller.spec.use_dob and seq_e < k:
                self.stats.count("old_estimate")
            seq_e, estimate = self._standing_in(msg, seq_e, estimate)
        self._pending = None
        self.stats.tick()
        if not msg.valid:
            out = self.controller.hold_zero(SolverStatus.STALE_STATE)
            self.stats.count("invalid_state")
        else:
            missed = k - self._last_seq - 1 if self._last_seq >= 0 else 0
            self._supervise(msg, estimate, seq_e, missed)
            if self.controller.bridge_gap(
                    missed, self._zero_after_missed, self._last_reference, reference,
                    self._last_deflection, msg.deflection, msg.applied_motor_torque,
                    estimate) == "caught_up":
                self.stats.count("missed_states", missed)
            out = self.controller.step(reference, msg.deflection, estimate)
            self._last_reference = reference
        self._last_seq = k
        self._last_deflection = msg.deflection
        cmd = self._msg
        cmd.header.stamp = msg.header.stamp
        cmd.header.frame_id = msg.header.frame_id
        cmd.seq = k
        cmd.run_id = msg.run_id
        cmd.controller_id = self.controller_id
        cmd.motor_torque = out.motor_torque
        cmd.planned_motor_torque = out.planned_motor_torque.tolist()
        cmd.controller_output = out.controller_output
        cmd.disturbance_compensation = out.disturbance_compensation
        cmd.mode = out.mode
        cmd.saturated = out.saturated
        cmd.solver_status = int(out.solver_status)
        cmd.solve_time_us = out.solve_time_us
        self._pub.publish(cmd)
        if out.solver_status == SolverStatus.FALLBACK:
            self.stats.count("solver_fallback")
        if out.solver_status == SolverStatus.INVALID_INPUT:
            self.stats.count("invalid_input")
        self._solve_us_sum += out.solve_time_us
        self._solve_n += 1
        self.stats.done()

    def _standing_in(self, msg: ActuatorState, seq_e: int, estimate: float
                     ) -> tuple[int, float]:
        """Real time: (sample, value) of the estimate to use for state ``msg``: the
        DOB node's while it is fresh, else the standby observer's (if valid)."""
        if self.standby is None:
            return seq_e, estimate
        own = self.standby.feed(msg.seq, msg.deflection, msg.applied_motor_torque, msg.valid)
        if not self.controller.spec.use_dob and not MODES[self.requested_mode].use_dob:
            return seq_e, estimate
        if math.isfinite(estimate) and self.supervisor.estimate_age.fresh(seq_e, msg.seq):
            return seq_e, estimate
        if not own.valid:
            return seq_e, estimate
        self.stats.count("standby_estimate")
        return msg.seq, own.d_hat

    def _supervise(self, msg: ActuatorState, estimate: float, estimate_seq: int,
                   missed: int) -> None:
        """Pick the mode that runs this period from the health of the inputs
        (``estimate_seq``: the sample of the estimate used, real time; ``missed``:
        states before this one never answered)."""
        spec = MODES[self.requested_mode]
        k = msg.seq
        on_time = None if k == 0 or self._last_seq < 0 else msg.answered_command_seq + 1 >= k
        health = self.supervisor.decide(
            self.requested_mode, spec.use_dob, k,
            estimate_seq if self.clock_mode == "realtime" else k,
            math.isfinite(estimate), on_time, missed)
        if health.mode != self.controller.mode:
            self._switch(health.mode, cold=health.cold, estimate=estimate)
            self.stats.count("degraded_switch")
            if health.reason:
                self.get_logger().warn(f"{health.reason} ({health.mode} for "
                                       f"{self.requested_mode})", throttle_duration_sec=1.0)
        if health.level == Level.ERROR:
            self.stats.count("timing_lost")
        elif health.level == Level.WARN:
            self.stats.count("estimate_stale")

    def _publish_zero(self, seq: int | None = None, run_id: int | None = None) -> None:
        """One zero-torque command (status STALE_STATE: it arms nothing and feeds
        no watchdog); the laws restart from zero torque after it."""
        out = self.controller.hold_zero(SolverStatus.STALE_STATE)
        cmd = MotorTorqueCommand(
            seq=max(self._last_seq, 0) if seq is None else seq, motor_torque=0.0,
            mode=out.mode, run_id=(self.epoch.run_id or 0) if run_id is None else run_id,
            controller_id=self.controller_id, solver_status=int(SolverStatus.STALE_STATE))
        cmd.header.stamp = self.get_clock().now().to_msg()
        self._pub.publish(cmd)

    def _watch_state(self) -> None:
        """Real time: no state within the timeout -> one zero-torque command."""
        if self._last_state_time is None or not self.is_active:
            return
        if time.monotonic() - self._last_state_time > self.state_timeout_s \
                and self.controller.last.solver_status != SolverStatus.STALE_STATE:
            self._publish_zero()
            self.stats.count("stale_state")
            self.get_logger().warn("state stale: commanding zero torque",
                                   throttle_duration_sec=1.0)

    def _diag_extra(self) -> dict:
        mean = self._solve_us_sum / self._solve_n if self._solve_n else 0.0
        self._solve_us_sum, self._solve_n = 0.0, 0
        return {"mode": self.controller.mode, "requested_mode": self.requested_mode,
                "solve_time_mean_us": f"{mean:.1f}",
                "run_id": f"{self.epoch.run_id or 0:08x}",
                "controller_id": self.controller_id,
                "on_time_share": f"{self.supervisor.on_time.share:.3f}",
                "estimate_dropouts_total": self.supervisor.estimate_dropouts,
                "qp_fallbacks_total": self.controller.mpc.fallbacks,
                "invalid_inputs_total": self.controller.invalid_inputs,
                # matched (DDS), not just seen in the graph: a link that never
                # matched shows here
                "reference_publishers_matched": self._reference_sub.get_publisher_count(),
                "reference_publishers_in_graph": self.count_publishers(REFERENCE)}

    def _diag_level(self):
        """ERROR: a second writer on ``command``, or timing lost; WARN: degraded
        (stale state or estimate, no reference, rejected inputs); OK otherwise.
        Counts are over the 1 s diagnostics window."""
        w = self.stats.window
        writers = self.count_publishers(COMMAND)
        if writers > 1:
            return Level.ERROR, f"{writers} publishers on {COMMAND}: only one controller " \
                                "may drive the motor"
        if not self.is_active:
            return Level.WARN, f"{self.lifecycle_state}: zero torque"
        if w.get("timing_lost"):
            return Level.ERROR, (f"timing lost: ran {self.supervisor.fallback_mode} for "
                                 f"{w['timing_lost']} periods (on-time share "
                                 f"{self.supervisor.on_time.share:.2f})")
        if self.controller.last.solver_status == SolverStatus.STALE_STATE:
            return Level.WARN, "state stale: zero torque"
        if self._last_seq >= 0 and self._newest_reference[0] < 0:
            return Level.WARN, "states but no reference yet: zero torque"
        if w.get("stale_reference"):
            return Level.WARN, f"reference stale in {w['stale_reference']} periods: zero torque"
        if w.get("standby_estimate"):
            return Level.WARN, (f"DOB estimate stale in {w['standby_estimate']} periods: "
                                "ran on the controller's standby observer")
        if w.get("estimate_stale"):
            return Level.WARN, (f"DOB estimate stale in {w['estimate_stale']} periods: "
                                f"ran {self.controller.mode} for {self.requested_mode}")
        rejected = sum(w.get(k, 0) for k in ("rejected_reference", "invalid_input",
                                             "invalid_state", "stale_state"))
        if rejected:
            return Level.WARN, f"{rejected} rejected or invalid inputs"
        return Level.OK, f"running {self.controller.mode}"


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
