"""An MCAP writer for ROS 2 recordings, equivalent to ``ros2 bag record -s mcap``.

What it writes (the ``ros2`` MCAP profile, as rosbag2_storage_mcap of Jazzy does):

- header profile ``ros2``; one schema per message type, encoding ``ros2msg``,
  holding the full definition with dependencies (:mod:`.schemas`);
- one channel per topic, message encoding ``cdr``, channel metadata
  ``offered_qos_profiles`` (rosbag2's YAML, metadata version 9) and ``topic_type_hash``;
- messages as CDR bytes exactly as ``rclpy.serialization.serialize_message``
  (or a raw subscription) gives them;
- a metadata record ``sea_run`` (scenario, mode, parameter YAML, git revision),
  written first so that even a killed recording describes itself, and at close
  a metadata record ``rosbag2`` (key ``serialized_metadata``: the bag metadata
  YAML rosbag2 writes, so ``ros2 bag info`` shows the right distro and QoS);
- chunked, zstd (or lz4) compressed, with message indexes, and a summary with
  schemas, channels, Statistics (per-channel counts) and chunk indexes;
- as a bag folder (:func:`bag_paths`, ``bag_metadata=True``): the file is
  ``<folder>/<name>_0.mcap`` and, at close, ``<folder>/metadata.yaml`` beside it
  (``rosbag2_bagfile_information``, the same document as the ``rosbag2`` record),
  the layout ``ros2 bag record -s mcap -o <folder>`` leaves.

Crash safety: a chunk is closed and handed to the OS (``write`` + ``flush``)
when it holds ``chunk_size`` bytes or has been open ``chunk_period_s``,
whichever comes first. A SIGKILL therefore loses only the open chunk: at most
``chunk_period_s`` of messages (0.25 s by default; about 1000 messages, ~60 kB
at 1 kHz on the four control topics), plus the summary, which
:mod:`.reader` does without. ``fsync=True`` also survives a power cut, at a cost.

A write that fails (a full disk: ENOSPC; a file size limit: EFBIG; EIO; any
OSError of a chunk's write or ``fsync``) stops the recording at once, and the
file is finished there, so that it stays valid whatever comes after (a kill):

1. it is cut back (``ftruncate``) to the end of the last chunk written whole
   with its message indexes: a failed write can leave part of a record, and a
   reader would stop at it, or (a record that happened to be cut where a
   following one could start) misread what follows; everything before the cut
   is whole, checked records;
2. it gets an ending of its own: the ``rosbag2`` metadata record (counts of
   what the file holds), a ``sea_recording_error`` metadata record (the error,
   its errno, the messages lost with the failed chunk), Data End and a Footer
   *without summary* (``summary_start`` 0, which MCAP allows: readers then scan
   the file, as :mod:`.reader` always does and the mcap package's seeking
   reader does without a summary). Not the mcap writer's own summary: its
   statistics and chunk indexes count the failed chunk. The ending is a few kB
   and often fits where a 100 kB chunk did not: the cut frees the partial
   record, and the file's last block is allocated already. If it still fails,
   the ending without the ``rosbag2`` record (~300 bytes) is tried, and if that
   fails too the file is left cut at the record boundary: no footer, which the
   reader reports as a truncation and reads up to (see :attr:`McapWriter.ending`);
3. the error is raised once, from the call that met it; from then on
   :meth:`McapWriter.write` only counts (``dropped``) and :meth:`~McapWriter.flush`
   does nothing, so a caller that must go on (the recorder) needs no second check.
   A bag folder's ``metadata.yaml`` is written then too, if there is room.
"""
from __future__ import annotations

import errno
import os
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from sea_control.recording.schemas import message_definition, type_hash
from sea_control.recording.sink import FileSink

