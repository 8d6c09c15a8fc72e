"""Fault-injection bench: the node graph in real time, separate processes, with one
fault injected per run, scored against a no-fault baseline of the same bench run.

    make chaos                                               # every fault x both modes
    python -m sea_sim.chaos --faults dob_kill --modes mpc_dob --duration 5
    python -m sea_sim.chaos --markdown                       # table of results/chaos.json

Writes ``results/chaos.json`` (``--out``)::

    {"faults": {"<fault>/<mode>": {"passed", "max_force_error_nm",
                                   "baseline_max_force_error_nm", "zero_torque_ms",
                                   "recovered_s", "diagnostics_levels", "orphans",
                                   "detail"}},
     "machine_on_time_ratio": ..}

Keys are flat, ``"<fault>/<mode>"`` (e.g. ``"dob_stall_1s/mpc_dob"``). A float that
could not be measured (no trajectory: the run never armed, the plant died) is
written as null. ``diagnostics_levels`` lists every change of a node's level seen on
/diagnostics during the run, as ``[node, level, message, t_s]`` with ``t_s``
relative to the injection. docs/safety.md has the fault table (what each fault is,
what it must cause, which level it deserves) and the numbers of the last full run.

Scoring (``score_fault``, pure, tested in sea_sim/test/test_chaos_scoring.py):

* force: the force error ``reference - spring torque`` (the plant's .npz) must stay
  within the baseline's maximum + 1 N m from the injection on (``track``), after
  the stalled node is resumed + ``SETTLE_S`` (``stall``), over the new plant's run
  (``restart``), before the signal (``bringup``);
* where the controller (or its reference) is gone (``zero``, ``stall``): torque zero
  within ``safety.command_timeout_s`` + one period + an allowance measured in the
  run (the longest gap between the plant's own ticks from the last command to the
  zero tick, beyond one period, from ``publish_monotonic_s``; else the bare loop's
  p99),
  and held; ``zero_torque_ms`` from the last command before the fault (for
  ``reference_kill``: from the kill) to the tick that applied zero;
* ``bounded`` (param_extremes): |spring torque| within ``safety.spring_torque_limit_nm``,
  or beyond it only until the envelope latched zero torque (from the next period on)
  and back within it ``ENVELOPE_SETTLE_S`` later; the controller alive;
* diagnostics: a status of an accepted level from a stack node within 1 s of the
  injection (cpu_contention: the level the run's timing deserves, any time);
* no orphan process 3 s after the run; no non-finite command at the plant
  (``rejected_commands`` of its summary).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sea_control.params import config_dir, field_specs, load_stack_config
from sea_control.processes import stop_processes
from sea_control.scenario import load_scenario_param
from sea_control.topics import (COMMAND, DIAGNOSTICS, DISTURBANCE, REFERENCE, STATE, control_qos,
                                input_qos)
from sea_sim.bench_ros import BareLoop

__all__ = ["FAULTS", "MODES", "Fault", "force_error", "max_abs_error", "zero_torque_ms",
           "zero_torque_event", "envelope_held", "first_level", "level_before",
           "deserved_level", "new_level", "expected_timing_level", "score_fault", "markdown_table",
           "text_table", "level_changes", "main"]

MODES = ("mpc_dob", "ff_pid_dob")
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
FORCE_MARGIN_NM = 1.0      # allowed excess over the baseline's maximum error
DIAG_WINDOW_S = 1.0        # the level must appear this soon after the injection
ORPHAN_WAIT_S = 3.0        # orphans are counted this long after the run
SETTLE_S = 0.5             # stall: force is checked from resume + this on
ZERO_HOLD = 10             # zero torque must hold this many periods to count
ENVELOPE_SETTLE_S = 0.2    # bounded: back inside the envelope this soon after a trip
NYQUIST_SHARE = 0.99       # param_extremes: cut-offs up to this share of Nyquist
RECOVERY_BOUND_S = 0.1     # plant_restart: controller and DOB follow within this
STALL_S = 1.0
INJECT_RATE_HZ = 50.0      # NaN injections per second, for INJECT_S
INJECT_S = 1.0
BASELINE_FRESH = 0.9       # a baseline with fewer on-time commands is run again, once
BRINGUP_EXIT_S = 15.0      # bringup must have exited this soon after SIGINT/SIGTERM


@dataclass(frozen=True)
class Fault:
    """One fault: how it is scored (``kind``) and which diagnostics levels are right.

    kind: track (tracking must hold), zero (torque must go to zero and stay),
    stall (zero while stalled, tracking again after), restart (the new plant's run
    must track; followers within RECOVERY_BOUND_S), bringup (bring-up stops cleanly),
    bounded (force within the envelope). ``levels``: accepted levels of a status
    within DIAG_WINDOW_S; empty: no level required, but no ERROR allowed unless
    ``error_ok``; None: the level the run's timing deserves (cpu_contention).
    """
    name: str
    kind: str
    levels: frozenset | None
    why: str
    error_ok: bool = False
    recorder: bool = False
    extra_s: float = 0.0   # the run is this much longer (the fault needs time to start)


WARN, ERROR = 1, 2
FAULTS = {f.name: f for f in [
    Fault("controller_kill", "zero", frozenset({ERROR}),
          "SIGKILL the controller: the plant's watchdog applies zero torque (ERROR)"),
    Fault("controller_stall_1s", "stall", frozenset({ERROR}),
          "SIGSTOP the controller for 1 s: zero torque while stalled (ERROR), tracking after"),
    Fault("dob_kill", "track", frozenset({WARN}),
          "SIGKILL the DOB: the controller's standby observer stands in (WARN)"),
    Fault("dob_stall_1s", "track", frozenset({WARN}),
          "SIGSTOP the DOB for 1 s: the standby observer while stale (WARN), DOB restarts after"),
    Fault("reference_kill", "zero", frozenset({WARN, ERROR}),
          "SIGKILL the reference: no goal, the controller commands zero torque; WARN "
          "(the controller handles it) or ERROR (the actuator cannot do its task)"),
    Fault("plant_restart", "restart", frozenset({WARN, ERROR}),
          "SIGKILL the plant, start a new one (new run_id): controller and DOB follow it "
          "within 0.1 s; the lost state is reported (WARN or ERROR)"),
    Fault("duplicate_controller", "track", frozenset({ERROR}),
          "a second controller (-r __node:=controller2): the plant keeps following the "
          "one it armed with; a second writer of command is an intrusion on who drives "
          "the motor (ERROR)", extra_s=3.0),
    Fault("nan_reference", "track", frozenset({WARN}),
          "NaN references (50 Hz for 1 s, run_id copied): rejected, counted (WARN)"),
    Fault("nan_state", "track", frozenset({WARN}),
          "NaN states (50 Hz for 1 s, next seq, run_id copied): rejected, counted (WARN)"),
    Fault("bringup_sigint", "bringup", frozenset(),
          "SIGINT to bringup: every node stops, none left"),
    Fault("bringup_sigterm", "bringup", frozenset(),
          "SIGTERM to bringup: every node stops, none left"),
    Fault("recorder_kill", "track", frozenset(),
          "SIGKILL the recorder: control unaffected (no level required, no ERROR)",
          recorder=True),
    Fault("param_extremes", "bounded", frozenset(),
          "in-range extreme gains/weights via SetParameters on /controller: the controller "
          "survives, |spring torque| within the envelope (any level)", error_ok=True),
    Fault("cpu_contention", "track", None,
          "two busy processes for the whole run: tracking holds; the level the timing "
          "deserves (ERROR below min_fresh_share, WARN above degraded_late_share)"),
]}


# -- pure scoring ---------------------------------------------------------------------
def force_error(reference_nm, spring_nm) -> np.ndarray:
    """reference - spring torque [N m], per sample."""
    return np.asarray(reference_nm, float) - np.asarray(spring_nm, float)


def max_abs_error(err, start: int = 0, stop: int | None = None) -> float:
    """max |err[start:stop]|; nan if no sample is finite; inf if a sample before the
    last finite one is not finite (a NaN torque is not bounded). Trailing non-finite
    samples are the unfilled end of a run that was stopped early, and are ignored."""
    seg = np.asarray(err, float)[max(int(start), 0):stop]
    finite = np.flatnonzero(np.isfinite(seg))
    if finite.size == 0:
        return math.nan
    seg = seg[:finite[-1] + 1]  # a run stopped early leaves its tail unfilled (nan)
    if not np.all(np.isfinite(seg)):
        return math.inf
    return float(np.max(np.abs(seg)))


def zero_torque_event(motor_torque, received, latency_s, k_from: int, dt: float,
                      publish_s=None, t_ref_s: float | None = None, hold: int = ZERO_HOLD,
                      k_until: int | None = None):
    """When the torque went to zero: ``(ms, tick_delay_ms)`` or None if it never did.

    ``ms``: from the last command before it (its arrival; or from ``t_ref_s``,
    monotonic, when given) to the tick that applied zero. Zero counts from the first
    period k >= ``k_from`` whose applied torque is exactly 0 and stays 0 for ``hold``
    periods (or up to ``k_until`` / the end); the tick that applied it published
    state k+1. Times are ``publish_s`` (monotonic time of each state publish) when
    known, else k*dt (only differences are used). ``tick_delay_ms``: the longest gap
    between two of the plant's ticks over that interval, beyond one period (0 without
    ``publish_s``): the watchdog acts at the first tick past its timeout, so that is
    how late the enforcing loop itself could make it.
    """
    u = np.asarray(motor_torque, float)
    n = u.size
    end = n if k_until is None else min(int(k_until), n)
    k_zero = None
    for k in range(max(int(k_from), 0), end):
        if u[k] == 0.0:
            span = u[k:min(k + hold, end)]
            if span.size and np.all(span == 0.0):
                k_zero = k
                break
    if k_zero is None:
        return None
    measured = publish_s is not None
    pub = np.asarray(publish_s, float) if measured else np.arange(n + 1) * dt
    t_zero = pub[k_zero + 1] if k_zero + 1 < pub.size and np.isfinite(pub[k_zero + 1]) \
        else pub[k_zero] + dt
    k_zero_tick = k_zero + 1 if k_zero + 1 < pub.size else k_zero
    if t_ref_s is None:  # the latest arrival, before the zero tick, of a command for a
        # period before k_zero (a resumed controller's answers to old states come later)
        rec = np.flatnonzero(np.asarray(received, bool)[:k_zero])
        lat = np.asarray(latency_s, float)[rec]
        arrival = pub[rec] + np.where(np.isfinite(lat), lat, 0.0)
        arrival = arrival[arrival <= t_zero]
        if arrival.size == 0:
            return None
        t_ref_s = float(np.max(arrival))
    delay = 0.0
    if measured:  # the longest gap between the plant's ticks from t_ref to the zero tick
        i0 = int(np.searchsorted(np.where(np.isfinite(pub), pub, np.inf), t_ref_s))
        seg = pub[max(i0 - 1, 0):k_zero_tick + 1]
        gaps = np.diff(seg[np.isfinite(seg)])
        if gaps.size:
            delay = max(float(gaps.max()) - dt, 0.0)
    return float((t_zero - t_ref_s) * 1e3), float(delay * 1e3)


def zero_torque_ms(*args, **kwargs):
    """``zero_torque_event``'s time [ms] alone (None if the torque never went to zero)."""
    ev = zero_torque_event(*args, **kwargs)
    return None if ev is None else ev[0]


