"""The controller's reference inputs: the reference node's ``ForceReference`` on
``reference`` (``reference_source: scenario``), or an application's setpoints on
``~/setpoint`` (``sea_msgs/ActuatorSetpoint``: force, impedance or transparent)
and ``~/setpoint_torque`` (``std_msgs/Float64``, a spring torque [N m]) with
``reference_source: setpoint``. Turns each message into the loop's call
(sea_control.control_loop: ``offer_reference``, ``offer_setpoint``) and counts
the writers of the reference, so that the node stays an adapter."""
from __future__ import annotations

from sea_control.impedance import Impedance
from sea_control.topics import REFERENCE, SETPOINT, SETPOINT_TORQUE, control_qos
from sea_msgs.msg import ActuatorSetpoint, ForceReference
from std_msgs.msg import Float64

__all__ = ["ReferenceInputs"]


class ReferenceInputs:
    """The subscriptions of ``node``'s reference. ``heard()`` is told of every message;
    ``publish`` takes the command a reference made ready (lockstep)."""

    def __init__(self, node, loop, source: str, qos, heard, publish):
        self.node, self.loop, self.source = node, loop, source
        self._heard, self._publish = heard, publish
        if source == "setpoint":
            # an application's, outside this loop's clock: every one, reliably
            self.subscription = node.create_subscription(
                ActuatorSetpoint, SETPOINT, self._on_setpoint, control_qos())
            self.others = [node.create_subscription(
                Float64, SETPOINT_TORQUE,
                lambda m: self._on_setpoint(ActuatorSetpoint(spring_torque=m.data)),
                control_qos())]
        else:
            self.subscription = node.create_subscription(ForceReference, REFERENCE,
                                                         self._on_reference, qos)
            self.others = []

    def _on_reference(self, msg: ForceReference) -> None:
        # the reference is the spring torque; the deflection it takes is the nominal
        # plant's (msg.deflection, the sender's view of it, is informative)
        self._heard()
        self._publish(self.loop.offer_reference(
            msg.seq, msg.spring_torque / self.loop.cfg.plant.spring_stiffness, msg.run_id))

    def _on_setpoint(self, msg: ActuatorSetpoint) -> None:
        self._heard()
        if msg.mode == ActuatorSetpoint.MODE_FORCE:
            stamp = msg.header.stamp   # the time the value is for; unset (0): by arrival
            self.loop.offer_setpoint(msg.spring_torque, stamp_s=(
                stamp.sec + stamp.nanosec * 1e-9) if (stamp.sec or stamp.nanosec) else None)
        elif msg.mode == ActuatorSetpoint.MODE_TRANSPARENT:
            self.loop.offer_setpoint(0.0, Impedance.transparent())
        elif msg.mode == ActuatorSetpoint.MODE_IMPEDANCE:
            self.loop.offer_setpoint(msg.spring_torque, Impedance(
                msg.link_angle, msg.link_velocity, msg.stiffness, msg.damping,
                msg.spring_torque))
        else:
            self.loop.setpoints.counts["refused_setpoints"] += 1
            self.node.get_logger().warn(f"setpoint of unknown mode {msg.mode} refused",
                                        throttle_duration_sec=1.0)

    def writers(self) -> int:
        """Publishers of the reference, on every topic it is taken from."""
        return sum(self.node.count_publishers(s.topic_name)
                   for s in [self.subscription, *self.others])
