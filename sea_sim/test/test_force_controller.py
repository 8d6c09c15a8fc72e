"""Mode registry, bad inputs and bumpless switching."""
import dataclasses
import math

import numpy as np
import pytest

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import MODES, ForceController, SolverStatus, check_mode
from sea_sim.bench.dob_transients import dob_taken_back, dropped_and_taken_back_in_one_period
from sea_sim.sim.plant import SeaPlant


def test_unknown_mode_lists_valid_ones(cfg):
    with pytest.raises(ValueError) as err:
        ForceController(cfg, "lqr")
    for name in MODES:
        assert name in str(err.value)


def hold_force(cfg, mode, target_nm, steps):
    dt = cfg.sample_time_s
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    ctrl = ForceController(cfg, mode)
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    for _ in range(steps):
        d = dob.step(plant.deflection, plant.applied_torque)
        plant.step(ctrl.step(target_nm / cfg.plant.spring_stiffness, plant.deflection,
                             d).motor_torque)
    return plant.state().spring_torque


@pytest.mark.parametrize("mode", [m for m in MODES if check_mode(m).law != "pid"])
def test_model_based_modes_hold_a_constant_force(cfg, mode):
    assert hold_force(cfg, mode, 2.0, 3000) == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("mode", ["pid", "pid_dob"])
def test_pid_alone_is_weak_with_table2_gains(cfg, mode):
    """K_p = 3 N m/rad on deflection gives a loop gain K_p P_n(0) ~ 0.05: the PID
    alone only creeps towards the target (why the paper pairs it with the FF)."""
    early, late = hold_force(cfg, mode, 2.0, 1000), hold_force(cfg, mode, 2.0, 3000)
    assert 0.0 < early < late < 2.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_gives_zero_torque(cfg, bad):
    ctrl = ForceController(cfg, "mpc_dob")
    ctrl.step(1e-3, 0.0, 0.0)
    out = ctrl.step(bad, 0.0, 0.0)
    assert out.motor_torque == 0.0 and out.solver_status == SolverStatus.INVALID_INPUT
    out = ctrl.step(1e-3, bad, 0.0)
    assert out.motor_torque == 0.0
    out = ctrl.step(1e-3, 1e-3, bad)  # a bad estimate: no compensation, still a command
    assert math.isfinite(out.motor_torque) and out.disturbance_compensation == 0.0
    assert ctrl.invalid_inputs == 3


def run_with_switch(cfg, first, second, reference, switch_at=1500, n=2000, bumpless=True,
                    gravity=True):
    dt, k_s = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = SeaPlant(cfg.plant, dt, gravity_on=gravity, simulator=cfg.simulator)
    ctrl = ForceController(cfg, first)
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    taus = []
    for k in range(n):
        ref = reference(k * dt) / k_s
        d = dob.step(plant.deflection, plant.applied_torque)
        if k == switch_at:
            if bumpless:
                ctrl.set_mode(second, ref, plant.deflection, d)
            else:
                ctrl = ForceController(cfg, second)
        taus.append(ctrl.step(ref, plant.deflection, d).motor_torque)
        plant.step(taus[-1])
    return np.array(taus)


MODEL_BASED = ["mpc", "mpc_dob", "ff_pid", "ff_pid_dob"]


@pytest.mark.parametrize("first, second", [(a, b) for a in MODEL_BASED for b in MODEL_BASED
                                           if a != b])
def test_switch_while_holding_a_force_is_bumpless(cfg, first, second):
    """At a steady hold (no gravity, so there is one) every law asks for about the
    torque already applied: a hand-over must not move it; a cold start does.
    'About': FF+PID leaves ~1e-4 N m of force error (its integrator is slow), which
    the MPC removes at once, a motor-torque step of ~4e-4 N m."""
    hold = lambda t: 5.0  # noqa: E731
    kw = dict(switch_at=3000, n=3002, gravity=False)  # 3 s: 13 time constants of -4.3 rad/s
    taus = run_with_switch(cfg, first, second, hold, **kw)
    assert abs(taus[3000] - taus[2999]) < 1e-3  # N m, against ~0.056 N m held
    cold = run_with_switch(cfg, first, second, hold, bumpless=False, **kw)
    assert abs(cold[3000] - cold[2999]) > 10 * abs(taus[3000] - taus[2999])


