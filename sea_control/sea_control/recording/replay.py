"""Replay a recording: republish it like ``ros2 bag play``, or re-run it offline.

    replay run.mcap                                   # original timing, all topics
    replay run.mcap --rate 0.5 --start-offset 2 --topics /state /reference --loop
    replay run.mcap --topics /state /reference -- --ros-args -r __ns:=/test
    replay run.mcap --wait-for-subscribers 1 --delay 0.2   # scripted: nothing lost at start
    replay run.mcap --offline ff_pid_dob              # open-loop re-run, no ROS graph
    replay run.mcap --offline dob                     # the observer alone

Republishing sends the recorded CDR bytes unchanged (an older recording's,
made before a field was added, re-encoded in today's layout:
``Recording.installed_data``) on the recorded topic names, each topic with the QoS its publishers offered (from the channel's
``offered_qos_profiles``; the control QoS if none), at the recorded log times
scaled by ``1 / rate``. So a DOB or controller node can be run on recorded
states and references (replay ``/state`` and ``/reference`` only and the node
answers them as it would the plant).

``--offline MODE`` feeds the recorded states and references through a
``ForceController(MODE)`` and a ``DisturbanceObserver`` in this process and prints
how the output differs from the recorded command (:mod:`.offline`), as JSON
with ``--json``. Exit status: 0, or 2 for an unreadable file or bad arguments.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import yaml

from sea_control.params import ConfigError, load_stack_config
from sea_control.processes import discovery_profile
from sea_control.recording.offline import rerun
from sea_control.recording.reader import Recording, RecordingError
from sea_control.recording.reader import import_message_class
from sea_control.topics import control_qos

__all__ = ["main", "qos_from_metadata", "schedule", "play"]

PUBLISH_DEPTH = 1000   # history of the replay publishers [messages], 1 s at 1 kHz


def qos_from_metadata(text: str):
    """The rclpy QoSProfile to publish with, from a channel's ``offered_qos_profiles``
    (rosbag2 YAML, string or integer policies); None if it holds no profile.
    Deadline, lifespan and liveliness are left at their defaults, as most
    recorded values are "infinite" spelled in one middleware's way or another."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    try:
        profiles = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return None
    if not isinstance(profiles, list) or not profiles or not isinstance(profiles[0], dict):
        return None
    p = profiles[0]

    def policy(enum, value, default):
        if isinstance(value, int):
            return enum(value)
        try:
            return enum[str(value).upper()]
        except KeyError:
            return default
    history = policy(HistoryPolicy, p.get("history", "keep_last"), HistoryPolicy.KEEP_LAST)
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history, depth=max(int(p.get("depth", 10) or 10), 1),
        reliability=policy(ReliabilityPolicy, p.get("reliability", "reliable"),
                           ReliabilityPolicy.RELIABLE),
        durability=policy(DurabilityPolicy, p.get("durability", "volatile"),
                          DurabilityPolicy.VOLATILE))


def schedule(messages, rate: float, start_offset_s: float) -> list[tuple[float, object]]:
    """(seconds after start of play, message) in log-time order, from
    ``start_offset_s`` into the recording, time scaled by ``1 / rate``."""
    if rate <= 0:
        raise ValueError("--rate must be positive")
    ordered = sorted(messages, key=lambda m: m.log_time_ns)   # stable: file order on ties
    if not ordered:
        return []
    t0 = ordered[0].log_time_ns + int(round(start_offset_s * 1e9))
    return [((m.log_time_ns - t0) * 1e-9 / rate, m) for m in ordered if m.log_time_ns >= t0]


def play(node, plan, publishers, loop: bool = False, clock=time.monotonic,
         sleep=time.sleep) -> dict[str, int]:
    """Publish ``plan`` (see :func:`schedule`) on ``publishers`` (topic -> rclpy
    publisher), on time; returns the count published per topic. Stops when
    rclpy shuts down (SIGINT)."""
    import rclpy
    counts = {topic: 0 for topic in publishers}
    while rclpy.ok():
        start = clock()
        for due, msg in plan:
            pub = publishers.get(msg.topic)
            if pub is None:
                continue
            wait = start + due - clock()
            if wait > 0:
                sleep(wait)
            if not rclpy.ok():
                return counts
            pub.publish(msg.data)   # bytes: rclpy publishes them as they are (publish_raw)
            counts[msg.topic] += 1
        if not loop:
            break
    return counts


