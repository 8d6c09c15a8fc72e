"""MCAP recording, reading (also damaged and foreign files), offline scoring and re-runs.

No ROS graph: recordings come from in-process runs (sea_sim.paper.from_run), which
writes the messages the lockstep nodes publish. Needs rclpy.serialization and
sea_msgs, hence the ROS environment (scripts/run.sh or make test).
"""
import array
import dataclasses
import io
import json
import os
import select
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import sea_msgs.msg as sea  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Chunk  # noqa: E402
from mcap.data_stream import ReadDataStream  # noqa: E402
from mcap.stream_reader import breakup_chunk  # noqa: E402
from mcap.records import Message  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from sea_control.params import config_dir  # noqa: E402
from sea_control.recording import score as score_mod  # noqa: E402
from sea_control.recording.cdr import flat_decoder  # noqa: E402
from sea_control.recording.offline import rerun  # noqa: E402
from sea_control.recording.reader import Recording, RecordingError, RecordingWarning  # noqa: E402
from sea_control.recording.replay import qos_from_metadata, schedule  # noqa: E402
from sea_control.recording.schemas import DELIMITER, message_definition  # noqa: E402
from sea_control.recording.writer import McapWriter, qos_profiles_yaml  # noqa: E402
from sea_control.topics import control_qos  # noqa: E402
from sea_sim.paper import score_table  # noqa: E402
from sea_sim.paper.from_run import record_run  # noqa: E402
from sea_sim.sim.inprocess import simulate  # noqa: E402

DURATION_S = 0.6          # short runs: the tests are about files, not control
SMALL_CHUNK = 16 * 1024   # several chunks per file, to cut between and inside them


# -- fixtures ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs(cfg, scenario):
    sc = dataclasses.replace(scenario("1"), duration_s=DURATION_S)
    return {m: simulate(cfg, sc, m) for m in ("mpc_dob", "ff_pid_dob")}, sc


@pytest.fixture(scope="module")
def recorded(runs, cfg, tmp_path_factory):
    """mode -> path of the recorded in-process run (zstd, small chunks)."""
    results, sc = runs
    folder = tmp_path_factory.mktemp("recordings")
    return {m: record_run(r, folder / f"s1_{m}.mcap", cfg, sc, chunk_size=SMALL_CHUNK)
            for m, r in results.items()}


def chunk_table(path):
    """(start offset, end offset, message count) of every chunk of an intact file, read
    with the mcap package's own summary and chunk parser (independent of ours)."""
    data = Path(path).read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        body = data[ci.chunk_start_offset + 9:ci.chunk_start_offset + ci.chunk_length]
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        n = sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))
        out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, n))
    return out


def header(sec=1_700_000_123, nanosec=456_789_012, frame="sea0"):
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)


def sample_messages():
    """One message of every recorded type with distinctive field values."""
    return {
        "/state": ("sea_msgs/msg/ActuatorState", sea.ActuatorState(
            header=header(), seq=2**64 - 3, deflection=0.0123, spring_torque=4.56,
            motor_angle=-12.5, motor_velocity=314.159, link_angle=0.7071, link_velocity=-1.25,
            applied_motor_torque=0.333, answered_command_seq=2**64 - 4, valid=True,
            status=sea.ActuatorState.STATUS_STALE_COMMAND)),
        "/reference": ("sea_msgs/msg/ForceReference", sea.ForceReference(
            header=header(frame=""), seq=42, spring_torque=-7.5, deflection=-0.0015)),
        "/command": ("sea_msgs/msg/MotorTorqueCommand", sea.MotorTorqueCommand(
            header=header(frame="x"), seq=43, motor_torque=1.5,
            planned_motor_torque=[1.4, 1.3125, -2.0], controller_output=1.2,
            disturbance_compensation=0.3, mode="mpc_dob", saturated=True,
            solver_status=sea.MotorTorqueCommand.SOLVER_FALLBACK, solve_time_us=87.25)),
        "/disturbance_estimate": ("sea_msgs/msg/DisturbanceEstimate", sea.DisturbanceEstimate(
            header=header(frame="abcdefg"), seq=7, disturbance_torque=-0.0421, valid=False)),
        "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", DiagnosticArray(
            header=header(), status=[DiagnosticStatus(
                level=DiagnosticStatus.WARN, name="controller", message="late",
                hardware_id="sea0", values=[KeyValue(key="fresh_ratio", value="0.99")])])),
    }


