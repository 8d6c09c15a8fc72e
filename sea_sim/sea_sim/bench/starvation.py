"""A starved control loop, in this process: which law survives it, and the stop.

On an overloaded host the real-time graph answers only some of the plant's states,
late, in bursts (docs/real-time.md: 0-12 % fresh commands, commands built from
states 10-40 ms old, the spring past the +-30 N m envelope). This bench replays
such starvation deterministically, without processes: which mode stays inside
the envelope (the timing fallback's choice), and what the stop that latches zero
torque in a loop whose watchdog keeps tripping (``safety.StarvationStop``) does.

The loop is the real-time graph's, with the same rule objects:

* the plant ticks every period and applies what the actuator guard
  (``sea_control.actuator_guard.ActuatorGuard``, the plant node's and the CAN
  drivers' own) chooses: at tick k+1 the command answering state k if one came
  ("fresh"), else the newest command (held, or with ``safety.late_command: plan``
  the move its MPC planned) until the watchdog (plant time since the state that
  command answered) gives zero torque; the starvation stop latches zero torque
  when the watchdog trips too often (the torque pulsing), the envelope at
  |K theta_d| > the limit;
* the controller runs only in the periods the starvation pattern gives it; it
  then answers the newest state, ``answer_delay`` periods before the tick that
  applies it, through the controller node's own loop
  (``sea_control.control_loop.ControlLoop``: timing lost -> the fallback mode,
  missed states caught up or the laws restarted from zero);
* the DOB sees every state (it is not starved: the optimistic case for the DOB
  modes; with timing lost they drop it anyway).

The pattern is a two-state chain per period, controller scheduled or starved,
with geometric stretches: ``mean_gap_periods`` starved on average, and as many
scheduled as give the long-run ``scheduled_share``.

    python -m sea_sim.bench.starvation                 # the sweep -> results/starvation.json
    python -m sea_sim.bench.starvation --quick         # fewer cases (a minute)
    python -m sea_sim.bench.starvation --set safety.timing_fallback_mode=without_dob --out x.json
    python -m sea_sim.bench.starvation --markdown now=results/starvation.json before=x.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from sea_control.actuator_guard import ActuatorGuard
from sea_control.control_loop import ControlLoop
from sea_control.dob import DisturbanceObserver
from sea_control.params import StackConfig, load_stack_config
from sea_control.scenario import Scenario, load_scenario_param
from sea_sim.sim.inprocess import build_plant

__all__ = ["Starvation", "answer_pattern", "StarvedRun", "run_starved", "sweep",
           "zero_torque_rms_error", "is_unsafe", "summarize", "markdown_table", "main"]


@dataclass(frozen=True)
class Starvation:
    scheduled_share: float   # long-run share of periods in which the controller runs
    mean_gap_periods: float  # mean length of a starved stretch [periods]
    answer_delay: int = 1    # state k's answer is applied at tick k + answer_delay (1: fresh)
    seed: int = 0
    onset_s: float = 0.5     # the loop runs unbroken until then (ten timing windows)


def answer_pattern(n: int, s: Starvation, period_s: float) -> np.ndarray:
    """``answers[t]``: the state whose command reaches the plant before tick t
    (-1: none): every state answered fresh until ``onset_s``, then starved.
    Deterministic for a given ``s``."""
    rng = np.random.default_rng(s.seed)
    answers = np.full(n + 1, -1, dtype=np.int64)
    onset = min(int(round(s.onset_s / period_s)), n)
    answers[1:onset + 1] = np.arange(onset)
    if s.scheduled_share <= 0:
        return answers
    p_end_gap = 1.0 / max(s.mean_gap_periods, 1.0)
    # mean scheduled stretch that gives the share: r / (r + g) = share
    mean_run = s.mean_gap_periods * s.scheduled_share / max(1.0 - s.scheduled_share, 1e-12)
    p_end_run = 1.0 / max(mean_run, 1.0) if s.scheduled_share < 1 else 0.0
    scheduled = True
    for t in range(onset + 1, n + 1):
        if scheduled:
            k = t - s.answer_delay
            if k >= 0:
                answers[t] = k
            scheduled = rng.random() >= p_end_run
        else:
            scheduled = rng.random() < p_end_gap
    return answers


@dataclass
class StarvedRun:
    fresh_share: float          # share of ticks that applied a fresh command
    zero_torque_share: float    # share of ticks at zero torque (watchdog, stop, envelope)
    rms_error_nm: float
    max_abs_error_nm: float
    max_abs_spring_torque_nm: float
    watchdog_trips: int              # zero torque after a commanded period, over the run
    envelope_fault_s: float | None   # when the envelope latched [s], None: never
    stop_fault_s: float | None       # when the starvation stop latched [s], None: never


def run_starved(cfg: StackConfig, scenario: Scenario, mode: str, s: Starvation,
                duration_s: float | None = None) -> StarvedRun:
    """``scenario`` under ``mode`` with the controller starved as ``s`` says, under
    the safety rules of ``cfg`` (``safety.stop_watchdog_trips`` 0: no starvation stop)."""
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    safety = cfg.safety
    n = int(round((duration_s or scenario.duration_s) / dt))
    plant = build_plant(cfg, scenario)
    loop = ControlLoop(cfg, mode)            # the controller node's own loop
    dob = DisturbanceObserver.from_params(loop.controller.nominal, cfg.dob, dt)
    guard = ActuatorGuard(safety, dt, run_id=0)
    answers = answer_pattern(n, s, dt)

    deflection = np.zeros(n)
    applied_before = np.zeros(n)   # torque applied over [k-1, k)
    estimate = np.zeros(n)
    answered_seq = np.full(n, -1)  # the command applied over [k-1, k) answered this state
    reference = np.array([scenario.reference(k * dt) / k_spring for k in range(n)])
    force = np.zeros(n)
    zero = 0
    applied_seq = -1
    last_k = -1
    envelope_at = stop_at = None
    for k in range(n):
        deflection[k], applied_before[k] = plant.deflection, plant.applied_torque
        answered_seq[k] = applied_seq
        estimate[k] = dob.step(deflection[k], applied_before[k])
        force[k] = k_spring * deflection[k]
        # the controller's answer that reaches the plant before tick k + 1
        j = int(answers[k + 1])
        if j > last_k:
            # the loop answers state j (the states it skipped are bridged inside)
            out = loop.step(reference[j], j, estimate[j], j, j, deflection[j],
                            applied_before[j], int(answered_seq[j]))
            last_k = j
            # what the command carries, offered when it reaches the plant
            guard.command(k * dt, j, out.motor_torque, out.planned_motor_torque)
        # tick k + 1: the actuator's choice, the guard's (as the plant node and drivers)
        decision = guard.period((k + 1) * dt, k)
        if decision.fresh:
            applied_seq = k
        if stop_at is None and guard.starved.fault is not None:
            stop_at = (k + 1) * dt
        torque = decision.torque_nm
        zero += torque == 0.0
        plant.step(torque, scenario.spring_disturbance, scenario.link_disturbance)
        if envelope_at is None and guard.spring_torque(k_spring * plant.deflection) \
                and guard.envelope.fault is not None:
            envelope_at = (k + 1) * dt
    err = reference * k_spring - force
    return StarvedRun(guard.counts["fresh_periods"] / n, zero / n,
                      float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))),
                      float(np.max(np.abs(force))), guard.counts["watchdog_trips"],
                      envelope_at, stop_at)


def _case(args) -> dict:
    cfg, name, mode, s, duration_s = args
    r = run_starved(cfg, load_scenario_param(name), mode, s, duration_s)
    return {"scenario": name, "mode": mode, **asdict(s), **asdict(r)}


def sweep(cfg: StackConfig, modes, scenarios, shares, gaps, delays, seeds,
          duration_s: float | None, jobs: int = 1) -> list[dict]:
    """Every combination, one run each (``jobs`` worker processes)."""
    cases = [(cfg, name, mode, Starvation(share, gap, delay, seed), duration_s)
             for name in scenarios for mode in modes for share in shares for gap in gaps
             for delay in delays for seed in seeds]
    if jobs <= 1:
        return [_case(c) for c in cases]
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(_case, cases, chunksize=4))


def zero_torque_rms_error(cfg: StackConfig, name: str, duration_s: float | None) -> float:
    """RMS force error [N m] of the scenario with the motor at zero torque throughout
    (what safe torque off gives)."""
    scenario = load_scenario_param(name)
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = build_plant(cfg, scenario)
    n = int(round((duration_s or scenario.duration_s) / dt))
    err = np.zeros(n)
    for k in range(n):
        err[k] = scenario.reference(k * dt) - k_spring * plant.deflection
        plant.step(0.0, scenario.spring_disturbance, scenario.link_disturbance)
    return float(np.sqrt(np.mean(err ** 2)))


def is_unsafe(row: dict, limit_nm: float, zero_torque_rms: dict) -> bool:
    """The spring left the envelope, or the loop tracked worse (RMS) than zero torque
    would have: the control did more harm than safe torque off."""
    return (row["max_abs_spring_torque_nm"] > limit_nm
            or row["rms_error_nm"] >= zero_torque_rms[row["scenario"]])


def summarize(rows: list[dict], limit_nm: float, zero_torque_rms: dict) -> dict:
    """Per mode and fresh-share bin (0.05 wide): runs, unsafe runs (``is_unsafe``),
    envelope crossings, the largest spring torque and the median RMS error."""
    out = {}
    for mode in sorted({r["mode"] for r in rows}):
        table = {}
        for lo in np.round(np.arange(0.0, 1.0, 0.05), 2):
            sel = [r for r in rows if r["mode"] == mode and lo <= r["fresh_share"] < lo + 0.05]
            if not sel:
                continue
            table[f"{lo:.2f}"] = {
                "runs": len(sel),
                "unsafe": sum(is_unsafe(r, limit_nm, zero_torque_rms) for r in sel),
                "envelope_crossed": sum(r["max_abs_spring_torque_nm"] > limit_nm for r in sel),
                "stopped": sum(r["stop_fault_s"] is not None for r in sel),
                "max_spring_torque_nm": max(r["max_abs_spring_torque_nm"] for r in sel),
                "median_rms_error_nm": float(np.median([r["rms_error_nm"] for r in sel]))}
        out[mode] = table
    return out


def markdown_table(results: dict[str, dict]) -> str:
    """Per mode, one row per results file (label -> the JSON of a sweep): runs,
    unsafe runs, envelope crossings, stops latched, the largest spring torque and the
    median / worst RMS error."""
    lines = ["| mode | safety values | runs | unsafe | past the envelope | stopped (latched) "
             r"| max \|spring torque\| [N m] | RMS error median / max [N m] |",
             "|---|---|---|---|---|---|---|---|"]
    modes = sorted({r["mode"] for res in results.values() for r in res["runs"]})
    for mode in modes:
        for label, res in results.items():
            runs = [r for r in res["runs"] if r["mode"] == mode]
            if not runs:
                continue
            limit = res["safety"]["spring_torque_limit_nm"]
            zero = res["zero_torque_rms_error_nm"]
            rms = [r["rms_error_nm"] for r in runs]
            lines.append(
                f"| {mode} | {label} | {len(runs)} "
                f"| {sum(is_unsafe(r, limit, zero) for r in runs)} "
                f"| {sum(r['max_abs_spring_torque_nm'] > limit for r in runs)} "
                f"| {sum(r['stop_fault_s'] is not None for r in runs)} "
                f"| {max(r['max_abs_spring_torque_nm'] for r in runs):.1f} "
                f"| {np.median(rms):.2f} / {max(rms):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.starvation", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", default=None, help="stack parameters YAML (default: embedded)")
    ap.add_argument("--modes", default="mpc,ff_pid,mpc_dob,ff_pid_dob")
    ap.add_argument("--scenarios", default="1,3")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one stack key for this sweep, e.g. "
                         "safety.timing_fallback_mode=without_dob (repeatable)")
    ap.add_argument("--duration", type=float, default=4.0,
                    help="seconds of each scenario (4: two square periods)")
    ap.add_argument("--quick", action="store_true", help="fewer cases")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--out", default="results/starvation.json")
    ap.add_argument("--markdown", nargs="+", metavar="LABEL=JSON",
                    help="print the per-mode table of these sweeps and exit")
    a = ap.parse_args(argv)
    if a.markdown:
        try:
            results = {item.partition("=")[0]: json.loads(Path(item.partition("=")[2])
                                                          .read_text())
                       for item in a.markdown}
        except (OSError, ValueError) as e:
            print(f"starvation: --markdown: {e}", file=sys.stderr)
            return 2
        try:
            print(markdown_table(results))
        except (KeyError, TypeError) as e:
            print(f"starvation: --markdown: not a sweep of this version (no {e})",
                  file=sys.stderr)
            return 2
        return 0
    try:
        cfg = load_stack_config(a.params)
        for item in a.set:
            key, sep, value = item.partition("=")
            section, dot, name = key.partition(".")
            if not (sep and dot):
                raise ValueError(f"--set {item!r}: expected SECTION.KEY=VALUE")
            cfg = cfg.with_section(section, **{name: yaml.safe_load(value)})
    except (OSError, ValueError, TypeError, AttributeError) as e:
        print(f"starvation: {e}", file=sys.stderr)
        return 2
    modes = [m for m in a.modes.split(",") if m]
    scenarios = [s for s in a.scenarios.split(",") if s]
    if a.quick:
        shares, gaps, delays, seeds = (0.2, 0.5, 0.8), (3, 10), (1, 2), (0,)
    else:
        shares = (0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
        gaps, delays, seeds = (2, 5, 20, 100), (1, 2, 3), (0,)
    t0 = time.perf_counter()
    rows = sweep(cfg, modes, scenarios, shares, gaps, delays, seeds, a.duration, a.jobs)
    zero_rms = {s: zero_torque_rms_error(cfg, s, a.duration) for s in scenarios}
    limit = cfg.safety.spring_torque_limit_nm
    result = {"duration_s": a.duration,
              "overrides": a.set, "safety": asdict(cfg.safety), "scenarios": scenarios,
              "zero_torque_rms_error_nm": zero_rms,
              "summary": summarize(rows, limit, zero_rms),
              "runs": rows, "wall_s": time.perf_counter() - t0}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    for mode, table in result["summary"].items():
        print(mode)
        for lo, row in table.items():
            print(f"  fresh {lo}: {row['unsafe']}/{row['runs']} unsafe, "
                  f"{row['envelope_crossed']} past the envelope, "
                  f"{row['stopped']} stopped (latched), max |tau_s| "
                  f"{row['max_spring_torque_nm']:.1f} N m, "
                  f"median RMS {row['median_rms_error_nm']:.2f} N m")
    print(f"wrote {out} ({len(rows)} runs, {result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
