"""Topic names and QoS shared by every node, the recorder and the replay tool.

Names are relative, so ``--ros-args -r __ns:=/knee`` runs a second actuator.
All control topics are RELIABLE, KEEP_LAST: a lockstep run must not lose a
sample and the recorder must see every message; on a 1 kHz loop a reader depth of
10 covers any burst while a late sample stays visible as late (its seq says so).
Their publishers keep CONTROL_WRITER_DEPTH samples (1 s at 1 kHz): what a reliable
reader that was stalled (the recorder on a loaded host, its listener not scheduled
until the shared-memory port overflowed) is sent again; with a writer history of
10 such a reader lost what came in the stall beyond it.
"""
from __future__ import annotations

__all__ = ["STATE", "REFERENCE", "COMMAND", "DISTURBANCE", "SETPOINT", "SETPOINT_TORQUE",
           "DIAGNOSTICS", "CLOCK",
           "TOPIC_TYPES", "CONTROL_QOS_DEPTH", "CONTROL_WRITER_DEPTH", "control_qos",
           "control_writer_qos", "input_qos"]

STATE = "state"                        # sea_msgs/ActuatorState, plant or CAN driver -> all
REFERENCE = "reference"                # sea_msgs/ForceReference, reference node -> controller
COMMAND = "command"                    # sea_msgs/MotorTorqueCommand, controller -> plant/driver
DISTURBANCE = "disturbance_estimate"   # sea_msgs/DisturbanceEstimate, DOB -> controller
SETPOINT = "~/setpoint"                # sea_msgs/ActuatorSetpoint, an application -> controller
SETPOINT_TORQUE = "~/setpoint_torque"  # std_msgs/Float64 [N m], a tool -> controller
DIAGNOSTICS = "/diagnostics"           # diagnostic_msgs/DiagnosticArray, every node, 1 Hz
CLOCK = "/clock"                       # rosgraph_msgs/Clock, plant in lockstep mode

TOPIC_TYPES = {
    STATE: "sea_msgs/msg/ActuatorState",
    REFERENCE: "sea_msgs/msg/ForceReference",
    COMMAND: "sea_msgs/msg/MotorTorqueCommand",
    DISTURBANCE: "sea_msgs/msg/DisturbanceEstimate",
}

CONTROL_QOS_DEPTH = 10
CONTROL_WRITER_DEPTH = 1000


def control_qos(depth: int = CONTROL_QOS_DEPTH):
    """QoS of the control topics (imports rclpy lazily: this module stays ROS-free)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def control_writer_qos():
    """QoS of a control topic's publisher: ``control_qos`` with a history of
    CONTROL_WRITER_DEPTH samples, what a stalled reliable reader can be sent again
    (the reader's depth is its own; matching is unchanged)."""
    return control_qos(CONTROL_WRITER_DEPTH)


def input_qos(clock_mode: str):
    """QoS of a control node's input subscriptions.

    Lockstep: every sample, reliably (control_qos). Real time: the newest sample
    only, best effort (ROS's sensor-data convention; a best-effort reader matches
    the reliable writers, so the recorder still gets everything). A queue of old
    samples would make a node that fell behind later still; and a reliable
    depth-1 reader can miss a writer's samples altogether after a start-up race.
    """
    if clock_mode != "realtime":
        return control_qos()
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
