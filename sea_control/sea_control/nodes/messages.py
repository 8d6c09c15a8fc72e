"""The control messages of the 1 kHz loop, built without their generated constructors.

A generated rosidl message's ``__init__`` runs one property setter per field (and an
import statement per nested message) even with field checks off: about 3 us for an
ActuatorState, several times per period. These builders fill the same slots
directly (``object.__new__`` and the ``_<field>`` slots, as the setters do with
``ROS_PYTHON_CHECK_FIELDS`` unset): the message is equal to, and serialises as, one
built field by field (sea_control/test/test_messages.py checks both, and that every
slot of each type is set, so a field added to a .msg cannot be left unset).

Every argument is given (no defaults): the caller says what each field is. Types are
the fields' own (int for integers, float, bool, str); nothing is converted but the
planned torques (a sequence -> ``array('d')``), so a caller passes floats where the
message has float64. A message handed to a subscriber of this process
(nodes/intra.py) must not change after publish: build a new one per publish.
"""
from __future__ import annotations

from array import array

from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from sea_control.nodes.stamps import stamp_parts
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, ForceReference, MotorTorqueCommand

__all__ = ["stamp", "header", "actuator_state", "motor_torque_command", "force_reference",
           "disturbance_estimate"]

_new = object.__new__


def stamp(t_s: float) -> Time:
    """builtin_interfaces/Time of ``t_s`` seconds (>= 0), as stamps.set_stamp sets it."""
    m = _new(Time)
    m._check_fields = False
    m._sec, m._nanosec = stamp_parts(t_s)
    return m


def header(time_stamp: Time, frame_id: str) -> Header:
    m = _new(Header)
    m._check_fields = False
    m._stamp = time_stamp
    m._frame_id = frame_id
    return m


def actuator_state(hdr: Header, seq: int, run_id: int, deflection: float,
                   spring_torque: float, motor_angle: float, motor_velocity: float,
                   link_angle: float, link_velocity: float, applied_motor_torque: float,
                   answered_command_seq: int, valid: bool, status: int,
                   controller_id: str) -> ActuatorState:
    m = _new(ActuatorState)
    m._check_fields = False
    m._header = hdr
    m._seq = seq
    m._run_id = run_id
    m._deflection = deflection
    m._spring_torque = spring_torque
    m._motor_angle = motor_angle
    m._motor_velocity = motor_velocity
    m._link_angle = link_angle
    m._link_velocity = link_velocity
    m._applied_motor_torque = applied_motor_torque
    m._answered_command_seq = answered_command_seq
    m._valid = valid
    m._status = status
    m._controller_id = controller_id
    return m


def motor_torque_command(hdr: Header, seq: int, run_id: int, controller_id: str,
                         motor_torque: float, planned_motor_torque,
                         controller_output: float, disturbance_compensation: float,
                         mode: str, saturated: bool, solver_status: int,
                         solve_time_us: float) -> MotorTorqueCommand:
    m = _new(MotorTorqueCommand)
    m._check_fields = False
    m._header = hdr
    m._seq = seq
    m._run_id = run_id
    m._controller_id = controller_id
    m._motor_torque = motor_torque
    m._planned_motor_torque = array("d", planned_motor_torque)
    m._controller_output = controller_output
    m._disturbance_compensation = disturbance_compensation
    m._mode = mode
    m._saturated = saturated
    m._solver_status = solver_status
    m._solve_time_us = solve_time_us
    return m


def force_reference(hdr: Header, seq: int, run_id: int, spring_torque: float,
                    deflection: float) -> ForceReference:
    m = _new(ForceReference)
    m._check_fields = False
    m._header = hdr
    m._seq = seq
    m._run_id = run_id
    m._spring_torque = spring_torque
    m._deflection = deflection
    return m


def disturbance_estimate(hdr: Header, seq: int, run_id: int, disturbance_torque: float,
                         valid: bool) -> DisturbanceEstimate:
    m = _new(DisturbanceEstimate)
    m._check_fields = False
    m._header = hdr
    m._seq = seq
    m._run_id = run_id
    m._disturbance_torque = disturbance_torque
    m._valid = valid
    return m
