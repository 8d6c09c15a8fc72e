"""Table III of recorded runs: a folder of recordings beside the paper's numbers.

    python -m sea_sim.paper.score_table recordings/ --out results/recorded   # + plots
    score_table run.mcap --out results/one                             # a single file

Each run is scored by ``sea_control.recording.score`` (the robot-side scorer: RMS
per run, no simulator); this adds the experiment's view, in the shape and text
format of ``sea_sim.paper.table3``: ``table3.json`` (``{"rows", "paper", "config",
...}``), the Table III text and ``fig_scenario_<name>.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from sea_control.force_controller import MODES, PAPER_MODES
from sea_control.params import ConfigError
from sea_control.recording.run_info import config_from_metadata
from sea_control.recording.score import RunScore, print_scores, score_paths, score_record
from sea_sim.paper.table3 import format_table, paper_table, plot_runs

__all__ = ["table_document", "format_scores", "main"]


def _row_key(name: str):
    try:
        return (0, tuple(int(x) for x in name.split(".")), name)
    except ValueError:
        return (1, (), name)


def _mode_order(modes) -> list[str]:
    known = [m for m in PAPER_MODES if m in modes] + \
        [m for m in MODES if m in modes and m not in PAPER_MODES]
    return known + sorted(m for m in modes if m not in known)


def _config_dict(parameters: str, source: str) -> dict:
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
           "recordings": [score_record(s) for s in scores]}
    return doc, notes


def format_scores(doc: dict) -> str:
    """Table III text as ``sea_sim.paper.table3`` prints it; a cell not recorded shows '-'."""
    modes = _mode_order({m for row in doc["rows"].values() for m in row})
    return format_table(doc["rows"], doc["paper"], modes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="MCAP files and/or folders of them")
    ap.add_argument("--out", default="results/recorded",
                    help="write table3.json and plots here (default: %(default)s)")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scores, errors = score_paths(args.paths)
    wall = time.perf_counter() - t0
    rc = print_scores(scores, errors)
    if rc:
        return rc
    out = Path(args.out)
    doc, notes = table_document(scores, wall)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table3.json").write_text(json.dumps(doc, indent=2))
    print()
    print(format_scores(doc))
    for note in notes:
        print(f"note: {note}")
    print(f"\n{len(scores)} run(s) scored in {wall:.2f} s; wrote {out / 'table3.json'}")
    if not args.no_plots:
        paths = plot_runs([s.result for s in scores], out)
        print(f"plots: {', '.join(str(p) for p in paths) or 'none (no paper-mode runs)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
