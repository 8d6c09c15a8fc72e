"""MCAP recorder node: the stack's topics into one bag per run.

    recorder --ros-args -p output:=runs/s1_mpc_dob -p scenario:=1 -p mode:=mpc_dob

``output``: a bag folder, as ``ros2 bag record -s mcap -o runs/s1_mpc_dob`` writes
it (``runs/s1_mpc_dob/s1_mpc_dob_0.mcap`` and, at the end, ``metadata.yaml``
beside it; the folder must be new); a folder ending in ``/`` gets a bag folder
with an automatic name inside it; a name ending in ``.mcap`` is one bare MCAP
file (what bring-up and the demo write, many runs to one folder).

Subscribes to ``state``, ``reference``, ``command``, ``disturbance_estimate``,
``joint_states`` (resolved in the node's namespace) and ``/diagnostics``, and writes every
message, still serialised (raw subscriptions: no decode, no re-encode), with
:class:`sea_control.recording.writer.McapWriter`. A topic's channel is created
at its first message, when its publishers are known, so the file carries their
offered QoS as ``ros2 bag record`` does.

Losing nothing at 1 kHz: the control topics use the control QoS (reliable,
volatile) but with a deeper reader history (``queue_depth``, default 1000 =
1 s at 1 kHz): depth is local to the subscription, so matching is unchanged,
and a recorder delayed by a disk stall catches up instead of dropping.

Stopping: SIGINT or SIGTERM ends intake; the messages the middleware has
already delivered are still taken and written, then the file is closed with
its summary (a complete, indexed file). A hard kill loses the open chunk only
(``chunk_period_s``, default 0.25 s): see :mod:`sea_control.recording.writer`.
The per-topic counts are logged at the end and returned by :meth:`close`.

A write error (a full disk: ENOSPC, a file size limit: EFBIG, EIO) stops the
recording, not the node: the writer finishes the file at once at its last whole
chunk (:mod:`sea_control.recording.writer`), the node logs one ERROR naming the
file, the errno and what the file holds, and goes on taking messages, only
counting them, until SIGINT/SIGTERM; then it logs, at ERROR again, the messages
lost with the failed chunk and dropped after it, and exits 3. It goes on because
its exit would end the run where a supervisor stops the graph when a node dies
(bringup does); nothing waits for the recorder, so the control loop never
notices. The recorder publishes no diagnostics: the log and the exit status are
how it says so.
"""
from __future__ import annotations

import datetime
import signal
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from sea_control.nodes.announce import announce, watch_inputs
from sea_control.node_params import RecorderNodeParams
from sea_control.processes import discovery_profile
from sea_control.nodes.ros_params import declare_params, stack_files
from sea_control.nodes.runner import make_executor
from sea_control.nodes.timers import steady_timer
from sea_control.recording.reader import import_message_class
from sea_control.recording.run_info import run_metadata
from sea_control.recording.writer import McapWriter, bag_paths, errno_name
from sea_control.topics import COMMAND, DIAGNOSTICS, DISTURBANCE, REFERENCE, STATE, \
    TOPIC_TYPES, control_qos

__all__ = ["RecorderNode", "main", "default_output", "output_paths", "write_failed_text",
           "stopped_text", "EXIT_STARTUP_FAILED", "EXIT_WRITE_FAILED"]

EXIT_STARTUP_FAILED = 1   # no recording (bad output, a disk full already)
EXIT_WRITE_FAILED = 3     # a write error stopped the recording; the file holds what came before

DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
JOINT_STATES = "joint_states"   # the plant's and the CAN driver's sensor_msgs/JointState
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"


