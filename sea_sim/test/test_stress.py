"""Stress plants beside Table III (sea_sim.paper.stress, ``python -m sea_sim.paper.table3 --stress``).

Short runs only: the real figures come from the command (results/stress.json).
"""
import dataclasses
import json
import math

import numpy as np
import pytest

from sea_control.params import ConfigError, config_dir
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.paper import stress, table3
from sea_sim.analysis.perturbed import Perturbation, run


def test_the_stress_file_lists_the_plants_of_the_target():
    sc = stress.load_stress_config()
    plants = dict(sc.plants)
    assert sc.perturbation(plants["link_inertia_x2"]) == Perturbation(link_inertia_scale=2.0)
    assert sc.perturbation(plants["link_damping_x0.5"]) == Perturbation(link_damping_scale=0.5)
    assert sc.perturbation(plants["extra_delay_1"]) == Perturbation(extra_delay_samples=1)
    assert plants["link_inertia_x2"].window_rms_tolerance == pytest.approx(0.20)
    assert plants["deflection_noise"].deflection_noise_std_rad > 0
    assert "1" in sc.scenarios and sc.settings.window_s > 0


@pytest.mark.parametrize("edit, key", [
    ("{link_inertia_scale: 2.0, window_rms_tolerance: 0.20}",
     "{link_inertia_scale: 50.0, window_rms_tolerance: 0.20}"),
    ("{link_inertia_scale: 2.0, window_rms_tolerance: 0.20}",
     "{link_inertia_scael: 2.0, window_rms_tolerance: 0.20}"),
    ("{link_inertia_scale: 2.0, window_rms_tolerance: 0.20}", "{link_inertia_scale: 2.0}"),
    ("link_inertia_x2:", "nominal:"),
    ('scenarios: ["1", "3"]', 'scenarios: ["1", "99"]'),
    ("window_s: 2.0", "window_s: 0.0"),
])
def test_stress_file_errors_name_the_file_and_key(tmp_path, capsys, edit, key):
    text = (config_dir() / "stress_plants.yaml").read_text()
    assert edit in text
    bad = tmp_path / "stress.yaml"
    bad.write_text(text.replace(edit, key, 1))
    with pytest.raises(ConfigError, match=str(bad)):
        stress.load_stress_config(bad)
    # the table command: one line, exit 2, no traceback
    assert table3.main(["--stress", "--stress-plants", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(bad) in err and "Traceback" not in err


def test_window_rms_of_a_known_signal():
    error = np.array([1.0] * 4 + [-3.0] * 4 + [2.0, -2.0])
    assert stress.window_rms(error, 4) == pytest.approx([1.0, 3.0, 2.0])
    assert stress.window_rms(error, 100) == pytest.approx([math.sqrt(np.mean(error ** 2))])


def tiny(tmp_path, plants: str, window_s=0.2):
    # the sine row: the reference moves in every window (a settled square-wave window
    # has a nominal RMS near zero, and any ratio to it is huge)
    path = tmp_path / "stress.yaml"
    path.write_text(f"""stress:
  scenarios: ["3"]
  modes: [mpc_dob]
  window_s: {window_s}
  force_bound_nm: 100.0
  plants:
{plants}""")
    return stress.load_stress_config(path)


def test_windows_ratios_and_verdicts(cfg, tmp_path):
    sc = tiny(tmp_path, "    same: {window_rms_tolerance: 0.0}\n"
                        "    heavy_strict: {link_inertia_scale: 2.0, window_rms_tolerance: 0.0}\n"
                        "    heavy_lax: {link_inertia_scale: 2.0, window_rms_tolerance: 10.0}\n")
    doc = stress.run_stress(cfg, sc, jobs=1, progress=False, duration_s=0.6)
    json.dumps(doc)  # the document is JSON
    nominal = doc["plants"]["nominal"]["modes"]["mpc_dob"]["3"]
    assert len(nominal["window_rms_nm"]) == 3
    # the windows (equal lengths) make up the run's RMS
    assert math.sqrt(np.mean(np.square(nominal["window_rms_nm"]))) == pytest.approx(
        nominal["rms_nm"], rel=1e-5)
    # the whole run, scored independently of the stress module
    heavy = run(cfg, dataclasses.replace(load_scenario(scenario_path("3")),
                                         duration_s=0.6), "mpc_dob",
                Perturbation(link_inertia_scale=2.0))
    strict = doc["plants"]["heavy_strict"]["modes"]["mpc_dob"]["3"]
    assert strict["rms_nm"] == pytest.approx(heavy.rms_error, abs=1e-6)
    ratios = [a / b for a, b in zip(strict["window_rms_nm"], nominal["window_rms_nm"])]
    assert strict["worst_window_ratio"] == pytest.approx(max(ratios), abs=1e-4)
    same = doc["plants"]["same"]["modes"]["mpc_dob"]["3"]
    assert same["window_rms_nm"] == nominal["window_rms_nm"] and same["met"]
    assert max(ratios) > 1.0 and not strict["met"]
    assert doc["plants"]["heavy_lax"]["modes"]["mpc_dob"]["3"]["met"]
    assert doc["summary"] == {"same": {"mpc_dob": True}, "heavy_strict": {"mpc_dob": False},
                              "heavy_lax": {"mpc_dob": True}}
    assert "nominal" in stress.format_stress(doc)


def test_a_diverged_run_misses_its_target(cfg, tmp_path):
    # a much too soft spring with an extra sample: the DOB loop runs away
    sc = tiny(tmp_path, "    soft: {spring_stiffness_scale: 0.2, link_inertia_scale: 10.0, "
                        "extra_delay_samples: 3, window_rms_tolerance: 10.0}\n")
    sc = dataclasses.replace(sc, settings=dataclasses.replace(sc.settings, force_bound_nm=12.0))
    doc = stress.run_stress(cfg, sc, jobs=1, progress=False, duration_s=0.6)
    r = doc["plants"]["soft"]["modes"]["mpc_dob"]["3"]
    assert r["diverged"] and r["rms_nm"] is None and not r["met"]


def test_both_engines_give_the_same_windows_and_verdicts(cfg, tmp_path):
    """The batched engine's recorded series cut into windows, against a scalar loop
    per run: noise, an extra sample, a heavy link and a run that diverges."""
    sc = tiny(tmp_path, "    noisy: {deflection_noise_std_rad: 2.0e-5, noise_seed: 3, "
                        "window_rms_tolerance: 0.25}\n"
                        "    late_heavy: {link_inertia_scale: 2.0, extra_delay_samples: 1, "
                        "window_rms_tolerance: 0.25}\n"
                        "    soft: {spring_stiffness_scale: 0.2, link_inertia_scale: 10.0, "
                        "extra_delay_samples: 3, window_rms_tolerance: 10.0}\n")
    sc = dataclasses.replace(sc, modes=("mpc_dob", "ff_pid_dob"), settings=dataclasses.replace(
        sc.settings, force_bound_nm=12.0))
    docs = {engine: stress.run_stress(cfg, sc, jobs=1, progress=False, duration_s=0.6,
                                      engine=engine) for engine in stress.ENGINES}
    batch, loop = docs["batch"], docs["loop"]
    assert (batch["engine"], loop["engine"]) == ("batch", "loop")
    assert batch["summary"] == loop["summary"]
    diverged = 0
    for plant, entry in loop["plants"].items():
        for mode, rows in entry["modes"].items():
            b, lo = batch["plants"][plant]["modes"][mode]["3"], rows["3"]
            assert (b["diverged"], b.get("met")) == (lo["diverged"], lo.get("met")), plant
            assert len(b["window_rms_nm"]) == len(lo["window_rms_nm"])
            np.testing.assert_allclose(b["window_rms_nm"], lo["window_rms_nm"], atol=1.01e-6)
            diverged += lo["diverged"]
    assert diverged  # the stopped runs' windows are compared too
