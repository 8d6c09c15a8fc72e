"""Pass rules: the pure scoring of one fault run (no ROS, no processes; tested in
sea_sim/test/test_chaos_scoring.py).

* force: the force error ``reference - spring torque`` must stay within the
  baseline's maximum + FORCE_MARGIN_NM from the injection on (``track``), after the
  stalled node is resumed + SETTLE_S (``stall``), over the new run (``restart``),
  before the signal (``bringup``); a starved baseline, its commands on time in
  less than ``safety.min_fresh_share`` of the periods of some 1 s window (the
  loop's own "timing lost": its error is that of the fallback or of no control),
  judges nothing, and such a case does not pass;
* where the controller (or its reference) is gone (``zero``, ``stall``,
  ``zero_then_track`` up to the resume): torque zero
  within ``safety.command_timeout_s`` + one period + an allowance measured in the
  run (the longest gap between the enforcing loop's ticks from the last command to
  the zero tick, beyond one period, from ``publish_monotonic_s``; else the bare
  loop's p99), and held; ``zero_torque_ms`` from the last command before the fault
  (for ``reference_kill``: from the kill) to the tick that applied zero;
* ``zero_then_track`` (a latched bus fault): the zero held from the injection up to
  the resume (the bench's accepted reset), with ZERO_HOLD samples of it after the cause had gone (the bus back:
  the latch, not the dead bus, held it), and the force as for a stall from the
  resume + SETTLE_S, with some torque applied after the resume (a baseline degraded
  by a loaded host allows the error of no torque at all); a combined fault's
  parts' levels each;
* ``bounded`` (param_extremes): |spring torque| within ``safety.spring_torque_limit_nm``,
  or beyond it only until the envelope latched zero torque (from the next period on)
  and back within it ENVELOPE_SETTLE_S later; the controller alive;
* ``latched`` (deflection_offset): the applied torque exactly zero from at most
  ``Observed.latch_within`` periods after the first state that carried the sensor's
  fault (plant time: the check runs on the plant's tick, so the bound does not
  depend on the host) to the end, and the true spring torque bounded as
  ``bounded``'s;
* diagnostics: a status of an accepted level from a stack node (the fault's
  ``level_from`` node, when it names one) within DIAG_WINDOW_S of the injection
  (cpu_contention: the level the run's timing deserves, any time);
* ``timing_held`` (second_plant): no 1 s window of on-time commands below
  ``safety.min_fresh_share`` from the injection on (the run keeps its timing);
* second_plant: the second plant published, reported, and no command answered its
  run (none of its run on the command tap, none accepted nor armed by its guard);
* no orphan process ORPHAN_WAIT_S after the run; no non-finite command at the plant
  (or the CAN driver).

``score_fault`` scores a trajectory and what was observed around it (``Observed``);
``score_case`` turns one run's measurements (``context.Measurements``) into that and
adds the run's context to the detail.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sea_control.safety import Level
from sea_sim.bench.chaos.faults import FAULTS, STALL_S, Fault

__all__ = ["FORCE_MARGIN_NM", "DIAG_WINDOW_S", "ORPHAN_WAIT_S", "SETTLE_S", "ZERO_HOLD",
           "ENVELOPE_SETTLE_S", "RECOVERY_BOUND_S", "BASELINE_FRESH", "Observed", "level_name",
           "force_error", "max_abs_error", "zero_torque_event", "zero_torque_ms",
           "envelope_held", "level_changes", "first_level", "level_before", "deserved_level",
           "new_level", "worst_on_time_share", "expected_timing_level", "loop_error",
           "second_plant_reasons",
           "held_after_clear", "first_held_zero", "filled_length", "torque_through",
           "parts_reasons", "latched_zero", "score_fault", "score_case", "k_of"]

FORCE_MARGIN_NM = 1.0      # allowed excess over the baseline's maximum error
DIAG_WINDOW_S = 1.0        # the level must appear this soon after the injection
ORPHAN_WAIT_S = 3.0        # orphans are counted this long after the run
SETTLE_S = 0.5             # stall: force is checked from resume + this on
ZERO_HOLD = 10             # zero torque must hold this many periods to count
ENVELOPE_SETTLE_S = 0.2    # bounded: back inside the envelope this soon after a trip
# restart: controller and DOB answer the new run this soon after its first state. The
# new plant (driver) is a new DDS participant, which each follower can answer only once
# it has matched it: that is discovery (docs/real-time.md, "Discovery": up to 0.54 s
# on the discovery bench), not the followers' own work, which is one period. Until a
# valid command arms the new run, the actuator holds zero torque.
RECOVERY_BOUND_S = 1.0
BASELINE_FRESH = 0.9       # a baseline with fewer on-time commands is run again, once
STALE = 3                  # diagnostic_msgs' STALE, beside sea_control.safety.Level


def level_name(level: int) -> str:
    """'OK', 'WARN', 'ERROR', 'STALE' (else the number)."""
    if level == STALE:
        return "STALE"
    try:
        return Level(level).name
    except ValueError:
        return str(level)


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


def first_held_zero(motor_torque, k_from: int, hold: int = ZERO_HOLD,
                    k_until: int | None = None) -> int | None:
    """The first period k >= ``k_from`` whose applied torque is exactly 0 and stays 0
    for ``hold`` periods (or up to ``k_until`` / the end); None if there is none."""
    u = np.asarray(motor_torque, float)
    end = u.size if k_until is None else min(int(k_until), u.size)
    for k in range(max(int(k_from), 0), end):
        if u[k] == 0.0:
            span = u[k:min(k + hold, end)]
            if span.size and np.all(span == 0.0):
                return k
    return None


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
    ``publish_s``), or the lateness of the whole span beyond its periods when that is
    more: the watchdog acts at the first tick past its timeout, the controller's
    stale-reference rule a number of samples on, so that is how late the enforcing
    loop itself could make it.
    """
    u = np.asarray(motor_torque, float)
    n = u.size
    k_zero = first_held_zero(u, k_from, hold, k_until)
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
    if measured:  # how late the plant's ticks from t_ref to the zero tick came
        i0 = int(np.searchsorted(np.where(np.isfinite(pub), pub, np.inf), t_ref_s))
        seg = pub[max(i0 - 1, 0):k_zero_tick + 1]
        seg = seg[np.isfinite(seg)]
        gaps = np.diff(seg)
        if gaps.size:
            # a wall-time deadline meets the longest gap; one counted in samples (the
            # controller's stale reference) meets the whole span's lateness
            delay = max(float(gaps.max()) - dt, float(seg[-1] - seg[0]) - gaps.size * dt, 0.0)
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


