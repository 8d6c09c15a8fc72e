"""A write error stops a recording and leaves a valid file (sea_control.recording.writer).

The full disk is the kernel's own (``disk_room.room``: RLIMIT_FSIZE, a partial
write then EFBIG, as a full disk's partial write then ENOSPC).
"""
import errno
import os

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import yaml  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from sea_control.recording import score as score_mod  # noqa: E402
from sea_control.recording.reader import Recording, RecordingWarning  # noqa: E402
from sea_control.recording.writer import (BAG_METADATA, WRITE_ERROR_METADATA,  # noqa: E402
                                          McapWriter, bag_paths)
from sea_msgs.msg import ActuatorState, ForceReference  # noqa: E402

from disk_room import room  # noqa: E402

STATE, REFERENCE = "/state", "/reference"
BEFORE = 300   # samples written (state + reference) and flushed before the disk fills


def new_writer(path, **kw):
    kw = {"compression": "none", "chunk_size": 64 * 1024, "chunk_period_s": 3600.0,
          "run_metadata": {"scenario": "3", "mode": "mpc_dob"}, **kw}
    w = McapWriter(path, **kw)
    w.add_topic(STATE, "sea_msgs/msg/ActuatorState")
    w.add_topic(REFERENCE, "sea_msgs/msg/ForceReference")
    return w


def write_sample(w, k):
    """Sample k: reference and state of seq k (the state tracks with 0.5 N m error)."""
    t = k * 1_000_000
    w.write(REFERENCE, serialize_message(ForceReference(seq=k, spring_torque=1.0)), t)
    w.write(STATE, serialize_message(ActuatorState(seq=k, spring_torque=0.5, valid=True)), t)


def fill_disk(path, extra_bytes, **kw):
    """BEFORE samples on disk, then a disk with ``extra_bytes`` left, written until
    the first error and 5 samples after it. Returns (writer, error, samples written)."""
    w = new_writer(path, **kw)
    for k in range(BEFORE):
        write_sample(w, k)
    w.flush()
    k, err = BEFORE, None
    with room(os.path.getsize(path) + extra_bytes):
        while err is None and k < 100_000:
            try:
                write_sample(w, k)
            except OSError as e:
                err = e
            k += 1
        for j in range(5):          # after the error: counted, not written, no raise
            write_sample(w, k + j)
        w.close()
    return w, err, k + 5


def read(path):
    rec = Recording(path, warn=False)
    seqs = {}
    for raw in rec.messages():
        seqs.setdefault(raw.topic, []).append(rec.decode(raw).seq)
    return rec, seqs


# How much room the disk has after the first chunks, and how the file must end:
# room for the ending with the rosbag2 record; for the short ending only; for none.
ROOMS = {"footer": 32 * 1024, "footer without rosbag2 metadata": 500,
         "cut at a record boundary": 0}


@pytest.mark.parametrize("ending", list(ROOMS))
def test_a_full_disk_keeps_every_whole_chunk_and_finishes_the_file(tmp_path, ending):
    path = tmp_path / "full.mcap"
    w, err, sent = fill_disk(path, ROOMS[ending])
    assert err is not None and err.errno == errno.EFBIG and w.error is err
    assert w.ending == ending and w.closed
    # every message is kept, lost with the failed chunk, or dropped after it
    kept = w.message_count
    assert kept + w.lost + w.dropped == 2 * sent and w.dropped == 10 and w.lost > 0
    assert kept >= 2 * BEFORE
    rec, seqs = read(path)
    # what the file holds is what the writer says it holds: a prefix of each topic
    assert seqs[STATE] == seqs[REFERENCE] == list(range(kept // 2))
    assert rec.topic_counts() == w.counts
    if ending == "cut at a record boundary":
        assert not rec.complete and WRITE_ERROR_METADATA not in rec.metadata
        assert any("truncated" in p and "at a record boundary" in p for p in rec.problems)
        return
    assert rec.complete and rec.statistics is None        # a footer, no summary
    note = rec.metadata[WRITE_ERROR_METADATA]
    assert note["errno"] == "EFBIG" and int(note["messages_lost"]) == w.lost
    assert int(note["messages_kept"]) == kept and note["file"] == str(path)
    assert any("stopped early at a write error (EFBIG" in p for p in rec.problems)
    assert len(rec.problems) == 1
    assert ("rosbag2" in rec.metadata) == (ending == "footer")
    if ending == "footer":   # the bag metadata counts what the file holds
        bag = yaml.safe_load(rec.metadata["rosbag2"]["serialized_metadata"])
        assert bag["message_count"] == kept
        assert {t["topic_metadata"]["name"]: t["message_count"]
                for t in bag["topics_with_message_count"]} == w.counts
    with open(path, "rb") as f:   # the mcap package's own reader: no summary, it scans
        assert sum(1 for _ in make_reader(f).iter_messages()) == kept


def test_a_recording_stopped_by_a_full_disk_still_scores(tmp_path):
    path = tmp_path / "full.mcap"
    w, _, _ = fill_disk(path, ROOMS["footer"])
    with pytest.warns(RecordingWarning, match="write error"):
        (s,) = score_mod.score_recording(path)
    assert s.matched == w.message_count // 2 and s.rms_nm == pytest.approx(0.5)
    assert not s.complete and s.mode == "mpc_dob"   # flagged: it ends early


def test_an_error_at_close_is_raised_once_and_the_file_finished(tmp_path):
    path = tmp_path / "close.mcap"
    w = new_writer(path)
    for k in range(BEFORE):
        write_sample(w, k)
    w.flush()
    for k in range(BEFORE, BEFORE + 100):   # the open chunk, written by close
        write_sample(w, k)
    with room(os.path.getsize(path) + 2000):   # not the chunk (~25 kB), its ending
        with pytest.raises(OSError) as info:
            w.close()
        w.close()   # once: closed now
    assert info.value.errno == errno.EFBIG and w.closed and w.lost == 200
    rec, seqs = read(path)
    assert w.ending.startswith("footer") and rec.complete
    assert seqs[STATE] == list(range(BEFORE))


def test_a_bag_folder_gets_its_metadata_of_what_the_file_holds(tmp_path):
    folder, path = bag_paths(tmp_path / "bag")
    w, _, _ = fill_disk(path, ROOMS["footer"], bag_metadata=True)
    info = yaml.safe_load((folder / BAG_METADATA).read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == w.message_count == read(path)[0].topic_counts()[STATE] * 2
    assert sorted(p.name for p in folder.iterdir()) == sorted([BAG_METADATA, path.name])


def test_a_disk_full_from_the_start_fails_the_writer_at_once(tmp_path):
    with pytest.raises(OSError) as info:
        McapWriter("/dev/full", run_metadata={"scenario": "x"})   # ENOSPC on every write
    assert info.value.errno == errno.ENOSPC