def envelope_held(spring_nm, motor_torque, k_from: int, dt: float, limit_nm: float,
                  settle_s: float = ENVELOPE_SETTLE_S) -> str | None:
    """None if the force stayed bounded from ``k_from`` on: |spring torque| within
    ``limit_nm``, or, once beyond it, zero torque from the next period on (latched,
    to the end) and |spring torque| back within the limit ``settle_s`` later and
    staying there. Otherwise the reason."""
    spring = np.abs(np.asarray(spring_nm, float))
    u = np.asarray(motor_torque, float)
    end = int(np.flatnonzero(np.isfinite(spring))[-1]) + 1 if np.isfinite(spring).any() else 0
    seg = spring[k_from:end]
    if seg.size and not np.all(np.isfinite(seg)):
        return "non-finite spring torque"
    out = np.flatnonzero(seg > limit_nm)
    if out.size == 0:
        return None
    k_out = k_from + int(out[0])
    peak = float(seg.max())
    held = u[k_out + 1:end]
    held = held[np.isfinite(held)]
    if held.size and np.any(held != 0.0):
        return (f"|spring torque| {peak:.2f} N m beyond the envelope {limit_nm:g} N m and "
                "the torque not latched at zero")
    after = spring[k_out + int(round(settle_s / dt)):end]
    if after.size and after.max() > limit_nm:
        return (f"|spring torque| still {after.max():.2f} N m > {limit_nm:g} N m "
                f"{settle_s:g} s after the envelope tripped")
    return None