# -- writing and reading ---------------------------------------------------------------------
@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_every_message_type_round_trips(tmp_path, compression):
    path = tmp_path / "all.mcap"
    msgs = sample_messages()
    with McapWriter(path, compression=compression) as w:
        for topic, (type_name, msg) in msgs.items():
            w.add_topic(topic, type_name, control_qos())
            w.write_message(topic, msg, 1000 + len(topic))
    rec = Recording(path)
    got = {raw.topic: rec.decode(raw) for raw in rec.messages()}
    assert rec.complete and rec.problems == []
    assert got == {t: m for t, (_, m) in msgs.items()}
    # an independent reader decodes them from the schema text alone (needs every dependency)
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    assert decoded["/state"].seq == 2**64 - 3 and decoded["/state"].header.frame_id == "sea0"
    assert decoded["/command"].mode == "mpc_dob"
    assert decoded["/diagnostics"].status[0].values[0].value == "0.99"


def test_fast_decoder_agrees_with_rclpy():
    for _, (type_name, msg) in sample_messages().items():
        fast = flat_decoder(type_name)
        if type_name.startswith("diagnostic_msgs"):
            assert fast is None  # has a sequence: not flat, rclpy decodes it
            continue
        values = dict(zip(fast.names, fast(serialize_message(msg))))
        for name, value in values.items():
            expected = msg
            for part in name.split("."):
                expected = getattr(expected, part)
            if isinstance(expected, array.array):   # a sequence decodes to a tuple
                expected = tuple(expected)
            assert value == expected, name


def test_schema_text_is_the_installed_msg_with_dependencies(tmp_path):
    from ament_index_python.packages import get_package_share_directory
    own = (Path(get_package_share_directory("sea_msgs")) / "msg" / "ActuatorState.msg").read_text()
    header_msg = (Path(get_package_share_directory("std_msgs")) / "msg" / "Header.msg").read_text()
    text = message_definition("sea_msgs/msg/ActuatorState")
    assert text.startswith(own)
    assert f"\n{DELIMITER}\nMSG: std_msgs/Header\n{header_msg}" in text
    assert text.count("MSG: builtin_interfaces/Time") == 1
    diag = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    for dep in ("diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue",
                "std_msgs/Header", "builtin_interfaces/Time"):
        assert diag.count(f"MSG: {dep}\n") == 1, dep
    # and the file stores exactly that text as the schema, encoding ros2msg
    path = tmp_path / "s.mcap"
    with McapWriter(path) as w:
        w.add_topic("/state", "sea_msgs/msg/ActuatorState")
        w.write_message("/state", sea.ActuatorState(), 0)
    with open(path, "rb") as f:
        schemas = make_reader(f).get_summary().schemas
    (schema,) = schemas.values()
    assert (schema.name, schema.encoding) == ("sea_msgs/msg/ActuatorState", "ros2msg")
    assert schema.data.decode() == text


def test_run_metadata_rosbag2_metadata_and_qos_are_in_the_file(recorded):
    rec = Recording(recorded["mpc_dob"])
    rec.read_all()
    assert rec.header.profile == "ros2"
    run = rec.metadata["sea_run"]
    assert run["scenario"] == "1" and run["mode"] == "mpc_dob"
    assert run["parameters"] == (config_dir() / "sea.yaml").read_text()
    assert run["git_revision"] == "unknown" or len(run["git_revision"].split("-")[0]) == 40
    bag = yaml.safe_load(rec.metadata["rosbag2"]["serialized_metadata"])
    assert bag["version"] == 9 and bag["storage_identifier"] == "mcap"
    n = int(round(DURATION_S / 0.001))
    assert bag["message_count"] == 4 * n
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in bag["topics_with_message_count"]} == \
        {"/state": n, "/reference": n, "/command": n, "/disturbance_estimate": n}
    for ch in rec.channels.values():
        assert ch.message_encoding == "cdr" and ch.schema_encoding == "ros2msg"
        (qos,) = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert (qos["reliability"], qos["durability"], qos["history"], qos["depth"]) == \
            ("reliable", "volatile", "keep_last", 10)
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")


