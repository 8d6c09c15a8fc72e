"""A recording made before a schema change still re-runs: its parameters are read
as today's schema spells the same run (sea_control.recording.run_info)."""
import pytest
import yaml

from sea_control.params import ConfigError, config_dir, load_stack_config
from sea_control.recording.run_info import config_from_metadata, upgrade_parameters

SIMULATOR_KEYS = ("link_length", "link_mass", "gravity", "integration_substeps")


def older_file() -> tuple[str, dict]:
    """config/sea.yaml as the schema before the split wrote it: the simulator keys
    inside plant, no dob.form, no mpc.sample_time_s, no safety.late_command."""
    doc = yaml.safe_load((config_dir() / "sea.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    simulator = params.pop("simulator")
    params["plant"].update(simulator)
    del params["dob"]["form"]
    del params["mpc"]["sample_time_s"]
    del params["safety"]["late_command"]
    del params["safety"]["setpoint_start_ramp_s"]
    return yaml.safe_dump(doc), simulator


def test_an_older_recordings_parameters_give_todays_config():
    text, simulator = older_file()
    old = config_from_metadata({"parameters": text}, "old.mcap")
    today = load_stack_config()
    assert old.simulator == today.simulator
    assert {k: getattr(old.simulator, k) for k in SIMULATOR_KEYS} == simulator
    assert old.dob.form == "previous_torque"
    assert old.mpc.sample_time_s == old.sample_time_s
    assert old.safety.late_command == "hold"   # what every run did before the key
    assert old.safety.setpoint_start_ramp_s == old.sample_time_s   # (no ramp: the shortest)
    assert old.plant == today.plant


def test_a_current_file_is_left_as_it_is():
    text = (config_dir() / "sea.yaml").read_text()
    assert upgrade_parameters(text, "now.mcap") == text


def test_a_recorded_value_is_never_replaced():
    text, _ = older_file()
    doc = yaml.safe_load(text)
    doc["/**"]["ros__parameters"]["dob"]["form"] = "current_torque"
    cfg = config_from_metadata({"parameters": yaml.safe_dump(doc)}, "old.mcap")
    assert cfg.dob.form == "current_torque"


def test_what_cannot_be_upgraded_is_still_named():
    text, _ = older_file()
    doc = yaml.safe_load(text)
    del doc["/**"]["ros__parameters"]["ff_pid"]["kp"]
    with pytest.raises(ConfigError, match=r"old\.mcap \(sea_run\.parameters\).*ff_pid\.kp"):
        config_from_metadata({"parameters": yaml.safe_dump(doc)}, "old.mcap")