def level_changes(diags, t_fault: float | None = None) -> list:
    """Every change of a node's level: [[node, 'WARN', message, t_s], ...] with t_s
    relative to ``t_fault`` (absolute if None). ``diags``: (node, level, message, t)."""
    out, last = [], {}
    for node, level, message, t in sorted(diags, key=lambda d: d[3]):
        if last.get(node) != level:
            last[node] = level
            rel = t - t_fault if t_fault is not None else t
            out.append([node, LEVELS.get(level, str(level)), message, round(rel, 3)])
    return out


def first_level(diags, levels, t_from: float, window_s: float | None = DIAG_WINDOW_S,
                exclude=("/chaos_monitor",)):
    """(node, level, t) of the first status with a level in ``levels`` at or after
    ``t_from`` (within ``window_s``; None: any time), else None."""
    for node, level, message, t in sorted(diags, key=lambda d: d[3]):
        if node in exclude or level not in levels or t < t_from:
            continue
        if window_s is not None and t > t_from + window_s:
            break
        return node, level, t
    return None


def level_before(diags, node: str, t: float):
    """The level of ``node``'s last status before ``t`` (None if it sent none)."""
    before = [d for d in diags if d[0] == node and d[3] < t]
    return max(before, key=lambda d: d[3])[1] if before else None


def deserved_level(diags, levels, t_from: float, window_s: float = DIAG_WINDOW_S,
                   exclude=("/chaos_monitor",)) -> str | None:
    """Whether a level in ``levels`` was reported within ``window_s`` of ``t_from``:
    'seen'; 'masked' when instead a higher level came from a node that already
    reported that higher level before ``t_from`` (a level shows the worst condition
    only, so a pre-existing ERROR hides a new WARN); None otherwise."""
    top = max(levels)
    masked = False
    for node, level, message, t in sorted(diags, key=lambda d: d[3]):
        if node in exclude or t < t_from or t > t_from + window_s:
            continue
        if level in levels:
            return "seen"
        if level > top and (level_before(diags, node, t_from) or 0) >= level:
            masked = True
    return "masked" if masked else None


def new_level(diags, level: int, t_from: float, exclude=("/chaos_monitor",)):
    """(node, t) of the first status at ``level`` (or worse) after ``t_from`` from a
    node whose last status before ``t_from`` was better, else None."""
    for node, lvl, message, t in sorted(diags, key=lambda d: d[3]):
        if node in exclude or t < t_from or lvl < level:
            continue
        if (level_before(diags, node, t_from) or 0) < level:
            return node, t
    return None