def _offline(args) -> int:
    try:
        cfg = load_stack_config(args.config) if args.config else None
        report = rerun(args.file, args.offline, cfg, args.namespace,
                       use_recorded_estimate=args.recorded_estimate, warn=False)
    except (RecordingError, ConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for problem in report.problems:
        print(f"warning: {problem}", file=sys.stderr)
    if args.json:
        print(json.dumps(report.summary(), default=lambda v: None if v != v else v))
        return 0
    what = "d_hat" if report.mode == "dob" else "motor torque"
    print(f"{args.file}: re-ran {report.mode} open loop on {report.samples} recorded samples "
          f"(recorded mode {report.recorded_mode})")
    print(f"  {what}: RMS difference {report.rms_diff:.3e} N m, max {report.max_diff:.3e} N m "
          f"over {report.compared} samples")
    if not math.isnan(report.controller_output_rms_diff):
        print("  controller output u_c: RMS difference "
              f"{report.controller_output_rms_diff:.3e} N m")
    if report.mode != "dob" and not math.isnan(report.estimate_rms_diff):
        print(f"  re-run DOB vs recorded d_hat: RMS difference {report.estimate_rms_diff:.3e} N m")
    return 0


def _wait_for_subscribers(publishers, n: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while any(p.get_subscription_count() < n for p in publishers):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _republish(args, ros_args) -> int:
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException
    rec = Recording(args.file, warn=False)
    try:
        messages = rec.read_all(args.topics)
    except RecordingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for problem in rec.problems:
        print(f"warning: {problem}", file=sys.stderr)
    missing = set(args.topics or ()) - {c.topic for c in rec.channels.values()}
    if missing:
        print(f"warning: not in the recording: {', '.join(sorted(missing))}", file=sys.stderr)
    discovery_profile()   # joins a running graph: matched in tenths of a second
    rclpy.init(args=["replay"] + ros_args)
    node = rclpy.create_node("replay")
    publishers = {}
    try:
        for channel in {m.channel.id: m.channel for m in messages}.values():
            cls = import_message_class(channel.schema_name)
            if cls is None:
                print(f"warning: {channel.topic}: type {channel.schema_name!r} not installed; "
                      "not replayed", file=sys.stderr)
                continue
            qos = qos_from_metadata(channel.metadata.get("offered_qos_profiles", "")) \
                or control_qos()
            # A deep history (depth does not affect matching): a reliable subscriber
            # that matches a moment after us, or lags, still gets every message resent.
            qos.depth = max(qos.depth, PUBLISH_DEPTH)
            publishers[channel.topic] = node.create_publisher(cls, channel.topic, qos)
        # an older recording's messages in today's layout: its bytes would be misread
        messages = [m if (data := rec.installed_data(m)) is m.data
                    else dataclasses.replace(m, data=data) for m in messages]
        plan = schedule(messages, args.rate, args.start_offset)
        if not _wait_for_subscribers(publishers.values(), args.wait_for_subscribers, 30.0):
            print(f"warning: fewer than {args.wait_for_subscribers} subscriber(s) after 30 s; "
                  "playing anyway", file=sys.stderr)
        time.sleep(args.delay)   # let subscribers discover the new publishers first
        counts = play(node, plan, publishers, args.loop)
        # like ros2 bag play --wait-for-all-acked: do not exit with messages in flight
        for pub in publishers.values():
            pub.wait_for_all_acked(Duration(seconds=5))
        print(json.dumps({"published": counts}))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    cut = [i for i, a in enumerate(argv) if a in ("--ros-args", "--")]
    if cut:   # everything from --ros-args (or --) on is for rclpy, like ros2 run
        argv, ros_args = argv[:cut[0]], [a for a in argv[cut[0]:] if a != "--"]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", help="the MCAP recording")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    ap.add_argument("--start-offset", type=float, default=0.0,
                    help="start this far into the recording [s]")
    ap.add_argument("--topics", nargs="+", default=None, help="only these topics")
    ap.add_argument("--loop", action="store_true", help="play again and again until SIGINT")
    ap.add_argument("--delay", type=float, default=0.5,
                    help="wait before the first message, for discovery [s]")
    ap.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                    help="first wait (up to 30 s) until every topic has N subscribers")
    ap.add_argument("--offline", metavar="MODE", default=None,
                    help="re-run open loop through ForceController(MODE) (or 'dob') and "
                         "compare with the recorded command; no ROS graph")
    ap.add_argument("--config", default=None,
                    help="offline: parameter file (default: the one stored in the recording)")
    ap.add_argument("--namespace", default="", help="offline: which actuator, e.g. /knee")
    ap.add_argument("--recorded-estimate", action="store_true",
                    help="offline: feed the recorded d_hat to the controller, not the re-run's")
    ap.add_argument("--json", action="store_true", help="offline: print the report as JSON")
    args = ap.parse_args(argv)
    if args.rate <= 0 or args.start_offset < 0 or args.delay < 0:
        print("error: --rate must be > 0, --start-offset and --delay >= 0", file=sys.stderr)
        return 2
    try:
        Recording(args.file, warn=False)   # a non-MCAP file: say so before touching ROS
    except RecordingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.offline:
        return _offline(args)
    return _republish(args, ros_args)


if __name__ == "__main__":
    sys.exit(main())
