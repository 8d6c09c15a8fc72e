"""The recorder node as a process: K messages per topic at ~1 kHz in, exactly K in the file.

A test publisher (its own rclpy context) and the recorder (a subprocess) share a
private ROS_DOMAIN_ID. Publishing waits until the recorder is matched, and
before the stop signal every publisher waits until the recorder acknowledged
all its messages (reliable QoS), so the count check is exact, not timing-based.
"""
import os
import re
import resource
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402

from sea_control.recording.reader import MCAP_MAGIC, Recording  # noqa: E402
from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, ForceReference, \
    MotorTorqueCommand  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

K = 400            # messages per control topic
N_DIAG = 3


@pytest.fixture
def ros(domain):
    """(domain id, context, node) of the test publisher side."""
    domain_id = domain
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("test_publisher", context=ctx)
    yield domain_id, ctx, node
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def start(cmd, domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def start_recorder(domain_id, output, **params):
    cmd = [sys.executable, "-m", "sea_control.nodes.recorder_node", "--ros-args",
           "-p", f"output:={output}"] + [a for k, v in params.items()
                                         for a in ("-p", f"{k}:={v}")]
    return start(cmd, domain_id)


def wait_matched(publishers, proc, timeout=30.0):
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() < 1 for p in publishers):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "the recorder never subscribed"
        time.sleep(0.05)