@pytest.mark.parametrize("first, second", [("mpc", "mpc_dob"), ("mpc_dob", "mpc"),
                                           ("ff_pid", "ff_pid_dob"), ("mpc_dob", "pid")])
def test_switch_on_a_moving_reference_continues_smoothly(cfg, first, second):
    """Same law (DOB in or out) or a switch to a law that asks for little: the
    step at the switch is no larger than the steps just before."""
    sine = lambda t: 5.0 * math.sin(2 * math.pi * t)  # noqa: E731
    taus = run_with_switch(cfg, first, second, sine)
    typical = np.max(np.abs(np.diff(taus[1000:1500])))
    assert abs(taus[1500] - taus[1499]) <= 2 * typical


def test_switch_to_unknown_mode_keeps_the_old_one(cfg):
    ctrl = ForceController(cfg, "mpc")
    with pytest.raises(ValueError):
        ctrl.set_mode("bogus", 0.0, 0.0)
    assert ctrl.mode == "mpc" and ctrl.spec == MODES["mpc"]


@pytest.mark.parametrize("mode", list(MODES))
def test_a_start_from_a_zero_torque_hold_is_the_start_of_a_new_controller(cfg, scenario, mode):
    """The controller node starts every run from a zero-torque hold (activation, a
    new run): its commands must be the in-process controller's. Scenario 1 starts at
    +10 N m, where a restart that hands over to zero torque made FF+PID's integrator
    cancel the whole feedforward (9.9 N m RMS through the nodes against 0.83)."""
    sc = scenario("1")
    K, dt = cfg.plant.spring_stiffness, cfg.sample_time_s
    fresh, restarted = ForceController(cfg, mode), ForceController(cfg, mode)
    restarted.hold_zero(SolverStatus.STALE_STATE)
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    dob = DisturbanceObserver(fresh.nominal, cfg.dob.q1_cutoff_hz, dt)
    for k in range(300):
        d = dob.step(plant.deflection, plant.applied_torque)
        r = sc.reference(k * dt) / K
        want = fresh.step(r, plant.deflection, d)
        got = restarted.step(r, plant.deflection, d)
        assert got.motor_torque == want.motor_torque, k
        plant.step(want.motor_torque)


@pytest.mark.parametrize("mode", ["ff_pid", "ff_pid_dob", "mpc", "mpc_dob"])
def test_after_a_zero_torque_gap_the_force_comes_back(cfg, mode):
    """20 ms of zero torque (a stale state) while holding 5 N m: within 0.5 s the
    force is back within 10 % (the restart must not leave a bias behind)."""
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    ctrl = ForceController(cfg, mode)
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    for k in range(2500):
        d = dob.step(plant.deflection, plant.applied_torque)
        if 1500 <= k < 1520:
            torque = ctrl.hold_zero(SolverStatus.STALE_STATE).motor_torque
        else:
            torque = ctrl.step(5.0 / K, plant.deflection, d).motor_torque
        plant.step(torque)
        if k == 1499:
            assert plant.state().spring_torque == pytest.approx(5.0, rel=0.02)
    assert plant.state().spring_torque == pytest.approx(5.0, rel=0.1)


def test_a_cold_switch_does_not_inherit_the_torque_of_the_law_that_lost_the_loop(cfg):
    """set_mode(cold=True), the fallback for lost timing: the new law answers from the
    measured deflection; a bumpless switch would carry the old law's torque on."""
    K = cfg.plant.spring_stiffness
    ref = defl = 5.0 / K                       # holding 5 N m, at the reference
    warm, cold = ForceController(cfg, "ff_pid"), ForceController(cfg, "mpc")
    for c in (warm, cold):
        c.set_mode("mpc", ref, defl)
        for _ in range(50):
            c.step(ref, defl)
        # a starving MPC winds the motor up: its last torque, 20x the steady one
        c.last = dataclasses.replace(c.last, motor_torque=2.0)
    warm.set_mode("ff_pid", ref, defl)
    cold.set_mode("ff_pid", ref, defl, cold=True)
    steady = 5.0 / (K * ForceController(cfg, "ff_pid").nominal.dc_gain)
    assert warm.step(ref, defl).motor_torque == pytest.approx(2.0, abs=0.05)
    assert cold.step(ref, defl).motor_torque == pytest.approx(steady, rel=0.05)