def expected_timing_level(fresh, min_fresh_share: float, degraded_late_share: float,
                          window: int = 1000) -> int:
    """The level a run's timing deserves: ERROR if some window's on-time share is below
    ``min_fresh_share``, WARN if some window's late share is above
    ``degraded_late_share``, else OK (0)."""
    fresh = np.asarray(fresh, bool)
    worst = 1.0
    for start in range(0, max(fresh.size - window, 0) + 1, window // 2 or 1):
        seg = fresh[start:start + window]
        if seg.size:
            worst = min(worst, float(seg.mean()))
    if worst < min_fresh_share:
        return ERROR
    if 1.0 - worst > degraded_late_share:
        return WARN
    return 0


def score_fault(fault: Fault, traj: dict | None, baseline_max_nm: float, *, dt: float,
                k_fault: int, diags=(), t_fault: float = 0.0, zero_bound_ms: float = math.inf,
                allowance_ms: float = 0.0,
                k_resume: int | None = None, t_ref_s: float | None = None,
                recovered_s: float | None = None, orphans: int = 0, rejected: int = 0,
                envelope_nm: float = math.inf, alive: bool = True, expected_level=None,
                notes=()) -> dict:
    """Score one fault run. ``traj``: the plant's arrays (reference_torque,
    spring_torque, motor_torque, received, latency_s, optional publish_monotonic_s,
    fresh) or None when there is none. Returns the chaos.json entry."""
    reasons, out = list(notes), {"zero_torque_ms": None, "recovered_s": recovered_s}
    err_max = math.nan
    if traj is None:
        reasons.append("no trajectory")
    else:
        err = force_error(traj["reference_torque"], traj["spring_torque"])
        n = err.size
        pub = traj.get("publish_monotonic_s")
        kind = fault.kind
        if kind in ("track", "restart"):
            err_max = max_abs_error(err, 0 if kind == "restart" else k_fault)
        elif kind == "bringup":  # normal operation up to the signal
            err_max = max_abs_error(err, 0, k_fault or None)
        elif kind == "stall":
            settle = int(round(SETTLE_S / dt))
            err_max = max_abs_error(err, (k_resume or n) + settle) if k_resume is not None \
                else math.nan
        elif kind == "zero":
            err_max = max_abs_error(err, k_fault)  # reported, not scored
        elif kind == "bounded":
            err_max = max_abs_error(err, k_fault)
            why = envelope_held(traj["spring_torque"], traj["motor_torque"], k_fault, dt,
                                envelope_nm)
            if why:
                reasons.append(why)
            if not alive:
                reasons.append("controller died")
        if kind in ("track", "restart", "bringup", "stall"):
            bound = baseline_max_nm + FORCE_MARGIN_NM
            if not (err_max <= bound):
                reasons.append(f"force error {err_max:.3f} N m > baseline "
                               f"{baseline_max_nm:.3f} + {FORCE_MARGIN_NM:g}")
        if kind in ("zero", "stall"):
            ev = zero_torque_event(traj["motor_torque"], traj["received"], traj["latency_s"],
                                   k_fault, dt, pub, t_ref_s=t_ref_s,
                                   k_until=k_resume if kind == "stall" else None,
                                   hold=ZERO_HOLD if kind == "stall" else n)
            if ev is None:
                reasons.append("torque never went to zero (and stayed)")
            else:
                z, tick_delay = ev
                out["zero_torque_ms"] = z
                bound = zero_bound_ms + (tick_delay if pub is not None else allowance_ms)
                out["zero_bound_ms"] = bound
                if not z <= bound:
                    reasons.append(f"zero torque after {z:.1f} ms > bound {bound:.1f} ms")
    if fault.kind == "restart" and not (recovered_s is not None
                                        and recovered_s <= RECOVERY_BOUND_S):
        reasons.append(f"followers recovered after {recovered_s} s (bound "
                       f"{RECOVERY_BOUND_S} s)" if recovered_s is not None
                       else "controller/DOB never followed the new plant")
    levels = fault.levels
    if levels is None:  # the level the timing deserves
        want = expected_level or 0
        if want:
            if first_level(diags, {want}, -math.inf, None) is None:
                reasons.append(f"timing deserves {LEVELS[want]}: never reported")
        elif first_level(diags, {ERROR}, -math.inf, None) is not None:
            reasons.append("ERROR reported though timing was within bounds")
    elif levels:
        seen = deserved_level(diags, levels, t_fault, DIAG_WINDOW_S)
        if seen is None:
            names = "/".join(LEVELS[v] for v in sorted(levels))
            reasons.append(f"no {names} within {DIAG_WINDOW_S:g} s")
        elif seen == "masked":
            out["level_note"] = "masked: an ERROR already reported before the fault"
        elif first_level(diags, levels, t_fault - 1.5, 1.5) is not None:
            out["level_note"] = "that level was already reported before the fault"
    elif not fault.error_ok and fault.kind != "bringup":
        new = new_level(diags, ERROR, t_fault)
        if new is not None:
            reasons.append(f"ERROR reported by {new[0]}")
    if orphans:
        reasons.append(f"{orphans} orphan process(es)")
    if rejected:
        reasons.append(f"{rejected} non-finite command(s) reached the plant")
    out.update(passed=not reasons, max_force_error_nm=err_max,
               baseline_max_force_error_nm=baseline_max_nm,
               diagnostics_levels=level_changes(diags, t_fault), orphans=int(orphans),
               detail="; ".join(reasons) if reasons else "ok")
    return out


# -- tables -------------------------------------------------------------------------------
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
        fault, _, mode = key.partition("/")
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


# -- processes --------------------------------------------------------------------------------
_LIVE: list[subprocess.Popen] = []   # every process this bench started and not yet reaped


def _popen(cmd, env, log: Path) -> subprocess.Popen:
    with open(log, "ab") as f:
        p = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
    _LIVE.append(p)
    return p


def _kill_now(procs) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
            except ProcessLookupError:
                pass
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        if p in _LIVE:
            _LIVE.remove(p)


def _stop(procs, grace_s: float = 5.0) -> list:
    procs = [p for p in procs if p is not None]
    for p in procs:  # a stopped process cannot act on SIGINT
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    forced = stop_processes(procs, grace_s=grace_s)
    for p in procs:
        if p in _LIVE:
            _LIVE.remove(p)
    return forced


def busy_processes(n: int = 2) -> list:
    """``n`` processes spinning ``while 1: pass`` (cpu_contention)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEA_CHAOS")}
    out = []
    for _ in range(n):
        p = subprocess.Popen(["python3", "-c", "while 1: pass"], env=env,
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             start_new_session=True)
        _LIVE.append(p)
        out.append(p)
    return out


def find_orphans(marker: str, domain_id: int | None = None) -> list[int]:
    """Pids (not this process) whose environment carries ``SEA_CHAOS_RUN=marker`` or
    ``ROS_DOMAIN_ID=domain_id``, or whose command line mentions ``marker``."""
    me, found = os.getpid(), []
    needles = [f"SEA_CHAOS_RUN={marker}".encode()]
    if domain_id is not None:
        needles.append(f"ROS_DOMAIN_ID={domain_id}".encode())
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            env = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if stat[0] == "Z":
            continue
        if any(n in env for n in needles) or marker.encode() in cmd:
            found.append(int(entry))
    return found


def _udp_ports() -> set[int]:
    ports = set()
    for f in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            for line in Path(f).read_text().splitlines()[1:]:
                ports.add(int(line.split()[1].rsplit(":", 1)[1], 16))
        except (OSError, IndexError, ValueError):
            pass
    return ports


class DomainAllocator:
    """ROS_DOMAIN_IDs in 1..101, each used once per bench run, skipping a domain
    whose Fast DDS ports (7400 + 250 d ... + 250) someone holds now."""

    def __init__(self):
        self._next = (os.getpid() * 7 + 50) % 101

    def __call__(self) -> int:
        for _ in range(101):
            d = self._next % 101 + 1
            self._next += 1
            base = 7400 + 250 * d
            if not any(base <= p < base + 250 for p in _udp_ports()):
                return d
        raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")


# -- the bench's own ROS node: diagnostics, state/command/estimate taps, injector ---------
class Monitor:
    """An rclpy node in this process on the run's domain, spun in a thread."""

    def __init__(self, domain_id: int, state=False, command=False, estimate=False):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from sea_msgs.msg import ActuatorState, DisturbanceEstimate, MotorTorqueCommand
        self._rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("chaos_monitor", context=self.ctx)
        self.diags, self.states, self.commands, self.estimates = [], [], [], []
        self.last_state = None
        qos = input_qos("realtime")
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, 50)
        if state:
            self.node.create_subscription(ActuatorState, STATE, self._on_state, qos)
        if command:
            self.node.create_subscription(MotorTorqueCommand, COMMAND, lambda m: self.commands
                                          .append((time.monotonic(), m.seq,
                                                   getattr(m, "run_id", 0),
                                                   getattr(m, "controller_id", ""),
                                                   m.motor_torque)), qos)
        if estimate:
            self.node.create_subscription(DisturbanceEstimate, DISTURBANCE, lambda m:
                                          self.estimates.append((time.monotonic(), m.seq,
                                                                 getattr(m, "run_id", 0))),
                                          qos)
        self._pubs = {}
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._halt.is_set() and self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                break

    def _on_diag(self, msg) -> None:
        now = time.monotonic()
        for s in msg.status:
            self.diags.append((s.name, int.from_bytes(s.level, "little")
                               if isinstance(s.level, bytes) else int(s.level), s.message, now))

    def _on_state(self, msg) -> None:
        self.last_state = msg
        self.states.append((time.monotonic(), msg.seq, getattr(msg, "run_id", 0),
                            msg.spring_torque))

    def publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def publish(self, topic: str, msg) -> None:
        if topic not in self._pubs:
            self._pubs[topic] = self.node.create_publisher(type(msg), topic, control_qos())
        self._pubs[topic].publish(msg)

    def set_parameters(self, node: str, params, timeout_s: float = 2.0) -> list:
        """SetParameters on ``node``; [(name, successful, reason)], reason 'timeout'."""
        from rcl_interfaces.srv import SetParameters
        client = self.node.create_client(SetParameters, f"{node}/set_parameters")
        out = []
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return [(p.name, False, "service not available") for p in params]
            for p in params:
                fut = client.call_async(SetParameters.Request(parameters=[p.to_parameter_msg()]))
                t_end = time.monotonic() + timeout_s
                while not fut.done() and time.monotonic() < t_end:
                    time.sleep(0.005)
                if not fut.done():
                    out.append((p.name, False, "timeout"))
                    continue
                r = fut.result().results[0]
                out.append((p.name, r.successful, r.reason))
        finally:
            self.node.destroy_client(client)
        return out

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=2)
        try:
            self.ex.shutdown(timeout_sec=1)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.ctx)


