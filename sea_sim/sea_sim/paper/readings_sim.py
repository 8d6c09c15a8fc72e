"""Many Table III runs at once: the closed loop of ``sea_sim.sim.inprocess`` over lanes.

The search over the paper's readings (``sea_sim.paper.readings``) needs thousands of
10 s runs; one at a time that is hours of CPU. Here a lane is one (MPC reading,
scenario, mode) and every lane advances together, period by period, in numpy:

- the plant is the simulator's own: each scenario's ``SeaPlant`` gives its ZOH
  matrices, gravity torque and substeps, and the substeps, the held torque, the
  disturbances sampled at the plant's own substep times and gravity's sin(theta_l)
  are applied as ``SeaPlant.step`` applies them;
- the DOB is each form's ``DisturbanceObserver`` filters, stepped as it steps them
  (the batched engine's, ``sea_sim.batch.dob``);
- the MPC is each reading's ``ModelPredictiveController``: its Kalman gain, models
  and condensed QP data (``condensed_law``). With no input limit in the way the
  QP's optimum is the unconstrained one, a matrix product; where a planned move
  would leave the limits (checked at every solve of every lane) that lane's QP is
  solved exactly (``constrained_moves``), so the limit is never ignored.
  OSQP solves the same QP to its tolerance, so a lane equals the full loop to
  that tolerance (sea_sim/test/test_readings.py compares them);
- FF+PID+DOB lanes run the core's ``ForceController`` and ``DisturbanceObserver``
  objects themselves, one per lane, on the batched plant.

Each lane is scored at the control period (the Table III metric, as
``inprocess``) and at every plant substep (the reference at the substep's time
against the spring torque then): one run, both scorings. A lane whose spring
torque leaves +-``DIVERGED_NM`` is stopped and scored inf.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.mpc import solve_box_qp
from sea_control.nominal_model import NominalPlant
from sea_control.params import StackConfig
from sea_control.scenario import Scenario
from sea_sim.batch.dob import BatchDob
from sea_sim.batch.filters import FilterBank
from sea_sim.batch.qp import box_qp_lanes
from sea_sim.sim.inprocess import build_plant, reference_preview

__all__ = ["LaneScores", "run_mpc_lanes", "run_ff_pid_dob_lanes", "run_object_lanes",
           "DIVERGED_NM"]

DIVERGED_NM = 1000.0  # |K theta_d| beyond this: the lane diverged (100x the references)


@dataclass
class LaneScores:
    """Per lane: RMS [N m] at the control period and at the plant substeps, whether
    it diverged, how many QP solves had a limit in the way, and how many periods the
    motor torque was clipped. Arrays shaped like the lanes."""
    rms: np.ndarray
    rms_fine: np.ndarray
    diverged: np.ndarray
    limit_solves: np.ndarray
    saturated_steps: np.ndarray


@dataclass(frozen=True)
class _Signals:
    """One scenario sampled as the in-process loop samples it."""
    reference: np.ndarray       # tau_ref(k dt) [N m], k = 0 .. n + lead - 1
    reference_fine: np.ndarray  # tau_ref at every substep start, (n, substeps)
    spring: np.ndarray          # D_s at the plant's substep times, (n, substeps)
    link: np.ndarray            # D_l likewise
    ad: np.ndarray              # the plant's substep ZOH matrices
    bd: np.ndarray
    gravity_torque: float
    gear_ratio: float
    torque_limit: float


_SIGNALS: dict = {}


def _signals(cfg: StackConfig, scenario: Scenario, lead: int) -> _Signals:
    """The scenario's signals and plant, built once per process (a forked worker
    inherits the parent's): they depend on the plant and the period only."""
    key = (cfg.sample_time_s, cfg.plant, getattr(cfg, "simulator", None), scenario, lead)
    if key not in _SIGNALS:
        _SIGNALS[key] = _build_signals(cfg, scenario, lead)
    return _SIGNALS[key]


def _build_signals(cfg: StackConfig, scenario: Scenario, lead: int) -> _Signals:
    plant = build_plant(cfg, scenario)
    dt, sub = cfg.sample_time_s, plant.substeps
    n = scenario.steps(dt)
    h = dt / sub
    ref = np.array([scenario.reference(k * dt) for k in range(n + lead)])
    fine = np.array([[scenario.reference(k * dt + i * h) for i in range(sub)]
                     for k in range(n)])
    times = plant.substep_times(n)  # where SeaPlant.step samples them
    spring = scenario.spring_disturbance.sample(times)
    link = scenario.link_disturbance.sample(times)
    return _Signals(ref, fine, spring, link, plant._ad, plant._bd, plant._gravity_torque,
                    plant.params.gear_ratio, plant.params.motor_torque_limit)