@pytest.mark.parametrize("second", ["mpc", "mpc_dob"])
def test_the_dob_dropped_or_taken_back_keeps_the_mpcs_own_sampling_instants(cfg, second):
    """An MPC that solves every 3 periods: dropping or taking back the DOB shifts
    its input by d_hat and holds it until the MPC's next own solve, on the grid it
    had (solving at once, off that grid, moved the torque by 13 % of d_hat through
    the nodes). A hand-over from another law still solves at once."""
    cfg3 = cfg.with_section("mpc", sample_time_s=3 * cfg.sample_time_s)
    first = "mpc_dob" if second == "mpc" else "mpc"
    dt, k_s = cfg3.sample_time_s, cfg3.plant.spring_stiffness
    plant = SeaPlant(cfg3.plant, dt, gravity_on=True, simulator=cfg3.simulator)
    ctrl = ForceController(cfg3, first)
    dob = DisturbanceObserver(ctrl.nominal, cfg3.dob.q1_cutoff_hz, dt)
    sine = lambda t: 5.0 * math.sin(2 * math.pi * t)  # noqa: E731
    switch_at = 1501  # 1500 is a solve (every third period from 0): off the grid
    taus, comps, solves = [], [], []
    for k in range(1510):
        ref, d = sine(k * dt) / k_s, dob.step(plant.deflection, plant.applied_torque)
        if k == switch_at:
            ctrl.set_mode(second, ref, plant.deflection, d)
        out = ctrl.step(ref, plant.deflection, d)
        if out.solve_time_us > 0.0:
            solves.append(k)
        taus.append(out.motor_torque)
        comps.append(out.disturbance_compensation)
        plant.step(taus[-1], 10.0)  # a spring disturbance: d_hat well away from 0
    assert [k for k in solves if k >= 1497] == [1497, 1500, 1503, 1506, 1509]
    d_hat = dob.step(plant.deflection, plant.applied_torque)
    assert abs(d_hat) > 0.05
    # held until the MPC's next own solve: no step at the switch, where a solve moved
    # it (with the DOB back, the torque then moves by the estimate's own change only)
    assert taus[1501] == pytest.approx(taus[1500], abs=1e-12)
    if second == "mpc":   # held: the torque moves only as the rest of d_hat ramps out
        assert taus[1502] - taus[1501] == pytest.approx(comps[1501] - comps[1502], abs=1e-12)
    handover = ForceController(cfg3, "ff_pid_dob")
    for k in range(3):
        handover.step(0.0, 0.0, 0.0)
    handover.set_mode("mpc", 0.0, 0.0, 0.0)
    assert handover.step(0.0, 0.0, 0.0).solve_time_us > 0.0  # another law's move: solve now


# Scenario 1: the square edge at 1 s (the DOB stale from 0.9 s) and the 1 N m step
# of D_l at 3.5 s (stale from 3.4 s); fresh from f, the DOB is back at f + 19,
# 1-7 samples after the event (with the MPC at 3 ms the worst comes later: 5 and 8).
TRANSIENTS = {"edge": (900, (982, 983, 985, 988)), "D_l step": (3400, (3483, 3485))}


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
@pytest.mark.parametrize("event", TRANSIENTS)
def test_the_dob_taken_back_in_a_transient_leaves_the_spring_as_if_never_lost(
        cfg, scenario, mode, event):
    """Taken back 1-7 samples after a square edge, the DOB's compensation entered
    at once ran the spring to 36-58 N m (MPC+DOB, the MPC at 1 ms; 44-71 at 3 ms)
    and 34-45 N m (FF+PID+DOB), and after the disturbance step to 15-22 and 25-31
    N m, where these runs otherwise stay at 10-12 N m: the estimate, the model
    error's swing then, shifted the law as if it were a slow disturbance. Ramped in
    (safety.dob_ramp_in_s), the peak is within 1 N m of the worse of the runs whose
    DOB was never lost and never came back."""
    stale_from, freshes = TRANSIENTS[event]
    bound = 1.0 + max(dob_taken_back(cfg, scenario("1"), mode, stale_from, fresh_from)[0]
                      for fresh_from in (stale_from, stale_from + 450))
    for fresh_from in freshes:
        peak, back_at = dob_taken_back(cfg, scenario("1"), mode, stale_from, fresh_from)
        assert back_at == fresh_from + 19, back_at
        assert peak < bound, (fresh_from, peak, bound)


