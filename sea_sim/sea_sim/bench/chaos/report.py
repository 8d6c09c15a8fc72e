"""The results: the fault table as text and Markdown, and results/chaos.json (floats
that could not be measured written as null).

chaos.json::

    {"faults": {"<fault>/<mode>" | "can/<fault>/<mode>": {
        "passed", "max_force_error_nm", "baseline_max_force_error_nm",
        "baseline_worst_on_time_share", "zero_torque_ms", "recovered_s",
        "diagnostics_levels", "orphans", "detail"}},
     "machine_on_time_ratio": .., "rt": .., "host": {"add_loop_s", "load_average_1min"}}

Plant-path keys are ``"<fault>/<mode>"`` (e.g. ``"dob_stall_1s/mpc_dob"``), CAN-path
keys ``"can/<fault>/<mode>"``. ``diagnostics_levels`` lists every change of a
node's level seen on /diagnostics during the run, as ``[node, level, message, t_s]``
with ``t_s`` relative to the injection.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

__all__ = ["HEADER", "result_key", "split_key", "markdown_table", "text_table",
           "finite_or_none", "write_json", "bench_error_entry"]


def result_key(path: str, fault: str, mode: str) -> str:
    """The chaos.json key: ``fault/mode`` on the plant path, ``can/fault/mode`` on CAN."""
    return f"{fault}/{mode}" if path == "plant" else f"{path}/{fault}/{mode}"


def split_key(key: str) -> tuple[str, str, str]:
    """(path, fault, mode) of a chaos.json key."""
    parts = key.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    fault, _, mode = key.partition("/")
    return "plant", fault, mode


def _num(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _short_detail(detail: str) -> str:
    """The reasons of a detail string and its run's on-time share, without the rest
    of the bracketed context (domain, baseline note, plant faults)."""
    reasons, _, extras = (detail or "").partition(" [")
    fresh = re.search(r"(?:^|; )(fresh \d\.\d+)", extras)
    masked = "masked" in extras
    parts = [reasons] + ([fresh.group(1)] if fresh else []) + (["level masked"] if masked
                                                               else [])
    return "; ".join(parts)


def _rows(doc: dict, short: bool = False):
    for key, e in doc.get("faults", {}).items():
        path, fault, mode = split_key(key)
        if path != "plant":
            fault = f"{path}/{fault}"
        # the non-OK levels around and after the injection, first time of each (s)
        seen, shown = [], set()
        for node, lvl, _m, t in e.get("diagnostics_levels", []):
            tag = f"{node.lstrip('/')}:{lvl}"
            if lvl != "OK" and t is not None and t >= -1.0 and tag not in shown:
                shown.add(tag)
                seen.append(f"{tag}@{t:+.1f}")
        yield [fault, mode, "PASS" if e.get("passed") else "FAIL",
               _num(e.get("max_force_error_nm"), "{:.2f}"),
               _num(e.get("baseline_max_force_error_nm"), "{:.2f}"),
               _num(e.get("zero_torque_ms"), "{:.1f}"), _num(e.get("recovered_s"), "{:.3f}"),
               ", ".join(seen) or "-", str(e.get("orphans", "-")),
               _short_detail(e.get("detail", "")) if short else e.get("detail", "")]


HEADER = ["fault", "mode", "result", "max err N m", "baseline N m", "zero ms",
          "recovered s", "level changes (s from fault)", "orphans", "detail"]


def markdown_table(doc: dict) -> str:
    """The fault table of a chaos.json document, as Markdown."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for row in _rows(doc, short=True):
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in row) + " |")
    passed = sum(1 for e in doc.get("faults", {}).values() if e.get("passed"))
    lines.append("")
    lines.append(f"{passed} of {len(doc.get('faults', {}))} passed; machine on-time ratio "
                 f"{_num(doc.get('machine_on_time_ratio'), '{:.4f}')}.")
    return "\n".join(lines)


def text_table(doc: dict, detail_width: int = 70) -> str:
    rows = [HEADER] + [r[:-1] + [r[-1][:detail_width]] for r in _rows(doc, short=True)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def finite_or_none(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.generic):
        return finite_or_none(obj.item())
    return obj


def write_json(doc: dict, path: Path) -> dict:
    """Write ``doc`` with non-finite floats as null; returns what was written."""
    doc = finite_or_none(doc)
    path.write_text(json.dumps(doc, indent=2))
    return doc


def bench_error_entry(err: BaseException, baseline: float,
                      baseline_worst_share: float | None = None) -> dict:
    """The entry of a case the bench itself failed on (a bug fails one case only)."""
    return {"passed": False, "max_force_error_nm": None,
            "baseline_max_force_error_nm": baseline,
            "baseline_worst_on_time_share": baseline_worst_share,
            "zero_torque_ms": None,
            "recovered_s": None, "diagnostics_levels": [], "orphans": 0,
            "detail": f"bench error: {type(err).__name__}: {err}"}
