"""sea_control.nodes.messages: each builder's message equals the one the generated
constructor and setters make, serialises to the same message, and sets every slot of
its type (a field added to a .msg and not to its builder fails here)."""
import math

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from sea_control.nodes import messages
from sea_control.nodes.stamps import set_stamp
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, ForceReference, MotorTorqueCommand


def by_setters(cls, fields: dict):
    msg = cls()
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def reference_header(t_s, frame_id):
    h = Header()
    set_stamp(h, t_s)
    h.frame_id = frame_id
    return h


CASES = {
    ActuatorState: (messages.actuator_state, dict(
        seq=2**40 + 3, run_id=0xDEADBEEF, deflection=-1.5e-3, spring_torque=-12.25,
        motor_angle=101.5, motor_velocity=-3.25, link_angle=0.7, link_velocity=-0.01,
        applied_motor_torque=0.3125, answered_command_seq=2**40 + 2, valid=True,
        status=ActuatorState.STATUS_STALE_COMMAND | ActuatorState.STATUS_FAULT,
        controller_id="/knee/controller#ab12")),
    MotorTorqueCommand: (messages.motor_torque_command, dict(
        seq=17, run_id=9, controller_id="/knee/controller#ab12", motor_torque=-0.75,
        planned_motor_torque=[0.1, -0.2, 0.3], controller_output=-0.5,
        disturbance_compensation=-0.25, mode="mpc_dob", saturated=True,
        solver_status=MotorTorqueCommand.SOLVER_FALLBACK, solve_time_us=27.5)),
    ForceReference: (messages.force_reference, dict(
        seq=5, run_id=1, spring_torque=10.0, deflection=10.0 / 3.0)),
    DisturbanceEstimate: (messages.disturbance_estimate, dict(
        seq=8, run_id=2, disturbance_torque=math.pi, valid=False)),
}


@pytest.mark.parametrize("cls", list(CASES), ids=lambda c: c.__name__)
@pytest.mark.parametrize("t_s", [0.0, 3.999999999, 1234.5678])
def test_a_built_message_equals_and_serialises_as_the_generated_one(cls, t_s):
    build, fields = CASES[cls]
    expected = by_setters(cls, {"header": reference_header(t_s, "knee"), **fields})
    built = build(messages.header(messages.stamp(t_s), "knee"), **fields)
    assert type(built) is cls
    assert built == expected
    # through CDR and back (the bytes themselves differ in their alignment padding,
    # which rmw leaves as it finds it)
    assert deserialize_message(serialize_message(built), cls) == expected


@pytest.mark.parametrize("cls", list(CASES), ids=lambda c: c.__name__)
def test_every_slot_of_the_type_is_set(cls):
    build, fields = CASES[cls]
    built = build(messages.header(messages.stamp(1.0), ""), **fields)
    for slot in cls.__slots__:
        getattr(built, slot)     # AttributeError: a slot the builder leaves unset
    assert set(cls.get_fields_and_field_types()) == {"header", *fields}


def test_the_planned_torques_are_a_double_array_a_caller_cannot_alias():
    plan = [1.0, 2.0]
    msg = messages.motor_torque_command(messages.header(messages.stamp(0.0), ""), 0, 0, "",
                                        0.0, plan, 0.0, 0.0, "mpc", False, 0, 0.0)
    plan[0] = 9.0
    assert msg.planned_motor_torque.typecode == "d" and list(msg.planned_motor_torque) == \
        [1.0, 2.0]
