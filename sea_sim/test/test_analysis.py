"""Issue 6 tools: perturbed loop, robustness sweep, frequency analysis, tuning.

Short scenarios and tiny budgets only: every test here runs in seconds.
"""
import dataclasses
import json
import math
import sys

import numpy as np
import pytest

from sea_control.nominal_model import NominalPlant
from sea_control.params import ConfigError, load_stack_config
from sea_sim.analysis import frequency, parallel, sweep, tuning
from sea_control.analysis.linearize import build_loop, closed_system, plant_block
from sea_control.analysis.lti import interconnect
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.sim.inprocess import simulate

PAPER = ("mpc", "mpc_dob", "ff_pid_dob")


def short(scenario, name, seconds):
    return dataclasses.replace(scenario(name), duration_s=seconds)


# -- the perturbed loop ------------------------------------------------------------

@pytest.mark.parametrize("mode", PAPER)
def test_unperturbed_run_is_simulate(cfg, scenario, mode):
    """No perturbation: the same trajectory as the core's reference run, exactly."""
    sc = short(scenario, "2", 0.4)
    assert run(cfg, sc, mode).rms_error == simulate(cfg, sc, mode).rms_error


def test_perturbations_change_the_run_and_noise_is_seeded(cfg, scenario):
    sc = short(scenario, "1", 0.3)
    base = run(cfg, sc, "mpc_dob").rms_error
    for p in (Perturbation(spring_stiffness_scale=1.2), Perturbation(motor_inertia_scale=0.8),
              Perturbation(extra_delay_samples=1), Perturbation(motor_damping_scale=4.0)):
        assert run(cfg, sc, "mpc_dob", p).rms_error != base, p
    noisy = Perturbation(deflection_noise_std_rad=2e-5, noise_seed=3)
    a, b = run(cfg, sc, "mpc_dob", noisy), run(cfg, sc, "mpc_dob", noisy)
    assert a.rms_error == b.rms_error != base
    assert run(cfg, sc, "mpc_dob", dataclasses.replace(noisy, noise_seed=4)).rms_error \
        != a.rms_error


def test_force_bound_stops_a_run(cfg, scenario):
    res = run(cfg, short(scenario, "1", 0.3), "ff_pid_dob", force_bound_nm=5.0)
    assert res.diverged and res.steps < 300 and math.isinf(res.rms_error)


@pytest.mark.parametrize("bad", [dict(link_inertia_scale=0.0), dict(extra_delay_samples=-1),
                                 dict(extra_delay_samples=0.5),
                                 dict(deflection_noise_std_rad=-1e-6)])
def test_perturbation_rejects_nonsense(bad):
    with pytest.raises(ValueError):
        Perturbation(**bad)


# -- robustness sweep ---------------------------------------------------------------

def tiny_sweep(samples=3, **changes):
    sc = dataclasses.replace(sweep.load_sweep_config(), samples=samples, duration_s=0.3,
                             **changes)
    return sc


def test_sweep_returns_the_documented_json(cfg):
    sc = tiny_sweep()
    doc = sweep.run_sweep(cfg, sc, jobs=1, progress=False)
    json.loads(json.dumps(doc))  # JSON-serialisable (no inf / numpy types)
    assert {"scenario", "duration_s", "method", "samples", "seed", "backend", "jobs", "wall_s",
            "unstable_definition", "parameters", "modes", "runs"} <= set(doc)
    assert doc["samples"] == 3 and set(doc["modes"]) == set(sc.modes)
    for stats in doc["modes"].values():
        assert set(stats) == {"runs", "stable_runs", "unstable_runs", "unstable_share",
                              "linear_unstable_share", "median_rms_nm", "p95_rms_nm",
                              "worst_rms_nm", "nominal_rms_nm"}
        assert stats["runs"] == 3 and stats["unstable_share"] == 0.0
        assert stats["linear_unstable_share"] == 0.0
        assert stats["median_rms_nm"] <= stats["p95_rms_nm"] <= stats["worst_rms_nm"]
    assert len(doc["runs"]) == 3 * len(sc.modes)
    run0 = doc["runs"][0]
    assert set(run0) == {"sample", "mode", "perturbation", "rms_nm", "max_abs_force_nm",
                         "unstable", "reason", "linear_stable", "mpc_fallbacks"}
    # each sample is one plant for every mode (common random numbers)
    by_sample = {}
    for r in doc["runs"]:
        by_sample.setdefault(r["sample"], []).append(json.dumps(r["perturbation"]))
    assert all(len(set(v)) == 1 for v in by_sample.values())