class _Plant:
    """SeaPlant.step over lanes (S, N): the scenario (and so the plant) varies along
    the first axis, N lanes share each scenario."""

    def __init__(self, signals: list[_Signals], lanes: int):
        self.ad_t = np.stack([s.ad.T for s in signals])         # (S, 4, 4), x @ ad^T
        bd = np.stack([s.bd for s in signals])                  # (S, 4, 3)
        self.b_tau = bd[:, None, :, 0]                          # (S, 1, 4)
        self.b_gravity = (bd[:, :, 2] * np.array([s.gravity_torque for s in signals])[:, None]
                          )[:, None, :]
        self.has_gravity = any(s.gravity_torque for s in signals)
        # the disturbances' part of every substep, (S, n, sub, 4)
        self.forcing = (np.stack([s.spring for s in signals])[..., None] * bd[:, None, None, :, 1]
                        + np.stack([s.link for s in signals])[..., None] * bd[:, None, None, :, 2])
        self.gear = np.array([s.gear_ratio for s in signals])[:, None]
        self.limit = np.array([s.torque_limit for s in signals])[:, None]
        self.substeps = self.forcing.shape[2]
        self.x = np.zeros((len(signals), lanes, 4))
        self.applied = np.zeros((len(signals), lanes))
        self.substep_deflection = np.zeros((self.substeps, len(signals), lanes))

    @property
    def deflection(self) -> np.ndarray:
        return self.x[..., 0] / self.gear - self.x[..., 2]

    def step(self, k: int, motor_torque: np.ndarray) -> None:
        """One period holding ``motor_torque`` (S, N); the deflection at the start of
        every substep is left in ``substep_deflection`` (for the finer scoring)."""
        tau = np.clip(motor_torque, -self.limit, self.limit)
        drive = self.b_tau[:, :, None, :] * tau[:, :, None, None] + self.forcing[:, None, k]
        x = self.x
        for i in range(self.substeps):
            self.substep_deflection[i] = x[..., 0] / self.gear - x[..., 2]
            x_next = np.matmul(x, self.ad_t)
            x_next += drive[:, :, i]
            if self.has_gravity:
                x_next -= self.b_gravity * np.sin(x[..., 2:3])
            x = x_next
        self.x = x
        self.applied = tau


class _Dob:
    """The batched engine's DOB (``sea_sim.batch.dob``) over lanes (..., V), one form
    per V; a ``None`` form gives no estimate."""

    def __init__(self, cfg: StackConfig, forms: list[str | None], shape):
        nominal = NominalPlant.from_params(cfg.plant)
        dt = cfg.sample_time_s
        obs = [DisturbanceObserver.from_params(
            nominal, dataclasses.replace(cfg.dob, form=f or cfg.dob.form), dt) for f in forms]
        self.use = np.array([f is not None for f in forms])
        self.q0 = np.array([o.torque_feedthrough if f == "current_torque" else 0.0
                            for o, f in zip(obs, forms)])
        self.observers = BatchDob(obs, shape)

    def step(self, deflection, applied_prev):
        return np.where(self.use, self.observers.step(deflection, applied_prev), 0.0)

    def clear(self, lanes: np.ndarray) -> None:
        self.observers.clear(lanes)


def _fine_squares(plant: _Plant, reference_fine: np.ndarray, k: int, k_spring: float):
    """Sum over the substeps of period k of (tau_ref - K theta_d)^2, per lane (S, N)."""
    e = reference_fine[:, k, :].T[:, :, None] - k_spring * plant.substep_deflection
    return np.einsum("isn,isn->sn", e, e)


