"""Score recordings offline: RMS force-tracking error per run.

    score run.mcap                       # RMS of each run in the file
    score recordings/ --json scores.json # every run below the folder, + a JSON list

A run is one actuator namespace of a file (``/state`` + ``/reference``, or
``/knee/state`` + ``/knee/reference``). Reference k and state k are paired by
``seq``, not by arrival time, so the score is the one the in-process benchmark
computes (``sea_control.scoring.rms_tracking_error`` of tau_ref - K theta_d) and a
lockstep run's recording scores exactly like the in-process simulation.
States flagged ``valid = false`` are left out; a resent sample counts once.
The run's mode is what its commands say ran (``MotorTorqueCommand.mode``); a run
that switched at run time is labelled ``first+second`` and ``modes`` counts the
samples of each (no commands recorded: the recorder's ``mode``).

A damaged file is scored from what it still holds, with a warning. Robot-side:
no simulator needed. The Table III view of a folder (beside the paper's, with
plots) is the simulator package's ``score_table`` module (``make demo`` uses it).
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sea_control.recording.reader import Recording, RecordingError
from sea_control.scoring import RunResult, rms_tracking_error

__all__ = ["RunScore", "score_recording", "score_paths", "print_scores", "score_record",
           "main"]

STATE_T = "sea_msgs/msg/ActuatorState"
REFERENCE_T = "sea_msgs/msg/ForceReference"
COMMAND_T = "sea_msgs/msg/MotorTorqueCommand"
ESTIMATE_T = "sea_msgs/msg/DisturbanceEstimate"
_TYPES = (STATE_T, REFERENCE_T, COMMAND_T, ESTIMATE_T)
_SOLVER_FALLBACK = 2   # sea_msgs/MotorTorqueCommand.SOLVER_FALLBACK


@dataclass
class RunScore:
    """The score of one run (one namespace of one recording)."""
    path: Path
    namespace: str            # '' for the root namespace
    scenario: str
    mode: str
    rms_nm: float             # RMS tracking error [N m]; NaN if nothing matched
    matched: int              # samples with both a valid state and a reference
    states: int               # distinct state seqs read
    references: int           # distinct reference seqs read
    invalid_states: int
    duplicates: int           # resent messages ignored
    fallbacks: int            # commands with SOLVER_FALLBACK
    complete: bool            # the file was read to its footer without problems
    problems: list = field(default_factory=list)
    result: RunResult | None = None   # the matched samples as a run
    parameters: str = ""      # sea_run.parameters (YAML text), '' if absent
    # the modes that ran (MotorTorqueCommand.mode of the matched samples), in the order
    # they first ran -> their samples; more than one: the run switched
    modes: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        ns = f" {self.namespace}" if self.namespace else ""
        return f"{self.path.name}{ns}"


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0] if "/" in topic else ""


# The fields each type contributes, read with the fast flat decoder (recording.cdr).
_FIELDS = {
    STATE_T: ("seq", "spring_torque", "valid", "header.stamp.sec", "header.stamp.nanosec"),
    REFERENCE_T: ("seq", "spring_torque"),
    COMMAND_T: ("seq", "motor_torque", "controller_output", "mode", "saturated",
                "solver_status"),
    ESTIMATE_T: ("seq", "disturbance_torque", "valid"),
}


def _collect(rec: Recording) -> dict:
    """namespace -> type -> seq -> field tuple (``_FIELDS`` order, seq first) of the
    first message with that seq; resent ones are counted under 'duplicates'."""
    runs: dict = collections.defaultdict(lambda: {t: {} for t in _TYPES} | {"duplicates": 0})
    readers: dict[int, tuple] = {}
    for raw in rec.messages():
        cid = raw.channel.id
        if cid not in readers:
            kind = raw.channel.schema_name
            readers[cid] = (kind, rec.field_reader(raw.channel, list(_FIELDS[kind]))
                            if kind in _FIELDS else None)
        kind, read = readers[cid]
        if read is None:
            continue
        values = read(raw)
        table = runs[_namespace(raw.topic)]
        if values[0] in table[kind]:
            table["duplicates"] += 1   # a resend (lockstep recovery): the first one counts
        else:
            table[kind][values[0]] = values
    return runs


def _modes_ran(seqs: list[int], commands: dict) -> dict[str, int]:
    """mode -> matched samples its command answered, in the order the modes first ran."""
    out: dict[str, int] = {}
    for k in seqs:
        c = commands.get(k)
        if c is not None:
            out[c[3]] = out.get(c[3], 0) + 1
    return out


def _run_result(scenario: str, mode: str, seqs: list[int], tables) -> RunResult:
    """The RunResult of the matched samples (what the Table III plots take)."""
    states, refs = tables[STATE_T], tables[REFERENCE_T]
    cmds, ests = tables[COMMAND_T], tables[ESTIMATE_T]
    nan = math.nan

    def column(get):
        return np.array([get(k) for k in seqs], dtype=float)

    return RunResult(
        scenario, mode,
        time_s=column(lambda k: states[k][3] + states[k][4] * 1e-9),
        reference_torque=column(lambda k: refs[k][1]),
        spring_torque=column(lambda k: states[k][1]),
        motor_torque=column(lambda k: cmds[k][1] if k in cmds else nan),
        controller_output=column(lambda k: cmds[k][2] if k in cmds else nan),
        disturbance_estimate=column(lambda k: ests[k][1] if k in ests and ests[k][2] else nan),
        fallbacks=sum(1 for c in cmds.values() if c[5] == _SOLVER_FALLBACK),
        saturated_steps=sum(1 for c in cmds.values() if c[4]))


def score_recording(path, warn: bool = True) -> list[RunScore]:
    """Score every run in the recording ``path``.

    Raises
    ------
    RecordingError
        If the file is not MCAP, or holds no ActuatorState and ForceReference
        channels (nothing to score); the message says which.
    """
    rec = Recording(path, warn=warn)
    runs = _collect(rec)
    meta = rec.metadata.get("sea_run", {})
    scores = []
    for ns, tables in sorted(runs.items()):
        states, refs = tables[STATE_T], tables[REFERENCE_T]
        if not states or not refs:
            continue
        valid = {k for k, s in states.items() if s[2]}
        seqs = sorted(valid & set(refs))
        modes = _modes_ran(seqs, tables[COMMAND_T])
        # what ran, not what the recorder was told at the start
        mode = "+".join(modes) if modes else (meta.get("mode") or "unknown")
        scenario = meta.get("scenario") or "unknown"
        result = _run_result(scenario, mode, seqs, tables)
        rms = rms_tracking_error(result.reference_torque, result.spring_torque) if seqs \
            else math.nan
        scores.append(RunScore(
            Path(path), ns, scenario, mode, rms, len(seqs), len(states), len(refs),
            len(states) - len(valid), tables["duplicates"], result.fallbacks,
            rec.complete and not rec.problems, list(rec.problems), result,
            meta.get("parameters", ""), modes))
    if not scores:
        found = ", ".join(sorted({c.schema_name or "(no schema)" for c in rec.channels.values()}))
        problems = f"; problems: {' | '.join(rec.problems)}" if rec.problems else ""
        raise RecordingError(f"{path}: nothing to score: no namespace has both {STATE_T} and "
                             f"{REFERENCE_T} messages (types found: {found or 'none'}){problems}")
    return scores


def score_paths(paths, warn: bool = False) -> tuple[list[RunScore], list[str]]:
    """Score files and folders (``*.mcap`` below them, sorted). Returns the scores
    and the errors of the files that could not be scored at all."""
    files: list[Path] = []
    for p in map(Path, paths):
        files.extend(sorted(p.rglob("*.mcap")) if p.is_dir() else [p])
    scores, errors = [], []
    for f in files:
        try:
            scores.extend(score_recording(f, warn=warn))
        except RecordingError as err:
            errors.append(str(err))
    return scores, errors


def score_record(s: RunScore) -> dict:
    """One run's score as a JSON-able dict."""
    return {"file": str(s.path), "namespace": s.namespace, "scenario": s.scenario,
            "mode": s.mode, "modes": s.modes,
            "rms_nm": None if math.isnan(s.rms_nm) else round(s.rms_nm, 9),
            "matched": s.matched, "complete": s.complete, "problems": s.problems}


