"""Disturbance observer node: a thin adapter around sea_control.dob.

On every ActuatorState k it publishes DisturbanceEstimate k from theta_d[k] and
the torque the plant reports as applied over the previous period. It sits
beside the controller, not in front of it, so in real time it adds no hop to
the control loop.
"""
from __future__ import annotations

import math

from rclpy.node import Node

from sea_control.dob import DisturbanceObserver
from sea_control.loop_stats import LoopStats
from sea_control.nominal_model import NominalPlant
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.nodes.ros_params import StackParameters, declare_plain
from sea_control.nodes.runner import run_node
from sea_control.topics import DISTURBANCE, STATE, control_qos, input_qos
from sea_msgs.msg import ActuatorState, DisturbanceEstimate

__all__ = ["DobNode", "main"]


class DobNode(Node):
    def __init__(self, **kwargs):
        super().__init__("dob", **kwargs)
        self.params = StackParameters(self, sections=("plant", "dob"), on_change=self._rebuild)
        self._rebuild(self.params.config)
        clock_mode = declare_plain(self, "clock_mode", "realtime", "lockstep or realtime",
                                   read_only=True, choices=("lockstep", "realtime"))
        self._pub = self.create_publisher(DisturbanceEstimate, DISTURBANCE, control_qos())
        self.create_subscription(ActuatorState, STATE, self._on_state, input_qos(clock_mode))
        self._last_seq = -1
        self._msg = DisturbanceEstimate()
        self.stats = LoopStats()
        DiagnosticsPublisher(self, self.stats, extra=lambda: {
            "q1_cutoff_hz": self.observer.q1_cutoff_hz, "estimate_nm": f"{self.observer.estimate:.5f}"})

    def _rebuild(self, cfg) -> None:
        # A new cut-off or nominal model restarts the observer from rest.
        self.observer = DisturbanceObserver(NominalPlant.from_params(cfg.plant),
                                            cfg.dob.q1_cutoff_hz, cfg.sample_time_s)

    def _on_state(self, msg: ActuatorState) -> None:
        if self._last_seq >= 0 and msg.seq > self._last_seq + 1:
            # real time, fell behind: the filters step once over the gap
            self.stats.count("skipped_samples", msg.seq - self._last_seq - 1)
        if msg.seq <= self._last_seq:  # resent sample: stepping twice would corrupt the filters
            self.stats.count("duplicate_state")
            if msg.seq == self._last_seq:
                self._pub.publish(self._msg)
            return
        self.stats.tick()
        self._last_seq = msg.seq
        d_hat = self.observer.step(msg.deflection, msg.applied_motor_torque) if msg.valid \
            else math.nan
        out = self._msg
        out.header = msg.header
        out.seq = msg.seq
        out.valid = math.isfinite(d_hat)
        out.disturbance_torque = d_hat if out.valid else 0.0
        if not out.valid:
            self.stats.count("invalid_state")
        self._pub.publish(out)
        self.stats.done()


def main(args=None) -> int:
    return run_node(DobNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
