"""Score recordings offline: RMS force-tracking error per run, Table III per folder.

    score run.mcap                       # RMS of each run in the file
    score recordings/ --out results/recorded   # Table III beside the paper's + plots

A run is one actuator namespace of a file (``/state`` + ``/reference``, or
``/knee/state`` + ``/knee/reference``). Reference k and state k are paired by
``seq``, not by arrival time, so the score is the one the in-process benchmark
computes (``sea_control.scoring.rms_tracking_error`` of tau_ref - K theta_d) and a
lockstep run's recording scores exactly like ``sea_sim.inprocess.simulate``.
States flagged ``valid = false`` are left out; a resent sample counts once.

A damaged file is scored from what it still holds, with a warning. The folder
output has the shape and text format of ``sea_sim.table3``: ``table3.json``
(``{"rows", "paper", "config", ...}``) and ``fig_scenario_<name>.png``.
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sea_control.recording.reader import Recording, RecordingError

__all__ = ["RunScore", "score_recording", "score_paths", "table_document", "main"]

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
    result: object = None     # sea_sim.inprocess.RunResult built from the recording
    parameters: str = ""      # sea_run.parameters (YAML text), '' if absent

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


def _run_result(scenario: str, mode: str, seqs: list[int], tables) -> object:
    """A sea_sim RunResult of the matched samples (so table3's plots take it)."""
    from sea_sim.inprocess import RunResult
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
    from sea_control.scoring import rms_tracking_error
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
        modes = collections.Counter(c[3] for c in tables[COMMAND_T].values())
        mode = meta.get("mode") or (modes.most_common(1)[0][0] if modes else "unknown")
        scenario = meta.get("scenario") or "unknown"
        result = _run_result(scenario, mode, seqs, tables)
        rms = rms_tracking_error(result.reference_torque, result.spring_torque) if seqs \
            else math.nan
        scores.append(RunScore(
            Path(path), ns, scenario, mode, rms, len(seqs), len(states), len(refs),
            len(states) - len(valid), tables["duplicates"], result.fallbacks,
            rec.complete and not rec.problems, list(rec.problems), result,
            meta.get("parameters", "")))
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


def _row_key(name: str):
    try:
        return (0, tuple(int(x) for x in name.split(".")), name)
    except ValueError:
        return (1, (), name)


def _mode_order(modes) -> list[str]:
    from sea_control.force_controller import MODES, PAPER_MODES
    known = [m for m in PAPER_MODES if m in modes] + \
        [m for m in MODES if m in modes and m not in PAPER_MODES]
    return known + sorted(m for m in modes if m not in known)


def _config_dict(parameters: str, source: str) -> dict:
    from sea_control.params import ConfigError
    from sea_control.recording.run_info import config_from_metadata
    try:
        cfg = config_from_metadata({"parameters": parameters}, source)
    except ConfigError as err:
        return {"error": str(err)}
    return {"mpc": dataclasses.asdict(cfg.mpc), "dob": dataclasses.asdict(cfg.dob),
            "ff_pid": dataclasses.asdict(cfg.ff_pid), "plant": dataclasses.asdict(cfg.plant),
            "sample_time_s": cfg.sample_time_s, "overrides": []}


def table_document(scores: list[RunScore], wall_s: float = 0.0) -> tuple[dict, list[str]]:
    """The table3.json document of ``scores`` and the notes on it (duplicates,
    differing parameters). ``rows[scenario][mode]`` is rounded like table3's."""
    from sea_sim.table3 import paper_table
    rows: dict[str, dict] = {}
    notes = []
    for s in sorted(scores, key=lambda s: (_row_key(s.scenario), s.label)):
        if math.isnan(s.rms_nm):
            continue
        row = rows.setdefault(s.scenario, {})
        if s.mode in row:
            notes.append(f"scenario {s.scenario} mode {s.mode} recorded more than once; "
                         f"{s.label} is the one in the table")
        row[s.mode] = round(s.rms_nm, 6)
    params = [s.parameters for s in scores if s.parameters]
    config = _config_dict(params[0], scores[0].label) if params else {}
    if len(set(params)) > 1:
        notes.append("the recordings were made with different parameters; 'config' is the "
                     "first one's, 'recordings' lists each")
    doc = {"rows": {k: rows[k] for k in sorted(rows, key=_row_key)},
           "paper": paper_table(), "config": config,
           "wall_s": round(wall_s, 3), "mpc_fallbacks": sum(s.fallbacks for s in scores),
           "recordings": [{"file": str(s.path), "namespace": s.namespace,
                           "scenario": s.scenario, "mode": s.mode,
                           "rms_nm": None if math.isnan(s.rms_nm) else round(s.rms_nm, 9),
                           "matched": s.matched, "complete": s.complete,
                           "problems": s.problems} for s in scores]}
    return doc, notes


def format_scores(doc: dict) -> str:
    """Table III text as ``sea_sim.table3`` prints it; a cell not recorded shows '-'."""
    from sea_sim.table3 import format_table
    modes = _mode_order({m for row in doc["rows"].values() for m in row})
    return format_table(doc["rows"], doc["paper"], modes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="MCAP files and/or folders of them")
    ap.add_argument("--out", default=None,
                    help="write table3.json and plots here (default for a folder: "
                         "results/recorded; a single file writes nothing unless given)")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scores, errors = score_paths(args.paths)
    wall = time.perf_counter() - t0
    for err in errors:
        print(f"error: {err}", file=sys.stderr)
    for problem in dict.fromkeys(p for s in scores for p in s.problems):
        print(f"warning: {problem}", file=sys.stderr)
    if not scores:
        print("error: nothing scored", file=sys.stderr)
        return 2
    for s in scores:
        flag = "" if s.complete else "  (incomplete file: scored from what it holds)"
        print(f"{s.label}: scenario {s.scenario} mode {s.mode}: RMS {s.rms_nm:.6f} N m over "
              f"{s.matched} samples{flag}")
    folder = any(Path(p).is_dir() for p in args.paths) or len(scores) > 1
    out = Path(args.out) if args.out else (Path("results/recorded") if folder else None)
    if out is None:
        return 0
    doc, notes = table_document(scores, wall)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table3.json").write_text(json.dumps(doc, indent=2))
    print()
    print(format_scores(doc))
    for note in notes:
        print(f"note: {note}")
    print(f"\n{len(scores)} run(s) scored in {wall:.2f} s; wrote {out / 'table3.json'}")
    if not args.no_plots:
        from sea_sim.table3 import plot_runs
        paths = plot_runs([s.result for s in scores], out)
        print(f"plots: {', '.join(str(p) for p in paths) or 'none (no paper-mode runs)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