def test_sweep_samples_are_seeded_and_within_ranges():
    sc = tiny_sweep(samples=50)
    a, b = sweep.draw_samples(sc), sweep.draw_samples(sc)
    assert a == b
    assert sweep.draw_samples(dataclasses.replace(sc, seed=sc.seed + 1)) != a
    # a sample does not depend on how many are drawn
    assert sweep.draw_samples(dataclasses.replace(sc, samples=5)) == a[:5]
    for p in sc.parameters:
        values = [getattr(s, p.name) for s in a]
        if p.low is not None:
            assert p.low <= min(values) and max(values) <= p.high
        else:
            assert set(values) <= set(p.values)


def test_sweep_grid_is_the_cartesian_product():
    sc = tiny_sweep(method="grid")
    n = math.prod(len(p.grid()) for p in sc.parameters if p.grid())
    assert len(sweep.draw_samples(sc)) == n


def test_sweep_flags_an_unstable_plant(cfg):
    """A motor 5x lighter than the model: the DOB loops' linear models are unstable
    and the runs oscillate with RMS far above the threshold."""
    fixed = sweep.ParameterRange("motor_inertia_scale", "fixed", value=0.2)
    sc = tiny_sweep(parameters=(fixed,), modes=("mpc_dob", "ff_pid_dob"))
    doc = sweep.run_sweep(cfg, sc, jobs=1, progress=False)
    for mode, stats in doc["modes"].items():
        assert stats["unstable_share"] == 1.0 and stats["linear_unstable_share"] == 1.0, mode
        assert stats["median_rms_nm"] is None and stats["nominal_rms_nm"] < 2.0
    assert all(r["reason"] in ("rms", "diverged") for r in doc["runs"])


def test_sweep_is_the_same_in_parallel(cfg):
    sc = tiny_sweep(samples=2, modes=("ff_pid_dob",))
    one = sweep.run_sweep(cfg, sc, jobs=1, progress=False)
    two = sweep.run_sweep(cfg, sc, jobs=2, progress=False)
    assert one["runs"] == two["runs"]


def test_sweep_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "sweep.yaml"
    bad.write_text("sweep:\n  scenario: '1'\n  duration_s: 1.0\n  modes: [mpc]\n"
                   "  method: monte_carlo\n  samples: 2\n  seed: 1\n"
                   "  parameters: {link_mass_scale: {distribution: fixed, value: 1.0}}\n"
                   "  unstable: {rms_nm: 5.0, force_bound_nm: 100.0}\n")
    with pytest.raises(ConfigError, match="link_mass_scale"):
        sweep.load_sweep_config(bad)


def test_missing_backend_fails_with_a_clear_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(parallel.BackendUnavailable, match="pip install"):
        parallel.parallel_map(abs, [1], backend="ray", progress=False)
    with pytest.raises(ValueError, match="unknown backend"):
        parallel.parallel_map(abs, [1], backend="spark", progress=False)


def _cluster_matches_local(cfg, backend):
    sc = tiny_sweep(samples=1, modes=("ff_pid_dob",))
    local = sweep.run_sweep(cfg, sc, jobs=1, progress=False)
    remote = sweep.run_sweep(cfg, sc, backend=backend, jobs=1, progress=False)
    assert remote["runs"] == local["runs"] and remote["backend"] == backend


def test_dask_backend_on_a_local_cluster(cfg):
    pytest.importorskip("dask.distributed")
    _cluster_matches_local(cfg, "dask")


@pytest.mark.slow  # a local Ray instance takes ~10 s to start on 2 cores
def test_ray_backend_on_a_local_instance(cfg):
    pytest.importorskip("ray")
    _cluster_matches_local(cfg, "ray")


# -- frequency analysis --------------------------------------------------------------

def test_plant_block_is_the_nominal_model(cfg):
    """The sim's plant (projected, ZOH) and the controllers' P_n (ZOH) agree."""
    dt = cfg.sample_time_s
    f = np.geomspace(0.1, 450.0, 50)
    sysd = interconnect([plant_block(cfg.plant, dt)], ("tau_phys", "d_s", "d_l"), ("y",), dt)
    a, b, c, d = NominalPlant.from_params(cfg.plant).discrete_state_space(dt)
    z = np.exp(2j * np.pi * f * dt)
    nominal = np.array([(c @ np.linalg.solve(zi * np.eye(3) - a, b)).item() + d.item()
                        for zi in z])
    assert np.allclose(sysd.freqresp(f, "y", "tau_phys"), nominal, rtol=1e-8)


