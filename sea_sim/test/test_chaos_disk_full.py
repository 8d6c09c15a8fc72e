"""recorder_disk_full in the fault bench: the injection (RLIMIT_FSIZE set on a running
process) and the pass rules on the recorder's exit, log and file
(sea_sim.bench.chaos.recording_check), on files a real writer left at a real
size limit."""
import errno
import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from rclpy.serialization import serialize_message  # noqa: E402

from sea_control.nodes.recorder_node import (EXIT_WRITE_FAILED, stopped_text,  # noqa: E402
                                             write_failed_text)
from sea_control.recording.writer import McapWriter  # noqa: E402
from sea_msgs.msg import ActuatorState  # noqa: E402
from sea_sim.bench.chaos.context import Measurements  # noqa: E402
from sea_sim.bench.chaos.faults import DISK_ROOM_BYTES, FAULTS  # noqa: E402
from sea_sim.bench.chaos.recording_check import disk_full_findings  # noqa: E402
from sea_sim.bench.chaos.runner import fill_disk  # noqa: E402

from disk_room import require_sigxfsz_ignored, room  # noqa: E402


def stopped_recording(path, extra_bytes):
    """A recorder's file and log after its disk filled ``extra_bytes`` past 200 states."""
    w = McapWriter(path, compression="none", chunk_size=16 * 1024, chunk_period_s=3600.0)
    w.add_topic("/state", "sea_msgs/msg/ActuatorState")
    log, k = [], 0

    def write():
        nonlocal k
        w.write("/state", serialize_message(ActuatorState(seq=k)), k)
        k += 1

    for _ in range(200):
        write()
    w.flush()
    with room(os.path.getsize(path) + extra_bytes):
        while w.error is None:
            try:
                write()
            except OSError as err:
                log.append(f"[ERROR] [1.0] [recorder]: {write_failed_text(path, w, err)}")
        write()
        w.close()
    log.append(f"[ERROR] [2.0] [recorder]: {stopped_text(path, w)}")
    return "\n".join(log)


@pytest.mark.parametrize("extra_bytes", [DISK_ROOM_BYTES, 0])   # a footer; cut, no room
def test_a_recorder_that_said_so_and_left_a_readable_file_passes(tmp_path, extra_bytes):
    path = tmp_path / "run.mcap"
    log = stopped_recording(path, extra_bytes)
    notes, info = disk_full_findings(EXIT_WRITE_FAILED, log, path)
    assert notes == [], notes
    ending = "a footer" if extra_bytes else "cut at a record boundary"
    assert any(f"ending {ending}" in i for i in info), info
    assert any("recorder EFBIG: " in i and "1 dropped after it" in i for i in info), info


def test_a_silent_recorder_a_wrong_exit_or_a_damaged_file_fails(tmp_path):
    path = tmp_path / "run.mcap"
    log = stopped_recording(path, DISK_ROOM_BYTES)
    assert disk_full_findings(0, log, path)[0] == [
        f"recorder exit 0, not {EXIT_WRITE_FAILED} (stopped by a write error)"]
    assert "the recorder logged no write error" in disk_full_findings(
        EXIT_WRITE_FAILED, log.split("\n")[1], path)[0]
    damaged = tmp_path / "damaged.mcap"   # a file cut inside a record: not what we leave
    data = path.read_bytes()
    damaged.write_bytes(data[:len(data) - 40])
    notes, _ = disk_full_findings(EXIT_WRITE_FAILED, log, damaged)
    assert len(notes) == 1 and notes[0].startswith("recording damaged: ")
    notes, _ = disk_full_findings(EXIT_WRITE_FAILED, log, tmp_path / "none.mcap")
    assert len(notes) == 1 and notes[0].startswith("recording unreadable: ")


def test_fill_disk_limits_a_running_process_files_to_the_room_past_the_file(tmp_path):
    require_sigxfsz_ignored()
    assert FAULTS["recorder_disk_full"].action == "disk_full"
    path = tmp_path / "run.mcap"
    child = textwrap.dedent(f"""
        import os, sys
        fd = os.open({str(path)!r}, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.write(fd, b"x" * 1000)
        print("ready", flush=True)
        sys.stdin.readline()
        taken = os.write(fd, b"y" * {2 * DISK_ROOM_BYTES})   # what fits
        try:
            os.write(fd, b"z")
            print(taken, 0)
        except OSError as err:
            print(taken, err.errno)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        res = Measurements(name="recorder_disk_full", mode="mpc_dob")
        fill_disk(proc.pid, path, res)
        out, _ = proc.communicate("go\n", timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert res.notes == [] and res.info == [f"recorder's files limited to 1000 + "
                                            f"{DISK_ROOM_BYTES} bytes"]
    assert out.split() == [str(DISK_ROOM_BYTES), str(errno.EFBIG)]


def recording(path, seqs, close=True):
    w = McapWriter(path, compression="none", chunk_size=16 * 1024, chunk_period_s=3600.0)
    w.add_topic("/state", "sea_msgs/msg/ActuatorState")
    for k in seqs:
        w.write("/state", serialize_message(ActuatorState(seq=k)), k)
    if close:
        w.close()
    else:
        w.flush()
    return path


def test_deflection_offset_needs_every_state_of_the_run_recorded(tmp_path):
    from sea_sim.bench.chaos.recording_check import states_recorded_findings
    every = recording(tmp_path / "all.mcap", [0, 0, 0, *range(1, 300)])  # state 0 resent
    notes, info = states_recorded_findings(every, 300)
    assert not notes and info == ["recording: 300 of 300 states"]
    gap = recording(tmp_path / "gap.mcap", [k for k in range(300) if k != 150])
    notes, _ = states_recorded_findings(gap, 300)
    assert notes == ["1 of 300 states missing from the recording (first seq 150)"]
    assert states_recorded_findings(every, None)[0]
    notes, _ = states_recorded_findings(tmp_path / "none.mcap", 300)
    assert notes and "unreadable" in notes[0]