def run_mpc_lanes(cfg: StackConfig, mpc_changes: list[dict], scenarios: list[Scenario],
                  variants: list[str | None]) -> LaneScores:
    """Every (MPC reading, variant, scenario) lane; arrays shaped (C, V, S).

    Parameters
    ----------
    cfg : StackConfig
        The base configuration (plant, DOB cut-off, limits).
    mpc_changes : list of dict
        One reading per entry: ``mpc`` keys to change (the horizons must stay).
    scenarios : list of Scenario
        Of one duration.
    variants : list
        Per variant the DOB form of an ``mpc_dob`` lane, or None for ``mpc``.
    """
    cfgs = [cfg.with_section("mpc", **ch) if ch else cfg for ch in mpc_changes]
    mpcs = [ForceController(c, "mpc").mpc for c in cfgs]
    # readings grouped by solve grid: each group a contiguous block of the C axis
    order = sorted(range(len(cfgs)), key=lambda i: (mpcs[i].periods_per_sample,
                                                    cfgs[i].mpc.reference_preview))
    cfgs, mpcs = [cfgs[i] for i in order], [mpcs[i] for i in order]
    first = mpcs[0]
    if any(not np.array_equal(m.A_period, first.A_period) or m.horizon != first.horizon
           or m.moves != first.moves for m in mpcs):
        raise ValueError("the readings of a batch must share the MPC's model and horizons")
    groups = []  # (start, stop, periods per sample, preview, preview offsets)
    for i, m in enumerate(mpcs):
        key = (m.periods_per_sample, cfgs[i].mpc.reference_preview)
        if groups and groups[-1][2:4] == key:
            groups[-1][1] = i + 1
        else:
            groups.append([i, i + 1, *key, m.preview_offsets()])
    k_spring = cfg.plant.spring_stiffness
    lead = max(m.preview_offsets()[-1] for m in mpcs) + 1
    signals = [_signals(cfg, s, lead) for s in scenarios]
    steps = len(signals[0].reference) - lead
    if any(len(s.reference) - lead != steps for s in signals):
        raise ValueError("all scenarios of a batch must have the same duration")
    C, V, S = len(cfgs), len(variants), len(scenarios)
    # two layouts of the same lanes: the plant and the DOB see (S, C, V), the MPC
    # (C, S, V), so that each does its products with one matrix per scenario / reading
    plant = _Plant(signals, C * V)
    dob = _Dob(cfg, list(variants), (S, C, V))
    ref = np.stack([s.reference for s in signals])                   # (S, n + lead)
    ref_fine = np.stack([s.reference_fine for s in signals])         # (S, n, sub)

    law = [m.condensed_law() for m in mpcs]
    q_z_t = np.stack([d["q_from_z"].T for d in law])                  # (C, 4, M)
    q_u = np.stack([d["q_from_u"] for d in law])[:, None, :]          # (C, 1, M)
    q_r_t = np.stack([d["q_from_r"].T for d in law])                  # (C, P, M)
    q_r_sum = q_r_t.sum(axis=1)[:, None, :]                           # (C, 1, M)
    h_inv_t = np.stack([d["hessian_inverse"].T for d in law])         # (C, M, M)
    box_h = np.stack([d["box_hessian"] for d in law])
    box_q = np.stack([d["box_from_q"] for d in law])
    box_u = np.stack([d["box_from_u"] for d in law])
    gain = np.stack([m.kalman_gain.ravel() for m in mpcs])[:, None, :]  # (C, 1, 4)
    c_out = np.stack([m.C.ravel() for m in mpcs])[:, None, :]
    scale = np.array([m.output_scale for m in mpcs])[:, None]         # (C, 1)
    a1_t = first.A_period.T
    b1 = first.B_period.ravel()
    u_min, u_max = first.u_min, first.u_max
    lanes = (C, S * V)

    z_pred = np.zeros(lanes + (4,))
    u = np.zeros(lanes)
    sq = np.zeros((S, C * V))
    sq_fine = np.zeros((S, C * V))
    limit_solves = np.zeros(lanes, dtype=int)
    active = np.zeros(lanes + (first.moves,), dtype=np.int8)  # warm starts of the exact QP
    saturated = np.zeros((S, C * V), dtype=int)
    alive = np.ones((S, C * V), dtype=bool)
    to_mpc = lambda a: a.reshape(S, C, V).swapaxes(0, 1).reshape(lanes)  # noqa: E731
    to_plant = lambda a: a.reshape(C, S, V).swapaxes(0, 1).reshape(S, C * V)  # noqa: E731
    q0 = dob.q0  # (V,)
    for k in range(steps):
        deflection = plant.deflection                                 # (S, CV)
        force = k_spring * deflection
        bad = alive & ~(np.abs(force) <= DIVERGED_NM)
        if bad.any():  # stop a diverged lane: zero its states, score it inf
            alive &= ~bad
            plant.x[bad] = 0.0
            bad_mpc = to_mpc(bad)
            z_pred[bad_mpc] = 0.0
            u[bad_mpc] = 0.0
            bad3 = bad.reshape(S, C, V)
            dob.clear(bad3)
            deflection = plant.deflection
            force = k_spring * deflection
        e = ref[:, k, None] - force
        sq += e * e
        estimate = dob.step(deflection.reshape(S, C, V), plant.applied.reshape(S, C, V))
        z = z_pred
        due = [g for g in groups if k % g[2] == 0]
        if due:
            y_all = to_mpc(deflection)
            alive_mpc = to_mpc(alive)
            z = z_pred.copy()
        for lo, hi, _n, preview, offsets in due:
            g = slice(lo, hi)
            y = y_all[g] * scale[g]
            zg = z_pred[g] + gain[g] * (y - np.sum(c_out[g] * z_pred[g], axis=-1))[..., None]
            z[g] = zg
            if preview:
                r = np.repeat(ref[:, k + offsets] / k_spring, V, axis=0)  # (SV, P)
                ref_term = np.matmul(r, q_r_t[g]) * scale[g][..., None]
            else:
                r = np.repeat(ref[:, k] / k_spring, V)                  # (SV,)
                ref_term = q_r_sum[g] * (r * scale[g])[..., None]
            ug = u[g]
            q = np.matmul(zg, q_z_t[g]) + q_u[g] * ug[..., None] + ref_term  # (c, SV, M)
            plan = -np.matmul(q, h_inv_t[g])
            absolute = ug[..., None] + np.cumsum(plan, axis=-1)
            du = plan[..., 0]
            blocked = (absolute.max(axis=-1) > u_max) | (absolute.min(axis=-1) < u_min)
            blocked &= alive_mpc[g]
            if blocked.any():
                cs, js = np.nonzero(blocked)
                qb = np.einsum("lij,lj->li", box_q[g][cs], q[cs, js]) \
                    + box_u[g][cs] * ug[cs, js][:, None]
                x, fixed, ok = box_qp_lanes(box_h[g][cs], qb, u_min, u_max,
                                             active[g][cs, js], 12)
                for i in np.flatnonzero(~ok):  # the rest: the MPC's own exact solver
                    m = mpcs[lo + cs[i]]
                    m.u_prev = float(ug[cs[i], js[i]])
                    moves, _, done = m.constrained_moves(q[cs[i], js[i]], fixed[i])
                    x[i] = m.u_prev + np.cumsum(moves) if done else x[i]
                    fixed[i] = solve_box_qp.last_fixed
                    if not done:
                        x[i, 0] = m.u_prev + m.unconstrained_first_move(q[cs[i], js[i]])
                active[lo + cs, js] = fixed
                du[cs, js] = x[:, 0] - ug[cs, js]
                limit_solves[g] += blocked
            u[g] = np.clip(ug + du, u_min, u_max)
        z_pred = z @ a1_t + b1 * u[..., None]
        tau = (to_plant(u).reshape(S, C, V) - estimate) / (1.0 - q0)
        tau = tau.reshape(S, C * V)
        saturated += (tau > plant.limit) | (tau < -plant.limit)
        plant.step(k, tau)
        sq_fine += _fine_squares(plant, ref_fine, k, k_spring)
    sub = plant.substeps
    rms = np.where(alive, np.sqrt(sq / steps), np.inf)
    rms_fine = np.where(alive, np.sqrt(sq_fine / (steps * sub)), np.inf)
    back = np.argsort(order)  # to the callers' order of readings
    out = lambda a: a.reshape(S, C, V).transpose(1, 2, 0)[back]  # noqa: E731  (C, V, S)
    return LaneScores(out(rms), out(rms_fine), out(~alive),
                      limit_solves.reshape(C, S, V).transpose(0, 2, 1)[back], out(saturated))


