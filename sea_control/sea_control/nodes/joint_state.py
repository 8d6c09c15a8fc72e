"""sensor_msgs/JointState beside sea_msgs/ActuatorState, for the tools that know
only standard messages (PlotJuggler, Foxglove, RViz, robot_state_publisher).

Two joints, ``<frame_id>_motor`` and ``<frame_id>_link``: position [rad] and
velocity [rad/s] of the motor (motor side, before the gear) and of the link;
effort of both = the spring torque [N m], the force the actuator controls.
Published on ``joint_states`` (relative: a namespace applies) every
``round(1 / (joint_state_rate_hz sample_time_s))`` samples (sample 0 first),
counted in samples so that a lockstep run has the same simulated rate as a
real-time one;
``joint_state_rate_hz`` 0 publishes none (no publisher).
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from sea_control.node_params import JointStateParams
from sea_control.nodes.ros_params import declare_params

__all__ = ["JointStateOutput", "samples_per_message", "JOINT_STATES", "RATE_KEY"]

JOINT_STATES = "joint_states"
RATE_KEY = "joint_state_rate_hz"


def samples_per_message(rate_hz: float, sample_time_s: float) -> int:
    """Publish every this many samples (>= 1); 0 for ``rate_hz`` 0 (none)."""
    if rate_hz <= 0.0:
        return 0
    return max(1, round(1.0 / (rate_hz * sample_time_s)))


class JointStateOutput:
    """Declares ``joint_state_rate_hz`` on ``node`` (from the schema) and publishes
    the JointState of every n-th sample given to :meth:`sample`."""

    def __init__(self, node, sample_time_s: float, frame_id: str):
        self.rate_hz = declare_params(node, JointStateParams).joint_state_rate_hz
        self.every = samples_per_message(self.rate_hz, sample_time_s)
        # the rate it really gets (a whole number of samples per message)
        self.actual_rate_hz = 1.0 / (self.every * sample_time_s) if self.every else 0.0
        self._pub = node.create_publisher(JointState, JOINT_STATES, 10) if self.every else None
        self.topic = self._pub.topic_name if self._pub is not None else ""
        self._msg = JointState(name=[f"{frame_id}_motor", f"{frame_id}_link"])
        self._msg.header.frame_id = frame_id
        self._last_k = -1

    @property
    def publisher(self):
        return self._pub

    def sample(self, k: int, stamp, motor_angle: float, motor_velocity: float,
               link_angle: float, link_velocity: float, spring_torque: float) -> bool:
        """Sample ``k`` of the actuator (``stamp``: a builtin_interfaces Time); it goes
        out as a JointState when k is a multiple of ``every`` (a resent sample only
        once). True if it did."""
        if self._pub is None or k % self.every or k == self._last_k:
            return False
        self._last_k = k
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp.sec, stamp.nanosec
        msg.position = [float(motor_angle), float(link_angle)]
        msg.velocity = [float(motor_velocity), float(link_velocity)]
        msg.effort = [float(spring_torque)] * 2
        self._pub.publish(msg)
        return True