__all__ = ["McapWriter", "qos_profiles_yaml", "qos_to_dict", "bag_paths", "errno_name",
           "PROFILE", "LIBRARY", "BAG_METADATA", "WRITE_ERROR_METADATA"]

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = "sea_control.recording"
ROSBAG2_METADATA_VERSION = 9   # rosbag2 of Jazzy: QoS policies written as strings
BAG_METADATA = "metadata.yaml"   # rosbag2's name for a bag folder's description
WRITE_ERROR_METADATA = "sea_recording_error"   # the ending of a recording a write error stopped
# Size of an MCAP Message record around its payload: opcode 1 + length 8 +
# channel id 2 + sequence 4 + log time 8 + publish time 8 [bytes].
_MESSAGE_RECORD_OVERHEAD = 31


def _duration_dict(value: Any) -> dict:
    """rclpy Duration, a number of nanoseconds, or a {sec, nsec} mapping -> {sec, nsec}."""
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = int(getattr(value, "nanoseconds", value) or 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


# rmw's policy enums (rmw/types.h) by value, for profiles that carry plain ints
# (rclpy's TopicEndpointInfo.qos_profile does); names as rmw_qos_*_to_str spells them.
_POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"),
}


def _policy(kind: str, value: Any) -> str:
    """An rclpy policy enum, an rmw int or a string -> rmw's name (``'reliable'``),
    the form rosbag2 writes from metadata version 9 on."""
    if isinstance(value, int):   # IntEnum members too: their value is rmw's
        names = _POLICY_NAMES[kind]
        return names[int(value)] if 0 <= int(value) < len(names) else "unknown"
    return str(getattr(value, "name", value)).lower()


def qos_to_dict(profile: Any) -> dict:
    """One QoS profile (rclpy ``QoSProfile`` or a mapping in rosbag2's form) as the
    mapping rosbag2 serialises; durations as {sec, nsec}."""
    if isinstance(profile, Mapping):
        get = profile.__getitem__
    else:
        def get(key):
            return getattr(profile, key)
    return {
        "history": _policy("history", get("history")),
        "depth": int(get("depth")),
        "reliability": _policy("reliability", get("reliability")),
        "durability": _policy("durability", get("durability")),
        "deadline": _duration_dict(get("deadline")),
        "lifespan": _duration_dict(get("lifespan")),
        "liveliness": _policy("liveliness", get("liveliness")),
        "liveliness_lease_duration": _duration_dict(get("liveliness_lease_duration")),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions")),
    }


def bag_paths(folder: Path | str) -> tuple[Path, Path]:
    """(bag folder, its MCAP file): ``runs/s1`` -> ``runs/s1``, ``runs/s1/s1_0.mcap``,
    as rosbag2 names the first file of a bag. A folder that exists and holds
    anything is refused (ValueError), as ``ros2 bag record`` refuses it."""
    folder = Path(folder)
    if folder.suffix == ".mcap":
        raise ValueError(f"{folder}: a bag folder is named without .mcap")
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise ValueError(f"{folder}: already exists (a bag folder must be new or empty)")
    return folder, folder / f"{folder.name}_0.mcap"


def errno_name(err: OSError) -> str:
    """``ENOSPC`` for an OSError of errno 28; the number if it has no name, '' without one."""
    if err.errno is None:
        return ""
    return errno.errorcode.get(err.errno, str(err.errno))


def qos_profiles_yaml(profiles: Iterable[Any]) -> str:
    """The ``offered_qos_profiles`` channel metadata: a YAML list of QoS mappings."""
    return yaml.safe_dump([qos_to_dict(p) for p in profiles], sort_keys=False,
                          default_flow_style=False)


