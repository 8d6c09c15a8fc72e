"""Writer-history benchmark: what a reliable reader that was stalled still receives.

    python -m sea_sim.bench.writer_history [--depths 10,1000] [--stall-s 0.3]
                                           [--out results/writer_history.json]

For each writer depth: a writer process publishes ActuatorState on TOPICS topics at
1 kHz (RELIABLE, KEEP_LAST depth, as ``topics.control_qos(depth)``) to a reader
process that takes them as the recorder does (RELIABLE, KEEP_LAST READER_DEPTH, the
recorder's default ``queue_depth``); the reader is SIGSTOPped ``--stall-s`` into the
run for ``--stall-s`` (a process not scheduled on a loaded host) and continued. Once
the writer is done and its repairs have had REPAIR_S, the reader reports how many
distinct samples each topic delivered. Also per depth: the writer's publish cost
[us per message] with the reader live (``publish_us``) and its process's CPU share.

Keys: ``runs`` [{``writer_depth``, ``stall_s``, ``sent``, ``received`` (per topic),
``lost`` (the largest per topic), ``publish_us``, ``writer_cpu``}], ``host``
(``sea_sim.bench.host``). ``topics.CONTROL_WRITER_DEPTH`` is what the nodes use.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sea_sim.bench.host import HostSpeed

TOPICS = 4               # state, command, reference, disturbance: one reader process
SAMPLES = 3000           # 3 s at 1 kHz
READER_DEPTH = 1000      # the recorder's queue_depth default
REPAIR_S = 2.5           # after the last sample: the writer's repairs reach the reader
MATCH_WAIT_S = 20.0


def _topic(i: int) -> str:
    return f"writer_history_{i}"


def reader(done_file: str) -> int:
    """The stalled reader (its own process): counts distinct seqs per topic until
    ``done_file`` appears and 2 s more have passed, then prints them as JSON."""
    import rclpy

    from sea_control.processes import discovery_profile
    from sea_control.topics import control_qos
    from sea_msgs.msg import ActuatorState
    discovery_profile()
    rclpy.init()
    node = rclpy.create_node("writer_history_reader")
    got = [set() for _ in range(TOPICS)]
    for i in range(TOPICS):
        node.create_subscription(ActuatorState, _topic(i),
                                 lambda m, g=got[i]: g.add(m.seq), control_qos(READER_DEPTH))
    print("ready", flush=True)
    end = None
    while end is None or time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        if end is None and os.path.exists(done_file):
            end = time.monotonic() + 2.0
    print(json.dumps([len(g) for g in got]), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def writer(depth: int, done_file: str) -> int:
    """The 1 kHz writer (its own process): prints ``matched``, then, once done and
    REPAIR_S later, its publish cost [us/message] and CPU share as JSON."""
    import rclpy

    from sea_control.processes import discovery_profile
    from sea_control.topics import control_qos
    from sea_msgs.msg import ActuatorState
    discovery_profile()
    rclpy.init()
    node = rclpy.create_node("writer_history_writer")
    pubs = [node.create_publisher(ActuatorState, _topic(i), control_qos(depth))
            for i in range(TOPICS)]
    end = time.monotonic() + MATCH_WAIT_S
    while min(p.get_subscription_count() for p in pubs) < 1:
        if time.monotonic() > end:
            print("unmatched", flush=True)
            return 1
        time.sleep(0.05)
    time.sleep(0.5)
    print("matched", flush=True)
    msg, cost, cpu0, t0 = ActuatorState(), 0.0, time.process_time(), time.monotonic()
    nxt = t0
    for k in range(SAMPLES):
        nxt += 0.001
        if (d := nxt - time.monotonic()) > 0:
            time.sleep(d)
        msg.seq = k
        start = time.perf_counter()
        for p in pubs:
            p.publish(msg)
        cost += time.perf_counter() - start
    cpu = (time.process_time() - cpu0) / (time.monotonic() - t0)
    time.sleep(REPAIR_S)   # the middleware's threads send the repairs meanwhile
    Path(done_file).touch()
    print(json.dumps({"publish_us": round(cost / (SAMPLES * TOPICS) * 1e6, 1),
                      "writer_cpu": round(cpu, 3)}), flush=True)
    time.sleep(3.0)        # the reader counts before the writer leaves
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def one_run(depth: int, stall_s: float, tmp: Path) -> dict:
    done = tmp / f"done_{depth}"
    me = [sys.executable, "-m", "sea_sim.bench.writer_history"]
    rd = subprocess.Popen(me + ["--reader", str(done)], stdout=subprocess.PIPE, text=True)
    try:
        rd.stdout.readline()
        wr = subprocess.Popen(me + ["--writer", str(depth), str(done)],
                              stdout=subprocess.PIPE, text=True)
        if wr.stdout.readline().strip() != "matched":
            wr.wait()
            return {"writer_depth": depth, "stall_s": stall_s, "error": "never matched"}
        time.sleep(stall_s)
        os.kill(rd.pid, signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(rd.pid, signal.SIGCONT)
        cost = json.loads(wr.stdout.readline())
        received = json.loads(rd.stdout.readline())
        wr.wait(timeout=30)
        return {"writer_depth": depth, "stall_s": stall_s, "sent": SAMPLES,
                "received": received, "lost": SAMPLES - min(received), **cost}
    finally:
        if rd.poll() is None:
            os.kill(rd.pid, signal.SIGCONT)
            rd.wait(timeout=30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depths", default="10,1000", help="comma-separated writer depths")
    ap.add_argument("--stall-s", type=float, default=0.3, help="the reader's stop [s]")
    ap.add_argument("--out", default="results/writer_history.json")
    ap.add_argument("--reader", metavar="DONE_FILE", help=argparse.SUPPRESS)
    ap.add_argument("--writer", nargs=2, metavar=("DEPTH", "DONE_FILE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.reader:
        return reader(args.reader)
    if args.writer:
        return writer(int(args.writer[0]), args.writer[1])
    try:
        depths = [int(d) for d in args.depths.split(",")]
    except ValueError:
        depths = []
    if not depths or min(depths) < 1 or not 0.0 < args.stall_s <= 1.0:
        print(f"error: --depths {args.depths!r} (integers >= 1) and --stall-s "
              f"{args.stall_s} (in (0, 1] s)", file=sys.stderr)
        return 2
    speed = HostSpeed()
    doc = {"topics": TOPICS, "reader_depth": READER_DEPTH, "runs": [], "host": speed.sample()}
    with tempfile.TemporaryDirectory() as tmp:
        for depth in depths:
            doc["runs"].append(one_run(depth, args.stall_s, Path(tmp)))
            print(json.dumps(doc["runs"][-1]), flush=True)
    doc["host"] = speed.sample()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
