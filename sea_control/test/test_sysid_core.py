"""The identification core (sea_control.sysid) without the simulator: excitation files,
the sampled model against the stack's nominal plant, the closed-form coefficient
map, and the console script's refusals. Recovery from the simulator's plant is
sea_sim/test/test_sysid.py."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from sea_control.nominal_model import NominalPlant
from sea_control.params import ConfigError
from sea_control.sysid import cli
from sea_control.sysid.excitation import excitation_path, load_excitation
from sea_control.sysid.fit import estimate_frf, first_guess
from sea_control.sysid.model import (FREE, coefficients_to_params, discrete_tf, simulate,
                                     values_of, with_values)

DT = 1e-3


def write_excitation(tmp_path, **changes):
    raw = yaml.safe_load(excitation_path("multisine").read_text())
    raw["excitation"].update(changes)
    raw["excitation"] = {k: v for k, v in raw["excitation"].items() if v is not None}
    path = tmp_path / "excitation_x.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.mark.parametrize("name", ["multisine", "prbs"])
def test_shipped_excitations_load_and_keep_their_peak(name):
    ex = load_excitation(excitation_path(name))
    u = ex.samples(DT)
    assert len(u) == ex.steps(DT)
    assert np.max(np.abs(u)) == pytest.approx(ex.amplitude_nm, rel=1e-9)
    assert abs(np.mean(u)) < 0.05 * ex.amplitude_nm


def test_multisine_lines_lie_in_the_band_on_the_period_grid(tmp_path):
    ex = load_excitation(write_excitation(tmp_path, ramp_s=0.0))
    f = ex.frequencies_hz()
    assert f.min() == pytest.approx(ex.f_min_hz) and f.max() == pytest.approx(ex.f_max_hz)
    assert np.allclose(f / ex.f_min_hz, np.round(f / ex.f_min_hz))
    u = ex.samples(DT)
    period = int(round(1.0 / (ex.f_min_hz * DT)))
    assert np.allclose(u[:period], u[period:2 * period], atol=1e-12)
    spectrum = np.abs(np.fft.rfft(u[:period]))
    excited = np.flatnonzero(spectrum > 1e-6 * spectrum.max())
    assert set(excited) == set(np.round(f / ex.f_min_hz).astype(int))


def test_prbs_is_two_level_and_chirp_sweeps(tmp_path):
    prbs = load_excitation(write_excitation(tmp_path, signal="prbs", lines=None, ramp_s=0.0))
    assert set(np.unique(prbs.samples(DT))) == {-prbs.amplitude_nm, prbs.amplitude_nm}
    chirp = load_excitation(write_excitation(tmp_path, signal="chirp", lines=None, ramp_s=0.0,
                                             f_min_hz=1.0, f_max_hz=10.0, duration_s=2.0))
    u = chirp.samples(DT)
    crossings = np.flatnonzero(np.diff(np.sign(u)) != 0)
    first, last = np.diff(crossings[:4]).mean(), np.diff(crossings[-4:]).mean()
    assert first > 5 * last   # 1 Hz at the start, 10 Hz at the end


@pytest.mark.parametrize("changes, key", [
    ({"amplitude_nm": -1.0}, "excitation.amplitude_nm"),
    ({"signal": "sawtooth"}, "excitation.signal"),
    ({"f_min_hz": 300.0}, "excitation.f_min_hz"),
    ({"bogus": 1}, "excitation.bogus"),
    ({"seed": None}, "excitation.seed"),
    ({"signal": "prbs"}, "excitation.lines"),
    ({"duration_s": 5.0}, "excitation.duration_s"),   # shorter than 1 / f_min_hz
])
def test_bad_excitation_files_name_the_key(tmp_path, changes, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_excitation(write_excitation(tmp_path, **changes))


def test_band_above_nyquist_is_refused(tmp_path):
    ex = load_excitation(write_excitation(tmp_path, f_max_hz=600.0))
    with pytest.raises(ConfigError, match="f_max_hz.*Nyquist"):
        ex.samples(DT)


def test_sampled_model_is_the_nominal_plants_zoh(cfg):
    """The fast partial-fraction discretisation equals NominalPlant's ZOH."""
    a, b, c, d = NominalPlant.from_params(cfg.plant).discrete_state_space(DT)
    u = np.random.default_rng(0).normal(0.0, 0.1, 500)
    x, ref = np.zeros(a.shape[0]), []
    for v in u:
        ref.append(float((c @ x)[0] + d[0, 0] * v))
        x = a @ x + b[:, 0] * v
    num, den = discrete_tf(cfg.plant, DT)
    got = simulate(cfg.plant, u, DT, ("deflection",))["deflection"]
    assert np.max(np.abs(got - ref)) < 1e-9 * np.max(np.abs(ref))
    assert num[0] == 0.0 and den[0] == 1.0


def test_coefficients_map_back_to_the_parameters(cfg):
    true = with_values(cfg.plant, values_of(cfg.plant) * [1.1, 1.4, 0.9, 1.3, 0.7])
    nominal = NominalPlant.from_params(true)
    num, den = nominal.num / nominal.den[0], nominal.den / nominal.den[0]
    got = coefficients_to_params(true.gear_ratio, num[0], num[1], *den[1:])
    assert np.allclose(got, values_of(true), rtol=1e-9)


def test_frequency_first_guess_is_close_on_clean_data(cfg):
    """Model-free start: within 1 % on J_m and 15 % on K, J_l, B_l from 20 s of
    noise-free multisine (B_m is the weak one, see sea_control.sysid.fit)."""
    ex = load_excitation(excitation_path("multisine"))
    ex = dataclasses.replace(ex, duration_s=20.0)
    true = with_values(cfg.plant, values_of(cfg.plant) * [1.1, 1.0, 0.9, 1.3, 0.7])
    u = ex.samples(DT)
    y = simulate(true, u, DT)["deflection"]
    guess, notes = first_guess(estimate_frf(u, y, DT, 10.0, (0.1, 200.0)), cfg.plant, DT)
    err = values_of(guess) / values_of(true) - 1.0
    assert abs(err[0]) < 0.01 and np.all(np.abs(err[2:]) < 0.15), dict(zip(FREE, err))
    assert not notes


def test_cli_refuses_a_missing_recording_in_one_line(tmp_path, capsys):
    assert cli.main([str(tmp_path / "none.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.mcap" in err[0]


def test_cli_refuses_a_fit_without_the_deflection(tmp_path, capsys):
    assert cli.main([str(tmp_path / "x.mcap"), "--outputs", "motor_velocity"]) == 2
    assert "deflection" in capsys.readouterr().err


def test_parameter_yaml_is_a_layer_the_schema_loads(cfg, tmp_path):
    from sea_control.params import config_dir, load_layered
    from sea_control.sysid.fit import Identification

    p = with_values(cfg.plant, values_of(cfg.plant) * 1.05)
    result = Identification(p, p, {n: getattr(p, n) * 0.99 for n in FREE},
                            {n: getattr(p, n) * 1.01 for n in FREE}, dict.fromkeys(FREE, 0.005),
                            99.0, 98.0, {}, {}, 0.0, None, 10, 1, True)
    path = tmp_path / "identified.yaml"
    path.write_text(cli.parameter_yaml(result, "run.mcap"))
    loaded = load_layered([config_dir() / "sea.yaml", path])
    for n in FREE:
        assert math.isclose(getattr(loaded.plant, n), getattr(p, n), rel_tol=1e-6)
    assert loaded.plant.gear_ratio == cfg.plant.gear_ratio
