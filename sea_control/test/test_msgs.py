"""sea_msgs: every field survives a CDR round trip through rclpy.serialization.

Needs the colcon-built workspace: run via `scripts/run.sh python -m pytest -q sea_control/test/test_msgs.py`
or `make test`. Outside that environment (SEA_ENV unset) the module is skipped instead of failing.
"""
import os

import pytest

pytestmark = pytest.mark.ros

if os.environ.get("SEA_ENV"):
    # inside scripts/env.sh: a missing/broken build must fail loudly, not skip
    import sea_msgs.msg as sea
    from rclpy.serialization import deserialize_message, serialize_message
else:  # pragma: no cover - plain `pytest` without the ROS environment
    _why = "ROS env not sourced (use scripts/run.sh or make test)"
    _ser = pytest.importorskip("rclpy.serialization", reason=_why)
    serialize_message, deserialize_message = _ser.serialize_message, _ser.deserialize_message
    sea = pytest.importorskip("sea_msgs.msg", reason=_why)
    if not hasattr(sea, "ActuatorState"):  # only the source dir seen as a namespace package
        pytest.skip(_why, allow_module_level=True)

from std_msgs.msg import Header  # noqa: E402  (after the ROS availability check)
from builtin_interfaces.msg import Time  # noqa: E402


def _header(frame="sea0"):
    return Header(stamp=Time(sec=1_700_000_123, nanosec=456_789_012), frame_id=frame)


U64_BIG = 2**64 - 3  # exercises the full uint64 range


def _actuator_state():
    return sea.ActuatorState(
        header=_header(), seq=U64_BIG, run_id=2**32 - 1, deflection=0.0123, spring_torque=4.56,
        motor_angle=-12.5, motor_velocity=314.159, link_angle=0.7071, link_velocity=-1.25,
        applied_motor_torque=0.333, answered_command_seq=U64_BIG - 1, valid=True,
        status=sea.ActuatorState.STATUS_STALE_COMMAND | sea.ActuatorState.STATUS_INVALID,
        controller_id="/knee/controller#1a2b")


def _force_reference():
    return sea.ForceReference(header=_header(), seq=42, run_id=3, spring_torque=-7.5, deflection=-0.0375)


def _motor_torque_command():
    return sea.MotorTorqueCommand(
        header=_header(), seq=U64_BIG, run_id=7, controller_id="/knee/controller#1a2b", motor_torque=1.5,
        planned_motor_torque=[1.25, -0.5, 3.0], controller_output=1.2,
        disturbance_compensation=0.3, mode="mpc_dob", saturated=True,
        solver_status=sea.MotorTorqueCommand.SOLVER_FALLBACK, solve_time_us=87.25)


def _disturbance_estimate():
    return sea.DisturbanceEstimate(header=_header(), seq=7, run_id=3, disturbance_torque=-0.0421, valid=True)


BUILDERS = {
    "ActuatorState": _actuator_state,
    "ForceReference": _force_reference,
    "MotorTorqueCommand": _motor_torque_command,
    "DisturbanceEstimate": _disturbance_estimate,
}

EXPECTED_FIELDS = {
    "ActuatorState": ["header", "seq", "run_id", "deflection", "spring_torque", "motor_angle",
                      "motor_velocity", "link_angle", "link_velocity", "applied_motor_torque",
                      "answered_command_seq", "valid", "status", "controller_id"],
    "ForceReference": ["header", "seq", "run_id", "spring_torque", "deflection"],
    "MotorTorqueCommand": ["header", "seq", "run_id", "controller_id", "motor_torque",
                           "planned_motor_torque", "controller_output",
                           "disturbance_compensation", "mode", "saturated", "solver_status",
                           "solve_time_us"],
    "DisturbanceEstimate": ["header", "seq", "run_id", "disturbance_torque", "valid"],
}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_fields_are_the_documented_ones(name):
    cls = getattr(sea, name)
    assert list(cls.get_fields_and_field_types()) == EXPECTED_FIELDS[name]


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_every_field_set_and_round_trips(name):
    cls = getattr(sea, name)
    msg = BUILDERS[name]()
    default = cls()
    for field in cls.get_fields_and_field_types():
        assert getattr(msg, field) != getattr(default, field), f"{name}.{field} left at default"
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    back = deserialize_message(data, cls)
    assert back == msg
    for field in cls.get_fields_and_field_types():
        assert getattr(back, field) == getattr(msg, field), f"{name}.{field}"


def test_status_constants():
    s = sea.ActuatorState
    assert (s.STATUS_OK, s.STATUS_STALE_COMMAND, s.STATUS_FAULT, s.STATUS_INVALID) == (0, 1, 2, 4)
    c = sea.MotorTorqueCommand
    assert (c.SOLVER_NONE, c.SOLVER_OK, c.SOLVER_FALLBACK, c.SOLVER_STALE_STATE) == (0, 1, 2, 3)



def test_core_solver_status_matches_message_constants():
    from sea_control.force_controller import SolverStatus
    from sea_msgs.msg import MotorTorqueCommand
    for status in SolverStatus:
        assert getattr(MotorTorqueCommand, f"SOLVER_{status.name}") == status.value
