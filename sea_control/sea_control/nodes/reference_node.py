"""Force reference node: the scenario's reference, one sample ahead of the plant.

On ActuatorState k it publishes ForceReference k+1 (and k, if that was not yet
sent), so reference k is at the controller a whole period before state k: the
reference adds no hop to the control loop, and lockstep stays deterministic.
After the scenario's ``duration_s`` the reference is zero (a driver runs on after
the scenario; the reference does not repeat it for ever), said once.

It follows one plant, as the controller and the DOB do (``RunEpoch.hold_s`` =
``safety.run_takeover_s``): a state of another run is taken as a restart (the
scenario again from sample 0) only once the followed run has been silent that long
and the other run's states have lasted as long (``RunEpoch``: a held-up node's
queued states are no silence); before, it is refused (a second plant or driver
publishing ``state``), counted ``other_run_state``, ERROR. In wall time, in either
clock: it has no clock of its own, and a restarted plant resends its state 0 until
it is answered.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from sea_control.loop_stats import LoopStats
from sea_control.nodes import intra, messages
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.node_params import ReferenceNodeParams
from sea_control.nodes.ros_params import StackParameters, declare_params, refuse_changes
from sea_control.nodes.runner import run_node
from sea_control.safety import Level, RunEpoch, malformed_state, sole_publisher
from sea_control.scenario import load_scenario_param
from sea_control.topics import REFERENCE, STATE, control_qos, control_writer_qos
from sea_msgs.msg import ActuatorState, ForceReference

__all__ = ["ReferenceNode", "reference_message", "main"]


class ReferenceNode(Node):
    def __init__(self, **kwargs):
        super().__init__("reference", **kwargs)
        # safety: run_takeover_s, the hold of the run followed
        cfg = StackParameters(self, sections=("plant", "safety"),
                              on_change=refuse_changes).config
        self.scenario = load_scenario_param(declare_params(self, ReferenceNodeParams).scenario)
        self.dt = cfg.sample_time_s
        self.spring_stiffness = cfg.plant.spring_stiffness
        self._pub = self.create_publisher(ForceReference, REFERENCE, control_writer_qos())
        state_sub = self.create_subscription(ActuatorState, STATE, self._on_state,
                                             control_qos())
        self._inputs = watch_inputs(self, [state_sub])
        self._state_topic = state_sub.topic_name
        self._next = 0  # first seq not yet published
        self.epoch = RunEpoch(cfg.safety.run_takeover_s)
        self.stats = LoopStats()
        DiagnosticsPublisher(self, self.stats, level=self._diag_level, extra=lambda: {
            "scenario": self.scenario.name, "next_seq": self._next,
            "run_id": f"{self.epoch.run_id or 0:08x}",
            "subscribers_matched": intra.matched_subscriptions(self._pub)})
        # no clock of its own: it answers each state, in either clock
        announce(self, None, [state_sub], [self._pub], scenario=self.scenario.name,
                 duration_s=self.scenario.duration_s, sample_time_s=self.dt)

    def _publish(self, k: int) -> None:
        self._pub.publish(reference_message(self.scenario, self.dt, self.spring_stiffness, k,
                                            self.epoch.run_id or 0))

    def _on_state(self, msg: ActuatorState) -> None:
        self._inputs.heard(self._state_topic)
        if malformed_state(msg.valid, msg.deflection, msg.applied_motor_torque):
            self.stats.count("invalid_state")   # no sample: neither a run nor a number
            return
        run = self.epoch.classify(msg.run_id, time.monotonic())
        if run in ("stale", "pending"):
            return
        if run == "other":   # a second plant's, while the one followed is live
            self.stats.count("other_run_state")
            return
        if run == "new":  # a restarted plant: its scenario starts again at sample 0
            if self._next:
                self.get_logger().info(f"new run {msg.run_id:08x}: scenario from sample 0")
            self._next = 0
        self.stats.tick()
        k = msg.seq
        if k + 1 < self._next:  # a resent sample: the controller may have missed ours
            self._publish(k)
            self._publish(k + 1)
            return
        for seq in range(max(self._next, k), k + 2):
            self._publish(seq)
        if self._next <= self.scenario.steps(self.dt) < k + 2:
            self.get_logger().info(f"scenario {self.scenario.name} done after "
                                   f"{self.scenario.duration_s:g} s: zero reference from here")
        self._next = k + 2
        self.stats.done()

    def _diag_level(self):
        """ERROR for more than one publisher on ``state`` (``sole_publisher``) or states
        of another run refused over the window; WARN for malformed states dropped
        over it (``safety.malformed_state``); OK otherwise."""
        for extra in (sole_publisher(self.count_publishers(STATE), STATE,
                                     f"following run {self.epoch.run_id or 0:08x}, other "
                                     "runs refused"),
                      self.epoch.refused(self.stats.window.get("other_run_state", 0))):
            if extra is not None:
                return extra
        if dropped := self.stats.window.get("invalid_state"):
            return Level.WARN, f"{dropped} malformed states dropped"
        return Level.OK, "ok"


def reference_message(scenario, dt: float, spring_stiffness: float, k: int,
                      run_id: int = 0) -> ForceReference:
    """ForceReference of sample k of run ``run_id``: the scenario's torque at k dt
    [N m] (0 once the scenario is over) and the deflection that gives it [rad]."""
    t = k * dt
    spring_torque = scenario.reference(t) if k < scenario.steps(dt) else 0.0
    return messages.force_reference(messages.header(messages.stamp(t), ""), k, run_id,
                                    spring_torque, spring_torque / spring_stiffness)


def main(args=None) -> int:
    return run_node(ReferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