def run_ff_pid_dob_lanes(cfgs: list[StackConfig], scenarios: list[Scenario]) -> LaneScores:
    """FF+PID+DOB (``ForceController`` with the ``ff_pid`` law and the DOB, as it
    steps them) over lanes; arrays shaped (len(cfgs), S). The configs may differ in
    ``ff_pid.q2_form`` and ``dob.form`` only (the PID and the plant are shared)."""
    base = cfgs[0]
    if any(dataclasses.replace(c.ff_pid, q2_form=base.ff_pid.q2_form) != base.ff_pid
           or c.plant != base.plant or c.dob.q1_cutoff_hz != base.dob.q1_cutoff_hz
           for c in cfgs):
        raise ValueError("FF+PID+DOB lanes may differ in ff_pid.q2_form and dob.form only")
    dt, k_spring = base.sample_time_s, base.plant.spring_stiffness
    signals = [_signals(base, s, 1) for s in scenarios]
    steps = len(signals[0].reference) - 1
    C, S = len(cfgs), len(scenarios)
    plant = _Plant(signals, C)
    dob = _Dob(base, [c.dob.form for c in cfgs], (S, C))
    laws = [ForceController(c, "ff_pid_dob").law("ff_pid") for c in cfgs]
    ff = FilterBank([law.ff.filter for law in laws], (S, C))
    pid = laws[0].pid
    derivative = FilterBank([pid.derivative_filter] * C, (S, C))
    kp, half_ki_dt, limit = pid.kp, 0.5 * pid.ki * pid.dt, pid.limit
    integral = np.zeros((S, C))
    e_prev = np.zeros((S, C))
    ref = np.stack([s.reference for s in signals])
    ref_fine = np.stack([s.reference_fine for s in signals])
    sq, sq_fine = np.zeros((S, C)), np.zeros((S, C))
    saturated = np.zeros((S, C), dtype=int)
    alive = np.ones((S, C), dtype=bool)
    q0 = dob.q0
    for k in range(steps):
        bad = alive & ~(np.abs(k_spring * plant.deflection) <= DIVERGED_NM)
        if bad.any():
            alive &= ~bad
            plant.x[bad] = 0.0
            integral[bad] = 0.0
        deflection = plant.deflection
        e = ref[:, k, None] - k_spring * deflection
        sq += e * e
        estimate = dob.step(deflection, plant.applied)
        half = (1.0 - q0) * limit
        low, high = estimate - half, estimate + half
        reference = ref[:, k, None] / k_spring
        u_ff = ff.step(np.broadcast_to(reference, (S, C)).copy())
        error = reference - deflection
        candidate = integral + half_ki_dt * (error + e_prev)
        p_d = kp * error + derivative.step(error)
        total = p_d + candidate + u_ff
        winding_out = ((total > high) & (error > 0)) | ((total < low) & (error < 0))
        integral = np.where(winding_out, integral, candidate)
        e_prev = error
        u_c = p_d + integral + u_ff
        tau = (u_c - estimate) / (1.0 - q0)
        saturated += (tau > limit) | (tau < -limit)
        tau = np.where(alive, np.clip(tau, -limit, limit), 0.0)
        plant.step(k, tau)
        sq_fine += _fine_squares(plant, ref_fine, k, k_spring)
    rms = np.where(alive, np.sqrt(sq / steps), np.inf)
    rms_fine = np.where(alive, np.sqrt(sq_fine / (steps * plant.substeps)), np.inf)
    return LaneScores(rms.T, rms_fine.T, ~alive.T, np.zeros((C, S), dtype=int), saturated.T)