def test_summary_statistics_count_what_was_written(recorded):
    path = recorded["ff_pid_dob"]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    rec = Recording(path)
    per_topic = {}
    for raw in rec.messages():
        per_topic[raw.topic] = per_topic.get(raw.topic, 0) + 1
    stats = summary.statistics
    assert stats.message_count == sum(per_topic.values()) == 4 * int(round(DURATION_S / 0.001))
    assert {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()} \
        == per_topic
    assert stats.chunk_count == len(summary.chunk_indexes) >= 3
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}


def test_qos_yaml_is_rosbag2s_and_replay_reads_it_back():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    text = qos_profiles_yaml([control_qos()])
    (p,) = yaml.safe_load(text)
    assert p == {"history": "keep_last", "depth": 10, "reliability": "reliable",
                 "durability": "volatile", "deadline": {"sec": 0, "nsec": 0},
                 "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "system_default",
                 "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                 "avoid_ros_namespace_conventions": False}
    back = qos_from_metadata(text)
    assert back.reliability == ReliabilityPolicy.RELIABLE
    assert back.durability == DurabilityPolicy.VOLATILE and back.depth == 10
    # graph-discovered profiles carry plain ints and infinite durations
    from rclpy.duration import Infinite
    endpoint = dataclasses.make_dataclass("Q", [
        "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
        "liveliness_lease_duration", "avoid_ros_namespace_conventions"])(
        3, 0, 2, 1, Infinite, Infinite, 1, Infinite, False)
    (p,) = yaml.safe_load(qos_profiles_yaml([endpoint]))
    assert (p["history"], p["reliability"], p["durability"], p["liveliness"]) == \
        ("unknown", "best_effort", "transient_local", "automatic")
    assert p["deadline"] == {"sec": 9223372036, "nsec": 854775807}


# -- damaged, corrupt and foreign files ---------------------------------------------------
def test_truncated_file_is_reported_and_scored_from_its_complete_chunks(recorded, runs,
                                                                         tmp_path):
    from sea_control.scoring import rms_tracking_error
    path = recorded["mpc_dob"]
    data = path.read_bytes()
    chunks = chunk_table(path)
    result = runs[0]["mpc_dob"]
    first_chunk_end = chunks[0][1]
    cuts = [first_chunk_end,                     # exactly after chunk 1
            first_chunk_end + 5,                 # inside chunk 2's record header
            (chunks[1][0] + chunks[1][1]) // 2,  # inside chunk 2
            chunks[-2][1] + 100,                 # inside the last chunk
            len(data) - 20]                      # inside the footer: every chunk is there
    for cut in cuts:
        cut_path = tmp_path / f"cut_{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        expected = sum(n for start, end, n in chunks if end <= cut)
        rec = Recording(cut_path)
        with pytest.warns(RecordingWarning, match="truncated"):
            got = rec.read_all()
        assert len(got) == expected, cut
        assert not rec.complete and any("truncated" in p for p in rec.problems)
        with pytest.warns(RecordingWarning):
            (s,) = score_mod.score_recording(cut_path)
        assert not s.complete and s.matched > 0
        k = s.matched   # states and references of a sample share a chunk or precede it
        assert s.rms_nm == pytest.approx(
            rms_tracking_error(result.reference_torque[:k], result.spring_torque[:k]),
            abs=1e-12)
    # a cut inside the first chunk leaves nothing to score: said so, not a crash
    early = tmp_path / "early.mcap"
    early.write_bytes(data[:chunks[0][0] + 50])
    with pytest.warns(RecordingWarning), pytest.raises(RecordingError, match="nothing to score"):
        score_mod.score_recording(early)


def test_corrupt_chunk_is_skipped_the_rest_is_read(recorded, tmp_path):
    path = recorded["mpc_dob"]
    data = bytearray(path.read_bytes())
    chunks = chunk_table(path)
    start, end, lost = chunks[1]
    middle = (start + end) // 2
    data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    with pytest.warns(RecordingWarning):
        got = rec.read_all()
    assert len(got) == sum(n for _, _, n in chunks) - lost
    assert rec.chunks_skipped == 1
    assert any(f"corrupt chunk at byte {start}" in p for p in rec.problems)
    assert any("fewer messages than the summary" in p for p in rec.problems)


@pytest.mark.parametrize("content, match", [
    (b"", "empty file"),
    (b"hello, this is not an MCAP file at all\n", "not an MCAP file"),
    (b"\x89PNG\r\n\x1a\n" + bytes(100), "not an MCAP file"),
])
def test_non_mcap_files_give_a_clear_error(tmp_path, content, match, capsys):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=match):
        Recording(path)
    assert score_mod.main([str(path)]) == 2
    assert match in capsys.readouterr().err
    with pytest.raises(RecordingError, match="cannot read"):
        Recording(tmp_path / "missing.mcap")