@pytest.mark.parametrize("mode, mpc_changes", [("mpc_dob", {}), ("ff_pid_dob", {}),
                                               ("mpc", {"sample_time_s": 0.003})])
def test_closed_system_is_build_loops_closed_loop(cfg, mode, mpc_changes):
    """The stability checks' closed loop alone is build_loop's, to the bit (a
    periodic loop's phases too)."""
    cfg = cfg.with_section("mpc", **mpc_changes) if mpc_changes else cfg
    plant = Perturbation(link_inertia_scale=1.7, spring_stiffness_scale=0.8).plant_params(
        cfg.plant)
    for delay in (0, 1):
        loop = build_loop(cfg, mode, plant=plant, extra_delay=delay, actuator_gain=1.3)
        alone = closed_system(cfg, mode, plant=plant, extra_delay=delay, actuator_gain=1.3)
        phases = getattr(loop.closed, "phases", (loop.closed,))
        assert len(getattr(alone, "phases", (alone,))) == len(phases) == loop.periods
        for a, b in zip(getattr(alone, "phases", (alone,)), phases):
            for m in "abcd":
                assert np.array_equal(getattr(a, m), getattr(b, m)), (mode, delay, m)
            assert (a.inputs, a.outputs) == (b.inputs, b.outputs)


def test_a_tuners_stability_plants_stay_in_the_plant_cache(cfg):
    """Every point of a tuning checks the same plants: a second point builds no plant
    block again (an LRU smaller than the plants would rebuild every one)."""
    tc = tuning.load_tuning_config()
    plants = tuning.draw_plants(sweep.load_sweep_config(), tc.robust.stability_plants,
                                tc.robust.seed)
    plant_block.cache_clear()
    for p in plants:
        plant_block(p.plant_params(cfg.plant), cfg.sample_time_s)
    misses = plant_block.cache_info().misses
    for p in plants:
        plant_block(p.plant_params(cfg.plant), cfg.sample_time_s)
    assert misses == len(set(p.plant_params(cfg.plant) for p in plants)) > 32
    assert plant_block.cache_info().misses == misses


CHIRP_TOLERANCE = 1e-3  # relative complex error: 0.009 dB and 0.06 deg


@pytest.mark.parametrize("mode, mpc_changes, amplitude_nm", [
    ("mpc", {}, 1.0), ("mpc_dob", {}, 1.0), ("ff_pid_dob", {}, 1.0),
    # weighed in N m with preview the MPC plans moves that reach the torque limit
    # already for a 1 N m chirp (its QP is then not the linear law): 0.1 N m
    ("mpc_dob", {"reference_preview": True, "output_unit": "nm"}, 0.1)])
def test_predicted_tracking_matches_a_chirp_below_the_resonance(cfg, mode, mpc_changes,
                                                                  amplitude_nm):
    """A 0.5-100 Hz chirp through SeaPlant + ForceController + DOB (gravity off,
    small enough that no limit is active) against T(z) of the linear loop, 1-60 Hz
    (below the 65.6 Hz resonance). The model is exact there, so the tolerance is
    tight; the same loop with one sample of extra delay must NOT pass it (the test
    can fail)."""
    # the MPC at the control period: T(z) of a time-invariant loop (an MPC at its own
    # slower rate is periodic; test_periodic_loop checks that one against sines)
    cfg = cfg.with_section("mpc", sample_time_s=cfg.sample_time_s, **mpc_changes)
    f, measured, predicted = frequency.chirp_estimate(cfg, mode, amplitude_nm, sweep_s=1.0,
                                                      tail_s=1.0)
    band = (f >= 1.0) & (f <= 60.0)
    assert band.sum() > 100
    err = np.abs(measured[band] - predicted[band]) / np.abs(predicted[band])
    assert err.max() < CHIRP_TOLERANCE
    delayed = build_loop(cfg, mode, extra_delay=1).tracking(f[band])
    wrong = np.abs(measured[band] - delayed) / np.abs(delayed)
    assert wrong.max() > 10 * CHIRP_TOLERANCE


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob", "mpc"])
def test_gain_margin_is_where_the_closed_loop_goes_unstable(cfg, mode):
    grid = frequency.frequency_grid(cfg.sample_time_s, 600)
    for delay in (0, 1):
        gm = frequency.margins(build_loop(cfg, mode, extra_delay=delay), grid)["gain_margin_db"]
        k = 10 ** (gm / 20)
        assert build_loop(cfg, mode, extra_delay=delay, actuator_gain=0.98 * k).is_stable()
        assert not build_loop(cfg, mode, extra_delay=delay, actuator_gain=1.02 * k).is_stable()


