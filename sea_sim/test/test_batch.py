"""The batched engine (sea_sim.batch) against the scalar loop it stands in for:
every mode, every DOB form, perturbed plants (one unstable), the MPC with its
limits in the way; equal RMS force error and equal instability verdicts. Short
scenarios, so that the scalar runs stay a second or two."""
import dataclasses
import math

import numpy as np
import pytest

from sea_control.discrete_filter import DiscreteFilter
from sea_control.dob import DOB_FORMS
from sea_control.force_controller import MODES
from sea_control.scenario import Signal
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.batch import Lane, run_lanes
from sea_sim.batch.filters import FilterBank
from sea_sim.batch.plant import BatchPlant
from sea_sim.sim.inprocess import build_plant, simulate
from sea_sim.sim.plant import SeaPlant

TOLERANCE_NM = 1e-6
FORCE_BOUND_NM = 30.0   # the envelope of config/sea.yaml
RMS_UNSTABLE_NM = 5.0   # and the sweep's RMS rule

PLANTS = (
    Perturbation(),
    Perturbation(spring_stiffness_scale=1.2, link_inertia_scale=2.0, link_damping_scale=0.5),
    Perturbation(motor_inertia_scale=0.8, extra_delay_samples=1),
    Perturbation(motor_damping_scale=4.0, deflection_noise_std_rad=2e-5, noise_seed=7),
    Perturbation(motor_inertia_scale=0.2),   # the DOB loops go unstable on it
)


def busy(scenario, seconds=0.3):
    """Scenario 1 squeezed: reference edges every 0.25 s and both disturbance steps
    inside the run, one of them between two control periods."""
    sc = scenario("1")
    return dataclasses.replace(
        sc, duration_s=seconds, reference=dataclasses.replace(sc.reference, period_s=0.5),
        link_disturbance=dataclasses.replace(sc.link_disturbance, start_s=0.1),
        spring_disturbance=dataclasses.replace(sc.spring_disturbance, start_s=0.20035))


def mode_configs(cfg):
    """Every mode; the DOB modes under every form."""
    for mode, spec in MODES.items():
        for form in (DOB_FORMS if spec.use_dob else (cfg.dob.form,)):
            yield cfg.with_section("dob", form=form), mode


def exact_qp(cfg):
    """The loop's OSQP solving to 1e-10 absolute: the batch solves the QP exactly,
    and at the shipped relative tolerance OSQP's answer moves an unstable lane's
    RMS by a few 1e-6 N m (the stable ones by ~1e-7)."""
    return cfg.with_section("mpc", osqp_eps_abs=1e-10, osqp_eps_rel=0.0)


def test_every_mode_form_and_perturbed_plant_equals_the_loop(cfg, scenario):
    sc = busy(scenario)
    lanes = [Lane(c, sc, m, p) for c, m in mode_configs(exact_qp(cfg)) for p in PLANTS]
    res = run_lanes(lanes, force_bound_nm=FORCE_BOUND_NM)
    for i, lane in enumerate(lanes):
        full = run(lane.cfg, sc, lane.mode, lane.perturbation, force_bound_nm=FORCE_BOUND_NM)
        where = (lane.cfg.dob.form, lane.mode, lane.perturbation)
        assert bool(res.diverged[i]) == full.diverged, where
        assert res.steps[i] == full.steps, where
        assert bool(res.rms_nm[i] > RMS_UNSTABLE_NM) == (full.rms_error > RMS_UNSTABLE_NM), where
        if not full.diverged:
            assert abs(res.rms_nm[i] - full.rms_error) <= TOLERANCE_NM, where
            assert abs(res.max_abs_force_nm[i] - full.max_abs_force) <= 1e-4, where  # a peak: OSQP's tolerance
    # every verdict occurs, so their comparison can fail
    unstable_rms = ~res.diverged & (res.rms_nm > RMS_UNSTABLE_NM)
    assert res.diverged.any() and unstable_rms.any() and (res.rms_nm < RMS_UNSTABLE_NM).any()


@pytest.mark.parametrize("form", DOB_FORMS)
def test_the_mpc_with_its_limits_in_the_way_equals_the_loop(cfg, scenario, form):
    """A new move every period, the error weighed in N m: the exact QP runs at the
    edges (OSQP in the loop solves the same QP to its tolerance)."""
    mpc_cfg = exact_qp(cfg).with_section("mpc", sample_time_s=cfg.sample_time_s, output_unit="nm",
                               squared_weights=False, reference_preview=True
                               ).with_section("dob", form=form)
    sc = busy(scenario, 0.3)
    lanes = [Lane(mpc_cfg, sc, m) for m in ("mpc", "mpc_dob")]
    res = run_lanes(lanes, record=True)
    assert res.limit_solves.min() > 0
    for i, lane in enumerate(lanes):
        full = simulate(mpc_cfg, sc, lane.mode)
        assert abs(res.rms_nm[i] - full.rms_error) <= TOLERANCE_NM, lane.mode
        assert np.abs(res.series["motor_torque"][i] - full.motor_torque).max() < 1e-4