def test_foreign_files(tmp_path, runs, recorded):
    from mcap.writer import Writer
    # not ROS 2 at all: json channel -> warned, skipped, nothing to score
    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, 1, b'{"a": 1}', 1)
        w.finish()
    rec = Recording(path, warn=False)
    assert rec.read_all() == []
    assert any("not 'ros2'" in p for p in rec.problems)
    assert any("'json', not cdr" in p for p in rec.problems)
    with pytest.raises(RecordingError, match="nothing to score"):
        score_mod.score_recording(path, warn=False)
    # ROS 2 written by another library (mcap_ros2's own CDR encoder): read and scored
    from mcap_ros2.writer import Writer as Ros2Writer
    result = runs[0]["mpc_dob"]
    path = tmp_path / "other_writer.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        st = w.register_msgdef("sea_msgs/msg/ActuatorState",
                               message_definition("sea_msgs/msg/ActuatorState"))
        rf = w.register_msgdef("sea_msgs/msg/ForceReference",
                               message_definition("sea_msgs/msg/ForceReference"))
        stamp = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "sea"}
        for k, (ref, meas) in enumerate(zip(result.reference_torque, result.spring_torque)):
            w.write_message("/knee/reference", rf, {"header": stamp, "seq": k,
                                                    "spring_torque": ref, "deflection": 0.0}, k)
            w.write_message("/knee/state", st, {
                "header": stamp, "seq": k, "deflection": 0.0, "spring_torque": meas,
                "motor_angle": 0.0, "motor_velocity": 0.0, "link_angle": 0.0,
                "link_velocity": 0.0, "applied_motor_torque": 0.0, "answered_command_seq": 0,
                "valid": True, "status": 0}, k)
        w.finish()
    (s,) = score_mod.score_recording(path)
    assert s.namespace == "/knee" and s.scenario == "unknown"
    assert s.rms_nm == pytest.approx(result.rms_error, abs=1e-12)
    # a type that is not installed here: decoded from the schema text in the file
    path = tmp_path / "unknown_type.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        thing = w.register_msgdef("other_msgs/msg/Thing", "float64 x\nstring name\n")
        w.write_message("/thing", thing, {"x": 2.5, "name": "left"}, 1)
        w.finish()
    rec = Recording(path)
    (raw,) = rec.read_all()
    msg = rec.decode(raw)
    assert (msg.x, msg.name) == (2.5, "left")


