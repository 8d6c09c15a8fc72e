"""Recording benchmark: recorder CPU and bytes/s at 1 kHz, scoring time per 10 s run.

    python -m sea_sim.bench.recording [--seconds 10] [--out results/bench_recording.json]

1. The recorder node (a process, each executor) records the four control topics
   published at 1 kHz by this process (private ROS_DOMAIN_ID) for ``--seconds``.
   Reported: the recorder's CPU [% of one core] over the publishing window
   (/proc utime + stime), file bytes per second of recording, messages
   published vs recorded per topic, and the largest chunk in messages and
   seconds (what a hard kill can lose).
2. The writer alone (no middleware): cost per message [us].
3. Scoring a 10 s recording (scenario 1, mpc_dob, recorded from an in-process
   run): wall time of ``score_recording`` (target < 1 s) and of an offline re-run.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sea_control.params import load_stack_config
from sea_control.recording.offline import rerun
from sea_control.recording.reader import Recording, import_message_class
from sea_control.recording.score import score_recording
from sea_control.recording.writer import McapWriter
from sea_control.scenario import load_scenario, scenario_path
from sea_control.topics import TOPIC_TYPES, control_qos
from sea_msgs.msg import ActuatorState
from sea_sim.paper.from_run import record_run
from sea_sim.sim.inprocess import simulate

__all__ = ["main"]

TOPICS = ("state", "reference", "command", "disturbance_estimate")


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def _chunk_stats(path: Path) -> dict:
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in summary.chunk_indexes]
    counts = []
    data = path.read_bytes()
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    for c in summary.chunk_indexes:
        body = data[c.chunk_start_offset + 9:c.chunk_start_offset + c.chunk_length]
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        counts.append(sum(isinstance(r, Message) for r in breakup_chunk(chunk)))
    return {"chunks": len(counts), "max_messages_per_chunk": max(counts),
            "max_chunk_span_s": round(max(spans), 3),
            "mean_chunk_compressed_bytes": round(statistics.mean(
                c.compressed_size for c in summary.chunk_indexes))}


def bench_recorder(seconds: float, executor: str, domain_id: int) -> dict:
    """Record the four control topics at 1 kHz for ``seconds`` with one executor kind."""
    import rclpy
    from rclpy.duration import Duration
    out = Path(tempfile.mkdtemp(prefix="bench_rec_")) / "bench.mcap"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "sea_control.nodes.recorder_node",
                             "--ros-args", "-p", f"output:={out}", "-p", f"executor:={executor}",
                             "-p", "scenario:=bench", "-p", "mode:=none"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("bench_publisher", context=ctx)
    qos = control_qos()
    qos.depth = 1000   # see sea_sim/test/test_recorder_node.py: survive the discovery race
    pubs = {t: node.create_publisher(import_message_class(TOPIC_TYPES[t]), t, qos)
            for t in TOPICS}
    msgs = {t: import_message_class(TOPIC_TYPES[t])() for t in TOPICS}
    try:
        deadline = time.monotonic() + 30
        while any(p.get_subscription_count() < 1 for p in pubs.values()):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the recorder did not subscribe")
            time.sleep(0.05)
        time.sleep(0.5)
        n = int(round(seconds * 1000))
        cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
        for k in range(n):
            for t in TOPICS:
                msgs[t].seq = k
                pubs[t].publish(msgs[t])
            delay = t0 + (k + 1) * 1e-3 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=30))
        wall = time.monotonic() - t0
        cpu = _cpu_seconds(proc.pid) - cpu0
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    rec = Recording(out, warn=False)
    state_seqs = [rec.field_reader(m.channel, ["seq"])(m)[0] for m in rec.messages(["/state"])]
    counts = rec.topic_counts()
    size = out.stat().st_size
    return {"executor": executor, "seconds": round(wall, 3), "rate_hz_per_topic": 1000,
            "published_per_topic": n,
            "recorded_per_topic": {t: counts.get("/" + t, 0) for t in TOPICS},
            "lost": sum(n - counts.get("/" + t, 0) for t in TOPICS),
            # a loss at the start is the discovery race, not throughput
            "first_state_seq": state_seqs[0] if state_seqs else None,
            "recorder_cpu_pct_of_one_core": round(100.0 * cpu / wall, 1),
            "file_bytes": size, "bytes_per_s": round(size / seconds),
            "file_complete": rec.complete, **_chunk_stats(out)}


def bench_writer(n: int = 20000) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        msg = ActuatorState()
        from rclpy.serialization import serialize_message
        data = serialize_message(msg)
        with McapWriter(Path(tmp) / "w.mcap") as w:
            w.add_topic("/state", "sea_msgs/msg/ActuatorState")
            t0 = time.perf_counter()
            for k in range(n):
                w.write("/state", data, k * 1_000_000)
            per_msg = (time.perf_counter() - t0) / n
    return {"writer_us_per_message": round(per_msg * 1e6, 2)}


def bench_scoring(repeats: int = 3) -> dict:
    cfg = load_stack_config()
    sc = dataclasses.replace(load_scenario(scenario_path("1")), duration_s=10.0)
    result = simulate(cfg, sc, "mpc_dob")
    with tempfile.TemporaryDirectory() as tmp:
        path = record_run(result, Path(tmp) / "s1_mpc_dob.mcap", cfg, sc)
        score_recording(path)   # warm: imports and decoder compilation are not per file
        times, score = [], None
        for _ in range(repeats):
            t0 = time.perf_counter()
            (score,) = score_recording(path)
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        report = rerun(path, "mpc_dob")
        rerun_s = time.perf_counter() - t0
        size = path.stat().st_size
    return {"recording_s": 10.0, "messages": 4 * len(result.time_s), "file_bytes": size,
            "score_s_median": round(statistics.median(times), 3), "score_target_s": 1.0,
            "score_equals_inprocess": abs(score.rms_nm - result.rms_error) < 1e-9,
            "offline_rerun_mpc_dob_s": round(rerun_s, 3),
            "offline_rerun_max_diff_nm": report.max_diff}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="recording length at 1 kHz")
    ap.add_argument("--out", default="results/bench_recording.json")
    ap.add_argument("--domain-id", type=int, default=231)
    args = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    # a fresh domain per run: no stale discovery data from the previous recorder
    doc = {"recorder": [bench_recorder(args.seconds, ex, args.domain_id - i)
                        for i, ex in enumerate(("events", "single"))],
           "writer": bench_writer(), "scoring": bench_scoring(),
           "chunk_period_s": 0.25, "host_cpus": os.cpu_count(),
           # other work on the host inflates every time above: say how much there was
           "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)]}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