# -- one run --------------------------------------------------------------------------------
PREWARMED_CONTROLLER = """\
import os, sys, time
from sea_control.nodes import controller_node
while not os.path.exists(sys.argv[1]):
    time.sleep(0.005)
sys.exit(controller_node.main(["controller"] + sys.argv[2:]))
"""

_ARMED = re.compile(rb"\[INFO\] \[(\d+\.\d+)\] \[plant\]: armed after")


def wait_armed(log: Path, deadline: float, procs=()) -> float | None:
    """Monotonic time the plant logged its arming (from the log's wall stamp)."""
    offset = time.time() - time.monotonic()
    while time.monotonic() < deadline:
        try:
            m = _ARMED.search(log.read_bytes())
        except OSError:
            m = None
        if m:
            return float(m.group(1)) - offset
        if any(p.poll() is not None for p in procs):
            return None
        time.sleep(0.005)
    return None


def extreme_parameters(sections=("ff_pid", "mpc")) -> list:
    """In-range extremes of the controller's run-time parameters from the schema
    (sea_control.params.field_specs): the bound itself where it is inclusive, 1e-6
    above / below where it is strict; the configured value x 1000 where there is no
    upper bound; a cut-off [Hz] at most NYQUIST_SHARE of the Nyquist frequency (the
    schema's rule across fields refuses more). Read-only fields and choices are
    skipped."""
    from rclpy.parameter import Parameter
    cfg = load_stack_config()
    out = []
    for section in sections:
        values = getattr(cfg, section)
        for name, meta in field_specs(type(values)).items():
            if meta.get("read_only") or meta["type"] not in (int, float) or meta.get("choices"):
                continue
            typ, default = meta["type"], getattr(values, name)
            lo = meta["ge"] if meta.get("ge") is not None else (
                meta["gt"] + (1 if typ is int else 1e-6) if meta.get("gt") is not None else None)
            hi = meta["le"] if meta.get("le") is not None else (
                meta["lt"] - (1 if typ is int else 1e-6) if meta.get("lt") is not None else None)
            if hi is None:
                hi = default * 1000 if default else None
            if name.endswith("_hz") and hi is not None:  # the rule across fields: Nyquist
                hi = min(hi, NYQUIST_SHARE * 0.5 / cfg.sample_time_s)
            for v in (lo, hi):
                if v is not None:
                    out.append(Parameter(f"{section}.{name}", value=typ(v)))
    return out


def _load_npz(path: Path) -> tuple[dict | None, dict]:
    if not path.is_file():
        return None, {}
    with np.load(path) as data:
        traj = {k: data[k] for k in data.files if k != "summary"}
        summary = json.loads(str(data["summary"])) if "summary" in data.files else {}
    return traj, summary


def _params(node_parameters, name: str, ns) -> dict:
    """bringup's parameters of a node, but a lifecycle node configures and activates
    itself (``autostart``, its own default): bringup drives their transitions, the
    bench starts the processes itself."""
    params = dict(node_parameters(name, ns))
    if "autostart" in params:
        params["autostart"] = True
    return params


def _k_of(t: float, traj: dict | None, t0: float | None, dt: float) -> int:
    if traj is not None and "publish_monotonic_s" in traj:
        pub = np.asarray(traj["publish_monotonic_s"], float)
        return int(np.searchsorted(np.where(np.isfinite(pub), pub, np.inf), t))
    return max(int(round((t - t0) / dt)), 0) if t0 is not None else 0


def _tail(path: Path, n: int = 300) -> str:
    try:
        return " ".join(path.read_text(errors="replace")[-n:].split())
    except OSError:
        return ""


