"""Disturbance observer node: a thin adapter around sea_control.dob.

On every ActuatorState k it publishes DisturbanceEstimate k from theta_d[k] and
the torque the plant reports as applied over the previous period. It sits
beside the controller, not in front of it, so in real time it adds no hop to
the control loop. With ``dob.form: current_torque`` the published
``disturbance_torque`` is the part of d_hat[k] that does not depend on tau[k]
(``DisturbanceObserver.estimate``); the controller closes the rest.

Real time on a busy host: samples the node never saw (it takes the newest
only) are interpolated for gaps shorter than ``safety.dob_restart_gap_s``; after
a longer gap (a stall) the observer restarts from the current measurement and
flags its estimate invalid for ``safety.dob_warmup_s``, so the controller runs
without it meanwhile. A new run id (a restarted plant) starts it from rest.
"""
from __future__ import annotations

import math

from rclpy.node import Node

from sea_control.dob import DisturbanceObserver
from sea_control.loop_stats import LoopStats
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nominal_model import NominalPlant
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.node_params import DobNodeParams
from sea_control.nodes.ros_params import StackParameters, declare_params
from sea_control.nodes.runner import run_node
from sea_control.safety import Level, RunEpoch
from sea_control.topics import DISTURBANCE, STATE, control_qos, input_qos
from sea_msgs.msg import ActuatorState, DisturbanceEstimate

__all__ = ["DobNode", "main"]


class DobNode(Node):
    def __init__(self, **kwargs):
        super().__init__("dob", **kwargs)
        self.params = StackParameters(
            self, sections=("plant", "dob", "safety"), on_change=self._rebuild,
            unused=("plant.motor_torque_limit",) + tuple(
                f"safety.{k}" for k in ("command_timeout_s", "state_timeout_s",
                                        "reference_max_age_s", "estimate_max_age_s",
                                        "dob_ramp_in_s",
                                        "timing_window_s", "timing_recover_s",
                                        "min_fresh_share", "late_command",
                                        "stop_watchdog_trips",
                                        "stop_window_s",
                                        "timing_fallback_mode", "degraded_late_share",
                                        "spring_torque_limit_nm")))
        self._rebuild(self.params.config)
        clock_mode = declare_params(self, DobNodeParams).clock_mode
        self._pub = self.create_publisher(DisturbanceEstimate, DISTURBANCE, control_qos())
        state_sub = self.create_subscription(ActuatorState, STATE, self._on_state,
                                             input_qos(clock_mode))
        self._inputs = watch_inputs(self, [state_sub])
        self._state_topic = state_sub.topic_name
        self.epoch = RunEpoch()
        self._last_seq = -1
        self._warm_until = 0   # first seq whose estimate is valid again after a (re)start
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

    def _rebuild(self, cfg) -> None:
        # A new cut-off or nominal model restarts the observer from rest.
        dt = cfg.sample_time_s
        self.cfg = cfg  # what the observer and the gap rules are built from
        self.observer = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant),
                                                        cfg.dob, dt)
        self._restart_gap = max(1, round(cfg.safety.dob_restart_gap_s / dt))
        self._warmup = round(cfg.safety.dob_warmup_s / dt)

    def _on_state(self, msg: ActuatorState) -> None:
        self._inputs.heard(self._state_topic)
        run = self.epoch.classify(msg.run_id)
        if run == "stale":
            self.stats.count("stale_run_state")
            return
        if run == "new":  # a new plant or driver: from rest at its first sample, as in-process
            if self._last_seq >= 0:
                self.get_logger().info(f"new run {msg.run_id:08x}: observer from rest")
            self.observer.reset()
            self._last_seq, self._warm_until = -1, 0
        if msg.seq <= self._last_seq:  # resent sample: stepping twice would corrupt the filters
            self.stats.count("duplicate_state")
            if msg.seq == self._last_seq:
                self._pub.publish(self._msg)
            return
        self.stats.tick()
        gap = msg.seq - self._last_seq - 1 if self._last_seq >= 0 else 0
        if gap:
            self.stats.count("skipped_samples", gap)
        if not msg.valid:
            d_hat = math.nan
        elif gap >= self._restart_gap:
            # back from a stall: the filters restart from the current measurement
            # instead of stepping once over the gap (which kicked d_hat to ~-25 N m)
            d_hat = self.observer.restart(msg.deflection, msg.applied_motor_torque)
            self._warm_until = msg.seq + self._warmup
            self.stats.count("restarts")
            self.get_logger().warn(f"{gap} samples missed: observer restarted",
                                   throttle_duration_sec=1.0)
        else:  # a short gap (a busy host): the missed samples interpolated
            d_hat = self.observer.step_over_gap(msg.deflection, msg.applied_motor_torque, gap)
        self._last_seq = msg.seq
        out = self._msg
        out.header = msg.header
        out.seq = msg.seq
        out.run_id = msg.run_id
        # while warming up after a restart the estimate is not offered for use
        out.valid = math.isfinite(d_hat) and msg.seq >= self._warm_until
        out.disturbance_torque = d_hat if math.isfinite(d_hat) else 0.0
        if not math.isfinite(d_hat):
            self.stats.count("invalid_state")
        self._pub.publish(out)
        self.stats.done()

    def _diag_level(self):
        """WARN while degraded (samples skipped, restarted, invalid states in the
        window, or still warming up); OK otherwise."""
        w = self.stats.window
        if w.get("restarts"):
            return Level.WARN, f"observer restarted after a gap ({w['restarts']}x)"
        if w.get("invalid_state"):
            return Level.WARN, f"{w['invalid_state']} invalid states"
        if w.get("skipped_samples"):
            return Level.WARN, f"{w['skipped_samples']} samples skipped (fell behind)"
        if self._last_seq >= 0 and self._last_seq < self._warm_until:
            return Level.WARN, "warming up"
        return Level.OK, "ok"


def main(args=None) -> int:
    return run_node(DobNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