def test_table_rows_of_every_scenario_mode_equal_simulate(cfg, scenario):
    """Lanes of different scenarios (their own J_l, B_l, signals) and modes in one
    batch, with the MPC at its own sample time; the recorded series are simulate's."""
    names = ("2", "4", "5.3", "6.1")
    scs = [dataclasses.replace(scenario(n), duration_s=0.15) for n in names]
    lanes = [Lane(cfg, sc, m) for sc in scs for m in MODES]
    res = run_lanes(lanes, record=True)
    for i, lane in enumerate(lanes):
        full = simulate(cfg, lane.scenario, lane.mode)
        assert abs(res.rms_nm[i] - full.rms_error) <= TOLERANCE_NM, (lane.scenario.name, lane.mode)
        assert np.array_equal(res.series["reference_torque"][i], full.reference_torque)
        np.testing.assert_allclose(res.series["spring_torque"][i], full.spring_torque, atol=1e-5)


def test_a_diverged_lane_stops_where_the_loop_stops(cfg, scenario):
    sc = busy(scenario, 0.3)
    lanes = [Lane(cfg, sc, "ff_pid_dob"), Lane(cfg, sc, "mpc")]
    res = run_lanes(lanes, force_bound_nm=5.0)
    for i, lane in enumerate(lanes):
        full = run(cfg, sc, lane.mode, force_bound_nm=5.0)
        assert res.diverged[i] and full.diverged and res.steps[i] == full.steps


def test_the_filter_bank_is_each_lanes_filter_to_the_bit():
    rng = np.random.default_rng(1)
    filters = [DiscreteFilter([0.2, 0.1, -0.05, 0.01], [1.0, -0.5, 0.2, -0.1], 1e-3),
               DiscreteFilter([0.3, 0.3], [1.0, -0.4], 1e-3),
               DiscreteFilter([0.0, 0.5], [1.0, -0.5], 1e-3)]
    bank = FilterBank(filters, (3,))
    for x in rng.normal(size=(50, 3)):
        peeks = bank.peek()
        assert list(peeks) == [f.peek() for f in filters]
        assert list(bank.step(x)) == [f.step(float(v)) for f, v in zip(filters, x)]


def test_a_period_of_the_batch_plant_is_seaplant_step(cfg):
    """Large link angles (sin far from linear), disturbances that change every
    substep, and a light link under a heavy arm, where gravity couples the substeps
    strongly: the batch's period (one product, then its gravity fixed point) is the
    scalar substep recursion to rounding."""
    light = dataclasses.replace(cfg.plant, link_inertia=1e-4)
    heavy_arm = dataclasses.replace(cfg.simulator, link_mass=200.0, link_length=2.0)
    plants = [SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator),
              SeaPlant(light, cfg.sample_time_s, simulator=heavy_arm)]
    periods, n = 6, cfg.simulator.integration_substeps
    rng = np.random.default_rng(3)
    spring, link = rng.normal(size=(2, 2, periods, n)) * 5.0
    batch = BatchPlant(plants, spring, link, np.arange(2), np.zeros((2, periods)),
                       np.zeros(2, dtype=int))
    start = np.array([[150.0, 30.0, 1.4, -2.0], [-80.0, -5.0, -2.5, 3.0]])
    batch._x = start.copy()
    for lane, plant in enumerate(plants):
        plant.x = start[lane].copy()
    for k in range(periods):
        tau = rng.uniform(-5.0, 5.0, 2)
        for lane, plant in enumerate(plants):
            ds, dl = iter(spring[lane, k]), iter(link[lane, k])
            plant.step(float(tau[lane]), lambda t: next(ds), lambda t: next(dl))
        batch.step(k, tau)
        for lane, plant in enumerate(plants):
            np.testing.assert_allclose(batch.x[lane], plant.x, rtol=1e-12,
                                       atol=1e-12 * np.abs(plant.x).max())