def test_a_recording_made_before_a_field_was_added_reads_and_scores(tmp_path, runs):
    """States recorded without ``controller_id`` (ActuatorState before it was added):
    decoded from the file's own schema, scored as before; the installed layout would
    misread them (rclpy refuses the short data)."""
    from mcap_ros2.writer import Writer as Ros2Writer
    from rclpy.serialization import deserialize_message
    new = message_definition("sea_msgs/msg/ActuatorState")
    (field,) = [line for line in new.splitlines() if line.startswith("string controller_id")]
    old = new.replace(field + "\n", "")
    result = runs[0]["mpc_dob"]
    path = tmp_path / "old_state.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        st = w.register_msgdef("sea_msgs/msg/ActuatorState", old)
        rf = w.register_msgdef("sea_msgs/msg/ForceReference",
                               message_definition("sea_msgs/msg/ForceReference"))
        stamp = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "sea"}
        for k, (ref, meas) in enumerate(zip(result.reference_torque, result.spring_torque)):
            w.write_message("/reference", rf, {"header": stamp, "seq": k,
                                               "spring_torque": ref, "deflection": 0.0}, k)
            w.write_message("/state", st, {
                "header": stamp, "seq": k, "deflection": 0.0, "spring_torque": meas,
                "motor_angle": 0.0, "motor_velocity": 0.0, "link_angle": 0.0,
                "link_velocity": 0.0, "applied_motor_torque": 0.0, "answered_command_seq": k,
                "valid": True, "status": 0}, k)
        w.finish()
    rec = Recording(path)
    raw = next(m for m in rec.messages(["/state"]) if m.data)
    with pytest.raises(Exception):
        deserialize_message(raw.data, sea.ActuatorState)
    msg = rec.decode(raw)
    assert (msg.seq, msg.spring_torque, msg.valid) == (0, result.spring_torque[0], True)
    read = rec.field_reader(raw.channel, ["seq", "spring_torque"])
    assert read(raw) == (0, result.spring_torque[0])
    # what a replay publishes: today's layout, the missing field at its default
    back = deserialize_message(rec.installed_data(raw), sea.ActuatorState)
    assert (back.seq, back.spring_torque, back.valid, back.header.frame_id,
            back.controller_id) == (0, result.spring_torque[0], True, "sea", "")
    (s,) = score_mod.score_recording(path)
    assert s.matched == len(result.time_s)
    assert s.rms_nm == pytest.approx(result.rms_error, abs=1e-12)


# -- scoring ------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_recorded_score_equals_inprocess_score(recorded, runs, mode):
    (s,) = score_mod.score_recording(recorded[mode])
    result = runs[0][mode]
    assert s.complete and s.mode == mode and s.scenario == "1"
    assert s.matched == len(result.time_s)
    assert abs(s.rms_nm - result.rms_error) < 1e-9


def test_folder_gives_table3_json_and_plots(recorded, tmp_path, capsys):
    out = tmp_path / "out"
    folder = recorded["mpc_dob"].parent
    assert score_table.main([str(folder), "--out", str(out)]) == 0
    doc = json.loads((out / "table3.json").read_text())
    assert set(doc) >= {"rows", "paper", "config"}
    assert set(doc["rows"]["1"]) == {"mpc_dob", "ff_pid_dob"}
    assert doc["paper"]["1"]["mpc_dob"] == 1.4626
    assert doc["config"]["dob"]["q1_cutoff_hz"] == 150.0
    assert (out / "fig_scenario_1.png").stat().st_size > 1000
    text = capsys.readouterr().out
    assert "scenario |" in text and "(1.4626 x" in text


def test_robot_side_score_prints_each_run_and_writes_json(recorded, tmp_path, capsys):
    folder = recorded["mpc_dob"].parent
    assert score_mod.main([str(folder), "--json", str(tmp_path / "scores.json")]) == 0
    text = capsys.readouterr().out
    assert "mode mpc_dob: RMS" in text and "mode ff_pid_dob: RMS" in text
    assert "scenario |" not in text   # Table III is sea_sim.paper.score_table's
    runs = json.loads((tmp_path / "scores.json").read_text())
    assert {r["mode"] for r in runs} == {"mpc_dob", "ff_pid_dob"}
    assert all(r["complete"] and r["scenario"] == "1" for r in runs)


# -- offline re-run ---------------------------------------------------------------------
def test_offline_rerun_reproduces_the_same_mode_and_not_another(recorded):
    same = rerun(recorded["mpc_dob"], "mpc_dob")
    assert same.compared == int(round(DURATION_S / 0.001))
    assert same.max_diff < 1e-9 and same.estimate_rms_diff < 1e-9
    other = rerun(recorded["mpc_dob"], "ff_pid_dob")
    assert other.rms_diff > 1e-3
    dob = rerun(recorded["ff_pid_dob"], "dob")
    assert dob.mode == "dob" and dob.max_diff < 1e-9