def default_output(folder: Path | str, scenario: str, mode: str) -> Path:
    """``<folder>/run_<scenario>_<mode>_<UTC time>``: a bag folder's name."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    parts = [p for p in (scenario, mode) if p]
    return Path(folder) / f"run_{'_'.join(parts + [stamp])}"


def output_paths(output: str, scenario: str = "", mode: str = "") -> tuple[Path, bool]:
    """(MCAP file to write, whether it is a bag folder's) for the ``output`` parameter."""
    path = Path(output)
    if output.endswith("/") or path.is_dir():
        path = default_output(path, scenario, mode)
    if path.suffix == ".mcap":
        return path, False
    return bag_paths(path)[1], True


def _topics(text: str, allowed, key: str) -> set[str]:
    """The comma-separated topic names of ``text``; ValueError naming ``key`` for one
    that is not ``allowed``."""
    names = {t.strip() for t in text.split(",") if t.strip()}
    unknown = sorted(names - set(allowed))
    if unknown:
        raise ValueError(f"{key}: {', '.join(unknown)} is not one of {', '.join(allowed)}")
    return names


def _params_file_from_args(argv) -> str:
    """The first ``--params-file`` among ROS arguments (what bring-up passes)."""
    argv = list(argv or ())
    for i, arg in enumerate(argv[:-1]):
        if arg == "--params-file":
            return argv[i + 1]
    return ""


def write_failed_text(path: Path, writer: McapWriter, err: OSError) -> str:
    """The recorder's ERROR line at a write error."""
    return (f"{path}: write failed, {errno_name(err) or 'OSError'} ({err.strerror or err}): "
            "recording stopped, the node goes on (nothing waits for it); the file holds "
            f"{writer.message_count} messages, finished: {writer.ending}; {writer.lost} lost "
            "with the failed chunk; from now on messages are only counted")


def stopped_text(path: Path, writer: McapWriter) -> str:
    """The recorder's closing ERROR line after a write error: what the file holds,
    what was lost with the failed chunk and dropped after it."""
    counts = ", ".join(f"{t} {n}" for t, n in writer.counts.items())
    return (f"recording stopped at a write error ({errno_name(writer.error) or 'OSError'}): "
            f"{path} holds {counts} (finished: {writer.ending}); {writer.lost} message(s) "
            f"lost with the failed chunk, {writer.dropped} dropped after it")


class RecorderNode(Node):
    def __init__(self, argv=None, **kwargs):
        super().__init__("recorder", **kwargs)
        local = declare_params(self, RecorderNodeParams)
        files = stack_files(self)
        output, self.scenario, self.mode = local.output, local.scenario, local.mode
        params_file, depth = local.params_file, local.queue_depth
        chunk_period, compression = local.chunk_period_s, local.compression
        self.with_info = local.executor == "single"
        path, is_bag = output_paths(output, self.scenario, self.mode)
        meta = run_metadata(self.scenario, self.mode,
                            params_file or files or _params_file_from_args(argv or sys.argv)
                            or None, recorder="sea_control recorder node")
        self.writer = McapWriter(path, run_metadata=meta, compression=compression,
                                 chunk_period_s=chunk_period, bag_metadata=is_bag)
        self.path = path
        self.bag = path.parent if is_bag else None
        self._sim_time = self.get_parameter("use_sim_time").value
        qos = control_qos()
        qos.depth = depth
        self._subs = []
        self._heard = {}   # topic -> the input watch's heard, for the ones a run needs
        # ROS's default publisher QoS (reliable, volatile, depth 10) is what
        # diagnostics publishers use.
        self._subscribe(DIAGNOSTICS, DIAGNOSTICS_TYPE, QoSProfile(depth=100))
        self._subscribe(JOINT_STATES, JOINT_STATE_TYPE, QoSProfile(depth=100))
        for name in (REFERENCE, COMMAND, DISTURBANCE):
            self._subscribe(name, TOPIC_TYPES[name], qos)
        # state last: the plant starts a run once its state readers are there. With
        # ``wait_for`` the state reader is made only once each of those topics' readers
        # has matched a publisher (DDS matches each pair of processes on its own time:
        # a reader made first is not matched first), so the run's first messages on
        # them are recorded; else at once, and a reader matched late misses the start.
        waited = _topics(local.wait_for, (REFERENCE, COMMAND, DISTURBANCE), "wait_for")
        self._waited = [s for s in self._subs if s.topic_name.rsplit("/", 1)[-1] in waited]
        self._state_qos = qos
        self._wait_timeout_s = local.wait_for_timeout_s
        self._wait_until = time.monotonic() + local.wait_for_timeout_s
        self._wait_timer = None
        if self._waited:
            self._wait_timer = steady_timer(self, 0.01, self._take_states_once_matched)
        else:
            self._subscribe(STATE, TOPIC_TYPES[STATE], qos)
        # a stalled stream still gets its open chunk written within this period
        steady_timer(self, min(chunk_period, 0.1), self._flush_if_due)
        state = SimpleNamespace(topic_name=self.resolve_topic_name(STATE))
        needed = [s for s in self._subs if s.topic_name.rsplit("/", 1)[-1] == COMMAND] + [state]
        watch = watch_inputs(self, needed)
        self._heard.update({s.topic_name: watch.heard for s in needed})
        announce(self, None, self._subs + ([state] if self._waited else []), [],
                 output=self.bag or path, bag_folder=self.bag is not None,
                 compression=compression, queue_depth=depth,
                 executor="single" if self.with_info else "events",
                 **({"wait_for": ",".join(sorted(waited))} if waited else {}))

    def _take_states_once_matched(self) -> None:
        """``wait_for``: make the state reader once every waited reader has matched a
        publisher, or at the timeout (WARN naming the ones that did not)."""
        missing = [s.topic_name for s in self._waited if s.get_publisher_count() < 1]
        if missing and time.monotonic() < self._wait_until:
            return
        self._wait_timer.cancel()
        if missing:
            self.get_logger().warn(
                f"no publisher matched on {', '.join(missing)} within "
                f"{self._wait_timeout_s:g} s: taking states anyway (their first messages "
                "may be missing)")
        self._subscribe(STATE, TOPIC_TYPES[STATE], self._state_qos)

    def _subscribe(self, topic: str, type_name: str, qos) -> None:
        cls = import_message_class(type_name)
        state = {"topic": None, "heard": None}

        def on_message(data, info=None):
            if state["topic"] is None:
                state["topic"] = self._open_channel(sub, type_name)
                state["heard"] = self._heard.get(state["topic"])
            if state["heard"] is not None:
                state["heard"](state["topic"])
            now = self.get_clock().now().nanoseconds if self._sim_time else time.time_ns()
            try:
                if info:   # single-threaded executor: the middleware's send time and counter
                    self.writer.write(state["topic"], data, now,
                                      info.get("source_timestamp") or now,
                                      info.get("publication_sequence_number") or 0)
                else:
                    self.writer.write(state["topic"], data, now)
            except OSError as err:   # the writer stopped and finished the file
                self._write_failed(err)

        callback = on_message if self.with_info else (lambda data: on_message(data))
        sub = self.create_subscription(cls, topic, callback, qos, raw=True)
        self._subs.append(sub)

    def _open_channel(self, sub, type_name: str) -> str:
        """Register the channel of ``sub`` with its publishers' offered QoS."""
        topic = sub.topic_name   # fully qualified (namespace and remapping applied)
        try:
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        except Exception:  # noqa: BLE001 - the graph query is informative only
            offered = []
        self.writer.add_topic(topic, type_name, offered or None)
        return topic

    def _flush_if_due(self) -> None:
        try:
            self.writer.flush_if_due()
        except OSError as err:
            self._write_failed(err)

    def _write_failed(self, err: OSError) -> None:
        """The one ERROR line of a write error (the writer raises it once)."""
        self.get_logger().error(write_failed_text(self.path, self.writer, err))

    @property
    def counts(self) -> dict[str, int]:
        return dict(self.writer.counts)

    def drain(self) -> int:
        """Take and write what the middleware has already delivered; returns how many."""
        taken = 0
        for sub in self._subs:
            while True:
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # noqa: BLE001 - context gone: nothing more to take
                    break
                if got is None:
                    break
                if self.with_info:
                    sub.callback(*got)
                else:
                    sub.callback(got[0])
                taken += 1
        return taken

    def close(self) -> dict[str, int]:
        """Drain, write the summary, close the file; returns the counts per topic."""
        w = self.writer
        if not w.closed:
            self.drain()
            try:
                w.close()
            except OSError as err:
                self._write_failed(err)
            counts = ", ".join(f"{t} {n}" for t, n in self.counts.items())
            if w.error is None:
                self.get_logger().info(f"wrote {self.bag or self.path}: {counts}")
            else:
                self.get_logger().error(stopped_text(self.path, w))
        return self.counts


def main(args=None) -> int:
    """Record until SIGINT/SIGTERM. Exit 0: a complete file; 1 (EXIT_STARTUP_FAILED):
    start-up failed, no recording; 3 (EXIT_WRITE_FAILED): a write error stopped the
    recording, the file holds the messages before it (module docstring)."""
    # Own signal handling: rclpy's would shut the context down at once, and the
    # messages already delivered could then no longer be taken and written.
    discovery_profile()   # joins a running graph: matched in tenths of a second
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    try:
        node = RecorderNode(argv=args if args is not None else sys.argv)
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_STARTUP_FAILED
    executor = make_executor("single" if node.with_info else "events")
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        # after the signal: whatever is still queued in the executor or the readers
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
    finally:
        node.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return EXIT_WRITE_FAILED if node.writer.error is not None else 0


if __name__ == "__main__":
    raise SystemExit(main())