def test_substep_times_are_where_the_plant_samples(cfg, scenario):
    plant = build_plant(cfg, scenario("1"))
    seen = []
    for _ in range(3):
        plant.step(0.0, lambda t: seen.append(t) or 0.0)
    assert seen == plant.substep_times(3).ravel().tolist()


@pytest.mark.parametrize("dt, substeps, periods", [(1e-3, 10, 20000), (7e-4, 7, 3000),
                                                     (1.5e-11, 10, 200)])
def test_substep_times_are_rounded_as_the_plant_rounds_them(cfg, dt, substeps, periods):
    """round(j h, 12) for every substep j, also where j h 1e12 lies at a half (the
    last grid: numpy's own rounding differs there)."""
    plant = SeaPlant(cfg.plant, dt, simulator=dataclasses.replace(
        cfg.simulator, integration_substeps=substeps))
    h = dt / substeps
    expected = [round(j * h, 12) for j in range(periods * substeps)]
    assert plant.substep_times(periods).ravel().tolist() == expected


@pytest.mark.parametrize("signal", [Signal("none"), Signal("step", 1.5, start_s=0.0015),
                                    Signal("square", 2.0, period_s=0.5),
                                    Signal("sine", 3.0, frequency_hz=2.0)])
def test_a_sampled_signal_is_the_signal_at_each_time(signal):
    times = np.round(np.arange(2000) * 1e-4, 12)
    assert signal.sample(times).tolist() == [signal(float(t)) for t in times]


def test_lanes_of_different_lengths_are_refused(cfg, scenario):
    a, b = busy(scenario, 0.1), busy(scenario, 0.2)
    with pytest.raises(ValueError, match="run length"):
        run_lanes([Lane(cfg, a, "mpc"), Lane(cfg, b, "mpc")])
    assert math.isfinite(run_lanes([Lane(cfg, a, "pid")]).rms_nm[0])


def test_table3_on_the_batch_engine_keeps_its_keys_and_adds_the_timing(tmp_path):
    import json
    from sea_sim.paper import table3
    assert table3.main(["--scenarios", "4", "--modes", "pid", "mpc_dob", "--no-plots",
                        "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "table3.json").read_text())
    assert {"rows", "paper", "config", "wall_s", "mpc_fallbacks"} <= doc.keys()
    assert doc["engine"] == "batch" and doc["cpu_s"] > 0
    assert doc["cpu_s_per_run"] == pytest.approx(doc["cpu_s"] / 2, abs=0.01)  # both rounded
    assert set(doc["rows"]["4"]) == {"pid", "mpc_dob"}
    assert all(math.isfinite(v) and v > 0.0 for v in doc["rows"]["4"].values())


def test_the_sweep_on_both_engines_gives_the_same_runs(cfg):
    from sea_sim.analysis import sweep
    sc = dataclasses.replace(sweep.load_sweep_config(), samples=4, duration_s=0.3)
    exact = exact_qp(cfg)
    batch = sweep.run_sweep(exact, sc, jobs=1, progress=False)
    loop = sweep.run_sweep(exact, sc, jobs=1, progress=False, engine="loop")
    assert batch["engine"] == "batch" and loop["engine"] == "loop"
    runs = 5 * len(sc.modes)   # the samples' and the nominal plant's
    assert batch["cpu_s_per_run"] == pytest.approx(batch["cpu_s"] / runs, abs=0.01)
    assert len(batch["runs"]) == len(loop["runs"]) == 4 * len(sc.modes)
    for b, lo in zip(batch["runs"], loop["runs"]):
        assert (b["sample"], b["mode"], b["perturbation"]) == \
            (lo["sample"], lo["mode"], lo["perturbation"])
        assert (b["unstable"], b["reason"], b["linear_stable"]) == \
            (lo["unstable"], lo["reason"], lo["linear_stable"])
        assert abs(b["rms_nm"] - lo["rms_nm"]) <= 1.01e-6  # both rounded to 1e-6
    for mode in sc.modes:
        assert batch["modes"][mode]["nominal_rms_nm"] == \
            pytest.approx(loop["modes"][mode]["nominal_rms_nm"], abs=1.01e-6)


def test_sweep_blocks_cover_the_work_in_order_a_multiple_of_jobs():
    from sea_sim.analysis.sweep import blocks
    for total, jobs, most in ((1003, 1, 400), (1003, 2, 400), (1003, 3, 100), (9, 4, 3),
                              (3, 4, 400)):
        work = list(range(total))
        parts = blocks(work, jobs, most)
        assert [w for p in parts for w in p] == work
        assert max(map(len, parts)) <= most and all(parts)
        assert len(parts) % jobs == 0 or len(parts) == total
