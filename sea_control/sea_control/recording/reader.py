"""Read ROS 2 MCAP recordings: ours, foreign ones, and damaged ones.

The file is read in one linear pass, record by record: framing is checked here,
records are parsed by the ``mcap`` package (messages inside chunks are cut out
here, for speed). Not mcap's seeking reader: it starts from the footer and
summary, which are exactly what a killed recorder never wrote. The one linear
path serves every case:

- a complete file: every message, plus header, metadata records, channels and
  the summary's Statistics (checked against what was read);
- a truncated file (a killed recorder, a partial copy): every chunk that ends
  before the cut is read; the cut is reported as a :class:`RecordingWarning`
  naming the byte offset;
- a corrupt chunk (failed CRC, undecompressible data): that chunk is skipped
  with a warning and the scan goes on with the next record; corrupt framing
  (a record running past the end, an unknown opcode) ends the scan with a warning;
- a recording a write error stopped (a full disk: see
  :mod:`.writer`): it ends early but whole, with a footer and no summary, and a
  ``sea_recording_error`` metadata record, reported as a problem (the error, the
  messages lost with the failed chunk); or, if not even its ending fitted, cut
  at a record boundary: a truncated file as above;
- a foreign file: channels that are not ``cdr`` are skipped with a warning; a
  ROS 2 type that is not installed is decoded from the schema text instead
  (``mcap_ros2``'s dynamic decoder);
- an older recording, whose schema of an installed type has other fields (made
  before a field was added, ``schemas.same_layout``): decoded from its own schema
  text the same way, so it reads with the fields it has.

Only a file that is not MCAP at all (missing, empty, wrong magic) raises
:class:`RecordingError`: there is nothing to salvage from it.
"""
from __future__ import annotations

import importlib
import io
import os
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from sea_control.recording.cdr import Unsupported, flat_decoder
from sea_control.recording.schemas import same_layout
from sea_control.recording.writer import WRITE_ERROR_METADATA