class McapWriter:
    """Write one ROS 2 recording (one run) to an MCAP file.

    Parameters
    ----------
    path : str or Path
        File to create (overwritten). Parent folders are created.
    run_metadata : mapping of str to str, optional
        Written at once as the metadata record ``sea_run``.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.
    chunk_size : int
        Close a chunk once it holds this many uncompressed bytes [bytes].
    chunk_period_s : float
        Close a chunk once it has been open this long [s, wall clock]; bounds
        what a hard kill loses. Checked on every write and by :meth:`flush_if_due`.
    fsync : bool
        ``os.fsync`` after every chunk (survives power loss, not only a kill).
    clock : callable
        Monotonic clock [s] for ``chunk_period_s`` (injectable for tests).
    bag_metadata : bool
        At close, also write ``metadata.yaml`` beside the file: the folder holding
        ``path`` is then a rosbag2 bag folder (give it ``path`` from :func:`bag_paths`).

    Attributes
    ----------
    error : OSError or None
        The write error that stopped the recording (see the module's docstring).
    lost : int
        Messages given to :meth:`write` before the error that the file does not
        hold (the failed chunk's).
    dropped : int
        Messages given to :meth:`write` after the error (not written).
    ending : str
        How the file was finished after the error: ``'footer'`` (with the
        ``rosbag2`` and ``sea_recording_error`` records), ``'footer without
        rosbag2 metadata'``, ``'cut at a record boundary'`` (no footer), or
        ``'not cut (ftruncate failed)'``; ``''`` while there was no error.

    Notes
    -----
    Not thread-safe: call it from one thread (the recorder's executor thread).
    """

    def __init__(self, path, *, run_metadata: Mapping[str, str] | None = None,
                 compression: str = "zstd", chunk_size: int = 256 * 1024,
                 chunk_period_s: float = 0.25, fsync: bool = False, clock=time.monotonic,
                 bag_metadata: bool = False):
        from mcap.writer import CompressionType, Writer
        if chunk_size <= 0 or chunk_period_s <= 0:
            raise ValueError("chunk_size and chunk_period_s must be positive")
        try:
            kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                    "none": CompressionType.NONE}[compression]
        except KeyError:
            raise ValueError(f"compression {compression!r}: use zstd, lz4 or none") from None
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = FileSink(self.path)
        # The mcap Writer would close chunks by size only; give it a size it never
        # reaches and close chunks here, by size *and* age, flushing each to the OS.
        self._mcap = Writer(self._file, chunk_size=1 << 62, compression=kind, enable_crcs=True)
        self.compression = compression
        self.bag_metadata = bool(bag_metadata)
        self.chunk_size = int(chunk_size)
        self.chunk_period_s = float(chunk_period_s)
        self._fsync = fsync
        self._clock = clock
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, dict] = {}        # topic -> {type, qos, hash}
        self.counts: dict[str, int] = {}          # messages written per topic
        self.chunks_written = 0
        self._open_bytes = 0                      # uncompressed message bytes in the open chunk
        self._open_messages = 0
        self._chunk_opened = 0.0
        self._first_log_ns: int | None = None
        self._last_log_ns = 0
        self.closed = False
        self.error: OSError | None = None
        self.lost = self.dropped = 0
        self.ending = ""
        self.run_metadata = dict(run_metadata or {})
        try:   # a disk full already: no recording (the caller's start-up fails)
            self._mcap.start(profile=PROFILE, library=f"{LIBRARY} (mcap-python)")
            if run_metadata:
                self._mcap.add_metadata("sea_run", _strings(run_metadata))
        except BaseException:
            self._file.close()
            raise
        self._keep()

    # -- set-up -------------------------------------------------------------------
    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (string keys and values), outside the chunks (written
        at once; the open chunk stays open). Nothing after a write error."""
        if self.error is not None:
            return
        try:
            self._mcap.add_metadata(name, _strings(data))
        except OSError as err:
            self._fail(err)
            raise
        self._kept = (self._file.size,) + self._kept[1:]   # the open chunk is not on disk

    def add_topic(self, topic: str, type_name: str, offered_qos: Any = None) -> int:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``) and return its channel id.

        ``offered_qos`` is the publishers' QoS: a YAML string already in rosbag2's
        form, one profile, or a list of profiles (see :func:`qos_to_dict`); None
        leaves the list empty (rosbag2 then plays with its default QoS).
        """
        if topic in self._channels:
            return self._channels[topic]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._mcap.register_schema(
                type_name, SCHEMA_ENCODING, message_definition(type_name).encode())
        if offered_qos is None:
            qos_text = "[]\n"  # what rosbag2 writes when it saw no publisher
        elif isinstance(offered_qos, str):
            qos_text = offered_qos
        else:
            profiles = offered_qos if isinstance(offered_qos, (list, tuple)) else [offered_qos]
            qos_text = qos_profiles_yaml(profiles)
        digest = type_hash(type_name)
        channel = self._mcap.register_channel(
            topic, MESSAGE_ENCODING, self._schemas[type_name],
            {"offered_qos_profiles": qos_text, "topic_type_hash": digest})
        self._channels[topic] = channel
        self._topics[topic] = {"type": type_name, "qos": qos_text, "hash": digest}
        self.counts[topic] = 0
        return channel

    # -- data -----------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialised (CDR) message on a registered ``topic``.

        ``log_time_ns``: receive time [ns]; ``publish_time_ns``: send time [ns]
        (defaults to the log time); ``sequence``: publisher sequence number (MCAP
        keeps 32 bits of it).
        """
        if self.closed:
            raise ValueError(f"{self.path}: writer is closed")
        if self.error is not None:
            self.dropped += 1
            return
        try:
            channel = self._channels[topic]
        except KeyError:
            raise KeyError(f"topic {topic!r} was not registered with add_topic") from None
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(channel, log_time_ns, bytes(data),
                               log_time_ns if publish_time_ns is None else int(publish_time_ns),
                               int(sequence) & 0xFFFFFFFF)
        self.counts[topic] += 1
        if self._first_log_ns is None:
            self._first_log_ns = log_time_ns
        self._first_log_ns = min(self._first_log_ns, log_time_ns)
        self._last_log_ns = max(self._last_log_ns, log_time_ns)
        if self._open_messages == 0:
            self._chunk_opened = self._clock()
        self._open_messages += 1
        self._open_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        if self._open_bytes >= self.chunk_size:
            self.flush()
        else:
            self.flush_if_due()

    def write_message(self, topic: str, msg: Any, log_time_ns: int,
                      publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Serialise a ROS message with rclpy and append it (see :meth:`write`)."""
        from rclpy.serialization import serialize_message
        self.write(topic, serialize_message(msg), log_time_ns, publish_time_ns, sequence)

    def flush_if_due(self) -> bool:
        """Close the open chunk if it is older than ``chunk_period_s``; True if it did.
        Call it from a timer so that a stalled stream is flushed too."""
        if self._open_messages and self._clock() - self._chunk_opened >= self.chunk_period_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand it to the OS.
        Raises the OSError that stops the recording (once; nothing after it)."""
        if self.error is not None:
            return
        try:
            self._mcap.flush()
            if self._fsync:
                self._file.fsync()
        except OSError as err:
            self._fail(err)
            raise
        if self._open_messages:
            self.chunks_written += 1
        self._open_bytes = self._open_messages = 0
        self._keep()

    # -- a write error --------------------------------------------------------------
    def _keep(self) -> None:
        """Remember what the file holds now, whole: its size (a record boundary) and
        the counts and times of its messages."""
        self._kept = (self._file.size, dict(self.counts), self._first_log_ns,
                      self._last_log_ns, self.chunks_written)

    def _fail(self, err: OSError) -> None:
        """Stop at ``err`` and finish the file at its last whole chunk (module docstring)."""
        self.error = err
        written = self.message_count
        size, counts, self._first_log_ns, self._last_log_ns, self.chunks_written = self._kept
        self.counts = {topic: counts.get(topic, 0) for topic in self.counts}
        self.lost = written - self.message_count
        self._open_bytes = self._open_messages = 0
        note = {"file": str(self.path), "error": err.strerror or str(err), "errno": errno_name(err),
                "messages_lost": str(self.lost), "messages_kept": str(self.message_count)}
        endings = (("footer", [("rosbag2", self._rosbag2_record()), (WRITE_ERROR_METADATA, note)]),
                   ("footer without rosbag2 metadata", [(WRITE_ERROR_METADATA, note)]))
        self.ending = "cut at a record boundary"
        try:
            for name, records in endings:
                try:
                    self._file.truncate(size)
                    self._file.write(_ending(records))
                    if self._fsync:
                        self._file.fsync()
                except OSError:
                    continue
                self.ending = name
                break
            else:
                self._file.truncate(size)
        except OSError:   # even the cut failed: the reader stops at the partial record
            self.ending = "not cut (ftruncate failed)"
        finally:
            self._file.close()
        if self.bag_metadata:
            try:
                self._write_bag_metadata()
            except OSError:
                pass   # no metadata.yaml: the MCAP file is the recording

    # -- end ------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def rosbag2_metadata(self) -> dict:
        """The bag metadata (rosbag2's BagMetadata, version 9) as a mapping."""
        start = self._first_log_ns or 0
        duration = max(0, self._last_log_ns - start)
        topics = []
        for topic, info in self._topics.items():
            topics.append({"topic_metadata": {
                "name": topic, "type": info["type"], "serialization_format": MESSAGE_ENCODING,
                "offered_qos_profiles": yaml.safe_load(info["qos"]) or [],
                "type_description_hash": info["hash"]},
                "message_count": self.counts[topic]})
        custom = {f"sea_run.{k}": v for k, v in self.run_metadata.items()
                  if k in ("scenario", "mode", "git_revision")}
        doc = {
            "version": ROSBAG2_METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": topics,
            "compression_format": "",   # chunk compression is inside MCAP, not rosbag2's
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [{"path": self.path.name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": self.message_count}],
            "custom_data": custom,
            "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"),
        }
        return doc

    def rosbag2_metadata_yaml(self) -> str:
        """The bag metadata rosbag2 stores in its ``rosbag2`` metadata record."""
        return yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False,
                              default_flow_style=False)

    @property
    def bag_metadata_path(self) -> Path:
        return self.path.parent / BAG_METADATA

    def _write_bag_metadata(self) -> None:
        """``metadata.yaml`` beside the file (rosbag2's ``rosbag2_bagfile_information``),
        written whole or not at all."""
        text = yaml.safe_dump({"rosbag2_bagfile_information": self.rosbag2_metadata()},
                              sort_keys=False, default_flow_style=False)
        tmp = self.bag_metadata_path.with_suffix(".yaml.tmp")
        try:
            with open(tmp, "w") as f:
                f.write(text)
                f.flush()
                if self._fsync:
                    os.fsync(f.fileno())
            os.replace(tmp, self.bag_metadata_path)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise

    def _rosbag2_record(self) -> dict:
        return {"serialized_metadata": self.rosbag2_metadata_yaml(),
                "ROS_DISTRO": os.environ.get("ROS_DISTRO", "jazzy")}

    def close(self) -> None:
        """Write the last chunk, the ``rosbag2`` metadata, the summary and the footer.

        After a write error the file was finished then; this only marks the writer
        closed. An error met here is handled as any other (the file is finished at
        its last whole chunk) and raised.
        """
        if self.closed:
            return
        try:
            if self.error is not None:
                return
            self.flush()   # raises a write error (the file is finished then)
            try:
                self._mcap.add_metadata("rosbag2", self._rosbag2_record())
                self._mcap.finish()
                if self._fsync:
                    self._file.fsync()
            except OSError as err:
                self._fail(err)
                raise
            self._file.close()
            if self.bag_metadata:
                self._write_bag_metadata()
        finally:
            self.closed = True

    def __enter__(self) -> "McapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ending(metadata: list[tuple[str, Mapping[str, str]]]) -> bytes:
    """Metadata records, Data End and a Footer without summary, and the closing magic:
    the end of a file whose data section stops early (see the module docstring)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import DataEnd, Footer, Metadata
    from mcap.writer import MCAP0_MAGIC
    builder = RecordBuilder()
    for name, data in metadata:
        Metadata(name=name, metadata=_strings(data)).write(builder)
    DataEnd(data_section_crc=0).write(builder)   # 0: no CRC (the mcap writer's too)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP0_MAGIC


def _strings(data: Mapping[str, Any]) -> dict[str, str]:
    """A metadata record's map: MCAP's keys and values are strings."""
    return {str(k): str(v) for k, v in data.items()}