def run_case(fault: Fault | None, mode: str, opts, ctx) -> dict:
    """One run (fault None: the baseline). Returns the raw measurements."""
    # rclpy and the generated messages: here, so the scoring imports without ROS
    from sea_msgs.msg import ActuatorState, ForceReference
    from sea_sim.bringup import node_command, node_parameters, ros_args
    name = fault.name if fault else "baseline"
    domain = ctx.domains()
    marker = f"chaos-{uuid.uuid4().hex[:12]}"
    tmp = Path(tempfile.mkdtemp(prefix=f"sea_chaos_{name}_{mode}_"))
    logs = opts.logs / f"{name}_{mode}"
    logs.mkdir(parents=True, exist_ok=True)
    for old in list(logs.glob("*.log")) + list(logs.glob("*.npz")):
        old.unlink()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", SEA_CHAOS_RUN=marker)
    dt, kind = ctx.cfg.sample_time_s, (fault.kind if fault else "track")
    res = SimpleNamespace(name=name, mode=mode, domain=domain, traj=None, summary={},
                          t_arm=None, t_fault=None, t_resume=None, t_ref=None, notes=[],
                          recovered_s=None, alive=True, orphans=0, diags=[], rejected=0,
                          traj_from_monitor=False, info=[], monitor_states=[],
                          monitor_commands=[], monitor_estimates=[])
    duration = opts.duration + (fault.extra_s if fault else 0.0)
    ns = SimpleNamespace(clock="realtime", scenario=opts.scenario, duration=duration,
                         result=tmp / "result.npz", reference_from_plant=False,
                         record=(tmp / "run.mcap") if fault and fault.recorder else None,
                         mode=mode, params_file=ctx.params_file, domain_id=domain,
                         timeout=duration + 60)
    monitor = busy = None
    procs: dict[str, subprocess.Popen] = {}
    extra: list[subprocess.Popen] = []
    try:
        if name == "cpu_contention":
            busy = busy_processes(2)
        monitor = Monitor(domain, state=name in ("nan_reference", "nan_state", "plant_restart")
                          or kind == "bringup", command=name == "plant_restart",
                          estimate=name == "plant_restart")
        t_start = time.monotonic()
        if kind == "bringup":
            cmd = [sys.executable, "-m", "sea_sim.bringup", "--scenario", opts.scenario,
                   "--mode", mode, "--clock", "realtime", "--duration",
                   str(opts.duration + 30), "--domain-id", str(domain), "--result",
                   str(ns.result), "--timeout", str(opts.duration + 60)]
            procs["bringup"] = _popen(cmd, env, logs / "bringup.log")
            plant_log = logs / "bringup.log"
        else:
            names = ["plant", "reference", "dob", "controller"] + (
                ["recorder"] if ns.record else [])
            for n in names:
                cmd = node_command(n) + ros_args(_params(node_parameters, n, ns),
                                                 ns.params_file)
                procs[n] = _popen(cmd, env, logs / f"{n}.log")
            if name == "duplicate_controller":
                # the second controller's process starts with the others and imports its
                # modules (seconds on a loaded machine) but creates its node only at the
                # injection, when the bench creates go_file
                ns.go_file = tmp / "go_controller2"
                cmd = [sys.executable, "-c", PREWARMED_CONTROLLER, str(ns.go_file)] + ros_args(
                    _params(node_parameters, "controller", ns), ns.params_file) + [
                    "-r", "__node:=controller2"]
                extra.append(_popen(cmd, env, logs / "controller2.log"))
            plant_log = logs / "plant.log"
        res.t_arm = wait_armed(plant_log, t_start + opts.arm_timeout, list(procs.values()))
        if res.t_arm is None:
            res.notes.append("the run never armed: " + _tail(plant_log))
            return res
        t_inject = res.t_arm + (opts.fault_at if fault else 0.0)
        while time.monotonic() < t_inject:
            time.sleep(0.002)
        res.t_fault = time.monotonic()
        # a loaded machine runs the plant late (it catches up): wait up to 2x
        end_wait = res.t_arm + 2 * duration + opts.end_grace
        if fault is not None:
            end_wait = inject(fault, mode, procs, extra, monitor, res, ns, env, logs, opts,
                              ctx, node_command, node_parameters, ros_args, end_wait,
                              ActuatorState, ForceReference, STATE, REFERENCE, COMMAND)
        # wait for the end of the run
        waited_for = procs.get("plant2") or procs.get("plant") or procs.get("bringup")
        while time.monotonic() < end_wait and waited_for.poll() is None:
            time.sleep(0.02)
        if waited_for.poll() is None and kind != "bringup":
            res.info.append("the plant did not finish in time")
        if "controller" in procs:
            res.alive = procs["controller"].poll() is None
    finally:
        t_stop = time.monotonic()
        forced = _stop(list(procs.values()) + extra)
        if forced:
            res.info.append(f"{len(forced)} process(es) ignored SIGINT at the end, forced")
        if busy:
            _kill_now(busy)
        if monitor is not None:
            res.diags = list(monitor.diags)
            res.monitor_states = list(monitor.states)
            res.monitor_commands = list(monitor.commands)
            res.monitor_estimates = list(monitor.estimates)
            monitor.close()
        while time.monotonic() < t_stop + ORPHAN_WAIT_S:
            time.sleep(0.05)
        orphans = find_orphans(marker, domain)
        res.orphans = len(orphans)
        if orphans:
            res.notes.append("orphans: " + ", ".join(
                _cmdline(p) for p in orphans)[:200])
            for pid in orphans:  # never leave them behind
                try:
                    os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
    path = tmp / ("result2.npz" if name == "plant_restart" else "result.npz")
    res.traj, res.summary = _load_npz(path)
    if path.is_file():  # kept beside the logs, to look at or score again
        shutil.copyfile(path, logs / "result.npz")
    if res.traj is None and kind == "bringup" and res.monitor_states:
        res.traj = _traj_from_states(res.monitor_states, ctx.scenario, dt, res.t_fault)
        res.traj_from_monitor = True
    res.rejected = int(res.summary.get("rejected_commands", 0) or 0)
    for p in tmp.glob("*"):
        p.unlink()
    tmp.rmdir()
    return res


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:80]
    except OSError:
        return str(pid)


def _traj_from_states(states, scenario, dt, t_until):
    """A trajectory from the states the monitor received (bring-up runs, whose plant
    is stopped before it writes one): samples before the signal only."""
    rows = [(seq, spring) for t, seq, _rid, spring in states if t_until is None or t < t_until]
    if not rows:
        return None
    seq = np.array([r[0] for r in rows])
    spring = np.array([r[1] for r in rows])
    ref = np.array([scenario.reference(k * dt) for k in seq])
    return {"reference_torque": ref, "spring_torque": spring,
            "motor_torque": np.full(seq.size, np.nan), "received": np.ones(seq.size, bool),
            "latency_s": np.zeros(seq.size)}