def test_replay_offline_command_line(recorded, capsys):
    from sea_control.recording.replay import main as replay_main
    assert replay_main([str(recorded["ff_pid_dob"]), "--offline", "ff_pid_dob", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["mode"] == report["recorded_mode"] == "ff_pid_dob"
    assert report["max_diff"] < 1e-9 and report["samples"] == int(round(DURATION_S / 0.001))
    assert replay_main([str(recorded["ff_pid_dob"]), "--offline", "no_such_mode"]) == 2
    assert "unknown mode" in capsys.readouterr().err


def test_replay_schedule_applies_rate_and_offset(recorded):
    msgs = Recording(recorded["mpc_dob"]).read_all(["/state"])
    plan = schedule(msgs, rate=2.0, start_offset_s=0.1)
    assert plan[0][0] == 0.0 and plan[0][1].log_time_ns == 100_000_000
    assert plan[-1][0] == pytest.approx((DURATION_S - 0.001 - 0.1) / 2.0)
    assert len(plan) == len(msgs) - 100


# -- a hard kill -------------------------------------------------------------------------
def test_sigkilled_writer_leaves_its_closed_chunks(tmp_path):
    path = tmp_path / "killed.mcap"
    n_chunks = 3
    child = textwrap.dedent(f"""
        import sys, time
        from sea_control.recording.writer import McapWriter
        from sea_msgs.msg import ActuatorState
        # chunks close by size only here, so the boundary is deterministic
        w = McapWriter({str(path)!r}, chunk_size=4096, chunk_period_s=3600.0,
                       run_metadata={{"scenario": "kill", "mode": "none"}})
        w.add_topic("/state", "sea_msgs/msg/ActuatorState")
        msg, k = ActuatorState(), 0
        while w.chunks_written < {n_chunks} and k < 100_000:
            msg.seq = k
            w.write_message("/state", msg, k * 1_000_000)
            k += 1
        closed = k
        for _ in range(7):          # these stay in the open chunk
            msg.seq = k
            w.write_message("/state", msg, k * 1_000_000)
            k += 1
        print(closed, flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)  # never hang the suite
        assert ready, "the writer process printed nothing"
        closed = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    rec = Recording(path)
    with pytest.warns(RecordingWarning, match="truncated"):
        seqs = [rec.decode(m).seq for m in rec.messages()]
    assert seqs == list(range(closed))
    assert rec.chunks_read == n_chunks
    assert rec.metadata["sea_run"]["scenario"] == "kill"   # written first: survives


def test_a_run_that_switched_modes_is_labelled_by_what_ran(tmp_path):
    """The recorder's `mode` is what it was told at the start; the commands say which
    law answered each sample."""
    from mcap_ros2.writer import Writer as Ros2Writer
    path = tmp_path / "switched.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        defs = {t: w.register_msgdef(f"sea_msgs/msg/{t}", message_definition(f"sea_msgs/msg/{t}"))
                for t in ("ActuatorState", "ForceReference", "MotorTorqueCommand")}
        stamp = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "sea"}
        for k in range(10):
            mode = "mpc_dob" if k < 6 else "ff_pid_dob"
            w.write_message("/reference", defs["ForceReference"], {
                "header": stamp, "seq": k, "spring_torque": 1.0, "deflection": 0.0}, k)
            w.write_message("/state", defs["ActuatorState"], {
                "header": stamp, "seq": k, "deflection": 0.0, "spring_torque": 0.5,
                "motor_angle": 0.0, "motor_velocity": 0.0, "link_angle": 0.0,
                "link_velocity": 0.0, "applied_motor_torque": 0.0, "answered_command_seq": 0,
                "valid": True, "status": 0}, k)
            w.write_message("/command", defs["MotorTorqueCommand"], {
                "header": stamp, "seq": k, "run_id": 0, "controller_id": "c",
                "motor_torque": 0.0, "planned_motor_torque": [], "controller_output": 0.0,
                "disturbance_compensation": 0.0, "mode": mode, "saturated": False,
                "solver_status": 1, "solve_time_us": 0.0}, k)
        w.finish()
    (s,) = score_mod.score_recording(path)
    assert s.mode == "mpc_dob+ff_pid_dob" and s.modes == {"mpc_dob": 6, "ff_pid_dob": 4}
    assert score_mod.score_record(s)["modes"] == s.modes
    assert s.rms_nm == pytest.approx(0.5)
