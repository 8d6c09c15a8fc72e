"""The search over the readings: its batched runs equal the full loop, its scores
and conclusions are what the paper's own table gives, and its command writes the
list it promises."""
import dataclasses
import json

import numpy as np
import pytest

from sea_control.dob import DOB_FORMS
from sea_sim.sim.inprocess import simulate
from sea_sim.paper.readings import CHOICES, conclusions, main, score_reading
from sea_sim.paper.readings_sim import run_ff_pid_dob_lanes, run_mpc_lanes, run_object_lanes
from sea_sim.paper.table3 import paper_table


def short(scenario, names, seconds):
    return [dataclasses.replace(scenario(n), duration_s=seconds) for n in names]


@pytest.mark.parametrize("changes", [
    {},
    # every period a new move, the limits in the way at the first edge
    {"sample_time_s": 0.001, "output_unit": "nm", "squared_weights": False,
     "reference_preview": True},
    # a slower MPC with preview and a fast estimator
    {"sample_time_s": 0.003, "reference_preview": True, "estimator_disturbance_variance": 1.0},
])
def test_batched_mpc_lanes_equal_the_full_loop(cfg, scenario, changes):
    """Each lane against inprocess.simulate (OSQP, the real objects): equal to the
    QP's tolerance, whether or not a limit was in the way."""
    scenarios = short(scenario, ["1", "4"], 0.25)
    variants = [None, *DOB_FORMS]
    res = run_mpc_lanes(cfg, [changes], scenarios, variants)
    mpc_cfg = cfg.with_section("mpc", **changes) if changes else cfg
    for v, form in enumerate(variants):
        lane_cfg = mpc_cfg.with_section("dob", form=form) if form else mpc_cfg
        for s, sc in enumerate(scenarios):
            full = simulate(lane_cfg, sc, "mpc" if form is None else "mpc_dob").rms_error
            assert res.rms[0, v, s] == pytest.approx(full, rel=2e-5), (form, sc.name)
    if changes.get("output_unit") == "nm":
        assert res.limit_solves[:, :, 0].min() > 0  # the exact QP ran in every square lane


def test_ff_pid_dob_lanes_equal_the_full_loop(cfg, scenario):
    """The batched FF+PID+DOB and the core's objects on the batched plant, against
    inprocess.simulate: the same law, so equal to rounding."""
    scenarios = short(scenario, ["1", "3"], 0.25)
    cfgs = [cfg.with_section("dob", form=f).with_section("ff_pid", q2_form=q)
            for f in DOB_FORMS for q in ("critically_damped", "butterworth")]
    batched = run_ff_pid_dob_lanes(cfgs, scenarios)
    objects = run_object_lanes(cfgs[:2], scenarios, "ff_pid_dob")
    for c, lane_cfg in enumerate(cfgs):
        for s, sc in enumerate(scenarios):
            full = simulate(lane_cfg, sc, "ff_pid_dob").rms_error
            assert batched.rms[c, s] == pytest.approx(full, rel=1e-9), (c, sc.name)
            if c < 2:
                assert objects.rms[c, s] == pytest.approx(full, rel=1e-9)


def test_substep_scoring_is_the_control_period_one_with_one_substep(cfg, scenario):
    """With the plant integrated in one step per period the finer scoring has nothing
    finer to see; with ten it does (the edges fall between samples)."""
    scenarios = short(scenario, ["1"], 0.2)
    one = cfg.with_section("simulator", integration_substeps=1)
    coarse = run_mpc_lanes(one, [{}], scenarios, [None])
    assert coarse.rms_fine == pytest.approx(coarse.rms, rel=1e-12)
    fine = run_mpc_lanes(cfg, [{}], scenarios, [None])
    assert abs(fine.rms_fine[0, 0, 0] / fine.rms[0, 0, 0] - 1) > 1e-3


def test_the_papers_table_keeps_every_conclusion_of_its_own():
    paper = paper_table()
    score = score_reading(paper, paper)
    assert score["cells_within_30pct"] == 27 and score["mean_abs_log_ratio"] == 0.0
    assert score["keeps_conclusions"]
    assert score["conclusions"] == {"mpc_dob_beats_ff_pid_dob_rows": 9,
                                    "dob_improves_mpc_rows": 8,
                                    "ff_pid_dob_more_robust_to_J_l": True,
                                    "mpc_beats_mpc_dob_in_5_3": True}