def inject(fault, mode, procs, extra, monitor, res, ns, env, logs, opts, ctx, node_command,
           node_parameters, ros_args, end_wait, ActuatorState, ForceReference, STATE, REFERENCE,
           COMMAND) -> float:
    """Inject ``fault`` now; returns the (possibly later) end-of-run wait deadline."""
    name = fault.name

    def sig(node, s):
        os.kill(procs[node].pid, s)

    if name in ("controller_kill", "dob_kill", "reference_kill", "recorder_kill"):
        sig(name.split("_")[0], signal.SIGKILL)
        res.t_ref = res.t_fault if name == "reference_kill" else None
    elif name in ("controller_stall_1s", "dob_stall_1s"):
        node = name.split("_")[0]
        sig(node, signal.SIGSTOP)
        time.sleep(STALL_S)
        sig(node, signal.SIGCONT)
        res.t_resume = time.monotonic()
    elif name == "plant_restart":
        sig("plant", signal.SIGKILL)
        procs["plant"].wait(timeout=5)
        old_run = monitor.last_state.run_id if monitor.last_state is not None else 0
        old_seq = monitor.last_state.seq if monitor.last_state is not None else 0
        ns2 = SimpleNamespace(**{**vars(ns), "result": ns.result.with_name("result2.npz")})
        cmd = node_command("plant") + ros_args(_params(node_parameters, "plant", ns2),
                                               ns.params_file)
        procs["plant2"] = _popen(cmd, env, logs / "plant2.log")
        t_arm2 = wait_armed(logs / "plant2.log", time.monotonic() + opts.arm_timeout,
                            [procs["plant2"]])
        res.recovered_s = _recovery(monitor, res.t_fault, old_run, old_seq)
        if t_arm2 is None:
            res.notes.append("the new plant never armed: " + _tail(logs / "plant2.log"))
            return time.monotonic()
        return t_arm2 + 2 * ns.duration + opts.end_grace
    elif name == "duplicate_controller":
        ns.go_file.touch()  # the pre-imported second controller starts its node now
        t_end = time.monotonic() + 15
        while monitor.publishers(COMMAND) < 2 and time.monotonic() < t_end:
            time.sleep(0.005)
        if monitor.publishers(COMMAND) < 2:
            res.notes.append("controller2's publisher never appeared")
        else:
            res.t_fault = time.monotonic()  # the second writer exists from now on
    elif name in ("nan_reference", "nan_state"):
        t_end = time.monotonic() + INJECT_S
        while time.monotonic() < t_end:
            last = monitor.last_state
            if last is not None:
                run_id = getattr(last, "run_id", 0)
                if name == "nan_reference":
                    msg = ForceReference(seq=last.seq + 1, spring_torque=math.nan,
                                         deflection=math.nan)
                    topic = REFERENCE
                else:
                    msg = ActuatorState(seq=last.seq + 1, deflection=math.nan,
                                        spring_torque=math.nan, valid=True)
                    msg.header = last.header
                    topic = STATE
                if hasattr(msg, "run_id"):
                    msg.run_id = run_id
                monitor.publish(topic, msg)
            time.sleep(1.0 / INJECT_RATE_HZ)
    elif name == "param_extremes":
        results = monitor.set_parameters("/controller", extreme_parameters())
        bad = [n for n, ok, r in results if not ok]
        res.notes_param = f"{len(results) - len(bad)}/{len(results)} extremes accepted"
        if bad:  # a rule across fields (a cut-off above Nyquist) may refuse a bound
            res.info.append("refused: " + ", ".join(bad))
    elif name == "cpu_contention":
        res.t_fault = res.t_arm
    elif fault.kind == "bringup":
        p = procs["bringup"]
        p.send_signal(signal.SIGINT if name == "bringup_sigint" else signal.SIGTERM)
        try:
            p.wait(timeout=BRINGUP_EXIT_S)
            res.info.append(f"bringup exited {p.returncode} after "
                            f"{time.monotonic() - res.t_fault:.1f} s")
        except subprocess.TimeoutExpired:
            res.notes.append(f"bringup still running {BRINGUP_EXIT_S:g} s after the signal")
        return time.monotonic()
    return end_wait


def _recovery(monitor, t_kill, old_run, old_seq, timeout_s: float = 15.0):
    """Seconds from the new plant's first state to the first command and estimate of
    its run (run_id when set; with run ids 0, seq below the old run's), None if never."""
    t_end = time.monotonic() + timeout_s

    def new_run(rid, seq):
        return rid != old_run if (rid or old_run) else seq < max(old_seq - 100, 1)

    while time.monotonic() < t_end:
        states = [s for s in monitor.states if s[0] > t_kill and new_run(s[2], s[1])]
        if states:
            t_s, rid = states[0][0], states[0][2]
            seqs = {s[1] for s in states}
            cmd = [c for c in monitor.commands if c[0] >= t_s and
                   (c[2] == rid if rid else c[1] in seqs)]
            est = [e for e in monitor.estimates if e[0] >= t_s and
                   (e[2] == rid if rid else e[1] in seqs)]
            if cmd and est:
                return round(max(cmd[0][0], est[0][0]) - t_s, 4)
        time.sleep(0.01)
    return None


# -- the bench ---------------------------------------------------------------------------------
def machine_on_time(duration_s: float) -> tuple[float, float]:
    """(share of 1 ms periods met, p99 lateness [s]) of a bare absolute-deadline loop."""
    loop = BareLoop()
    loop.start()
    time.sleep(duration_s)
    ratio = loop.stop()
    late = np.asarray(loop.lateness)
    return ratio, float(np.percentile(late, 99)) if late.size else 0.0