@pytest.mark.parametrize("mode, event", [("mpc_dob", "edge"), ("ff_pid_dob", "D_l step")])
def test_the_dob_taken_back_at_once_in_a_transient_runs_the_spring_away(
        cfg, scenario, mode, event):
    """The hazard the ramp removes, kept measured (dob_ramp_in_s 0: at once)."""
    stale_from, freshes = TRANSIENTS[event]
    bound = max(dob_taken_back(cfg, scenario("1"), mode, stale_from, fresh_from)[0]
                for fresh_from in (stale_from, stale_from + 450))
    peak = max(dob_taken_back(cfg, scenario("1"), mode, stale_from, fresh_from,
                              ramp_in_s=0.0)[0] for fresh_from in freshes)
    assert peak > bound + 10.0, (peak, bound)


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_the_dob_lost_on_a_square_edge_keeps_the_spring_inside_half_the_envelope(
        cfg, scenario, mode):
    """The DOB lost 2-9 samples after the edge (no standby: lockstep, or the standby
    warming up) and never back. The law taking up the last compensation sent, the
    edge's swing included, ran the spring to 21-36 N m with MPC+DOB (34-42 with the
    MPC at 1 ms) and 17-23 with FF+PID+DOB; taking it up low-passed, with the rest
    ramped out, at most 14.0 (docs/safety.md, "The DOB lost")."""
    half = 0.5 * cfg.safety.spring_torque_limit_nm
    for j in (2, 3, 4, 6, 9):
        peak, _ = dob_taken_back(cfg, scenario("1"), mode, 1000 + j, 10**9, peak_from=-60)
        assert peak < half, (j, peak)


def test_the_dob_lost_on_a_square_edge_taking_up_the_last_compensation_runs_away(
        cfg, scenario):
    """The hazard the low-passed take-up removes, kept measured (dob_ramp_in_s 0:
    the law takes up what was sent last)."""
    peak = max(dob_taken_back(cfg, scenario("1"), "mpc_dob", 1000 + j, 10**9, ramp_in_s=0.0,
                              peak_from=-60)[0] for j in (4, 6, 9))
    assert peak > cfg.safety.spring_torque_limit_nm, peak


@pytest.mark.parametrize("seed", [3, 8])
def test_under_noise_the_dob_taken_back_gives_the_law_back_what_it_took_up(
        cfg, scenario, seed):
    """Taken back at once, the law was shifted by this period's estimate while the
    drop had taken up the last one: under the sweep's largest deflection noise
    the two differ by the estimate's noise, and FF+PID+DOB ran the spring to 43 and
    66 N m with these seeds (10.6 and 10.9 without the switch). The ramp gives back
    what was taken up: the loop ends as it was."""
    sc = scenario("1")
    never = dropped_and_taken_back_in_one_period(cfg, sc, "ff_pid_dob", seed, switch=False)
    ramped = dropped_and_taken_back_in_one_period(cfg, sc, "ff_pid_dob", seed)
    at_once = dropped_and_taken_back_in_one_period(
        dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, dob_ramp_in_s=0.0)),
        sc, "ff_pid_dob", seed)
    assert ramped < never + 1.0, (ramped, never)
    assert at_once > never + 20.0, (at_once, never)   # the hazard, kept measured


def test_the_transients_bench_refuses_a_bad_override_in_one_line(tmp_path, capsys):
    from sea_sim.bench.dob_transients import main
    out = tmp_path / "dob_transients.json"
    assert main(["--set", "mpc.nokey=1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mpc.nokey" in err and not out.exists()
