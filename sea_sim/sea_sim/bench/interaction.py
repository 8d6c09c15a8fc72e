"""Interaction figures in-process: an application's setpoints at its own rate, an
impedance rendered on the link, a person moving a transparent link. The control
loop is the nodes' own (sea_control.control_loop, reference_source 'setpoint', on
a simulated clock), the plant sea_sim.sim.plant without link gravity, the DOB
sea_control.dob; no ROS.

    python -m sea_sim.bench.interaction            # make interaction
    python -m sea_sim.bench.interaction --quick    # shorter runs

Writes ``results/interaction.json``:

    {"setpoint_tracking": {"<rate_hz>": {"<mode>": {
         "rms_nm",            # spring torque against the application's signal
         "scenario_rms_nm",   # the same signal as a per-sample scenario reference (lockstep)
         "ratio",             # rms_nm / scenario_rms_nm (target: <= 1.05 at 100 Hz)
         "between",           # safety.setpoint_between of those (the shipped value)
         "linear_rms_nm", "linear_ratio"}}},   # the same with setpoint_between: linear
     "impedance": {"<K>": {"<mode>": {
         "commanded_nm_per_rad", "apparent_nm_per_rad",   # external step / link angle it leaves
         "relative_error"}}},                             # target: <= 0.05
     "transparency": {"<mode>": {"<f_hz>": {
         "rms_interaction_nm",      # the spring torque on the link (target: <= 0.1 at 1 Hz)
         "rms_person_torque_nm"}}},  # the person's, with the link's own inertia and damping
     "signal", "person", "setpoint_jitter", "duration_s", "modes"}

The signal: a 1 Hz sine of 5 N m peak, sent as setpoints every 1 / rate s with
arrival jitter up to 20 % of that period (seeded), each taken when it arrives. The person: a position source 0.3 rad sin(2 pi f t)
through their own stiffness and damping (PERSON), felt as a link torque computed
from the link's state at the start of each period.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import sys
from pathlib import Path

import numpy as np

from sea_control.control_loop import ControlLoop
from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import MODES
from sea_control.impedance import Impedance
from sea_control.nominal_model import NominalPlant
from sea_control.params import ConfigError, StackConfig, load_stack_config
from sea_sim.sim.plant import SeaPlant

__all__ = ["run", "setpoint_tracking", "apparent_stiffness", "transparency", "main",
           "SIGNAL", "PERSON"]

SIGNAL = {"amplitude_nm": 5.0, "frequency_hz": 1.0}
PERSON = {"amplitude_rad": 0.3, "stiffness_nm_per_rad": 200.0, "damping_nm_s_per_rad": 2.0}
JITTER = 0.2          # arrival jitter, share of the setpoint period
RUN_ID = 1


def signal_nm(t: float) -> float:
    return SIGNAL["amplitude_nm"] * math.sin(2.0 * math.pi * SIGNAL["frequency_hz"] * t)


def run(cfg: StackConfig, mode: str, duration_s: float, *, setpoints=None, reference=None,
        link_torque=None) -> dict:
    """One run of ``duration_s``: ``setpoints`` [(arrival_s, torque_nm, Impedance | None)]
    sorted by arrival (real time, reference_source 'setpoint'), or ``reference``
    (t -> N m, each sample's, lockstep); ``link_torque`` (plant -> N m on the link,
    read at each period's start). Returns arrays t, spring_torque, link_angle,
    link_torque."""
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    dob = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob, dt)
    clock = [0.0]
    loop = ControlLoop(cfg, mode, "realtime" if setpoints is not None else "lockstep",
                       clock=lambda: clock[0],
                       reference_source="setpoint" if setpoints is not None else "scenario")
    loop.activate()
    n = round(duration_s / dt)
    out = {k: np.zeros(n) for k in ("t", "spring_torque", "link_angle", "link_torque")}
    j = 0
    for k in range(n):
        t = k * dt
        while setpoints is not None and j < len(setpoints) and setpoints[j][0] <= t:
            clock[0] = setpoints[j][0]   # taken when it arrives, as a node's callback is
            loop.offer_setpoint(setpoints[j][1], setpoints[j][2])
            j += 1
        clock[0] = t
        y, applied = plant.deflection, plant.applied_torque
        d_hat = dob.step(y, applied)
        if setpoints is not None:
            loop.offer_estimate(k, d_hat, RUN_ID)
            cmd = loop.offer_state(k, y, applied, k - 1, run_id=RUN_ID,
                                   link_angle_rad=float(plant.x[2]),
                                   link_velocity_rad_s=float(plant.x[3]))
        else:
            cmd = loop.step(reference(t) / K, k, d_hat, k, k, y, applied, k - 1,
                            run_id=RUN_ID)
        tau_link = 0.0 if link_torque is None else link_torque(plant)
        out["t"][k], out["link_torque"][k] = t, tau_link
        plant.step(cmd.motor_torque, 0.0, tau_link)
        out["spring_torque"][k], out["link_angle"][k] = K * plant.deflection, plant.x[2]
    return out


def held(law: Impedance, duration_s: float, rate_hz: float = 100.0) -> list:
    """The same impedance sent at ``rate_hz`` (a setpoint not renewed goes stale)."""
    return [(i / rate_hz, law.feedforward_nm, law) for i in range(int(duration_s * rate_hz) + 1)]


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def setpoint_tracking(cfg, mode, rate_hz, duration_s, seed=1) -> dict:
    """The signal sent as setpoints at ``rate_hz`` against the same signal as a
    scenario, with the shipped ``safety.setpoint_between`` and with ``linear``; the
    first second (the start from rest) left out of each."""
    rng = random.Random(seed)
    period = 1.0 / rate_hz
    sent = [i * period for i in range(int(duration_s * rate_hz) + 1)]
    setpoints = [(s + rng.uniform(0.0, JITTER * period), signal_nm(s), None) for s in sent]
    setpoints.sort(key=lambda e: e[0])
    ref = run(cfg, mode, duration_s, reference=signal_nm)
    keep = ref["t"] >= 1.0
    want = np.array([signal_nm(t) for t in ref["t"]])
    base = _rms((want - ref["spring_torque"])[keep])
    out = {"scenario_rms_nm": round(base, 6), "between": cfg.safety.setpoint_between}
    for prefix, c in (("", cfg), ("linear_", cfg.with_section("safety",
                                                              setpoint_between="linear"))):
        live = run(c, mode, duration_s, setpoints=setpoints)
        rms = _rms((want - live["spring_torque"])[keep])
        out[prefix + "rms_nm"] = round(rms, 6)
        out[prefix + "ratio"] = round(rms / base, 4) if base > 0 else None
    return out


def apparent_stiffness(cfg, mode, stiffness, duration_s=3.0, step_nm=1.0) -> dict:
    """An impedance about 0 rad; a steady external torque ``step_nm`` on the link
    from 0.5 s; the apparent stiffness is that torque over the link angle it leaves
    (the mean of the last 0.5 s)."""
    law = Impedance(stiffness_nm_per_rad=stiffness, damping_nm_s_per_rad=1.0)
    out = run(cfg, mode, duration_s, setpoints=held(law, duration_s),
              link_torque=lambda p: step_nm if p.time >= 0.5 else 0.0)
    angle = float(np.mean(out["link_angle"][out["t"] >= duration_s - 0.5]))
    apparent = step_nm / angle if angle else math.inf
    return {"commanded_nm_per_rad": stiffness, "apparent_nm_per_rad": round(apparent, 4),
            "relative_error": round(abs(apparent - stiffness) / stiffness, 4)}


def transparency(cfg, mode, frequency_hz, duration_s=4.0) -> dict:
    """A transparent link moved by the person at ``frequency_hz``, after the first
    second: the RMS of the spring torque (what the actuator exerts on the link and
    the person: the transparency figure) and of the torque the person exerts (that
    and the link's own inertia and damping, plant.link_inertia, plant.link_damping,
    which no actuator behind the spring can take away)."""
    w = 2.0 * math.pi * frequency_hz
    a, kh, dh = (PERSON[k] for k in ("amplitude_rad", "stiffness_nm_per_rad",
                                     "damping_nm_s_per_rad"))

    def person(p):
        t = p.time
        return kh * (a * math.sin(w * t) - p.x[2]) + dh * (a * w * math.cos(w * t) - p.x[3])
    out = run(cfg, mode, duration_s, setpoints=held(Impedance.transparent(), duration_s),
              link_torque=person)
    keep = out["t"] >= 1.0
    return {"rms_interaction_nm": round(_rms(out["spring_torque"][keep]), 5),
            "rms_person_torque_nm": round(_rms(out["link_torque"][keep]), 5)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.interaction",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", default="mpc_dob,ff_pid_dob")
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    ap.add_argument("--out", default="results/interaction.json")
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        print(f"interaction: --modes: unknown {', '.join(bad) or '(none)'}; "
              f"known: {', '.join(MODES)}", file=sys.stderr)
        return 2
    try:
        cfg = load_stack_config()
    except ConfigError as err:
        print(f"interaction: {err}", file=sys.stderr)
        return 2
    duration = 2.0 if args.quick else 6.0
    doc = {"signal": SIGNAL, "person": PERSON, "setpoint_jitter": JITTER,
           "duration_s": duration, "modes": modes,
           "setpoint_tracking": {}, "impedance": {}, "transparency": {}}
    for rate in (100, 250, 500, 1000):
        doc["setpoint_tracking"][str(rate)] = {
            m: setpoint_tracking(cfg, m, rate, duration) for m in modes}
    max_k = cfg.safety.setpoint_max_stiffness_share * cfg.plant.spring_stiffness
    for k in (20.0, 100.0, max_k):
        doc["impedance"][f"{k:g}"] = {m: apparent_stiffness(cfg, m, k) for m in modes}
    for m in modes:
        doc["transparency"][m] = {f"{f:g}": transparency(cfg, m, f) for f in (0.5, 1.0, 2.0)}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: doc[k] for k in ("setpoint_tracking", "impedance", "transparency")},
                     indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