def latched_zero(motor_torque, k_from: int | None, within: int) -> tuple[int | None, str | None]:
    """(periods from ``k_from`` to the first of an unbroken run of exactly zero torque
    that lasts to the end of the trajectory, the reason it fails or None). ``within``:
    the most periods allowed; ``k_from`` None: the fault never reached a state."""
    if k_from is None:
        return None, "the sensor's fault reached no state (not injected)"
    u = np.asarray(motor_torque, float)
    end = filled_length(u)
    nonzero = np.flatnonzero(u[int(k_from):end] != 0.0)
    first_zero = int(nonzero[-1]) + 1 if nonzero.size else 0
    if int(k_from) + first_zero >= end:
        return None, "torque not latched at zero to the end"
    if first_zero > within:
        return first_zero, (f"zero torque latched {first_zero} periods after the first wrong "
                            f"state > bound {within}")
    return first_zero, None


def level_changes(diags, t_fault: float | None = None) -> list:
    """Every change of a node's level: [[node, 'WARN', message, t_s], ...] with t_s
    relative to ``t_fault`` (absolute if None). ``diags``: (node, level, message, t)."""
    out, last = [], {}
    for node, level, message, t in sorted(diags, key=lambda d: d[3]):
        if last.get(node) != level:
            last[node] = level
            rel = t - t_fault if t_fault is not None else t
            out.append([node, level_name(level), message, round(rel, 3)])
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
                   exclude=("/chaos_monitor",), only: str = "", says=()) -> str | None:
    """Whether a level in ``levels`` was reported within ``window_s`` of ``t_from``
    (by node ``only``, when given; with a message holding one of ``says``, when
    given: that status is about the fault): 'seen'; 'masked' when instead a higher level came
    from a node that already reported that higher level before ``t_from`` (a level
    shows the worst condition only, so a pre-existing ERROR hides a new WARN); None
    otherwise."""
    top = max(levels)
    masked = False
    for node, level, message, t in sorted(diags, key=lambda d: d[3]):
        if node in exclude or (only and node != only) or t < t_from or t > t_from + window_s:
            continue
        if level in levels and (not says or any(w in message for w in says)):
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


