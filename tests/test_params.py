"""Bad parameter and scenario files fail at load with the file and key named."""
import math

import pytest
import yaml

from sea_control.params import ConfigError, config_dir, load_stack_config
from sea_sim.scenario import list_scenarios, load_scenario, scenario_path


def edited_copy(tmp_path, mutate, name="sea.yaml"):
    doc = yaml.safe_load((config_dir() / name).read_text())
    mutate(doc)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def params(doc):
    return doc["/**"]["ros__parameters"]


@pytest.mark.parametrize("mutate, words", [
    (lambda d: params(d)["plant"].pop("link_inertia"), ["missing", "plant.link_inertia"]),
    (lambda d: params(d)["plant"].update(link_inertia=-0.03), ["plant.link_inertia", "> 0"]),
    (lambda d: params(d)["plant"].update(motor_inertia=math.nan), ["plant.motor_inertia", "finite"]),
    (lambda d: params(d)["mpc"].update(prediction_horizon="30"), ["mpc.prediction_horizon",
                                                                  "integer"]),
    (lambda d: params(d)["mpc"].update(output_unit="furlong"), ["mpc.output_unit", "nm"]),
    (lambda d: params(d)["dob"].update(q1_cutof_hz=150.0), ["unknown", "dob.q1_cutof_hz"]),
    (lambda d: params(d).pop("ff_pid"), ["missing section", "ff_pid"]),
])
def test_bad_stack_file(tmp_path, mutate, words):
    path = edited_copy(tmp_path, mutate)
    with pytest.raises(ConfigError) as err:
        load_stack_config(path)
    assert str(path) in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_the_shipped_file_loads_with_table_values(cfg):
    # spot-check that the loader reads what the file says, not defaults
    raw = params(yaml.safe_load((config_dir() / "sea.yaml").read_text()))
    assert cfg.plant.spring_stiffness == raw["plant"]["spring_stiffness"]
    assert cfg.mpc.prediction_horizon == raw["mpc"]["prediction_horizon"]


def test_override_is_validated(cfg):
    with pytest.raises(ConfigError, match="mpc.output_weight"):
        cfg.with_section("mpc", output_weight=-1.0)


def test_all_table3_scenarios_present_and_valid():
    names = list_scenarios()
    assert names == ["1", "2", "3", "4", "5.1", "5.2", "5.3", "6.1", "6.2"]
    for n in names:
        assert load_scenario(scenario_path(n)).name == n


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ConfigError, match="5.2"):
        scenario_path("7")


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["scenario"].pop("duration_s"), ["scenario.duration_s"]),
    (lambda d: d["scenario"]["reference"].pop("period_s"), ["scenario.reference.period_s"]),
    (lambda d: d["scenario"]["reference"].update(shape="triangle"), ["triangle"]),
    (lambda d: d["scenario"].update(link_inertia_scale=-1), ["link_inertia_scale"]),
    (lambda d: d["scenario"]["link_disturbance"].update(amplitude_nm=math.inf), ["finite"]),
])
def test_bad_scenario_file(tmp_path, mutate, words):
    doc = yaml.safe_load(scenario_path("1").read_text())
    mutate(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_stack_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_stack_config(bad)