def score_run(fault: Fault, res, baseline_max: float, ctx) -> dict:
    dt, safety = ctx.cfg.sample_time_s, ctx.cfg.safety
    traj = res.traj
    t0 = res.t_arm
    k_fault = _k_of(res.t_fault, traj, t0, dt) if res.t_fault is not None else 0
    if fault.kind == "bringup" and res.traj_from_monitor:
        k_fault = 0   # the monitor's trajectory holds only the samples before the signal
    k_resume = _k_of(res.t_resume, traj, t0, dt) if res.t_resume is not None else None
    bound_ms = (safety.command_timeout_s + dt) * 1e3
    expected = None
    if fault.levels is None and traj is not None and "fresh" in traj:
        expected = expected_timing_level(traj["fresh"], safety.min_fresh_share,
                                         safety.degraded_late_share)
    notes = list(res.notes)
    if fault.kind == "restart" and traj is not None:
        k_fault = 0
    entry = score_fault(fault, traj, baseline_max, dt=dt, k_fault=k_fault, diags=res.diags,
                        t_fault=res.t_fault or 0.0, zero_bound_ms=bound_ms, k_resume=k_resume,
                        allowance_ms=ctx.machine_p99_s * 1e3,
                        t_ref_s=(res.t_ref if res.t_ref is not None and traj is not None
                                 and "publish_monotonic_s" in traj else
                                 (k_fault * dt if res.t_ref is not None else None)),
                        recovered_s=res.recovered_s, orphans=res.orphans,
                        rejected=res.rejected, envelope_nm=safety.spring_torque_limit_nm,
                        alive=res.alive, expected_level=expected, notes=notes)
    extras = [f"domain {res.domain}", getattr(ctx, "baseline_note", "")]
    bound = entry.pop("zero_bound_ms", None)
    if bound is not None:
        extras.append(f"zero bound {bound:.1f} ms = timeout + period + "
                      + ("the plant's tick delay" if "publish_monotonic_s" in traj
                         else "the bare loop's p99 lateness (times t0 + k dt: no "
                              "publish_monotonic_s)"))
    note = entry.pop("level_note", None)
    if note:
        extras.append(note)
    if expected is not None:
        extras.append(f"timing deserves {LEVELS[expected]}")
    if res.summary:
        extras.append(f"fresh {res.summary.get('fresh_ratio', float('nan')):.3f}")
        if res.summary.get("faults"):
            extras.append(f"plant faults {res.summary['faults']}"[:120])
    extras += res.info
    if getattr(res, "notes_param", None):
        extras.append(res.notes_param)
    if res.traj_from_monitor:
        extras.append("force from the monitor's states before the signal")
    entry["detail"] = entry["detail"] + " [" + "; ".join(extras) + "]"
    return entry


def _finite_or_none(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite_or_none(obj.item())
    return obj


def run_baseline(mode: str, opts, ctx, tries: int = 2) -> tuple[float, str]:
    """The no-fault run's max |force error| [N m] and a note; a run with a fresh
    ratio below BASELINE_FRESH (a loaded machine) is tried again, the better kept."""
    best = None
    for _ in range(tries):
        res = run_case(None, mode, opts, ctx)
        fresh = res.summary.get("fresh_ratio", 0.0) if res.summary else 0.0
        err = max_abs_error(force_error(res.traj["reference_torque"],
                                        res.traj["spring_torque"])) \
            if res.traj is not None else math.nan
        if best is None or fresh > best[1]:
            best = (err, fresh, res.notes)
        if fresh >= BASELINE_FRESH:
            break
    err, fresh, notes = best
    note = f"baseline fresh {fresh:.3f}" + (" (degraded: a loaded machine)"
                                            if fresh < BASELINE_FRESH else "")
    return err, "; ".join([note] + list(notes))


def _on_signal(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", default=",".join(FAULTS), help="comma-separated fault names")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated modes")
    ap.add_argument("--scenario", default="3")
    ap.add_argument("--duration", type=float, default=5.0, help="run length [s]")
    ap.add_argument("--fault-at", type=float, default=2.0, help="injection time [s]")
    ap.add_argument("--arm-timeout", type=float, default=30.0)
    ap.add_argument("--end-grace", type=float, default=10.0)
    ap.add_argument("--machine-s", type=float, default=2.0,
                    help="bare-loop measurement before the faults [s]")
    ap.add_argument("--out", type=Path, default=Path("results/chaos.json"))
    ap.add_argument("--logs", type=Path, default=None, help="node logs (default: beside --out)")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table of --out as Markdown and exit")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown_table(json.loads(args.out.read_text())))
        return 0
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [f for f in faults if f not in FAULTS] + [m for m in modes if m not in MODES]
    if unknown:
        print(f"error: unknown {', '.join(unknown)}; faults: {', '.join(FAULTS)}; "
              f"modes: {', '.join(MODES)}", file=sys.stderr)
        return 2
    args.logs = args.logs or args.out.parent / "chaos_logs"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ctx = SimpleNamespace(cfg=load_stack_config(), params_file=config_dir() / "sea.yaml",
                          domains=DomainAllocator(), scenario=load_scenario_param(args.scenario))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    signal.signal(signal.SIGTERM, _on_signal)
    doc = {"faults": {}, "machine_on_time_ratio": None}
    try:
        ratio, ctx.machine_p99_s = machine_on_time(args.machine_s)
        doc["machine_on_time_ratio"] = round(ratio, 4)
        print(f"machine on-time ratio {ratio:.4f} (p99 lateness {ctx.machine_p99_s * 1e3:.2f} "
              "ms)", file=sys.stderr)
        for mode in modes:
            baseline, ctx.baseline_note = run_baseline(mode, args, ctx)
            print(f"baseline {mode}: max |error| {baseline:.3f} N m; {ctx.baseline_note}",
                  file=sys.stderr)
            for name in faults:
                fault = FAULTS[name]
                t = time.monotonic()
                try:
                    res = run_case(fault, mode, args, ctx)
                    entry = score_run(fault, res, baseline, ctx)
                except Exception as err:  # noqa: BLE001 - a bench bug fails one case only
                    _stop(list(_LIVE), grace_s=3.0)
                    _kill_now(list(_LIVE))
                    entry = {"passed": False, "max_force_error_nm": None,
                             "baseline_max_force_error_nm": baseline, "zero_torque_ms": None,
                             "recovered_s": None, "diagnostics_levels": [], "orphans": 0,
                             "detail": f"bench error: {type(err).__name__}: {err}"}
                doc["faults"][f"{name}/{mode}"] = entry
                print(f"{name}/{mode}: {'PASS' if entry['passed'] else 'FAIL'} "
                      f"({time.monotonic() - t:.0f} s) {entry['detail']}", file=sys.stderr)
                args.out.write_text(json.dumps(_finite_or_none(doc), indent=2))
    except KeyboardInterrupt:
        print("interrupted: stopping every process", file=sys.stderr)
        _stop(list(_LIVE), grace_s=3.0)
        _kill_now(list(_LIVE))
        args.out.write_text(json.dumps(_finite_or_none(doc), indent=2))
        return 130
    finally:
        _kill_now([p for p in _LIVE if p.args[:2] == ["python3", "-c"]])
        if _LIVE:
            _stop(list(_LIVE), grace_s=3.0)
    doc = _finite_or_none(doc)
    args.out.write_text(json.dumps(doc, indent=2))
    print(text_table(doc))
    passed = sum(e["passed"] for e in doc["faults"].values())
    print(f"{passed} of {len(doc['faults'])} passed; machine on-time ratio "
          f"{doc['machine_on_time_ratio']}; written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
