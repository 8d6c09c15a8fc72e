"""The recordings' pass rules. recorder_disk_full: the recorder said so, and left a
file the project's reader takes (what ``sea_control.recording.writer`` promises on a
write error); deflection_offset: nothing lost, every state of the run in the file.
Reads the recorder's exit status, its log and its file; no ROS graph."""
from __future__ import annotations

import re
from pathlib import Path

__all__ = ["disk_full_findings", "states_recorded_findings"]

_FAILED = re.compile(r"\[ERROR\].*: write failed, (E[A-Z0-9]+)")
_COUNTS = re.compile(r"\[ERROR\].*recording stopped at a write error.*; (\d+) message\(s\) "
                     r"lost with the failed chunk, (\d+) dropped after it")


def disk_full_findings(returncode: int | None, log_text: str,
                       path: Path) -> tuple[list[str], list[str]]:
    """(reasons to fail, context) of a run whose recorder's disk filled.

    It passes when the recorder exited EXIT_WRITE_FAILED, its log has the write
    error's ERROR line and its closing counts, and ``path`` reads with state
    messages and either a footer (the writer's ending) or cut at a record boundary
    (no room even for that), nothing else wrong with it.
    """
    from sea_control.nodes.recorder_node import EXIT_WRITE_FAILED
    from sea_control.recording.reader import Recording, RecordingError
    notes, info = [], []
    if returncode != EXIT_WRITE_FAILED:
        notes.append(f"recorder exit {returncode}, not {EXIT_WRITE_FAILED} (stopped by a "
                     "write error)")
    failed, counts = _FAILED.search(log_text), _COUNTS.search(log_text)
    if failed is None:
        notes.append("the recorder logged no write error")
    if counts is None:
        notes.append("the recorder logged no lost/dropped counts")
    else:
        info.append(f"recorder {failed.group(1) if failed else '?'}: {counts.group(1)} lost "
                    f"with the failed chunk, {counts.group(2)} dropped after it")
    try:
        rec = Recording(path, warn=False)
        states = [m for m in rec.messages() if m.topic.rsplit("/", 1)[-1] == "state"]
    except RecordingError as err:
        notes.append(f"recording unreadable: {err}")
        return notes, info
    cut = [p for p in rec.problems if "at a record boundary" in p]
    other = [p for p in rec.problems if p not in cut and "stopped early at a write error" not in p]
    ending = "a footer" if rec.complete else "cut at a record boundary" if cut else None
    if ending is None or other:
        notes.append("recording damaged: " + " | ".join(other or rec.problems)[:300])
    if not states:
        notes.append("the recording holds no state")
    else:
        info.append(f"recording: {sum(rec.topic_counts().values())} messages, states up to "
                    f"seq {rec.decode(states[-1]).seq}, ending {ending}")
    return notes, info


def states_recorded_findings(path: Path, samples: int | None) -> tuple[list[str], list[str]]:
    """(reasons to fail, context) of a recording that must hold every state of a run
    of ``samples`` states (seq 0 .. samples - 1; None: the plant's summary is missing)
    and end in a footer."""
    from sea_control.recording.reader import Recording, RecordingError
    if samples is None:
        return ["no plant summary: the states recorded cannot be counted"], []
    try:
        rec = Recording(path, warn=False)
        seqs = {rec.decode(m).seq for m in rec.messages()
                if m.topic.rsplit("/", 1)[-1] == "state"}
    except (RecordingError, OSError) as err:
        return [f"recording unreadable: {err}"], []
    notes = []
    if not rec.complete or rec.problems:
        notes.append("recording not complete: " + " | ".join(rec.problems)[:300])
    missing = sorted(set(range(int(samples))) - seqs)
    if missing:
        notes.append(f"{len(missing)} of {samples} states missing from the recording "
                     f"(first seq {missing[0]})")
    return notes, [f"recording: {len(seqs & set(range(int(samples))))} of {samples} states"]