__all__ = ["RecordingError", "RecordingWarning", "ChannelInfo", "RawMessage", "Recording",
           "MCAP_MAGIC", "import_message_class"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")   # opcode, length


class RecordingError(ValueError):
    """The file cannot be read as MCAP at all (missing, empty, not MCAP)."""


class RecordingWarning(UserWarning):
    """The file is damaged or partly foreign; what could be read was read."""


@dataclass
class ChannelInfo:
    """One channel (topic) of a recording."""
    id: int
    topic: str
    message_encoding: str
    schema_name: str          # e.g. 'sea_msgs/msg/ActuatorState'; '' without schema
    schema_encoding: str      # e.g. 'ros2msg'
    schema_text: str
    metadata: dict = field(default_factory=dict)


@dataclass
class RawMessage:
    """One recorded message, still serialised."""
    channel: ChannelInfo
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    @property
    def topic(self) -> str:
        return self.channel.topic


def import_message_class(type_name: str):
    """``'pkg/msg/Type'`` -> the generated Python class, or None if not importable."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        return None
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        return None


def _installed_layout(channel: ChannelInfo) -> bool:
    """Whether a channel's data has the installed type's layout (no ros2msg schema
    to say otherwise, or one with the installed fields)."""
    if channel.schema_encoding != "ros2msg" or not channel.schema_text:
        return True
    return same_layout(channel.schema_text, channel.schema_name)


def _as_installed(value, cls):
    """A message of the installed class ``cls`` from ``value`` (any object with
    its fields as attributes, e.g. a dynamic decoder's): every field ``value`` has,
    nested messages converted the same way; the others left at their defaults."""
    msg = cls()
    for name, kind in cls.get_fields_and_field_types().items():
        if not hasattr(value, name):
            continue
        field = getattr(value, name)
        if "/" in kind and "<" not in kind and "[" not in kind:
            field = _as_installed(field, type(getattr(msg, name)))
        setattr(msg, name, field)
    return msg


class _Msg:
    """A Message record from inside a chunk, parsed without mcap's per-field reads."""
    __slots__ = ("channel_id", "sequence", "log_time", "publish_time", "data")

    def __init__(self, channel_id, sequence, log_time, publish_time, data):
        self.channel_id, self.sequence = channel_id, sequence
        self.log_time, self.publish_time, self.data = log_time, publish_time, data


_MSG_HEAD = struct.Struct("<HIQQ")


def _chunk_records(chunk) -> list:
    """Decompress a chunk, check its CRC and split it into records.

    mcap's ``breakup_chunk`` reads every field through a stream object (~15 us a
    message); messages are the bulk of a chunk, so they are cut out here with one
    ``struct`` call each, and only schemas and channels go through mcap's parsers.
    Any inconsistency raises (the caller skips the chunk).
    """
    import zlib

    from mcap import records as r
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    if chunk.compression == "zstd":
        import zstandard
        data = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                       max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk decompressed to {len(data)} bytes, "
                         f"header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    out = []
    view = memoryview(data)
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        body = pos + _RECORD_HEAD.size
        if body + length > end:
            raise ValueError(f"record at chunk offset {pos} runs past the chunk end")
        if opcode == Opcode.MESSAGE:
            channel_id, seq, log_time, publish_time = _MSG_HEAD.unpack_from(data, body)
            out.append(_Msg(channel_id, seq, log_time, publish_time,
                            bytes(view[body + _MSG_HEAD.size:body + length])))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            parser = r.Schema.read if opcode == Opcode.SCHEMA else r.Channel.read
            out.append(parser(ReadDataStream(io.BytesIO(bytes(view[body:body + length])))))
        pos = body + length
    return out


class Recording:
    """A recording on disk, read lazily in one linear pass per :meth:`messages` call.

    After a full pass, ``header`` (profile, library), ``metadata`` (name ->
    dict, e.g. ``metadata['sea_run']['mode']``), ``channels``, ``statistics``
    (None if the summary was not reached), ``complete`` and ``problems`` (the
    warning texts, also issued as :class:`RecordingWarning`) describe the file.

    Parameters
    ----------
    path : str or Path
    warn : bool
        Issue each problem as a :class:`RecordingWarning` too (default True).

    Raises
    ------
    RecordingError
        If ``path`` is missing, empty or does not start with the MCAP magic.
    """

    def __init__(self, path, warn: bool = True):
        self.path = Path(path)
        self._warn = warn
        try:
            self.size = os.path.getsize(self.path)
            with open(self.path, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except IsADirectoryError:
            raise RecordingError(f"{self.path}: is a folder, not an MCAP file") from None
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot read: {err.strerror}") from None
        if self.size == 0:
            raise RecordingError(f"{self.path}: empty file (0 bytes), not an MCAP recording")
        if head != MCAP_MAGIC:
            raise RecordingError(f"{self.path}: not an MCAP file (starts with {head!r}, "
                                 f"expected the MCAP magic {MCAP_MAGIC!r})")
        self._reset()

    def _reset(self) -> None:
        self.header = None
        self.metadata: dict[str, dict] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[int, Any] = {}
        self.statistics = None
        self.complete = False
        self.problems: list[str] = []
        self.counts: dict[int, int] = {}      # messages read per channel id
        self.chunks_read = 0
        self.chunks_skipped = 0
        self._skipped_channels: set[int] = set()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}

    # -- problems ---------------------------------------------------------------------
    def _problem(self, text: str) -> None:
        text = f"{self.path}: {text}"
        self.problems.append(text)
        if self._warn:
            warnings.warn(text, RecordingWarning, stacklevel=3)

    # -- scanning ---------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Every readable message in file order (not re-sorted by time), optionally
        only on ``topics``. Each call re-reads the file and resets the problems."""
        from mcap.opcode import Opcode
        self._reset()
        wanted = set(topics) if topics is not None else None
        with open(self.path, "rb") as f:
            f.seek(len(MCAP_MAGIC))
            for offset, opcode, body in self._records(f):
                if opcode == Opcode.CHUNK:
                    yield from self._chunk(offset, body, wanted)
                elif opcode == Opcode.MESSAGE:   # unchunked files have messages at top level
                    msg = self._parse(offset, opcode, body)
                    if msg is not None:
                        raw = self._message(msg, wanted)
                        if raw is not None:
                            yield raw
                elif opcode == Opcode.FOOTER:
                    magic = f.read(len(MCAP_MAGIC))
                    if magic != MCAP_MAGIC:
                        self._problem("footer is not followed by the MCAP magic")
                    else:
                        self.complete = True
                    break
                else:
                    self._parse(offset, opcode, body)
        self._finish()

    def read_all(self, topics: Iterable[str] | None = None) -> list[RawMessage]:
        return list(self.messages(topics))

    def _records(self, f) -> Iterator[tuple[int, int, bytes]]:
        """(offset, opcode, body) of each top-level record; stops at a cut or bad framing."""
        valid_opcodes = set(range(0x01, 0x10))
        while True:
            offset = f.tell()
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                where = "at a record boundary" if not head else "inside a record header"
                self._problem(f"truncated at byte {self.size} ({where}): no footer or "
                              "summary, the writer did not finish; read "
                              f"{self.chunks_read} complete chunk(s)")
                return
            opcode, length = _RECORD_HEAD.unpack(head)
            end = offset + _RECORD_HEAD.size + length
            if opcode not in valid_opcodes:
                self._problem(f"corrupt record at byte {offset} (opcode 0x{opcode:02x}); "
                              f"stopped there after {self.chunks_read} complete chunk(s)")
                return
            if end > self.size:
                self._problem(f"truncated at byte {self.size}: the record at byte {offset} "
                              f"needs {length} bytes, {self.size - offset - _RECORD_HEAD.size} "
                              f"remain; read {self.chunks_read} complete chunk(s) before it")
                return
            yield offset, opcode, f.read(length)

    def _parse(self, offset: int, opcode: int, body: bytes):
        """Parse one record and remember header, schemas, channels, metadata, statistics."""
        from mcap import records as r
        from mcap.data_stream import ReadDataStream
        from mcap.opcode import Opcode
        parsers = {Opcode.HEADER: r.Header.read, Opcode.SCHEMA: r.Schema.read,
                   Opcode.CHANNEL: r.Channel.read, Opcode.METADATA: r.Metadata.read,
                   Opcode.STATISTICS: r.Statistics.read,
                   Opcode.MESSAGE: lambda s: r.Message.read(s, len(body))}
        parser = parsers.get(opcode)
        if parser is None:        # indexes, attachments, data end, summary offsets: not needed
            return None
        try:
            record = parser(ReadDataStream(io.BytesIO(body)))
        except Exception as err:  # noqa: BLE001 - any parse failure is the same: bad record
            self._problem(f"corrupt {Opcode(opcode).name.lower()} record at byte {offset} "
                          f"({type(err).__name__}: {err}); skipped")
            return None
        self._remember(record)
        return record

    def _remember(self, record) -> None:
        from mcap import records as r
        if isinstance(record, r.Header):
            self.header = record
            if record.profile != "ros2":
                self._problem(f"profile {record.profile!r}, not 'ros2': a foreign recording; "
                              "only its cdr channels can be read")
        elif isinstance(record, r.Schema):
            self._schemas[record.id] = record
        elif isinstance(record, r.Channel):
            schema = self._schemas.get(record.schema_id)
            self.channels[record.id] = ChannelInfo(
                record.id, record.topic, record.message_encoding,
                schema.name if schema else "", schema.encoding if schema else "",
                schema.data.decode("utf-8", "replace") if schema else "", dict(record.metadata))
        elif isinstance(record, r.Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, r.Statistics):
            self.statistics = record

    def _chunk(self, offset: int, body: bytes, wanted) -> Iterator[RawMessage]:
        from mcap import records as r
        from mcap.data_stream import ReadDataStream
        try:
            chunk = r.Chunk.read(ReadDataStream(io.BytesIO(body)))
            inner = _chunk_records(chunk)
        except Exception as err:  # noqa: BLE001 - CRC, zstd/lz4 and framing errors alike
            self.chunks_skipped += 1
            self._problem(f"corrupt chunk at byte {offset} ({type(err).__name__}: {err}); "
                          "skipped, its messages are lost")
            return
        self.chunks_read += 1
        for record in inner:
            if isinstance(record, _Msg):
                raw = self._message(record, wanted)
                if raw is not None:
                    yield raw
            else:
                self._remember(record)

    def _message(self, msg, wanted) -> RawMessage | None:
        channel = self.channels.get(msg.channel_id)
        if channel is None:
            if msg.channel_id not in self._skipped_channels:
                self._skipped_channels.add(msg.channel_id)
                self._problem(f"messages on unknown channel id {msg.channel_id} "
                              "(its channel record was lost); skipped")
            return None
        if channel.message_encoding != "cdr":
            if msg.channel_id not in self._skipped_channels:
                self._skipped_channels.add(msg.channel_id)
                self._problem(f"channel {channel.topic!r} has message encoding "
                              f"{channel.message_encoding!r}, not cdr: skipped")
            return None
        self.counts[msg.channel_id] = self.counts.get(msg.channel_id, 0) + 1
        if wanted is not None and channel.topic not in wanted:
            return None
        return RawMessage(channel, msg.log_time, msg.publish_time, msg.sequence, msg.data)

    def _finish(self) -> None:
        if self.header is None:
            self._problem("no MCAP header record")
        stopped = self.metadata.get(WRITE_ERROR_METADATA)
        if stopped is not None:
            error = ": ".join(v for v in (stopped.get("errno"), stopped.get("error")) if v)
            self._problem(f"the recording stopped early at a write error ({error or 'unknown'}); "
                          f"{stopped.get('messages_lost', 'an unknown number of')} message(s) "
                          "of the failed chunk lost, none written after it")
        if self.statistics is not None:
            expected = dict(self.statistics.channel_message_counts)
            got = {cid: self.counts.get(cid, 0) for cid in expected
                   if cid not in self._skipped_channels}
            missing = {cid: n - got[cid] for cid, n in expected.items()
                       if cid in got and got[cid] != n}
            if missing:
                names = ", ".join(f"{self._topic(cid)}: {n}" for cid, n in missing.items())
                self._problem(f"read fewer messages than the summary counts ({names} missing)")

    def _topic(self, channel_id: int) -> str:
        channel = self.channels.get(channel_id)
        return channel.topic if channel else f"channel {channel_id}"

    # -- decoding ---------------------------------------------------------------------
    def decode(self, raw: RawMessage) -> Any:
        """The message as a ROS object: the installed Python class when there is
        one (rclpy deserialisation), else a dynamic object built from the schema."""
        decoder = self._decoders.get(raw.channel.id)
        if decoder is None:
            decoder = self._decoders[raw.channel.id] = self._make_decoder(raw.channel)
        return decoder(raw.data)

    @staticmethod
    def _make_decoder(channel: ChannelInfo) -> Callable[[bytes], Any]:
        cls = import_message_class(channel.schema_name)
        if cls is not None and _installed_layout(channel):
            from rclpy.serialization import deserialize_message
            return lambda data: deserialize_message(data, cls)
        if channel.schema_encoding != "ros2msg" or not channel.schema_text:
            raise RecordingError(f"cannot decode {channel.topic!r}: type "
                                 f"{channel.schema_name!r} is not installed and the schema "
                                 f"({channel.schema_encoding or 'none'}) is not ros2msg")
        from mcap_ros2._dynamic import generate_dynamic
        decoders = generate_dynamic(channel.schema_name, channel.schema_text)
        return decoders[channel.schema_name]

    def installed_data(self, raw: RawMessage) -> bytes:
        """The message's CDR in the installed type's layout: ``raw.data`` itself when
        the recording has it; for an older recording (``same_layout`` false), the
        message decoded from its own schema and serialised as the installed type,
        the fields it lacks at their defaults (what a replay may publish to today's
        nodes)."""
        if _installed_layout(raw.channel):
            return raw.data
        cls = import_message_class(raw.channel.schema_name)
        if cls is None:
            raise RecordingError(f"cannot re-encode {raw.channel.topic!r}: type "
                                 f"{raw.channel.schema_name!r} is not installed")
        from rclpy.serialization import serialize_message
        return serialize_message(_as_installed(self.decode(raw), cls))

    def field_reader(self, channel: ChannelInfo, names: list[str]) -> Callable[[RawMessage], tuple]:
        """A function giving the fields ``names`` (dotted, e.g. ``'header.stamp.sec'``)
        of a message on ``channel`` as a tuple: the fast flat CDR decoder when the
        type allows (:mod:`.cdr`), else :meth:`decode` and attribute look-ups."""
        fast = flat_decoder(channel.schema_name) if _installed_layout(channel) else None
        if fast is not None and all(n in fast.names for n in names):
            idx = [fast.index(n) for n in names]

            def read(raw: RawMessage) -> tuple:
                try:
                    values = fast(raw.data)
                except Unsupported:   # e.g. big-endian data from another middleware
                    return slow(raw)
                return tuple(values[i] for i in idx)
        else:
            read = None

        def slow(raw: RawMessage) -> tuple:
            msg = self.decode(raw)
            out = []
            for name in names:
                value = msg
                for part in name.split("."):
                    value = getattr(value, part)
                out.append(value)
            return tuple(out)

        return read or slow

    # -- summary ----------------------------------------------------------------------
    def topic_counts(self) -> dict[str, int]:
        """Messages read per topic (after a pass)."""
        return {self._topic(cid): n for cid, n in self.counts.items()}

    def channels_of_type(self, type_name: str) -> list[ChannelInfo]:
        """Channels whose schema is ``type_name`` (``pkg/msg/Type``), in id order."""
        return [c for _, c in sorted(self.channels.items()) if c.schema_name == type_name]