def test_conclusions_follow_the_numbers():
    rows = {n: dict(r) for n, r in paper_table().items()}
    rows["2"]["mpc_dob"] = rows["2"]["ff_pid_dob"] * 1.01   # loses to FF+PID+DOB and MPC
    rows["5.3"]["ff_pid_dob"] = rows["5.1"]["ff_pid_dob"] * 1.5  # FF+PID+DOB now fragile
    found = conclusions(rows)
    assert found["mpc_dob_beats_ff_pid_dob_rows"] == 8
    assert found["dob_improves_mpc_rows"] == 7
    assert not found["ff_pid_dob_more_robust_to_J_l"]
    assert not score_reading(rows, paper_table())["keeps_conclusions"]
    half = {n: {m: v * 0.5 for m, v in r.items()} for n, r in paper_table().items()}
    assert score_reading(half, paper_table())["mean_abs_log_ratio"] == pytest.approx(np.log(2))
    assert score_reading(half, paper_table())["cells_within_30pct"] == 0


def test_the_command_writes_the_readings_best_first(tmp_path):
    only = ["mpc.sample_time_s=0.002", "mpc.squared_weights=true",
            "mpc.output_unit=rad", "mpc.input_weight_on=delta_u",
            "mpc.estimator_disturbance_variance=1e-4,1.0",
            f"dob.form={DOB_FORMS[0]}", "ff_pid.q2_form=critically_damped"]
    argv = ["--out", str(tmp_path), "--duration", "0.1", "--jobs", "1", "--no-progress",
            "--no-verify"]
    for item in only:
        argv += ["--only", item]
    assert main(argv) == 0
    readings = json.loads((tmp_path / "readings.json").read_text())
    assert len(readings) == 2 * 2 * 2  # variance x preview x scoring
    keys = {"choices", "cells_within_30pct", "mean_abs_log_ratio", "conclusions"}
    assert all(keys <= set(r) for r in readings)
    assert set(readings[0]["choices"]) == set(CHOICES)
    order = [(not r["keeps_conclusions"], -r["cells_within_30pct"], r["mean_abs_log_ratio"])
             for r in readings]
    assert order == sorted(order)
    summary = json.loads((tmp_path / "readings_summary.json").read_text())
    assert summary["readings"] == len(readings) and summary["front"]


@pytest.mark.parametrize("bad", ["mpc.sample_time_s=0.004", "mpc.nothing=1", "scoring"])
def test_a_bad_restriction_is_one_line_and_exit_2(tmp_path, capsys, bad):
    assert main(["--out", str(tmp_path), "--only", bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --only") and len(err.strip().splitlines()) == 1


def test_figures_zoom_on_an_edge_and_a_disturbance_step(cfg, scenario, tmp_path):
    from sea_sim.paper.readings_figures import plot_scenario, zoom_windows
    (edge_title, e0, e1), (step_title, s0, s1) = zoom_windows(scenario("1"))
    assert e0 < 1.0 < e1 and s0 < 3.5 < s1 and "step" in step_title
    (peak_title, p0, p1), (sine_title, _, _) = zoom_windows(scenario("4"))
    assert p0 < 0.25 < p1 and "sine" in sine_title
    sc = dataclasses.replace(scenario("1"), duration_s=1.1)
    runs = [simulate(cfg, sc, m) for m in ("mpc", "mpc_dob", "ff_pid_dob")]
    path = plot_scenario(runs, sc, tmp_path / "s1.png")
    assert path.stat().st_size > 10_000


def test_figures_run_on_the_batch_engine_and_say_so(tmp_path):
    from sea_control.params import load_stack_config
    from sea_sim.paper import readings_figures, table3
    assert readings_figures.main(["--scenarios", "4", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "rms.json").read_text())
    assert {"rows", "config", "overrides"} <= doc.keys()
    assert doc["engine"] == "batch" and doc["wall_s"] > 0 and doc["cpu_s"] > 0
    assert doc["cpu_s_per_run"] == pytest.approx(doc["cpu_s"] / 3, abs=0.01)  # both rounded
    assert (tmp_path / "scenario_4.png").stat().st_size > 10_000
    rows = table3.run_table(load_stack_config(), ["4"], list(doc["rows"]["4"]), 1,
                            engine="batch")
    assert doc["rows"]["4"] == {r.mode: round(r.rms_error, 6) for r in rows}


def test_the_variants_layer_on_sea_yaml_and_are_readings_of_the_search():
    """config/variants/*.yaml are partial files of the search's choices: layered on
    sea.yaml they build, and each is one of the readings (its choices at a level)."""
    from sea_control.params import config_dir, load_layered
    from sea_sim.paper.readings import config_choices
    for name in ("paper_reading", "before_readings"):
        cfg = load_layered([config_dir() / "sea.yaml", config_dir() / "variants" / f"{name}.yaml"])
        choices = config_choices(cfg)
        assert all(choices[k] in CHOICES[k] for k in CHOICES), name
    paper = load_layered([config_dir() / "sea.yaml", config_dir() / "variants" / "paper_reading.yaml"])
    assert paper.mpc.sample_time_s == 3 * paper.sample_time_s and paper.mpc.output_unit == "nm"
