"""Recordings as bag folders: ``metadata.yaml`` beside ``<name>_0.mcap``, as
``ros2 bag record -s mcap -o <name>`` leaves them.

The metadata is checked against rosbag2's format (Jazzy, version 9: what
rosbag2_storage's yaml.hpp decodes, field by field) and against the MCAP file's
own summary; where ``rosbags`` (an independent, pure-Python rosbag2 reader) is
installed, it opens the folder and decodes every message from the file's schemas."""
import os
import re
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
import yaml  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402

from sea_control.nodes.recorder_node import RecorderNode, output_paths  # noqa: E402
from sea_control.recording.writer import BAG_METADATA, McapWriter, bag_paths  # noqa: E402
from sea_control.topics import COMMAND, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

# rmw's policy names as rosbag2 writes them from metadata version 9 on (rmw_qos_*_to_str)
POLICIES = {"history": {"system_default", "keep_last", "keep_all", "unknown"},
            "reliability": {"system_default", "reliable", "best_effort", "unknown",
                            "best_available"},
            "durability": {"system_default", "transient_local", "volatile", "unknown",
                           "best_available"},
            "liveliness": {"system_default", "automatic", "manual_by_topic", "unknown",
                           "best_available"}}


def check_rosbag2_metadata(folder):
    """metadata.yaml of ``folder`` as rosbag2 (Jazzy) decodes it; returns the document."""
    doc = yaml.safe_load((folder / BAG_METADATA).read_text())
    assert list(doc) == ["rosbag2_bagfile_information"]
    m = doc["rosbag2_bagfile_information"]
    assert m["version"] == 9 and m["storage_identifier"] == "mcap"
    assert isinstance(m["duration"]["nanoseconds"], int)
    assert isinstance(m["starting_time"]["nanoseconds_since_epoch"], int)
    assert m["compression_format"] == "" and m["compression_mode"] == ""
    assert isinstance(m["ros_distro"], str) and m["ros_distro"]
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in m["custom_data"].items())
    for rel in m["relative_file_paths"]:
        assert (folder / rel).is_file() and "/" not in rel
    assert [f["path"] for f in m["files"]] == m["relative_file_paths"]
    for f in m["files"]:
        assert set(f) == {"path", "starting_time", "duration", "message_count"}
    for t in m["topics_with_message_count"]:
        meta = t["topic_metadata"]
        assert set(meta) == {"name", "type", "serialization_format", "offered_qos_profiles",
                             "type_description_hash"}
        assert meta["serialization_format"] == "cdr"
        assert re.fullmatch(r"[a-z_]+/msg/[A-Za-z]+", meta["type"])
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", meta["type_description_hash"])
        assert isinstance(meta["offered_qos_profiles"], list)   # v9: a sequence, not text
        for q in meta["offered_qos_profiles"]:
            for key, names in POLICIES.items():
                assert q[key] in names, (key, q[key])
            for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert set(q[key]) == {"sec", "nsec"}
            assert isinstance(q["depth"], int)
            assert isinstance(q["avoid_ros_namespace_conventions"], bool)
    assert m["message_count"] == sum(t["message_count"] for t in m["topics_with_message_count"])
    # the counts and times agree with the MCAP file's own summary
    (path,) = [folder / r for r in m["relative_file_paths"]]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    counts = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
    assert counts == {t["topic_metadata"]["name"]: t["message_count"]
                      for t in m["topics_with_message_count"]}
    assert m["message_count"] == stats.message_count == m["files"][0]["message_count"]
    assert m["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
    assert m["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    return m


def rosbags_messages(folder):
    """(topic, log time [ns], decoded message) of every message, read by rosbags."""
    rosbag2 = pytest.importorskip("rosbags.rosbag2")
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with rosbag2.Reader(folder) as reader:
        for conn in reader.connections:
            # the schema text: the type, then each dependency after a line of '='
            parts = re.split(r"^=+\s*$", conn.msgdef.data, flags=re.M)
            types = get_types_from_msg(parts[0], conn.msgtype)
            for part in parts[1:]:
                head, _, body = part.strip("\n").partition("\n")
                name = head.split("MSG:", 1)[1].strip()
                types.update(get_types_from_msg(body, name if "/msg/" in name
                                                else name.replace("/", "/msg/")))
            store.register(types)
        for conn, t, raw in reader.messages():
            out.append((conn.topic, t, store.deserialize_cdr(raw, conn.msgtype)))
        assert reader.message_count == len(out)
    return out


def test_bag_paths_name_the_file_as_rosbag2_and_refuse_a_used_folder(tmp_path):
    assert bag_paths(tmp_path / "s1") == (tmp_path / "s1", tmp_path / "s1" / "s1_0.mcap")
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    with pytest.raises(ValueError, match="already exists"):
        bag_paths(tmp_path / "used")
    with pytest.raises(ValueError, match="without .mcap"):
        bag_paths(tmp_path / "s1.mcap")
    assert output_paths(str(tmp_path / "run.mcap")) == (tmp_path / "run.mcap", False)
    path, is_bag = output_paths(str(tmp_path) + "/", "1", "pid")
    assert is_bag and re.fullmatch(r"run_1_pid_\d{8}T\d{6}Z_0\.mcap", path.name)
    assert path.parent.parent == tmp_path


def test_a_written_bag_folder_is_what_rosbag2_reads(tmp_path):
    folder, path = bag_paths(tmp_path / "s1_pid")
    t0 = 1_700_000_000_000_000_000
    with McapWriter(path, run_metadata={"scenario": "1", "mode": "pid"},
                    bag_metadata=True) as w:
        w.add_topic("/state", "sea_msgs/msg/ActuatorState", QoSProfile(depth=10))
        w.add_topic("/command", "sea_msgs/msg/MotorTorqueCommand", [control_qos()] * 2)
        for k in range(7):
            w.write_message("/state", ActuatorState(seq=k, spring_torque=0.25 * k), t0 + k * 10**6)
            if k % 2:
                w.write_message("/command", MotorTorqueCommand(seq=k, motor_torque=-0.5 * k),
                                t0 + k * 10**6 + 500)
        assert not (folder / BAG_METADATA).exists()   # written at close
    assert sorted(p.name for p in folder.iterdir()) == [BAG_METADATA, "s1_pid_0.mcap"]
    m = check_rosbag2_metadata(folder)
    assert m["custom_data"] == {"sea_run.scenario": "1", "sea_run.mode": "pid"}
    assert len(m["topics_with_message_count"][1]["topic_metadata"]["offered_qos_profiles"]) == 2
    got = rosbags_messages(folder)
    states = [(t, msg.seq, msg.spring_torque) for topic, t, msg in got if topic == "/state"]
    assert states == [(t0 + k * 10**6, k, 0.25 * k) for k in range(7)]
    assert [msg.motor_torque for topic, _, msg in got if topic == "/command"] == [-0.5, -1.5, -2.5]


def test_the_recorder_node_writes_a_bag_folder(tmp_path, domain):
    rclpy.init(args=["--ros-args"], domain_id=domain)
    try:
        ns = f"/bag_{os.getpid()}"
        rec = RecorderNode(namespace=ns, argv=[], parameter_overrides=[
            Parameter("output", value=str(tmp_path / "run1")), Parameter("scenario", value="2"),
            Parameter("mode", value="mpc")])
        io = rclpy.create_node("io", namespace=ns)
        ex = SingleThreadedExecutor()
        ex.add_node(rec)
        ex.add_node(io)
        qos = control_qos(50)
        pubs = [io.create_publisher(ActuatorState, STATE, qos),
                io.create_publisher(MotorTorqueCommand, COMMAND, qos),
                io.create_publisher(JointState, "joint_states", qos)]
        deadline = time.monotonic() + 20
        while any(p.get_subscription_count() < 1 for p in pubs):
            assert time.monotonic() < deadline, "the recorder never subscribed"
            ex.spin_once(timeout_sec=0.02)
        for k in range(20):
            pubs[0].publish(ActuatorState(seq=k, valid=True))
            pubs[1].publish(MotorTorqueCommand(seq=k))
            if k % 10 == 0:   # the plant's 100 Hz beside its 1 kHz
                pubs[2].publish(JointState(name=["sea_motor", "sea_link"], effort=[k, k]))
        while sum(rec.counts.values()) < 42 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
        counts = rec.close()
        ex.remove_node(rec)
        ex.remove_node(io)
        rec.destroy_node()
        io.destroy_node()
    finally:
        rclpy.try_shutdown()
    folder = tmp_path / "run1"
    assert rec.bag == folder and rec.path == folder / "run1_0.mcap"
    assert counts == {f"{ns}/state": 20, f"{ns}/command": 20, f"{ns}/joint_states": 2}
    m = check_rosbag2_metadata(folder)
    assert m["custom_data"]["sea_run.mode"] == "mpc"
    got = rosbags_messages(folder)
    assert sorted(msg.seq for t, _, msg in got if t == f"{ns}/state") == list(range(20))
    assert [list(msg.effort) for t, _, msg in got if t == f"{ns}/joint_states"] == \
        [[0.0, 0.0], [10.0, 10.0]]