def run_object_lanes(cfgs: list[StackConfig], scenarios: list[Scenario], mode: str
                     ) -> LaneScores:
    """``mode`` run by the core's own ForceController and DisturbanceObserver, one
    pair per lane, on the batched plant; arrays shaped (len(cfgs), S). The configs
    must share the plant (they may differ in the controllers and the DOB)."""
    base = cfgs[0]
    dt, k_spring = base.sample_time_s, base.plant.spring_stiffness
    signals = [_signals(base, s, 1) for s in scenarios]
    steps = len(signals[0].reference) - 1
    C, S = len(cfgs), len(scenarios)
    plant = _Plant(signals, C)
    ctrls = [[ForceController(c, mode) for c in cfgs] for _ in scenarios]
    dobs = [[DisturbanceObserver.from_params(ctrls[s][i].nominal, c.dob, dt)
             for i, c in enumerate(cfgs)] for s in range(S)]
    ref = np.stack([s.reference for s in signals])
    ref_fine = np.stack([s.reference_fine for s in signals])
    sq, sq_fine = np.zeros((S, C)), np.zeros((S, C))
    saturated = np.zeros((S, C), dtype=int)
    alive = np.ones((S, C), dtype=bool)
    tau = np.zeros((S, C))
    for k in range(steps):
        deflection = plant.deflection
        force = k_spring * deflection
        alive &= np.abs(force) <= DIVERGED_NM
        plant.x[~alive] = 0.0
        deflection = plant.deflection
        e = ref[:, k, None] - k_spring * deflection
        sq += e * e
        applied = plant.applied
        for s in range(S):
            for c in range(C):
                if not alive[s, c]:
                    tau[s, c] = 0.0
                    continue
                d_hat = dobs[s][c].step(float(deflection[s, c]), float(applied[s, c]))
                out = ctrls[s][c].step(float(ref[s, k]) / k_spring, float(deflection[s, c]),
                                       d_hat, reference_preview(scenarios[s], cfgs[c], k))
                tau[s, c] = out.motor_torque
                saturated[s, c] += out.saturated
        plant.step(k, tau)
        sq_fine += _fine_squares(plant, ref_fine, k, k_spring)
    rms = np.where(alive, np.sqrt(sq / steps), np.inf)
    rms_fine = np.where(alive, np.sqrt(sq_fine / (steps * plant.substeps)), np.inf)
    return LaneScores(rms.T, rms_fine.T, ~alive.T, np.zeros((C, S), dtype=int), saturated.T)
