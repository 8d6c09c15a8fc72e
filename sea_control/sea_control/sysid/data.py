"""An identification record from an MCAP recording: applied torque and measured outputs.

Only the ActuatorState messages are needed: state k carries theta_d[k] and the
velocities at sample k, and the motor torque applied over [k-1, k) (what the
plant or the drive actually applied, after its limits). So the torque held over
[k, k+1) is state k+1's ``applied_motor_torque``; the last state gives only a
torque. The record used is the longest run of consecutive valid samples; the
model starts it from rest, so a recording should begin before the excitation.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sea_control.recording.reader import Recording, RecordingError

__all__ = ["IdRecord", "load_record", "STATE_TYPE"]

STATE_TYPE = "sea_msgs/msg/ActuatorState"
_FIELDS = ("seq", "valid", "applied_motor_torque", "deflection", "motor_velocity",
           "link_velocity")


@dataclass
class IdRecord:
    """torque_nm[k]: held over [k, k+1); outputs[name][k]: sample k (SI units)."""
    torque_nm: np.ndarray
    outputs: dict
    first_seq: int
    states: int           # ActuatorState messages on the channel
    skipped: int          # states outside the longest valid run
    topic: str
    metadata: dict        # the recording's sea_run record ({} if none)


def load_record(path: Path | str, topic: str | None = None) -> IdRecord:
    """Read the states of ``path`` (the one ActuatorState topic, or ``topic``).

    Raises
    ------
    RecordingError
        Not MCAP, no (or more than one, without ``topic``) ActuatorState topic, or
        fewer than two consecutive valid states.
    """
    rec = Recording(path, warn=False)
    channels = {}
    rows: dict[int, dict[int, tuple]] = {}
    for raw in rec.messages():
        ch = raw.channel
        if ch.schema_name != STATE_TYPE or (topic is not None and ch.topic != topic):
            continue
        if ch.id not in channels:
            channels[ch.id] = (ch.topic, rec.field_reader(ch, list(_FIELDS)))
        values = channels[ch.id][1](raw)
        rows.setdefault(ch.id, {}).setdefault(int(values[0]), values)   # first copy of a seq
    topics = sorted({t for t, _ in channels.values()})
    if not topics:
        want = f"topic {topic!r} of type {STATE_TYPE}" if topic else f"{STATE_TYPE} messages"
        raise RecordingError(f"{path}: no {want}")
    if len(topics) > 1:
        raise RecordingError(f"{path}: several {STATE_TYPE} topics ({', '.join(topics)}); "
                             "pick one with --topic")
    table = {}
    for cid in rows:
        table.update(rows[cid])
    seqs = sorted(table)
    # longest run of consecutive valid seqs
    best, start = (0, 0), None
    for i, k in enumerate(seqs):
        ok = bool(table[k][1])
        if ok and (start is None or k != seqs[i - 1] + 1 or not table[seqs[i - 1]][1]):
            start = i
        if not ok:
            start = None
        if start is not None and i - start + 1 > best[1] - best[0]:
            best = (start, i + 1)
    run = seqs[best[0]:best[1]]
    if len(run) < 2:
        raise RecordingError(f"{path}: fewer than two consecutive valid states on {topics[0]}")
    arr = np.array([table[k] for k in run], dtype=float)
    outputs = {name: arr[:-1, _FIELDS.index(name)] for name in
               ("deflection", "motor_velocity", "link_velocity")}
    return IdRecord(torque_nm=arr[1:, _FIELDS.index("applied_motor_torque")], outputs=outputs,
                    first_seq=run[0], states=len(seqs), skipped=len(seqs) - len(run),
                    topic=topics[0], metadata=dict(rec.metadata.get("sea_run", {})))
