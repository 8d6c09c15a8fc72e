"""The closed loop of ``sea_sim.sim.inprocess.run_closed_loop`` over many lanes at once.

Every lane advances together, period by period, in numpy: plant state k ->
DOB estimate k -> the law's u_c -> motor torque tau = sat((u_c - d_hat) / (1 - q0))
-> the plant advances (after the lane's extra delay). The blocks are the core's
objects' own data (``sea_sim.batch``: plant, DOB, FF+PID, MPC); a lane runs the
mode it was given for the whole run (no switches, no gaps: what every offline
experiment runs).

A lane stops, ``diverged``, when the scored spring torque K_nom theta_d (theta_d
true) is non-finite or beyond ``force_bound_nm``, as ``run_closed_loop`` stops:
its series end before that sample and its RMS is over the samples run.
sea_sim/test/test_batch.py runs every mode, DOB form and a set of perturbed
plants through both and compares them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sea_control.force_controller import MODES
from sea_sim.analysis.perturbed import deflection_noise
from sea_sim.batch.dob import BatchDob
from sea_sim.batch.lanes import Lane, Shared
from sea_sim.batch.mpc import BatchMpc
from sea_sim.batch.pid import BatchPid
from sea_sim.batch.plant import BatchPlant

__all__ = ["LaneResults", "run_lanes"]

_max, _sum = np.maximum.reduce, np.add.reduce   # without ndarray.max's Python layer


@dataclass
class LaneResults:
    """Per lane (arrays of the lanes' length): RMS of tau_ref - K_nom theta_d over
    the samples run [N m], whether the lane diverged, samples run, the largest
    |K_nom theta_d| [N m], periods the motor torque was clipped, MPC solves with a
    limit in the way (solved exactly). With ``record``, series (lanes, samples):
    time [s], tau_ref, K_nom theta_d, tau, u_c, d_hat [N m] (a diverged lane's
    past its ``steps`` are zero)."""
    rms_nm: np.ndarray
    diverged: np.ndarray
    steps: np.ndarray
    max_abs_force_nm: np.ndarray
    saturated_steps: np.ndarray
    limit_solves: np.ndarray
    series: dict | None = None


def run_lanes(lanes: list[Lane], force_bound_nm: float = math.inf,
              record: bool = False) -> LaneResults:
    """Run every lane; they must share the control period, the substeps and the
    number of samples (the scenario's duration)."""
    if not lanes:
        raise ValueError("no lanes to run")
    dts = {lane.cfg.sample_time_s for lane in lanes}
    steps_of = {lane.scenario.steps(lane.cfg.sample_time_s) for lane in lanes}
    if len(dts) != 1 or len(steps_of) != 1:
        raise ValueError("the lanes of a batch must share sample_time_s and the run length")
    # the lanes of one law (each MPC configuration, then FF+PID / PID) side by side,
    # so that each block reads and writes a slice, not a gathered copy
    first: dict = {}   # an MPC configuration's first lane
    for i, lane in enumerate(lanes):
        if MODES[lane.mode].law == "mpc":
            first.setdefault(lane.cfg, i)
    order = sorted(range(len(lanes)), key=lambda i: (0, first[lanes[i].cfg])
                   if MODES[lanes[i].mode].law == "mpc" else (1, 0))
    res = _run([lanes[i] for i in order], steps_of.pop(), dts.pop(), force_bound_nm, record)
    back = np.argsort(order)
    series = None if res.series is None else {k: v[back] for k, v in res.series.items()}
    return LaneResults(res.rms_nm[back], res.diverged[back], res.steps[back],
                       res.max_abs_force_nm[back], res.saturated_steps[back],
                       res.limit_solves[back], series)


def _slice(idx: np.ndarray) -> slice:
    """Contiguous lane indices as a slice."""
    return slice(int(idx[0]), int(idx[-1]) + 1)


def _run(lanes: list[Lane], n: int, dt: float, force_bound_nm: float,
         record: bool) -> LaneResults:
    count = len(lanes)
    shared = Shared()
    controllers = [shared.controller(lane.cfg) for lane in lanes]
    specs = [MODES[lane.mode] for lane in lanes]

    # the MPC lanes, one block per MPC (configuration)
    groups: dict = {}
    for i, (lane, spec) in enumerate(zip(lanes, specs)):
        if spec.law == "mpc":
            groups.setdefault(lane.cfg, []).append(i)
    mpcs = [(_slice(idx), BatchMpc(controllers[idx[0]].mpc, len(idx),
                                   cfg.mpc.reference_preview))
            for cfg, idx in groups.items()]
    lead = 1 + max((int(m.offsets[-1]) for _, m in mpcs if m.previews), default=0)
    pid_idx = np.array([i for i, s in enumerate(specs) if s.law != "mpc"], dtype=int)
    pid = BatchPid([controllers[i].law(specs[i].law) for i in pid_idx]) if pid_idx.size \
        else None
    pids = _slice(pid_idx) if pid is not None else None

    plants = [shared.plant(lane) for lane in lanes]
    scenario_index: dict = {}
    tables = []
    for lane, plant in zip(lanes, plants):
        key = (lane.scenario, plant.dt, plant.substeps)
        if key not in scenario_index:
            scenario_index[key] = len(tables)
            tables.append(shared.signals(lane.scenario, plant, n, lead))
    scen = np.array([scenario_index[(lane.scenario, p.dt, p.substeps)]
                     for lane, p in zip(lanes, plants)])
    one_scenario = len(tables) == 1
    reference = np.stack([t[0] for t in tables])                     # (S, n + lead)
    noise = np.stack([deflection_noise(lane.perturbation, n) for lane in lanes])
    noisy = bool(noise.any())
    plant = BatchPlant(plants, np.stack([t[1] for t in tables]), np.stack([t[2] for t in tables]),
                       scen, noise,
                       np.array([lane.perturbation.extra_delay_samples for lane in lanes]))
    dob = BatchDob([shared.observer(lane.cfg) for lane in lanes])
    use_dob = np.array([s.use_dob for s in specs])
    any_dob, all_dob = bool(use_dob.any()), bool(use_dob.all())
    q0 = np.where(use_dob, [c.torque_feedthrough for c in controllers], 0.0)
    gain = 1.0 - q0
    limit = np.array([c.limit for c in controllers])
    k_spring = np.array([lane.cfg.plant.spring_stiffness for lane in lanes])
    bounded = math.isfinite(force_bound_nm)
    inside = (lambda f: np.abs(f) <= force_bound_nm) if bounded else np.isfinite
    # every lane inside, from the largest |force| (a Python float; NaN fails both)
    all_inside = (lambda peak: peak <= force_bound_nm) if bounded else math.isfinite
    neg_limit = -limit
    if pid is not None:
        half = gain[pids] * limit[pids]   # the window of u_c the motor torque leaves unclipped
    mpc_refs = [(rows, m, scen[rows][:, None], k_spring[rows, None]) for rows, m in mpcs]

    alive = np.ones(count, dtype=bool)
    all_alive = True
    steps = np.full(count, n)
    sq = np.zeros(count)
    max_force = np.zeros(count)
    saturated = np.zeros(count, dtype=int)
    u_c = np.zeros(count)
    zero = np.zeros(count)
    series = {name: np.zeros((count, n)) for name in
              ("reference_torque", "spring_torque", "motor_torque", "controller_output",
               "disturbance_estimate")} if record else None
    for k in range(n):
        true = plant.true_deflection()
        force = k_spring * true
        abs_force = np.abs(force)
        if not all_inside(float(_max(abs_force))):
            bad = alive & ~inside(force)
            if bad.any():  # stopped here: zero the lane's states, so no inf or NaN spreads
                steps[bad] = k
                alive &= ~bad
                all_alive = False
                plant.clear(bad)
                dob.clear(bad)
                for rows, m in mpcs:
                    m.clear(bad[rows])
                if pid is not None:
                    pid.clear(bad[pids])
                true = plant.true_deflection()
                force = k_spring * true
                abs_force = np.abs(force)
        measured = true + plant.noise[:, k] if noisy else true
        applied_prev = plant.applied
        tau_ref = reference[0, k] if one_scenario else reference[scen, k]
        e = tau_ref - force
        if not all_alive:   # a stopped lane's plant still feels its disturbances
            e = np.where(alive, e, 0.0)
            abs_force = np.where(alive, abs_force, 0.0)
        sq += e * e
        np.maximum(max_force, abs_force, out=max_force)
        if any_dob:
            d_hat = dob.step(measured, applied_prev)
            if not all_dob:
                d_hat = np.where(use_dob, d_hat, 0.0)
        else:
            d_hat = zero
        r = tau_ref / k_spring
        for rows, m, scen_rows, k_rows in mpc_refs:
            if m.previews:
                ref = (reference[0, k + m.offsets][None, :] if one_scenario
                       else reference[scen_rows, k + m.offsets]) / k_rows
            else:
                ref = r[rows]
            u_c[rows] = m.step(k, measured[rows], ref, alive[rows])
        if pid is not None:
            est = d_hat[pids]
            u_c[pids] = pid.step(r[pids], measured[pids], est - half, est + half)
        tau = (u_c - d_hat) / gain
        over = np.abs(tau) > limit
        saturated += over if all_alive else alive & over
        tau = np.minimum(np.maximum(tau, neg_limit), limit)   # NaN stays NaN: zeroed below
        # nothing non-finite to a motor (tau is clipped: its sum is NaN only with a NaN)
        if not all_alive or math.isnan(_sum(tau)):
            tau = np.where(alive & ~np.isnan(tau), tau, 0.0)
        if record:
            series["reference_torque"][:, k] = tau_ref
            series["spring_torque"][:, k] = np.where(alive, force, 0.0)
            series["motor_torque"][:, k] = tau
            series["controller_output"][:, k] = np.where(alive, u_c, 0.0)
            series["disturbance_estimate"][:, k] = np.where(alive, d_hat - q0 * tau, 0.0)
        plant.apply(k, tau)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(steps > 0, np.sqrt(sq / np.maximum(steps, 1)), np.nan)
    limit_solves = np.zeros(count, dtype=int)
    for rows, m in mpcs:
        limit_solves[rows] = m.limit_solves
    if record:
        series["time_s"] = np.broadcast_to(np.arange(n) * dt, (count, n))
    return LaneResults(rms, ~alive, steps, max_force, saturated, limit_solves, series)
