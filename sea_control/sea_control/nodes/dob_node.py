"""Disturbance observer node: a thin adapter around sea_control.dob_stream.

On every ActuatorState k it publishes DisturbanceEstimate k from theta_d[k] and
the torque the plant reports as applied over the previous period. It sits
beside the controller, not in front of it, so in real time it adds no hop to
the control loop. With ``dob.form: current_torque`` the published
``disturbance_torque`` is the part of d_hat[k] that does not depend on tau[k]
(``DisturbanceObserver.estimate``); the controller closes the rest.

Real time on a busy host: samples the node never saw (it takes the newest
only) are interpolated for gaps shorter than ``safety.dob_restart_gap_s``; after
a longer gap (a stall) the observer restarts from the current measurement and
flags its estimate invalid for ``safety.dob_warmup_s``, so the controller uses
its standby observer (``safety.dob_standby``, the same StateObserver) or runs
without the DOB meanwhile. A new run id (a restarted plant) starts it from rest.

A change of ``dob.*``, ``plant.*`` or ``sample_time_s`` passes the stability gate
first (``sea_control.analysis.stability.observer_modes``: every DOB mode, on the
laws of the node's parameter files) or is refused with one line, the running
observer untouched. The gate judges the change on the parameter services' own
thread, before the executor thread applies it (nodes/parameter_service.py), so
the estimates go on meanwhile.
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node

from sea_control.analysis import stability
from sea_control.dob_stream import StateObserver
from sea_control.loop_stats import LoopStats
from sea_control.nodes import messages
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.node_params import DobNodeParams
from sea_control.nodes.parameter_service import ParametersOffLoop
from sea_control.nodes.ros_params import StackParameters, declare_params
from sea_control.nodes.runner import run_node
from sea_control.nodes.said_after import SaidAfter
from sea_control.safety import Level, RunEpoch, malformed_state, sole_publisher
from sea_control.topics import DISTURBANCE, STATE, control_writer_qos, input_qos
from sea_msgs.msg import ActuatorState, DisturbanceEstimate

__all__ = ["DobNode", "main"]


class DobNode(ParametersOffLoop, Node):
    def __init__(self, **kwargs):
        super().__init__("dob", start_parameter_services=False, **kwargs)
        self._later = SaidAfter(self)   # a sample's log lines, said after its estimate
        self._restart_said = -math.inf
        self.params = StackParameters(
            self, sections=("plant", "dob", "safety"), on_change=self._rebuild,
            unused=("plant.motor_torque_limit",) + tuple(
                f"safety.{k}" for k in ("command_timeout_s", "reference_max_age_s", "estimate_max_age_s",
                                        "dob_ramp_in_s", "dob_standby",
                                        "timing_window_s", "timing_recover_s",
                                        "min_fresh_share", "late_command",
                                        "stop_watchdog_trips",
                                        "stop_window_s",
                                        "timing_fallback_mode", "degraded_late_share",
                                        "spring_torque_limit_nm")))
        self._rebuild(self.params.config)
        clock_mode = declare_params(self, DobNodeParams).clock_mode
        self._pub = self.create_publisher(DisturbanceEstimate, DISTURBANCE, control_writer_qos())
        state_sub = self.create_subscription(ActuatorState, STATE, self._on_state,
                                             input_qos(clock_mode))
        self._inputs = watch_inputs(self, [state_sub])
        self._state_topic = state_sub.topic_name
        # real time: one plant followed (another run taken once the followed one is
        # silent for safety.run_takeover_s and the other's states last as long; a
        # second plant's states are refused: RunEpoch)
        self.epoch = RunEpoch(self.params.config.safety.run_takeover_s
                              if clock_mode == "realtime" else 0.0)
        self._msg = DisturbanceEstimate()
        self.stats = LoopStats()
        DiagnosticsPublisher(self, self.stats, level=self._diag_level, extra=lambda: {
            "q1_cutoff_hz": self.observer.q1_cutoff_hz,
            "form": self.observer.form,
            "estimate_nm": f"{self.observer.estimate:.5f}",
            "run_id": f"{self.epoch.run_id or 0:08x}"})
        cfg = self.params.config
        announce(self, clock_mode, [state_sub], [self._pub], sample_time_s=cfg.sample_time_s,
                 **{"dob.q1_cutoff_hz": cfg.dob.q1_cutoff_hz,
                    "safety.dob_restart_gap_s": cfg.safety.dob_restart_gap_s})
        # a change's gate judged off the observer's thread (nodes/parameter_service)
        self.serve_parameters(self._prepare_parameters)

    def _prepare_parameters(self, groups) -> None:
        """On the parameter services' thread, before a set request runs here: the
        stability gate's verdicts on each change it would make (``_rebuild`` then
        finds them cached)."""
        for cfg, _ in self.params.each_would_be(groups):
            if stability.observer_inputs(cfg) != stability.observer_inputs(self.cfg):
                stability.check(cfg, stability.observer_modes(cfg))

    def _rebuild(self, cfg) -> None:
        # The stability gate first, on every loop this estimate may serve (refused:
        # UnstableChange, one line; the running observer untouched). Then a new
        # cut-off or nominal model restarts the observer from rest.
        old = getattr(self, "cfg", None)
        if old is None or stability.observer_inputs(old) != stability.observer_inputs(cfg):
            stability.require(cfg, stability.observer_modes(cfg),
                              change=stability.describe_change(old, cfg))
        self.cfg = cfg  # what the observer and the gap rules are built from
        self.stream = StateObserver(cfg)
        self.observer = self.stream.observer

    def _on_state(self, msg: ActuatorState) -> None:
        self._inputs.heard(self._state_topic)
        if malformed_state(msg.valid, msg.deflection, msg.applied_motor_torque):
            self.stats.count("invalid_state")   # no estimate: its sample stays open
            return
        run = self.epoch.classify(msg.run_id, time.monotonic())
        if run == "stale":
            self.stats.count("stale_run_state")
            return
        if run == "pending":   # another run while the followed one is silent: not yet
            return
        if run == "other":   # a second plant's, while the one followed is live
            self.stats.count("other_run_state")
            return
        if run == "new":  # a new plant or driver: from rest at its first sample, as in-process
            if self.stream.last_seq >= 0:
                self._later.info(f"new run {msg.run_id:08x}: observer from rest")
            self.stream.reset()
        est = self.stream.feed(msg.seq, msg.deflection, msg.applied_motor_torque, msg.valid)
        if est.how == "resent":
            self.stats.count("duplicate_state")
            if msg.seq == self.stream.last_seq:
                self._pub.publish(self._msg)
            self._later.say()
            return
        self.stats.tick()
        if est.missed:
            self.stats.count("skipped_samples", est.missed)
        if est.how == "restart":
            self.stats.count("restarts")
            now = time.monotonic()
            if now - self._restart_said >= 1.0:   # at most once a second
                self._restart_said = now
                why = f"{est.missed} samples missed" if est.missed else \
                    "the run's first state on a loaded spring"
                self._later.warn(f"{why}: observer restarted")
        # a new message per publish: one handed to a subscriber of this process
        # (nodes/intra.py) must not change after publish
        # (the state's header: its stamp and frame). While warming up after a restart
        # the estimate is not offered for use (valid false).
        finite = math.isfinite(est.d_hat)
        out = self._msg = messages.disturbance_estimate(
            msg.header, msg.seq, msg.run_id, est.d_hat if finite else 0.0, est.valid)
        if not finite:   # flagged invalid, or not finite
            self.stats.count("invalid_state")
        self._pub.publish(out)
        self._later.say()   # what this sample logged, once its estimate is out
        self.stats.done()

    def _diag_level(self):
        """ERROR for more than one publisher on ``state`` (``sole_publisher``) or states
        of another run refused; WARN while degraded (samples skipped, restarted, invalid states in the
        window, or still warming up); OK otherwise."""
        w = self.stats.window
        if extra := sole_publisher(self.count_publishers(STATE), STATE,
                                   f"following run {self.epoch.run_id or 0:08x}, other runs "
                                   "refused"):
            return extra
        if (refused := self.epoch.refused(w.get("other_run_state", 0))) is not None:
            return refused
        if w.get("restarts"):
            return Level.WARN, f"observer restarted after a gap ({w['restarts']}x)"
        if w.get("invalid_state"):
            return Level.WARN, f"{w['invalid_state']} invalid states"
        if w.get("skipped_samples"):
            return Level.WARN, f"{w['skipped_samples']} samples skipped (fell behind)"
        if self.stream.warming_up:
            return Level.WARN, "warming up"
        return Level.OK, "ok"


def main(args=None) -> int:
    return run_node(DobNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