def test_frequency_metrics_of_the_paper_modes(cfg):
    """Numbers a reader can check by hand: FF+PID+DOB tracks like its Q2 (a
    critically damped 30 Hz pair: -3 dB at 0.644 x 30 Hz), the DOB modes lose
    margin with one extra sample, and the DOB rejects a 1 Hz link disturbance
    far better than plain MPC."""
    res = frequency.analyse(cfg, PAPER, frequency.frequency_grid(cfg.sample_time_s, 600))
    ff = res["ff_pid_dob"]["no_extra_delay"]
    assert ff["tracking_bandwidth_hz"] == pytest.approx(0.6436 * 30.0, rel=0.1)
    for mode in ("mpc_dob", "ff_pid_dob"):
        m0, m1 = res[mode]["no_extra_delay"], res[mode]["one_sample_delay"]
        assert m0["stable"] and m1["stable"]
        assert m1["gain_margin_db"] < m0["gain_margin_db"]
        assert m1["sensitivity_peak_db"] > m0["sensitivity_peak_db"]
        assert m0["link_disturbance_to_force_at_1hz"] < \
            0.1 * res["mpc"]["no_extra_delay"]["link_disturbance_to_force_at_1hz"]


def test_frequency_command_writes_json_and_plots(tmp_path):
    assert frequency.main(["--modes", "ff_pid_dob", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "frequency.json").read_text())
    assert set(doc["modes"]["ff_pid_dob"]) == {"no_extra_delay", "one_sample_delay",
                                               "delay_effect"}
    assert (tmp_path / "frequency_bode.png").stat().st_size > 10_000


# -- tuning ----------------------------------------------------------------------------

def tiny_tuning(**changes):
    """The nominal objective (the robust one: test_robust_tuning.py)."""
    tc = tuning.load_tuning_config()
    changes.setdefault("robust", dataclasses.replace(tc.robust, objective="nominal"))
    return dataclasses.replace(tc, training=(("1", 1.0),), held_out=("2",), duration_s=1.2,
                               method="nelder_mead", max_evaluations=8, **changes)


def test_tuner_does_not_worsen_and_writes_a_loadable_params_file(cfg, scenario, tmp_path):
    tc = tiny_tuning()
    tuned_cfg, report = tuning.tune(cfg, "ff_pid_dob", tc, workers=1, progress=False)
    assert report["objective"]["tuned"] <= report["objective"]["start"]
    path = tuning.write_params_yaml(tuned_cfg, tmp_path / "tuned.yaml", "test\nheader")
    loaded = load_stack_config(path)
    assert loaded.ff_pid == tuned_cfg.ff_pid and loaded.dob == tuned_cfg.dob
    # only the free parameters moved
    names = {p.key for p in tc.modes["ff_pid_dob"]}
    assert loaded.plant == cfg.plant and loaded.mpc == cfg.mpc
    for f in dataclasses.fields(cfg.ff_pid):
        if f.name not in names:
            assert getattr(loaded.ff_pid, f.name) == getattr(cfg.ff_pid, f.name)
    # the file reproduces the reported objective
    rms = run(loaded, short(scenario, "1", 1.2), "ff_pid_dob")
    assert rms.rms_error == pytest.approx(report["objective"]["tuned"], abs=1e-6)
    assert set(report["scenarios"]) == {"1", "2"}


def test_margin_constraint_rejects_an_aggressive_dob_without_simulating(cfg):
    tc = tiny_tuning()
    ok, _ = tuning.check_constraints(cfg, "mpc_dob", tc.constraints)
    assert ok == 0.0  # the paper's values are feasible (start point)
    obj = tuning.Objective(cfg, "mpc_dob", tc.modes["mpc_dob"], tc.training, 1.2,
                           tc.constraints)
    x = np.array([p.to_x(v) for p, v in zip(obj.params, (0.03, 1e-4, 290.0))])
    res = obj.evaluate(x)  # Q1 at 290 Hz: GM ~3 dB with one extra sample
    assert not res["feasible"] and res["rms"] == {} and res["objective"] > tuning.PENALTY


def test_tuning_config_rejects_plant_parameters(tmp_path):
    original = (tuning.config_dir() / "tuning.yaml").read_text()
    text = original.replace("dob.q1_cutoff_hz: {", "plant.link_inertia: {", 1)
    assert text != original  # the edit must hit a searched parameter
    bad = tmp_path / "tuning.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="plant"):
        tuning.load_tuning_config(bad)
