"""The tuner's robust objective: worst case / CVaR over seeded perturbed plants, with
and without the extra sample, margins on every plant (sea_sim.analysis.tuning).

A tiny plant set, a 0.3 s scenario and a couple of evaluations: seconds, not the
real tuning (``make tuning``)."""
import dataclasses
import math

import numpy as np
import pytest

from sea_control.params import ConfigError
from sea_sim.analysis import sweep, tuning
from sea_sim.analysis.perturbed import Perturbation, run


def robust_tc(**robust):
    tc = tuning.load_tuning_config()
    r = dataclasses.replace(tc.robust, **{"plants": 1, "duration_s": 0.3, "held_out_plants": 1,
                                          "objective": "cvar", "cvar_share": 0.5} | robust)
    return dataclasses.replace(tc, training=(("1", 1.0),), held_out=(), duration_s=0.3,
                               method="nelder_mead", max_evaluations=2, robust=r,
                               robust_scenarios=("1",))


def test_worst_case_and_cvar_scores():
    rms = [0.5, 2.0, 1.0, 4.0, 3.0, 0.1, 0.2, 0.3]
    base = dict(plants=(Perturbation(),), delays=(0,), scenarios=())
    assert tuning.RobustSet("worst_case", 0.25, **base).score(rms) == 4.0
    assert tuning.RobustSet("cvar", 0.25, **base).score(rms) == pytest.approx(3.5)
    assert tuning.RobustSet("cvar", 0.3, **base).score(rms) == pytest.approx(3.0)  # 3 of 8
    assert tuning.RobustSet("cvar", 1.0, **base).score(rms) == pytest.approx(np.mean(rms))


def test_training_plants_are_seeded_nominal_first_and_not_the_sweeps():
    sc = sweep.load_sweep_config()
    tc = robust_tc(plants=4)
    a, b = tuning.robust_set(tc, sc), tuning.robust_set(tc, sc)
    assert a.plants == b.plants and len(a.plants) == 5 and a.plants[0] == Perturbation()
    assert a.delays == (0, 1) and all(p.extra_delay_samples == 0 for p in a.plants)
    assert len(a.runs()) == 5 * 2 * 1
    # the perturbed plants' own margins; the rest of the constraints as for the nominal
    assert a.plant_constraints.max_sensitivity_peak_db == tc.robust.plant_max_sensitivity_peak_db
    assert a.plant_constraints.min_phase_margin_deg == tc.robust.plant_min_phase_margin_deg
    assert a.plant_constraints.force_bound_nm == tc.constraints.force_bound_nm
    other = tuning.robust_set(robust_tc(plants=4, seed=tc.robust.seed + 1), sc)
    assert other.plants[1:] != a.plants[1:]
    swept = {p.link_inertia_scale for p in sweep.draw_samples(sc)}
    assert not swept & {p.link_inertia_scale for p in a.plants[1:]}
    assert tuning.robust_set(robust_tc(objective="nominal"), sc) is None


def test_robust_objective_scores_every_plant_and_delay(cfg, scenario):
    """The objective is the CVaR of independent runs on every (plant, delay)."""
    tc = robust_tc()
    rs = tuning.robust_set(tc, sweep.load_sweep_config())
    params = tc.modes["ff_pid_dob"]
    obj = tuning.Objective(cfg, "ff_pid_dob", params, tc.training, 0.3, tc.constraints, rs)
    x0 = np.array([p.to_x(getattr(getattr(cfg, p.section), p.key)) for p in params])
    res = obj.evaluate(x0)
    assert res["margins"]["perturbed_plants"]["loops"] == 2  # one drawn plant x 2 delays
    short = dataclasses.replace(scenario("1"), duration_s=0.3)
    rms = sorted((run(cfg, short, "ff_pid_dob", dataclasses.replace(p, extra_delay_samples=d))
                  .rms_error for p in rs.plants for d in (0, 1)), reverse=True)
    if res["feasible"]:
        assert res["objective"] == pytest.approx(np.mean(rms[:2]), abs=1e-9)
        assert res["robust_rms"]["worst_nm"] == pytest.approx(rms[0], abs=1e-9)
    else:  # a margin fails on the drawn plant: penalised, not simulated
        assert res["objective"] > tuning.PENALTY and "robust_rms" not in res


def test_margins_hold_on_every_plant_not_only_the_nominal(cfg):
    """A heavy link with the extra sample: the paper's MPC+DOB passes the nominal check
    but not the plant set's."""
    tc = robust_tc()
    violation, _ = tuning.check_constraints(cfg, "mpc_dob", tc.constraints)
    assert violation == 0.0
    heavy = (Perturbation(link_inertia_scale=2.0),)
    extra, worst = tuning.check_plant_constraints(cfg, "mpc_dob", tc.constraints, heavy)
    assert extra > 0 and worst["failing"] >= 1 and worst["loops"] == 2
    rs = tuning.RobustSet("cvar", 0.5, (Perturbation(),) + heavy, (0, 1),
                          (tuning._scenario("1", 0.3),))
    params = tc.modes["mpc_dob"]
    obj = tuning.Objective(cfg, "mpc_dob", params, tc.training, 0.3, tc.constraints, rs)
    x0 = np.array([p.to_x(getattr(getattr(cfg, p.section), p.key)) for p in params])
    res = obj.evaluate(x0)
    assert not res["feasible"] and res["objective"] > tuning.PENALTY


