"""Serialised messages on the control topics (sea_control.nodes.wire): the bytes it
packs read back as the typed message, the views it decodes read like the typed messages."""
import array
import math
import os
import random
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sea_msgs.msg import (ActuatorState, DisturbanceEstimate, ForceReference,  # noqa: E402
                          MotorTorqueCommand)

from sea_control.nodes import wire  # noqa: E402

TYPES = (ActuatorState, DisturbanceEstimate, ForceReference, MotorTorqueCommand)


def random_message(cls, rng):
    msg = cls()
    for name, kind in cls.get_fields_and_field_types().items():
        if name == "header":
            msg.header.stamp.sec = rng.randrange(2 ** 31)
            msg.header.stamp.nanosec = rng.randrange(10 ** 9)
            msg.header.frame_id = rng.choice(["", "sea", "knee_joint"])
        elif kind == "double":
            setattr(msg, name, rng.choice([rng.uniform(-1e3, 1e3), -0.0, 1e-300, math.inf]))
        elif kind == "boolean":
            setattr(msg, name, rng.random() < 0.5)
        elif kind == "string":
            setattr(msg, name, rng.choice(["", "mpc_dob", "/knee/controller#3fa2c1"]))
        elif kind.startswith("sequence<double"):   # the plan: empty to its bound (32)
            setattr(msg, name, [rng.uniform(-1e3, 1e3) for _ in range(rng.choice([0, 1, 5, 32]))])
        else:
            bits = {"uint8": 8, "uint32": 32, "uint64": 64}[kind]
            setattr(msg, name, rng.randrange(2 ** bits))
    return msg


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_raw_round_trip_equals_typed(cls):
    rng = random.Random(cls.__name__)
    codec = wire.Codec(cls)
    for _ in range(50):
        msg = random_message(cls, rng)
        data = codec.encode(msg)
        # what rclpy sends, but for the alignment padding (Fast DDS leaves the buffer's
        # old bytes there; this encoder writes zeros)
        assert len(data) == len(serialize_message(msg))
        typed = deserialize_message(data, cls)
        assert typed == msg
        view = codec.take(data)
        for name in cls.get_fields_and_field_types():
            value = getattr(typed, name)
            if isinstance(value, array.array):   # a sequence reads as a tuple
                value = tuple(value)
            assert getattr(view, name) == value, name
        assert isinstance(view.header, type(typed.header))   # a real Header


def test_install_sends_and_takes_bytes_between_typed_nodes():
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")) % 100 + 1)
    assert wire.install("raw")
    try:
        node = Node("wired", context=context)
        got, other = [], []
        pub = node.create_publisher(ActuatorState, "state", 10)
        node.create_subscription(ActuatorState, "state", got.append, 10)
        node.create_subscription(ActuatorState, "not_a_control_topic", other.append, 10)
        ex = EventsExecutor(context=context)
        ex.add_node(node)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        sent = [random_message(ActuatorState, random.Random(k)) for k in range(3)]
        for m in sent:
            pub.publish(m)
        while len(got) < 3 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        node.destroy_node()
    finally:
        wire.uninstall()
        rclpy.try_shutdown(context=context)
    assert [type(m).__name__ for m in got] == ["ActuatorStateView"] * 3
    assert [(m.seq, m.deflection, m.header.frame_id) for m in got] == \
        [(m.seq, m.deflection, m.header.frame_id) for m in sent]


def test_an_unknown_wire_mode_is_refused():
    with pytest.raises(ValueError, match="raw or typed"):
        wire.install("zerocopy")