def worst_on_time_share(fresh, start: int = 0, stop: int | None = None,
                        window: int = 1000) -> float:
    """The lowest on-time share of ``fresh[start:stop]`` over windows of ``window``
    samples, half a window apart (1.0 with no sample)."""
    fresh = np.asarray(fresh, bool)[max(int(start), 0):stop]
    worst = 1.0
    for first in range(0, max(fresh.size - window, 0) + 1, window // 2 or 1):
        seg = fresh[first:first + window]
        if seg.size:
            worst = min(worst, float(seg.mean()))
    return worst


def filled_length(values) -> int:
    """The samples up to the last finite one: a run stopped early leaves its tail
    unfilled (nan)."""
    finite = np.flatnonzero(np.isfinite(np.asarray(values, float)))
    return int(finite[-1]) + 1 if finite.size else 0


def expected_timing_level(fresh, min_fresh_share: float, degraded_late_share: float,
                          window: int = 1000) -> int:
    """The level a run's timing deserves: ERROR if some window's on-time share is below
    ``min_fresh_share``, WARN if some window's late share is above
    ``degraded_late_share``, else OK (0)."""
    worst = worst_on_time_share(fresh, window=window)
    if worst < min_fresh_share:
        return Level.ERROR
    if 1.0 - worst > degraded_late_share:
        return Level.WARN
    return 0


def loop_error(fresh, safety, dt: float) -> bool:
    """Whether the periods of ``fresh`` (on time or not, ``dt`` [s] apart) met one of
    the actuator loop's own ERROR rules: the periods replayed through the actuator's
    own guard (``sea_control.actuator_guard.ActuatorGuard`` with the ``safety``
    section), each on-time period's command offered before its period, the first one
    arming the run as it arms a real one. True once the guard counts a timing loss
    (``OnTimeMonitor``) or a command watchdog trip."""
    from sea_control.actuator_guard import ActuatorGuard
    guard = ActuatorGuard(safety, dt, run_id=1)
    first = next((k for k, on_time in enumerate(fresh) if on_time), None)
    if first is None:
        return False
    for sample, on_time in enumerate(np.asarray(fresh, bool)[first:].tolist()):
        now = sample * dt
        if on_time:
            guard.command(now, sample, 0.0, run_id=1)
        guard.period(now, sample)
        if guard.counts["timing_losses"] or guard.counts["watchdog_trips"]:
            return True
    return False


def second_plant_reasons(seen: dict | None, t_end: float = math.inf) -> list[str]:
    """Why a second_plant run fails on the second plant itself (``seen``:
    runner.second_plant_seen): it must have published on ``state`` and reported, and
    no command may have answered its run, nor armed it, before ``t_end`` (monotonic:
    the followed run's last state; after it the second plant is the only one, and
    the followers take it as a restart, by the rule)."""
    if not seen or not seen.get("reported"):
        return ["the second plant never reported (no status from it)"]
    if not seen.get("resends"):
        return ["the second plant published no state (not injected)"]
    out = []
    answers = sum(1 for t in seen.get("answered_at", ()) if t < t_end)
    if answers:
        out.append(f"{answers} command(s) answered the second plant's run while the "
                   "followed run was live")
    armed = seen.get("armed_at")
    if armed is not None and armed < t_end:
        out.append("the second plant's run was armed while the followed run was live")
    return out


@dataclass
class Observed:
    """What one run showed besides its trajectory, as ``score_fault`` needs it.

    dt: sample time [s]; k_fault: the sample of the injection; diags: (node, level,
    message, t) of /diagnostics; t_fault: monotonic time of the injection;
    zero_bound_ms: timeout + one period; allowance_ms: added to it when the
    trajectory has no publish times; k_resume: sample of the resume (stall);
    t_ref_s: the time zero torque is measured from (None: the last command);
    recovered_s: followers' recovery (restart); orphans: processes left; rejected:
    non-finite commands at the plant (driver); envelope_nm: the spring-torque
    envelope; alive: the controller survived; expected_level: the level the timing
    deserves (faults with ``levels`` None); loop_error: the periods met one of the
    loop's own ERROR rules (``loop_error``: a timing window below
    ``min_fresh_share``, the command watchdog), so an ERROR is right even where the
    1 s windows of ``expected_level`` deserve less; min_fresh_share: the bound of the
    run's on-time share from the injection on (faults with ``timing_held``);
    intruder: what was seen of the second plant (second_plant); k_clear: the
    sample the fault's cause had gone by (zero_then_track: the bus back; None: no
    such moment); k_sensor_fault: the first state that carried the sensor's fault
    (latched; from the plant's summary); latch_within: the periods allowed from it to
    the latched zero; baseline_worst_share: the baseline's lowest on-time share of
    commands over 1 s windows (None: not known); starved_below: a baseline below
    this (``safety.min_fresh_share``) judges no force rule; followers_lost: the
    killed process held the other nodes too (``Fault.whole_process`` in a group:
    nothing lived on to report, so ``levels`` is not required, and no ERROR may
    follow); notes: reasons to fail found elsewhere.
    """
    dt: float
    k_fault: int = 0
    diags: list = field(default_factory=list)
    t_fault: float = 0.0
    zero_bound_ms: float = math.inf
    allowance_ms: float = 0.0
    k_resume: int | None = None
    t_ref_s: float | None = None
    recovered_s: float | None = None
    orphans: int = 0
    rejected: int = 0
    envelope_nm: float = math.inf
    alive: bool = True
    expected_level: int | None = None
    loop_error: bool = False
    min_fresh_share: float | None = None
    intruder: dict | None = None
    k_clear: int | None = None
    k_sensor_fault: int | None = None
    latch_within: int = 0
    baseline_worst_share: float | None = None
    starved_below: float = 0.0
    followers_lost: bool = False
    notes: list = field(default_factory=list)


def held_after_clear(k_clear: int | None, k_resume: int | None) -> str | None:
    """zero_then_track: why the zero does not show a latch (None: it does, or the
    fault has no moment its cause went): fewer than ZERO_HOLD samples between the
    cause's end (``k_clear``) and the resume (``k_resume``)."""
    if k_clear is None or k_resume is None:
        return None
    if k_resume - k_clear < ZERO_HOLD:
        return (f"{max(k_resume - k_clear, 0)} sample(s) between the bus back and the reset "
                f"(< {ZERO_HOLD}): the latch was not seen holding")
    return None


def torque_through(motor_torque, k_fault: int, k_resume: int | None) -> int:
    """zero_then_track: periods of non-zero torque between the fault's zero (the first
    one from ``k_fault`` on that holds ZERO_HOLD periods) and ``k_resume``: a zero
    that did not hold up to the resume. A shorter zero before it (the command
    watchdog's, a late controller's, while the fault was still on its way) is not
    the fault's."""
    u = np.asarray(motor_torque, float)
    stop = u.size if k_resume is None else min(int(k_resume), u.size)
    k_zero = first_held_zero(u, k_fault, ZERO_HOLD, stop)
    if k_zero is None:
        return 0
    return int(np.count_nonzero(u[k_zero:stop] != 0.0))


def parts_reasons(fault: Fault, diags, t_fault: float) -> list[str]:
    """A combined fault: each part's level rule within DIAG_WINDOW_S of the injection;
    a stalled part's within DIAG_WINDOW_S of the stall's end (STALL_S after the
    injection): with the controller killed nothing reads the stalled node while it is
    stopped (dob_stall_1s's WARN is the controller's, which stands by), and the node
    says its gap itself once it runs again."""
    out = []
    for name in fault.parts:
        part = FAULTS[name]
        window = DIAG_WINDOW_S + (STALL_S if part.kind == "track" and part.action == "stall"
                                  else 0.0)
        if part.levels and deserved_level(diags, part.levels, t_fault, window,
                                          only=part.level_from, says=part.level_says) is None:
            names = "/".join(level_name(v) for v in sorted(part.levels))
            out.append(f"{name}'s part: no {names} within {window:g} s")
    return out


def score_fault(fault: Fault, traj: dict | None, baseline_max_nm: float, obs: Observed) -> dict:
    """Score one fault run. ``traj``: the run's arrays (reference_torque,
    spring_torque, motor_torque, received, latency_s, optional publish_monotonic_s,
    fresh) or None when there is none. Returns the chaos.json entry."""
    dt, k_fault, diags, t_fault = obs.dt, obs.k_fault, obs.diags, obs.t_fault
    k_resume, recovered_s = obs.k_resume, obs.recovered_s
    reasons, out = list(obs.notes), {"zero_torque_ms": None, "recovered_s": recovered_s}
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
        elif kind in ("stall", "zero_then_track"):
            settle = int(round(SETTLE_S / dt))
            err_max = max_abs_error(err, (k_resume or n) + settle) if k_resume is not None \
                else math.nan
            if kind == "zero_then_track":
                if k_resume is None:
                    reasons.append("never resumed (no reset accepted, no new controller's "
                                   "command)")
                elif why := held_after_clear(obs.k_clear, k_resume):
                    reasons.append(why)
                if through := torque_through(traj["motor_torque"], k_fault, k_resume):
                    reasons.append(f"{through} period(s) of torque after the zero, before "
                                   "the resume: not held")
                if k_resume is not None and not np.any(
                        np.asarray(traj["motor_torque"], float)[k_resume:] != 0.0):
                    # zero torque tracks nothing, whatever a degraded baseline allows
                    reasons.append("no torque after the resume: the actuator never "
                                   "followed again")
        elif kind == "zero":
            err_max = max_abs_error(err, k_fault)  # reported, not scored
        elif kind == "bounded":
            err_max = max_abs_error(err, k_fault)
            why = envelope_held(traj["spring_torque"], traj["motor_torque"], k_fault, dt,
                                obs.envelope_nm)
            if why:
                reasons.append(why)
            if not obs.alive:
                reasons.append("controller died")
        elif kind == "latched":
            err_max = max_abs_error(err, k_fault)  # reported, not scored
            periods, why = latched_zero(traj["motor_torque"], obs.k_sensor_fault,
                                        obs.latch_within)
            out["latched_after_periods"] = periods
            if why:
                reasons.append(why)
            why = envelope_held(traj["spring_torque"], traj["motor_torque"], k_fault, dt,
                                obs.envelope_nm)
            if why:
                reasons.append(why)
        if fault.timing_held and obs.min_fresh_share is not None and "fresh" in traj:
            worst = worst_on_time_share(traj["fresh"], k_fault,
                                        filled_length(traj["spring_torque"]))
            out["worst_on_time_share"] = round(worst, 3)
            if worst < obs.min_fresh_share:
                reasons.append(f"on-time share {worst:.2f} < min_fresh_share "
                               f"{obs.min_fresh_share:g} in a 1 s window after the injection")
        if kind in ("track", "restart", "bringup", "stall", "zero_then_track"):
            starved = obs.baseline_worst_share
            if starved is not None and not starved >= obs.starved_below:
                reasons.append(f"baseline starved (on-time share "
                               f"{starved:.3f} < min_fresh_share "
                               f"{obs.starved_below:g} in a 1 s window: timing lost or a "
                               "stop latched): its force error cannot judge this run's")
            bound = baseline_max_nm + FORCE_MARGIN_NM
            if not (err_max <= bound):
                reasons.append(f"force error {err_max:.3f} N m > baseline "
                               f"{baseline_max_nm:.3f} + {FORCE_MARGIN_NM:g}")
        if kind in ("zero", "stall", "zero_then_track"):
            # zero_then_track: held (every sample) up to the resume
            ev = zero_torque_event(traj["motor_torque"], traj["received"], traj["latency_s"],
                                   k_fault, dt, pub, t_ref_s=obs.t_ref_s,
                                   k_until=k_resume if kind != "zero" else None,
                                   hold=ZERO_HOLD if kind == "stall" else n)
            if ev is None:
                reasons.append("torque never went to zero (and stayed)")
            else:
                z, tick_delay = ev
                out["zero_torque_ms"] = z
                bound = obs.zero_bound_ms + (tick_delay if pub is not None else obs.allowance_ms)
                out["zero_bound_ms"] = bound
                if not z <= bound:
                    reasons.append(f"zero torque after {z:.1f} ms > bound {bound:.1f} ms")
    if fault.kind == "restart" and not (recovered_s is not None
                                        and recovered_s <= RECOVERY_BOUND_S):
        reasons.append(f"followers recovered after {recovered_s} s (bound "
                       f"{RECOVERY_BOUND_S} s)" if recovered_s is not None
                       else "controller/DOB never followed the new plant")
    if fault.action == "second_plant":
        pub = None if traj is None else traj.get("publish_monotonic_s")
        pub = np.asarray(pub if pub is not None else [], float)
        pub = pub[np.isfinite(pub) & (pub > 0)]   # unsent samples: 0 in the plant's .npz
        reasons += second_plant_reasons(obs.intruder, float(pub.max()) if pub.size
                                        else math.inf)
    levels = frozenset() if obs.followers_lost else fault.levels
    if levels is None:  # the level the timing deserves
        want = obs.expected_level or 0
        if want:
            if first_level(diags, {want}, -math.inf, None) is None:
                reasons.append(f"timing deserves {level_name(want)}: never reported")
        elif first_level(diags, {Level.ERROR}, -math.inf, None) is not None \
                and not obs.loop_error:
            reasons.append("ERROR reported though timing was within bounds")
    elif levels:
        seen = deserved_level(diags, levels, t_fault, DIAG_WINDOW_S, only=fault.level_from,
                              says=fault.level_says)
        if seen is None:
            names = "/".join(level_name(v) for v in sorted(levels))
            by = f" from {fault.level_from}" if fault.level_from else ""
            about = f" saying {' or '.join(repr(w) for w in fault.level_says)}" \
                if fault.level_says else ""
            reasons.append(f"no {names}{by}{about} within {DIAG_WINDOW_S:g} s")
        elif seen == "masked":
            out["level_note"] = "masked: an ERROR already reported before the fault"
        elif first_level(diags, levels, t_fault - 1.5, 1.5) is not None:
            out["level_note"] = "that level was already reported before the fault"
    elif not fault.error_ok and fault.kind != "bringup":
        new = new_level(diags, Level.ERROR, t_fault)
        if new is not None:
            reasons.append(f"ERROR reported by {new[0]}")
    reasons += parts_reasons(fault, diags, t_fault)
    if obs.orphans:
        reasons.append(f"{obs.orphans} orphan process(es)")
    if obs.rejected:
        reasons.append(f"{obs.rejected} non-finite command(s) reached the plant")
    out.update(passed=not reasons, max_force_error_nm=err_max,
               baseline_max_force_error_nm=baseline_max_nm,
               baseline_worst_on_time_share=(None if obs.baseline_worst_share is None
                                             else round(obs.baseline_worst_share, 4)),
               diagnostics_levels=level_changes(diags, t_fault), orphans=int(obs.orphans),
               detail="; ".join(reasons) if reasons else "ok")
    return out




def k_of(t: float, traj: dict | None, t0: float | None, dt: float) -> int:
    """The sample of monotonic time ``t``: from the trajectory's publish times when
    it has them, else counted from ``t0`` (the arming) in periods."""
    if traj is not None and "publish_monotonic_s" in traj:
        pub = np.asarray(traj["publish_monotonic_s"], float)
        return int(np.searchsorted(np.where(np.isfinite(pub), pub, np.inf), t))
    return max(int(round((t - t0) / dt)), 0) if t0 is not None else 0


def score_case(fault: Fault, res, baseline_max: float, run) -> dict:
    """The chaos.json entry of one run: ``res`` (context.Measurements) scored with
    the bench's context ``run`` (context.ChaosRun); the run's context in brackets
    after the reasons in ``detail``."""
    dt, safety = run.dt, run.cfg.safety
    traj, t0 = res.traj, res.t_arm
    timed = traj is not None and "publish_monotonic_s" in traj
    k_fault = k_of(res.t_fault, traj, t0, dt) if res.t_fault is not None else 0
    if fault.kind == "bringup" and res.traj_source:
        k_fault = 0   # the monitor's trajectory holds only the samples before the signal
    if fault.kind == "restart" and traj is not None:
        k_fault = 0
    expected, loop_lost = None, False
    if fault.levels is None and traj is not None and "fresh" in traj:
        expected = expected_timing_level(traj["fresh"], safety.min_fresh_share,
                                         safety.degraded_late_share)
        loop_lost = loop_error(traj["fresh"], safety, dt)
    t_ref = None
    if res.t_ref is not None:
        t_ref = res.t_ref if timed else k_fault * dt
    obs = Observed(dt=dt, k_fault=k_fault, diags=res.diags, t_fault=res.t_fault or 0.0,
                   zero_bound_ms=(safety.command_timeout_s + dt) * 1e3,
                   allowance_ms=run.machine_p99_s * 1e3,
                   k_resume=k_of(res.t_resume, traj, t0, dt) if res.t_resume is not None
                   else None,
                   t_ref_s=t_ref, recovered_s=res.recovered_s, orphans=res.orphans,
                   rejected=res.rejected, envelope_nm=safety.spring_torque_limit_nm,
                   alive=res.alive, expected_level=expected, loop_error=loop_lost,
                   min_fresh_share=safety.min_fresh_share if fault.timing_held else None,
                   intruder=res.intruder,
                   k_clear=k_of(res.t_clear, traj, t0, dt) if res.t_clear is not None else None,
                   k_sensor_fault=(res.summary or {}).get("deflection_fault_sample"),
                   latch_within=round(safety.deflection_check_window_s / dt) + 1,
                   baseline_worst_share=run.baseline_worst_share,
                   starved_below=safety.min_fresh_share, followers_lost=res.followers_lost,
                   notes=list(res.notes))
    entry = score_fault(fault, traj, baseline_max, obs)
    extras = [f"domain {res.domain}", run.baseline_note]
    bound = entry.pop("zero_bound_ms", None)
    if bound is not None:
        extras.append(f"zero bound {bound:.1f} ms = timeout + period + "
                      + (("the plant's tick delay" if res.path == "plant" else
                          "the longest gap between the driver's states") if timed
                         else "the bare loop's p99 lateness (times t0 + k dt: no "
                              "publish_monotonic_s)"))
    worst = entry.pop("worst_on_time_share", None)
    if worst is not None:
        extras.append(f"worst 1 s on-time share after the injection {worst:.3f}")
    if res.intruder:
        seen = res.intruder
        armed = seen.get("armed_at")
        extras.append(f"second plant: {seen.get('resends', 0)} resends of its state 0, "
                      f"{len(seen.get('answered_at', ()))} commands of its run, "
                      + ("never armed" if armed is None else
                         f"armed {armed - (res.t_fault or 0.0):+.2f} s from the injection"))
    note = entry.pop("level_note", None)
    if note:
        extras.append(note)
    if expected is not None:
        extras.append(f"timing deserves {level_name(expected)}")
    if res.summary:
        extras.append(f"fresh {res.summary.get('fresh_ratio', float('nan')):.3f}")
        if res.summary.get("faults"):
            extras.append(f"plant faults {res.summary['faults']}"[:120])
    extras += res.info
    if res.param_note:
        extras.append(res.param_note)
    if res.traj_source:
        extras.append(f"force from {res.traj_source}")
    entry["detail"] = entry["detail"] + " [" + "; ".join(e for e in extras if e) + "]"
    return entry
