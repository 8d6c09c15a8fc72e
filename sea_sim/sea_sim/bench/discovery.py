"""Discovery benchmark: how soon a participant that joins a running graph is matched.

    python -m sea_sim.bench.discovery [--joiners 5] [--out results/discovery.json]

For each Fast DDS profile (``fast_dds_defaults``: an empty default profile, so
Fast DDS's own 3 s participant announcements; ``shipped``: no profile exported, so
every node process takes config/fastdds_discovery.xml, ``processes.
discovery_profile``; ``joiner_without``: the graph shipped, the joiners on Fast
DDS's defaults, as an application that does not take the profile) the simulated
graph runs in real time, separate processes
(``bringup``: plant, controller, DOB, reference), and ``--joiners`` processes join
it one after the other, as a second plant does: each makes a node with a publisher
of ``state`` and measures the time from that publisher's creation until it has
matched the graph's three readers of ``state`` (controller, DOB, reference).
A joiner leaves cleanly before the next one comes.

Reported per profile (``profiles.<name>``): ``match_s`` (each joiner), its
``median_s`` and ``max_s``, joiners never matched within ``JOINER_WAIT_S``
(``unmatched``), and the graph's CPU [% of one core, per node process and
``total``] over ``QUIET_S`` with no joiner (``graph_cpu_pct``): what the faster
announcements cost.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sea_control.processes import DDS_PROFILE_ENV, cpu_snapshot, discovery_profile, window_cpu

PROFILES = ("fast_dds_defaults", "shipped", "joiner_without")
STATE_READERS = 3          # controller, DOB, reference
JOINER_WAIT_S = 6.0        # twice Fast DDS's default announcement period
GRAPH_SETTLE_S = 4.0       # the graph armed and running before the CPU window
QUIET_S = 5.0              # the CPU window, before the first joiner
EMPTY_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com"><profiles>
  <participant profile_name="fast_dds_defaults" is_default_profile="true"><rtps/></participant>
</profiles></dds>
"""


def joiner() -> int:
    """One late joiner (run as its own process): prints the seconds until its
    ``state`` publisher matched STATE_READERS readers (null: not within the wait)."""
    import rclpy

    from sea_control.topics import STATE, control_qos
    from sea_msgs.msg import ActuatorState
    discovery_profile()   # as a node process of the stack does (kept when exported)
    rclpy.init()
    node = rclpy.create_node("late_joiner")
    pub = node.create_publisher(ActuatorState, STATE, control_qos())
    t0 = time.monotonic()
    matched = None
    while time.monotonic() - t0 < JOINER_WAIT_S:
        if pub.get_subscription_count() >= STATE_READERS:
            matched = time.monotonic() - t0
            break
        time.sleep(0.002)
    node.destroy_node()
    rclpy.shutdown()
    print(json.dumps({"match_s": matched}), flush=True)
    return 0


def run_profile(name: str, joiners: int, domain_id: int, tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != DDS_PROFILE_ENV}
    env["ROS_DOMAIN_ID"] = str(domain_id)
    empty = tmp / "fast_dds_defaults.xml"
    empty.write_text(EMPTY_PROFILE)
    joiner_env = dict(env)
    if name == "fast_dds_defaults":
        env[DDS_PROFILE_ENV] = joiner_env[DDS_PROFILE_ENV] = str(empty)
    elif name == "joiner_without":
        joiner_env[DDS_PROFILE_ENV] = str(empty)
    duration = GRAPH_SETTLE_S + QUIET_S + joiners * (JOINER_WAIT_S + 3.0)
    graph = subprocess.Popen(
        [sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", "3", "--mode",
         "ff_pid_dob", "--clock", "realtime", "--duration", f"{duration:g}",
         "--domain-id", str(domain_id), "--result", str(tmp / f"{name}.npz")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    times = []
    try:
        time.sleep(GRAPH_SETTLE_S)
        nodes = _children(graph.pid)
        start = cpu_snapshot(nodes)
        time.sleep(QUIET_S)
        cpu = window_cpu(start, cpu_snapshot(nodes))
        for _ in range(joiners):
            out = subprocess.run([sys.executable, "-m", "sea_sim.bench.discovery", "--joiner"],
                                 env=joiner_env, capture_output=True, text=True,
                                 timeout=JOINER_WAIT_S + 60)
            lines = out.stdout.strip().splitlines()
            times.append(json.loads(lines[-1])["match_s"] if lines else None)
        graph.send_signal(signal.SIGINT)   # bringup stops its nodes
        graph.wait(timeout=60)
    finally:
        if graph.poll() is None:
            graph.kill()
            graph.wait()
    pct = {label: round(100 * p["cpu_s"] / cpu["seconds"], 1)
           for label, p in cpu["processes"].items()}
    pct["total"] = round(sum(pct.values()), 1)
    seen = [t for t in times if t is not None]
    return {"match_s": [None if t is None else round(t, 4) for t in times],
            "median_s": round(statistics.median(seen), 4) if seen else None,
            "max_s": round(max(seen), 4) if seen else None,
            "unmatched": len(times) - len(seen),
            "graph_cpu_pct": pct}


def _children(pid: int) -> dict:
    """{node name: pid} of bringup's node processes (each runs one node's executable)."""
    out = {}
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            kids = open(f"/proc/{pid}/task/{task}/children").read().split()
        except OSError:
            continue
        for kid in kids:
            try:
                argv = open(f"/proc/{kid}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            words = [a.decode() for a in argv if a]
            if len(words) > 1:   # python <install>/lib/<package>/<node> --ros-args ...
                out[Path(words[1]).name] = int(kid)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--joiners", type=int, default=5)
    ap.add_argument("--domain-id", type=int, default=57)
    ap.add_argument("--out", default="results/discovery.json")
    ap.add_argument("--joiner", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.joiner:
        return joiner()
    if args.joiners < 1:
        print(f"--joiners {args.joiners}: at least 1", file=sys.stderr)
        return 2
    doc = {"joiners": args.joiners, "state_readers": STATE_READERS, "profiles": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in PROFILES:
            doc["profiles"][name] = run_profile(name, args.joiners, args.domain_id, Path(tmp))
            print(name, json.dumps(doc["profiles"][name]), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
