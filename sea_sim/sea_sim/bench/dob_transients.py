"""The DOB lost and taken back around a transient, in-process, with the controller
node's supervisor deciding (docs/safety.md, "The DOB taken back", "The DOB lost").

    python -m sea_sim.bench.dob_transients [--set SECTION.KEY=VALUE ...] [--out FILE]

Writes ``results/dob_transients.json`` and prints its tables:

* ``take_back``: per mode and event (scenario 1's square edge at 1 s and its 1 N m
  D_l step at 3.5 s, scenario 3's D_l step), the estimate stale from 0.1 s before
  the event and the DOB back 0-11 samples after it: peak |spring torque| [N m]
  with the compensation entered at once (``dob_ramp_in_s`` 0) and ramped (the
  configured value), beside the runs whose DOB was never lost or never came back;
* ``drop``: the estimate stale from j samples after the edge and never back, the
  law taking up the last compensation (``dob_ramp_in_s`` 0) or the low-passed one;
* ``noise``: the sweep's largest deflection noise (2e-5 rad), eight seeds: the DOB
  dropped and taken back in one period, and stale for 0.1 s in mid-plateau;
* ``steady_disturbance``: scenario 3 with a 10 N m spring disturbance, the
  estimate stale for 60 ms at 0.2 s: the largest force error of each 0.25 s.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import MODES, ForceController
from sea_control.params import ConfigError, load_stack_config
from sea_control.safety import DegradeSupervisor
from sea_sim.sim.inprocess import build_plant

__all__ = ["dob_taken_back", "dropped_and_taken_back_in_one_period", "main"]

NOISE_RAD = 2e-5   # the sweep's largest deflection noise (config/stress_plants.yaml)


def with_ramp(cfg, ramp_in_s):
    return cfg if ramp_in_s is None else dataclasses.replace(
        cfg, safety=dataclasses.replace(cfg.safety, dob_ramp_in_s=ramp_in_s))


def dob_taken_back(cfg, sc, mode, stale_from, fresh_from, ramp_in_s=None, noise_rad=0.0,
                   seed=1, peak_from=50, errors=False):
    """Scenario ``sc`` under ``mode`` with the controller node's supervisor: the DOB
    estimate stale from sample ``stale_from`` (its DOB node stalled) and fresh again
    from ``fresh_from`` (``dob_warmup_s`` later the DOB comes back); ``noise_rad``:
    white noise on the measured deflection. Returns the largest |spring torque|
    [N m] from ``stale_from`` + ``peak_from`` to ``stale_from`` + 450 and the
    sample the DOB came back at (``errors``: also |reference - spring torque| of
    every sample)."""
    cfg = with_ramp(cfg, ramp_in_s)
    dt, k_s = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant, ctrl = build_plant(cfg, sc), ForceController(cfg, mode)
    supervisor = DegradeSupervisor.from_params(cfg.safety, dt)
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    peak, back_at, err = 0.0, None, []
    rng = np.random.default_rng(seed)
    for k in range(stale_from + 450):
        y = plant.state().deflection + (rng.normal(0.0, noise_rad) if noise_rad else 0.0)
        d = dob.step(y, plant.applied_torque)
        ref = sc.reference(k * dt) / k_s
        estimate_sample = 0 if stale_from <= k < fresh_from else k
        health = supervisor.decide(mode, True, k, estimate_sample, True, True)
        if health.mode != ctrl.mode:
            ctrl.set_mode(health.mode, ref, y, d)
            if health.mode == mode:
                back_at = k
        plant.step(ctrl.step(ref, y, d).motor_torque, sc.spring_disturbance,
                   sc.link_disturbance)
        tau = plant.state().spring_torque
        if errors:
            err.append(abs(sc.reference((k + 1) * dt) - tau))
        if k > stale_from + peak_from:
            peak = max(peak, abs(tau))
    return (peak, back_at, err) if errors else (peak, back_at)


def dropped_and_taken_back_in_one_period(cfg, sc, mode, seed, switch=True):
    """Largest |spring torque| [N m] after 0.95 s of ``sc`` with NOISE_RAD on the
    deflection, the DOB dropped and taken back at 0.9 s in the same period (the
    limit of a one-period dropout) if ``switch``."""
    dt = cfg.sample_time_s
    plant, ctrl = build_plant(cfg, sc), ForceController(cfg, mode)
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    rng, peak = np.random.default_rng(seed), 0.0
    for k in range(1500):
        y = plant.state().deflection + rng.normal(0.0, NOISE_RAD)
        d = dob.step(y, plant.applied_torque)
        ref = sc.reference(k * dt) / cfg.plant.spring_stiffness
        if switch and k == 900:
            ctrl.set_mode(MODES[mode].law, ref, y, d)
            ctrl.set_mode(mode, ref, y, d)
        plant.step(ctrl.step(ref, y, d).motor_torque, sc.spring_disturbance,
                   sc.link_disturbance)
        if k > 950:
            peak = max(peak, abs(plant.state().spring_torque))
    return peak


# (scenario, sample of the event, first stale sample): the DOB is back 19 samples
# after the estimate is fresh again (dob_warmup_s = 20 ms at 1 kHz)
EVENTS = {"edge, row 1": ("1", 1000, 900), "D_l step, row 1": ("1", 3500, 3400),
          "D_l step, row 3": ("3", 3500, 3400)}
BACK_AFTER = (0, 1, 2, 4, 7, 11)
DROP_AFTER = (1, 2, 3, 4, 6, 9, 14, 24)


def _r(x):
    return round(float(x), 2)


def take_back_table(cfg, scenario):
    warm = max(1, round(cfg.safety.dob_warmup_s / cfg.sample_time_s)) - 1
    out = {}
    for mode in ("mpc_dob", "ff_pid_dob", "pid_dob"):
        for event, (row, at, stale) in EVENTS.items():
            sc = scenario(row)
            cell = {"never_lost": _r(dob_taken_back(cfg, sc, mode, stale, stale)[0]),
                    "never_back": _r(dob_taken_back(cfg, sc, mode, stale, stale + 450)[0])}
            for label, ramp in (("at_once", 0.0), ("ramped", None)):
                cell[label] = [_r(dob_taken_back(cfg, sc, mode, stale, at + j - warm, ramp)[0])
                               for j in BACK_AFTER]
            out[f"{mode} / {event}"] = cell
    return out


def drop_table(cfg, scenario):
    out = {}
    for mode in ("mpc_dob", "ff_pid_dob"):
        for event, (row, at, _) in list(EVENTS.items())[:2]:
            sc = scenario(row)
            out[f"{mode} / {event}"] = {
                label: [_r(dob_taken_back(cfg, sc, mode, at + j, 10**9, ramp, peak_from=-60)[0])
                        for j in DROP_AFTER]
                for label, ramp in (("last_taken_up", 0.0), ("low_passed", None))}
    return out


def noise_table(cfg, scenario):
    sc, seeds, out = scenario("1"), range(1, 9), {}
    for mode in ("ff_pid_dob", "mpc_dob"):
        out[f"{mode} / one-period dropout"] = {
            "no_switch": [_r(dropped_and_taken_back_in_one_period(cfg, sc, mode, s, False))
                          for s in seeds],
            **{label: [_r(dropped_and_taken_back_in_one_period(with_ramp(cfg, ramp), sc,
                                                                mode, s)) for s in seeds]
               for label, ramp in (("at_once", 0.0), ("ramped", None))}}
        out[f"{mode} / stale 0.1 s mid-plateau"] = {
            label: [_r(dob_taken_back(cfg, sc, mode, 1400, fresh, ramp, NOISE_RAD, s)[0])
                    for s in seeds]
            for label, fresh, ramp in (("never_lost", 1400, None), ("at_once", 1482, 0.0),
                                       ("ramped", 1482, None))}
    return out


def steady_disturbance_table(cfg, scenario):
    sc = scenario("3")
    sc = dataclasses.replace(
        sc, spring_disturbance=dataclasses.replace(sc.spring_disturbance, shape="step",
                                                   amplitude_nm=10.0, start_s=0.0),
        link_disturbance=dataclasses.replace(sc.link_disturbance, amplitude_nm=0.0))
    out = {}
    for mode in ("mpc_dob", "ff_pid_dob"):
        for label, fresh, ramp in (("never_lost", 200, None), ("at_once", 260, 0.0),
                                   ("ramped", 260, None)):
            err = dob_taken_back(cfg, sc, mode, 200, fresh, ramp, errors=True)[2]
            out.setdefault(mode, {})[label] = [_r(max(err[i:i + 250]))
                                               for i in range(250, len(err), 250)]
    return out


def _markdown(result) -> str:
    lines = []
    for name, table in (("take_back", result["take_back"]), ("drop", result["drop"]),
                        ("noise", result["noise"]),
                        ("steady_disturbance", result["steady_disturbance"])):
        lines.append(f"\n{name}:")
        for key, cell in table.items():
            lines.append(f"  {key}: " + "; ".join(f"{k} {v}" for k, v in cell.items()))
    return "\n".join(lines)


def main(argv=None) -> int:
    from sea_control.scenario import load_scenario_param
    from sea_sim.paper.table3 import apply_overrides
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.dob_transients", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one stack key, e.g. mpc.sample_time_s=0.001 (repeatable)")
    ap.add_argument("--out", default="results/dob_transients.json")
    a = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_stack_config(), a.set)
    except ConfigError as e:
        print(f"dob_transients: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    result = {"overrides": a.set, "back_after_event_samples": list(BACK_AFTER),
              "drop_after_edge_samples": list(DROP_AFTER),
              "take_back": take_back_table(cfg, load_scenario_param),
              "drop": drop_table(cfg, load_scenario_param),
              "noise": noise_table(cfg, load_scenario_param),
              "steady_disturbance": steady_disturbance_table(cfg, load_scenario_param)}
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(_markdown(result))
    print(f"\n{result['wall_s']} s; wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