def stop(proc, sig):
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    return proc.returncode, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_recorder_keeps_every_message_at_1khz(ros, tmp_path, sig):
    domain_id, ctx, node = ros
    path = tmp_path / "run.mcap"
    proc = start_recorder(domain_id, path, scenario="t", mode="pid")
    # The control QoS, with a history deep enough to hold the whole burst: discovery
    # is asymmetric, so our publishers can see the recorder before its readers see
    # them, and a depth-10 history would already have dropped what a reader that
    # matches a moment later asks to have resent. The recorder side is unchanged.
    qos = control_qos()
    qos.depth = K + 10
    topics = {STATE: ActuatorState, REFERENCE: ForceReference, COMMAND: MotorTorqueCommand,
              DISTURBANCE: DisturbanceEstimate}
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in topics.items()}
    diag = node.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=N_DIAG))
    try:
        wait_matched(list(pubs.values()) + [diag], proc)
        msgs = {t: cls() for t, cls in topics.items()}
        period = 1e-3
        t0 = time.monotonic()
        for k in range(K):
            for topic, msg in msgs.items():
                msg.seq = k
                pubs[topic].publish(msg)
            if k % (K // N_DIAG + 1) == 0:
                diag.publish(DiagnosticArray())
            delay = t0 + (k + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        for p in list(pubs.values()) + [diag]:
            assert p.wait_for_all_acked(Duration(seconds=20)), "not acknowledged"
        rc, out = stop(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert rc == 0, out
    rec = Recording(path)
    seqs = {}
    for raw in rec.messages():
        seqs.setdefault(raw.topic, []).append(raw)
    assert rec.complete and rec.problems == []
    for topic in topics:
        got = [rec.decode(m).seq for m in seqs["/" + topic]]
        assert got == list(range(K)), topic
    assert len(seqs["/diagnostics"]) == N_DIAG
    assert rec.metadata["sea_run"]["mode"] == "pid"
    assert {rec.channels[c].topic: n for c, n in rec.statistics.channel_message_counts.items()} \
        == {"/" + t: K for t in topics} | {"/diagnostics": N_DIAG}
    assert "wrote" in out   # the recorder logged its counts


def test_a_full_disk_stops_the_recording_not_the_recorder(ros, tmp_path):
    """K messages per topic on disk, then the disk full (RLIMIT_FSIZE on the recorder,
    set from here: the kernel's EFBIG past it, a partial write first), K more, and K
    more once the file is finished: the recorder logs the error, keeps taking messages
    until SIGINT, exits 3, and the file holds a prefix of every topic; every message
    is kept, lost with the failed chunk, or dropped (at least the last K per topic)."""
    domain_id, ctx, node = ros
    path = tmp_path / "run.mcap"
    proc = start_recorder(domain_id, path, scenario="t", mode="pid")
    qos = control_qos()
    qos.depth = 2 * K + 10
    topics = {STATE: ActuatorState, REFERENCE: ForceReference, COMMAND: MotorTorqueCommand,
              DISTURBANCE: DisturbanceEstimate}
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in topics.items()}

    def publish(seqs, acked=True):
        for k in seqs:   # at ~2 kHz: a burst overflows the transport and waits for repair
            for topic, cls in topics.items():
                pubs[topic].publish(cls(seq=k))
            time.sleep(5e-4)
        for p in pubs.values():
            assert not acked or p.wait_for_all_acked(Duration(seconds=20)), "not acknowledged"

    try:
        wait_matched(list(pubs.values()), proc)
        publish(range(K), acked=False)   # (acks come late: Fast DDS's heartbeat period)
        deadline = time.monotonic() + 20   # the recorder's chunk timer writes them out
        while time.monotonic() < deadline:
            rec = Recording(path, warn=False)
            rec.read_all()
            if sorted(rec.topic_counts().values()) == [K] * len(topics):
                break
            time.sleep(0.05)
        # 1 kB of room left: the ending fits, the next chunk does not (a chunk stays open
        # chunk_period_s from its first message: ~1000 messages of the second batch)
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE,
                         (path.stat().st_size + 1024, resource.RLIM_INFINITY))
        publish(range(K, 2 * K), acked=False)   # (acked with the third)
        deadline = time.monotonic() + 20   # finished at the error: it ends in the magic
        while not path.read_bytes().endswith(MCAP_MAGIC) and time.monotonic() < deadline:
            time.sleep(0.05)
        publish(range(2 * K, 3 * K))       # after the error: taken and counted only
        rc, out = stop(proc, signal.SIGINT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert rc == 3, out
    assert "Traceback" not in out
    assert re.search(rf"ERROR.*{re.escape(str(path))}: write failed, EFBIG", out), out
    end = re.search(r"ERROR.*recording stopped at a write error \(EFBIG\).*\); (\d+) "
                    r"message\(s\) lost with the failed chunk, (\d+) dropped after it", out)
    assert end, out
    lost, dropped = int(end.group(1)), int(end.group(2))
    assert dropped >= K * len(topics)   # the third batch, and what of the second came late
    rec = Recording(path, warn=False)
    seqs = {}
    for raw in rec.messages():
        seqs.setdefault(raw.topic, []).append(rec.decode(raw).seq)
    assert rec.complete   # 1 kB held the ending: a footer
    assert any("stopped early at a write error" in p for p in rec.problems)
    for topic in topics:
        got = seqs["/" + topic]
        assert K <= len(got) < 2 * K and got == list(range(len(got))), topic
    assert sum(map(len, seqs.values())) + lost + dropped == 3 * K * len(topics)
    # the fault bench's check (recorder_disk_full) reads this very log and file
    from sea_sim.bench.chaos.recording_check import disk_full_findings
    assert disk_full_findings(rc, out, path)[0] == []


def test_replay_republishes_a_recording_the_recorder_gets_back(ros, tmp_path, recorded_run):
    """replay (a process) -> recorder (a process): the same messages on the same topics.
    (Compared decoded: the middleware pads payloads to 4 bytes, so raw bytes may differ.)"""
    domain_id, _, _ = ros
    copy = tmp_path / "again.mcap"
    rec_proc = start_recorder(domain_id, copy)
    try:
        player = start([sys.executable, "-m", "sea_control.recording.replay", str(recorded_run),
                        "--rate", "4", "--wait-for-subscribers", "1", "--delay", "0.3"],
                       domain_id)
        out, _ = player.communicate(timeout=60)
        assert player.returncode == 0, out
        rc, log = stop(rec_proc, signal.SIGINT)
    finally:
        if rec_proc.poll() is None:
            rec_proc.kill()
            rec_proc.communicate()
    assert rc == 0, log
    def messages(path):
        rec, out = Recording(path), {}
        for raw in rec.messages():
            out.setdefault(raw.topic, []).append(rec.decode(raw))
        return out
    original, again = messages(recorded_run), messages(copy)
    assert set(original) == {"/state", "/reference", "/command", "/disturbance_estimate"}
    assert again == original


@pytest.fixture
def recorded_run(cfg, scenario, tmp_path):
    import dataclasses

    from sea_sim.paper.from_run import record_run
    from sea_sim.sim.inprocess import simulate
    sc = dataclasses.replace(scenario("3"), duration_s=0.2)
    return record_run(simulate(cfg, sc, "ff_pid_dob"), tmp_path / "orig.mcap", cfg, sc)


def test_with_wait_for_the_recorder_takes_states_only_once_it_matched_those_writers(ros,
                                                                                   tmp_path):
    """A run starts once its state readers are there: with wait_for the recorder's
    state reader comes only after its reference and command readers matched a
    publisher, so those topics' first messages are in the file; without a writer of
    one of them it takes states at the timeout, with a WARN."""
    domain_id, ctx, node = ros
    q = control_qos()
    state_pub = node.create_publisher(ActuatorState, STATE, q)
    proc = start_recorder(domain_id, tmp_path / "run.mcap", wait_for="reference,command",
                          wait_for_timeout_s=60.0)
    try:
        deadline = time.monotonic() + 2.0   # the recorder up, its other readers matching
        while time.monotonic() < deadline:
            assert state_pub.get_subscription_count() == 0, "state taken before its writers"
            time.sleep(0.05)
        ref_pub = node.create_publisher(ForceReference, REFERENCE, q)
        cmd_pub = node.create_publisher(MotorTorqueCommand, COMMAND, q)
        wait_matched([state_pub, ref_pub, cmd_pub], proc)
        for k in range(5):   # the first messages of a run, sent as soon as it may start
            ref_pub.publish(ForceReference(seq=k))
            state_pub.publish(ActuatorState(seq=k, valid=True))
        for p in (ref_pub, state_pub):
            assert p.wait_for_all_acked(Duration(seconds=10))
    finally:
        rc, out = stop(proc, signal.SIGINT)
    assert rc == 0, out
    counts = {}
    for raw in Recording(tmp_path / "run.mcap").messages():
        counts[raw.topic] = counts.get(raw.topic, 0) + 1
    assert counts.get(f"/{REFERENCE}") == 5 and counts.get(f"/{STATE}") == 5, counts

    proc = start_recorder(domain_id, tmp_path / "other.mcap", wait_for=DISTURBANCE,
                          wait_for_timeout_s=0.5)
    try:
        wait_matched([state_pub], proc)
    finally:
        rc, out = stop(proc, signal.SIGINT)
    assert rc == 0 and f"no publisher matched on /{DISTURBANCE}" in out, out


def test_an_unknown_topic_to_wait_for_is_one_line(ros, tmp_path):
    domain_id, ctx, node = ros
    proc = start_recorder(domain_id, tmp_path / "run.mcap", wait_for="referenc")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "wait_for: referenc is not one of" in out, out
    assert "Traceback" not in out, out