def test_stability_plants_make_an_unstable_corner_infeasible(cfg):
    """A plant only the linear stability check sees: the paper's MPC+DOB on J_l x 2 is
    unstable with the extra sample, so the point is infeasible although no simulated
    plant and no margin check covers it; Q1 below that link's resonance is stable."""
    heavy = (Perturbation(link_inertia_scale=2.0),)
    violation, counts = tuning.check_stability(cfg, "mpc_dob", heavy, (0, 1))
    assert counts == {"loops": 2, "unstable": 1} and violation == pytest.approx(5.0)
    low_q1 = cfg.with_section("dob", q1_cutoff_hz=10.0)
    assert tuning.check_stability(low_q1, "mpc_dob", heavy, (0, 1)) == (
        0.0, {"loops": 2, "unstable": 0})
    tc = robust_tc()
    rs = tuning.RobustSet("cvar", 0.5, (Perturbation(),), (0, 1),
                          (tuning._scenario("1", 0.3),), stability_plants=heavy)
    params = tc.modes["mpc_dob"]
    obj = tuning.Objective(cfg, "mpc_dob", params, tc.training, 0.3, tc.constraints, rs)
    x0 = np.array([p.to_x(getattr(getattr(cfg, p.section), p.key)) for p in params])
    res = obj.evaluate(x0)
    assert not res["feasible"] and res["margins"]["stability_plants"]["unstable"] == 1
    assert res["objective"] == pytest.approx(tuning.PENALTY * (1.0 + 5.0))


def test_stability_plants_are_seeded_and_begin_with_the_training_plants():
    sc = sweep.load_sweep_config()
    rs = tuning.robust_set(robust_tc(plants=3, stability_plants=20), sc)
    assert len(rs.stability_plants) == 20 and rs.stability_plants[:3] == rs.plants[1:]
    assert tuning.robust_set(robust_tc(stability_plants=0), sc).stability_plants == ()


def test_robust_tuning_reports_held_out_plants(cfg):
    tc = robust_tc()
    tuned_cfg, report = tuning.tune(cfg, "ff_pid_dob", tc, workers=1, progress=False,
                                    sweep_check=False)
    assert report["objective"]["tuned"] <= report["objective"]["start"]
    assert "CVaR" in report["objective"]["definition"]
    assert isinstance(report["objective"]["feasible_tuned"], bool)
    rb = report["robust"]
    assert len(rb["training_plants"]) == 2 and rb["delays"] == [0, 1]
    for group in ("start", "tuned"):
        held = rb["held_out"][group]
        assert held["runs"] == 2 and 0 <= held["unstable"] <= 2
        assert held["mean_rms_nm"] is None or math.isfinite(held["mean_rms_nm"])
    assert "sweep_plants" not in rb


def test_the_tuner_takes_the_same_steps_on_both_engines(cfg):
    """Differential evolution with each generation on the batched engine (its points in
    two workers' blocks) and with a scalar loop per run: the same budget, points,
    objective and report (to the engines' rounding)."""
    tc = dataclasses.replace(robust_tc(stability_plants=4), method="differential_evolution",
                             popsize=1, max_evaluations=10)
    reports = {engine: tuning.tune(cfg, "ff_pid_dob", tc, workers=workers, progress=False,
                                   sweep_check=False, engine=engine)[1]
               for engine, workers in (("batch", 2), ("loop", 1))}
    batch, loop = reports["batch"], reports["loop"]
    assert (batch["engine"], loop["engine"]) == ("batch", "loop")
    assert batch["evaluations"] == loop["evaluations"] == 10
    for key in ("start", "tuned", "optimiser_best"):
        assert batch["objective"][key] == pytest.approx(loop["objective"][key], abs=1.01e-6)
    for name, p in batch["parameters"].items():
        assert p["tuned"] == pytest.approx(loop["parameters"][name]["tuned"], rel=1e-9), name
    assert batch["objective"]["tuned"] < batch["objective"]["start"]  # the search moved
    held_b, held_l = batch["robust"]["held_out"], loop["robust"]["held_out"]
    for group in ("start", "tuned"):
        assert held_b[group]["unstable"] == held_l[group]["unstable"]
        assert held_b[group]["mean_rms_nm"] == pytest.approx(held_l[group]["mean_rms_nm"],
                                                             abs=1.01e-6)
    for r in (batch, loop):
        assert r["runs"] > 0 and r["cpu_s_per_run"] == pytest.approx(r["cpu_s"] / r["runs"],
                                                                      abs=1e-3)


def test_robust_section_errors_name_the_key(tmp_path):
    text = (tuning.config_dir() / "tuning.yaml").read_text()
    for old, new, key in (("objective: cvar ", "objective: median ", "tuning.robust.objective"),
                          ("cvar_share: 0.25", "cvar_share: 0.0", "tuning.robust.cvar_share"),
                          ('scenarios: ["1"]', "scenarios: []", "tuning.robust.scenarios"),
                          ("plant_max_sensitivity_peak_db: 12.0",
                           "plant_max_sensitivity_peak_db: 0.0",
                           "tuning.robust.plant_max_sensitivity_peak_db")):
        assert old in text
        bad = tmp_path / "tuning.yaml"
        bad.write_text(text.replace(old, new, 1))
        with pytest.raises(ConfigError, match=key):
            tuning.load_tuning_config(bad)
    assert tuning.main(["--tuning", str(bad), "--out", str(tmp_path)]) == 2
