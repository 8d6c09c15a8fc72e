"""sea_control.control_loop fed a scenario sample by sample in lockstep, with plain
numbers: its motor torques equal the in-process run's (sea_sim.sim.inprocess.simulate)."""
import dataclasses

import numpy as np
import pytest

from sea_control.control_loop import ControlLoop
from sea_control.dob import DisturbanceObserver
from sea_control.dob_stream import StateObserver
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.inprocess import build_plant, simulate


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob", "mpc"])
def test_lockstep_sample_by_sample_equals_the_inprocess_run(cfg, scenario, mode):
    sc = dataclasses.replace(scenario("1"), duration_s=0.3)
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = build_plant(cfg, sc)
    dob = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob, dt)
    loop = ControlLoop(cfg, mode, "lockstep")
    loop.activate()                    # as the node does: from zero torque
    torques = []
    for k in range(sc.steps(dt)):
        y, applied = plant.deflection, plant.applied_torque
        d_hat = dob.step(y, applied)
        cmd = loop.step(reference_rad=sc.reference(k * dt) / K, reference_seq=k,
                        disturbance_estimate_nm=d_hat, estimate_seq=k,
                        seq=k, deflection_rad=y, applied_torque_prev_nm=applied,
                        answered_command_seq=k - 1)
        torques.append(cmd.motor_torque)
        plant.step(cmd.motor_torque, sc.spring_disturbance, sc.link_disturbance)
    ref = simulate(cfg, sc, mode)
    assert np.count_nonzero(ref.motor_torque) > 100
    np.testing.assert_array_equal(np.array(torques), ref.motor_torque)
    assert loop.stats.totals.get("degraded_switch", 0) == 0


def _real_time_run(cfg, sc, mode, held_up=range(0), change=None, new_run_at=None):
    """ControlLoop in real time on the simulated plant, the DOB by the DOB node's rules
    (``StateObserver``), the reference node answering state k with references k and
    k + 1, except over ``held_up`` (states it took late: their references come in one
    burst with the next state's); ``change``: (k, cfg) reconfigures the loop before
    state k; ``new_run_at``: from that period on the states are a new run's, numbered
    from 0 again, on the plant as it stands (a restarted driver whose module kept its
    state), the scenario from its start. A period the loop does not answer applies
    zero torque (the watchdog). Returns {run id: force error [N m] per sample}, the
    motor torque per period and the loop."""
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    clock = [0.0]
    loop = ControlLoop(cfg, mode, "realtime", clock=lambda: clock[0])
    plant = build_plant(cfg, sc)
    observer = StateObserver(cfg)
    queued, answered, run, first = [], -1, 1, 0
    err, torque = {1: []}, []
    for step in range(sc.steps(dt) + (new_run_at or 0)):
        clock[0] = step * dt
        if step == new_run_at:
            run, first, answered, queued = 2, step, -1, []
            err[run] = []
            observer.reset()
        if change is not None and step == change[0]:
            loop.reconfigure(change[1])
        k = step - first
        y, applied = plant.deflection, plant.applied_torque
        est = observer.feed(k, y, applied)
        queued.append(k)
        if step not in held_up:
            for j in queued:
                for seq in (j, j + 1):
                    loop.offer_reference(seq, sc.reference(seq * dt) / K, run_id=run)
            queued = []
        if est.valid:
            loop.offer_estimate(k, est.d_hat, run_id=run)
        cmd = loop.offer_state(k, y, applied, answered, True, run_id=run)
        u, answered = (cmd.motor_torque, k) if cmd is not None else (0.0, answered)
        err[run].append(sc.reference(k * dt) - K * y)
        torque.append(u)
        plant.step(u, sc.spring_disturbance, sc.link_disturbance)
    return {r: np.array(e) for r, e in err.items()}, np.array(torque), loop


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc", "ff_pid_dob"])
def test_a_zero_torque_hold_on_a_loaded_spring_leaves_no_offset(cfg, scenario, mode):
    """The reference late for longer than safety.reference_max_age_s at the sine's
    peak (the spring at ~10 N m): a few periods of zero torque, then the law restarts
    from the measured deflection and tracks as the uninterrupted run does. (In the
    MPC's slow output-disturbance state, the spring torque would be an offset of
    ~3.5 N m for about a second.)"""
    sc = dataclasses.replace(scenario("3"), duration_s=0.7)
    dt = cfg.sample_time_s
    k0 = round(0.25 / dt)                                # 1 Hz sine: its peak
    gap = round(cfg.safety.reference_max_age_s / dt) + 2
    base = _real_time_run(cfg, sc, mode)[0][1]
    errs, torque, _ = _real_time_run(cfg, sc, mode, held_up=range(k0, k0 + gap))
    err = errs[1]
    assert np.count_nonzero(torque[k0:k0 + gap + 2] == 0.0) >= 1   # the hold happened
    after = slice(k0 + round(0.1 / dt), None)                        # 0.1 s on
    assert np.max(np.abs(err[after])) <= np.max(np.abs(base[after])) + 0.1


@pytest.mark.parametrize("mode, key", [("mpc_dob", "mpc.output_weight"),
                                       ("ff_pid_dob", "ff_pid.kp"),
                                       ("ff_pid_dob", "ff_pid.q2_cutoff_hz")])
def test_a_small_run_time_change_in_the_middle_of_a_motion_moves_the_force_little(
        cfg, scenario, mode, key):
    """A 1 % change of a gain or a cut-off at the sine's peak: the rebuilt laws take
    over where the old ones stand (the MPC's estimate, the feedforward and the
    derivative filter), so the force tracks as the unchanged run's. (Restarted
    from steady state mid-motion, they would double the force error for half a
    second.)"""
    sc = dataclasses.replace(scenario("3"), duration_s=0.8)
    dt = cfg.sample_time_s
    k0 = round(0.25 / dt)
    section, name = key.split(".")
    new = cfg.with_section(section, **{name: getattr(getattr(cfg, section), name) * 1.01})
    base = _real_time_run(cfg, sc, mode)[0][1]
    err = _real_time_run(cfg, sc, mode, change=(k0, new))[0][1]
    after = slice(k0, None)
    assert np.max(np.abs(err[after])) <= np.max(np.abs(base[after])) + 0.05


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_a_new_run_on_a_loaded_spring_is_tracked_without_an_offset(cfg, scenario, mode):
    """A restarted driver whose module kept its spring loaded (~10 N m at the sine's
    peak): the new run's first state restarts the laws and the DOB from there, and
    0.25 s into it the force tracks the scenario (restarted at sample 0) about as
    well as the first run did. (With the spring torque in the MPC's
    output-disturbance state, the error would stay at ~3 N m for about a second.)
    The new run is taken a period after its first state (``safety.run_takeover_s``
    at one period): this is about the laws' restart, not about when a run is taken."""
    sc = dataclasses.replace(scenario("3"), duration_s=0.8)
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    cfg = cfg.with_section("safety", run_takeover_s=dt)
    k_new = round(0.25 / dt)
    err, _, loop = _real_time_run(cfg, sc, mode, new_run_at=k_new)
    loaded_nm = sc.reference((k_new - 1) * dt) - err[1][-1]   # the spring torque then
    assert loaded_nm > 9.0 and loop.epoch.run_id == 2
    first = np.max(np.abs(err[1][round(0.1 / dt):]))      # the first run, tracking
    new = np.max(np.abs(err[2][round(0.25 / dt):]))
    assert new <= first + 0.5, (new, first)
