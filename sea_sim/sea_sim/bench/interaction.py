"""Interaction figures in-process: an application's setpoints at its own rate, an
impedance rendered on the link, a person moving a transparent link, the impedance's
gain limits from the linear analysis and the energy its port gives out. The control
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
     "impedance_limits": {"<mode>": {"nominal" | "sweep": {   # every mode, linear analysis
         "stable_max_damping_nm_s_per_rad": {"<K_v>"},   # largest stable D_v at K_v =
                                          # 0 and at the shipped maximum
         "damping": {"<D_v>": {
             "stable_max_nm_per_rad", "stable_max_share",   # largest stable K_v (/ K)
             "passive_max_nm_per_rad"}},   # largest stable and passive K_v (null:
                                           # not even K_v = 0 is)
         "plants", "inner_unstable_plants"}}},   # sweep only
     "shipped_limits": {"<mode>": {"nominal" | "sweep": {   # the modes it may run
         "max_stiffness_nm_per_rad", "max_damping_nm_s_per_rad", "inside", "why"}}},
     "passivity": {"<mode>": {
         "max_energy_out_j",   # the most energy the port gave out in any run [J]
         "worst": {...},       # its run (sweep_sample -1: the nominal plant)
         "by_motion": {"<f_hz>": {"nominal_j", "sweep_j"}},   # the same per motion
         "min_energy_in_j", "runs", "grid"}},
     "signal", "person", "setpoint_jitter", "duration_s", "modes"}

``impedance_limits``: sea_sim.analysis.impedance_limits (the nominal plant with the
command in its own period and one late; the first LIMIT_SAMPLES plants of
config/sweep.yaml; 2 with --quick). ``passivity``: the person's MOTIONS (0.5 and
2 Hz at 0.3 rad; a 2 mrad vibration at 50 Hz) moving the link through every
impedance of the grid (K_v 0, 20, 100 and the shipped maximum; D_v 1 and the
shipped maximum), on the nominal plant and the first ENERGY_SAMPLES sweep plants
(none with --quick), each run half the duration from rest (``port_energy``).

The signal: a 1 Hz sine of 5 N m peak, sent as setpoints every 1 / rate s, each
stamped with its sending time (as ``ActuatorSetpoint.header.stamp``) and arriving
up to 20 % of that period later (seeded), taken when it arrives. The
person: a position source 0.3 rad sin(2 pi f t) through their own stiffness and
damping (PERSON), felt as a link torque computed from the link's state at the start
of each period.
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
from sea_control.safety import modes_run_for
from sea_sim.analysis.impedance_limits import DAMPINGS, mode_limits, shipped_inside, sweep_plants
from sea_sim.analysis.perturbed import Perturbation, deflection_noise
from sea_sim.sim.plant import SeaPlant

__all__ = ["run", "setpoint_tracking", "apparent_stiffness", "transparency", "person",
           "port_energy", "passivity", "main", "SIGNAL", "PERSON"]

SIGNAL = {"amplitude_nm": 5.0, "frequency_hz": 1.0}
PERSON = {"amplitude_rad": 0.3, "stiffness_nm_per_rad": 200.0, "damping_nm_s_per_rad": 2.0}
JITTER = 0.2          # arrival jitter, share of the setpoint period
LIMIT_SAMPLES = 20    # sweep plants of the linear limits
ENERGY_SAMPLES = 4    # ... and of the simulated port energy (the first of them)
# the person's motions (frequency_hz, amplitude_rad) of the port energy: moving the
# link, and a small vibration in the band where the DOB modes' port is active
MOTIONS = ((0.5, PERSON["amplitude_rad"]), (2.0, PERSON["amplitude_rad"]), (50.0, 0.002))
RUN_ID = 1


def signal_nm(t: float) -> float:
    return SIGNAL["amplitude_nm"] * math.sin(2.0 * math.pi * SIGNAL["frequency_hz"] * t)


def run(cfg: StackConfig, mode: str, duration_s: float, *, setpoints=None, reference=None,
        link_torque=None, perturbation: Perturbation = Perturbation()) -> dict:
    """One run of ``duration_s``: ``setpoints`` [(arrival_s, torque_nm, Impedance | None)]
    sorted by arrival (real time, reference_source 'setpoint'), or ``reference``
    (t -> N m, each sample's, lockstep); ``link_torque`` (plant -> N m on the link,
    read at each period's start, held over the period); the simulated plant, its
    deflection noise and extra command delay from ``perturbation`` (the controllers
    keep the nominal model). Returns arrays t, spring_torque, link_angle (after each
    period), link_torque, motor_torque (the command answering each period's state)."""
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = SeaPlant(perturbation.plant_params(cfg.plant), dt, gravity_on=False,
                     simulator=cfg.simulator)
    dob = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob, dt)
    pending = [0.0] * perturbation.extra_delay_samples
    clock = [0.0]
    loop = ControlLoop(cfg, mode, "realtime" if setpoints is not None else "lockstep",
                       clock=lambda: clock[0],
                       reference_source="setpoint" if setpoints is not None else "scenario")
    loop.activate()
    n = round(duration_s / dt)
    noise = deflection_noise(perturbation, n)
    out = {k: np.zeros(n) for k in ("t", "spring_torque", "link_angle", "link_torque",
                                    "motor_torque")}
    j = 0
    for k in range(n):
        t = k * dt
        while setpoints is not None and j < len(setpoints) and setpoints[j][0] <= t:
            clock[0] = setpoints[j][0]   # taken when it arrives, as a node's callback is
            loop.offer_setpoint(*setpoints[j][1:])   # value, impedance[, stamp]
            j += 1
        clock[0] = t
        y, applied = plant.deflection + noise[k], plant.applied_torque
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
        out["motor_torque"][k] = cmd.motor_torque
        pending.append(cmd.motor_torque)
        plant.step(pending.pop(0), 0.0, tau_link)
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
    # each stamped with the time it is for (its sending time), as ActuatorSetpoint's
    # header carries it; it arrives up to JITTER of a period later
    setpoints = [(s + rng.uniform(0.0, JITTER * period), signal_nm(s), None, s) for s in sent]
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


def person(frequency_hz: float, amplitude_rad: float = PERSON["amplitude_rad"]):
    """The person (PERSON, their position ``amplitude_rad`` sin(2 pi f t)) moving the
    link at ``frequency_hz``: plant -> the torque [N m] they exert on it, from the
    link's state."""
    w, a = 2.0 * math.pi * frequency_hz, amplitude_rad
    kh, dh = PERSON["stiffness_nm_per_rad"], PERSON["damping_nm_s_per_rad"]

    def torque(p) -> float:
        t = p.time
        return kh * (a * math.sin(w * t) - p.x[2]) + dh * (a * w * math.cos(w * t) - p.x[3])
    return torque


def port_energy(cfg, mode, stiffness, damping, frequency_hz, perturbation=Perturbation(),
                duration_s=3.0, amplitude_rad=PERSON["amplitude_rad"]) -> dict:
    """The person moving the link at ``frequency_hz`` (``person``) through an
    impedance (about 0 rad) from rest. E(t) = integral of tau omega dt, tau the
    person's torque on the link (held over each period, so each period's share is
    tau times the link's displacement in it: exact) and omega the link's velocity,
    is the energy into the port; ``energy_out_j`` = max over t of -E(t), the most the port has given
    out (0 for a passive port from rest), ``energy_in_j`` = E at the end."""
    law = Impedance(stiffness_nm_per_rad=stiffness, damping_nm_s_per_rad=damping)
    out = run(cfg, mode, duration_s, setpoints=held(law, duration_s),
              link_torque=person(frequency_hz, amplitude_rad), perturbation=perturbation)
    moved = np.diff(np.concatenate([[0.0], out["link_angle"]]))
    energy = np.cumsum(out["link_torque"] * moved)
    return {"energy_out_j": max(0.0, float(-energy.min())), "energy_in_j": float(energy[-1])}


def passivity(cfg, mode, stiffnesses, dampings, motions, plants, duration_s=3.0) -> dict:
    """``port_energy`` over the impedance grid (``stiffnesses`` x ``dampings``), the
    person's ``motions`` ((frequency_hz, amplitude_rad) each) and the nominal plant
    and ``plants`` (sweep samples): the largest energy the port gave out [J], in
    which run, per motion on the nominal plant and on the sweep's, and the smallest
    energy it took in by a run's end."""
    worst, least_in, runs = None, math.inf, 0
    by_motion = {f"{f:g}": {"nominal_j": 0.0, "sweep_j": 0.0} for f, _ in motions}
    for index, p in [(-1, Perturbation())] + list(enumerate(plants)):
        for k in stiffnesses:
            for d in dampings:
                for f, a in motions:
                    e = port_energy(cfg, mode, k, d, f, p, duration_s, a)
                    runs += 1
                    least_in = min(least_in, e["energy_in_j"])
                    slot = by_motion[f"{f:g}"]
                    key = "nominal_j" if index < 0 else "sweep_j"
                    slot[key] = max(slot[key], e["energy_out_j"])
                    if worst is None or e["energy_out_j"] > worst["energy_out_j"]:
                        worst = {"energy_out_j": e["energy_out_j"], "stiffness_nm_per_rad": k,
                                 "damping_nm_s_per_rad": d, "frequency_hz": f,
                                 "amplitude_rad": a, "sweep_sample": index}
    return {"max_energy_out_j": round(worst["energy_out_j"], 9),
            "worst": {k: v for k, v in worst.items() if k != "energy_out_j"},
            "by_motion": {f: {k: round(v, 9) for k, v in slot.items()}
                          for f, slot in by_motion.items()},
            "min_energy_in_j": round(least_in, 6), "runs": runs,
            "grid": {"stiffness_nm_per_rad": list(stiffnesses),
                     "damping_nm_s_per_rad": list(dampings),
                     "motions": [list(m) for m in motions], "sweep_samples": len(plants)}}


def transparency(cfg, mode, frequency_hz, duration_s=4.0) -> dict:
    """A transparent link moved by the person at ``frequency_hz``, after the first
    second: the RMS of the spring torque (what the actuator exerts on the link and
    the person: the transparency figure) and of the torque the person exerts (that
    and the link's own inertia and damping, plant.link_inertia, plant.link_damping,
    which no actuator behind the spring can take away)."""
    out = run(cfg, mode, duration_s, setpoints=held(Impedance.transparent(), duration_s),
              link_torque=person(frequency_hz))
    keep = out["t"] >= 1.0
    return {"rms_interaction_nm": round(_rms(out["spring_torque"][keep]), 5),
            "rms_person_torque_nm": round(_rms(out["link_torque"][keep]), 5)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.interaction",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", default="mpc_dob,ff_pid_dob")
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    ap.add_argument("--out", default="results/interaction.json")
    ap.add_argument("--config", default=None,
                    help="stack parameter file (default config/sea.yaml)")
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        print(f"interaction: --modes: unknown {', '.join(bad) or '(none)'}; "
              f"known: {', '.join(MODES)}", file=sys.stderr)
        return 2
    try:
        cfg = load_stack_config(args.config)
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
    # the linear analysis's limits, for every mode a requested one may fall back to
    max_d = cfg.safety.setpoint_max_damping_nm_s_per_rad
    dampings = sorted(set(DAMPINGS) | {max_d})
    plants = sweep_plants(2 if args.quick else LIMIT_SAMPLES)
    doc["impedance_limits"] = {m: mode_limits(cfg, m, dampings, plants) for m in MODES}
    fallback = cfg.safety.timing_fallback_mode
    doc["shipped_limits"] = {
        m: {where: shipped_inside(cfg, doc["impedance_limits"], modes_run_for(m, fallback),
                                  where) for where in ("nominal", "sweep")}
        for m in modes}
    energy_plants = [] if args.quick else plants[:ENERGY_SAMPLES]
    doc["passivity"] = {m: passivity(cfg, m, (0.0, 20.0, 100.0, max_k), sorted({1.0, max_d}),
                                     MOTIONS, energy_plants, duration_s=duration / 2)
                        for m in modes}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: doc[k] for k in ("setpoint_tracking", "impedance", "transparency",
                                          "shipped_limits", "passivity")}, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