def print_scores(scores: list[RunScore], errors: list[str]) -> int:
    """The errors and warnings (stderr) and one line per run (stdout); 2 if nothing
    was scored, else 0."""
    for err in errors:
        print(f"error: {err}", file=sys.stderr)
    for problem in dict.fromkeys(p for s in scores for p in s.problems):
        print(f"warning: {problem}", file=sys.stderr)
    if not scores:
        print("error: nothing scored", file=sys.stderr)
        return 2
    for s in scores:
        flag = "" if s.complete else "  (incomplete file: scored from what it holds)"
        switched = "" if len(s.modes) < 2 else " (switched: " + ", ".join(
            f"{m} {n}" for m, n in s.modes.items()) + " samples)"
        print(f"{s.label}: scenario {s.scenario} mode {s.mode}{switched}: RMS {s.rms_nm:.6f} "
              f"N m over {s.matched} samples{flag}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="MCAP files and/or folders of them")
    ap.add_argument("--json", type=Path, default=None,
                    help="also write the runs' scores here as a JSON list")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scores, errors = score_paths(args.paths)
    wall = time.perf_counter() - t0
    rc = print_scores(scores, errors)
    if rc:
        return rc
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([score_record(s) for s in scores], indent=2))
        print(f"wrote {args.json}")
    print(f"{len(scores)} run(s) scored in {wall:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
