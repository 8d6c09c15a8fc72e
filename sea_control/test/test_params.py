"""Bad parameter and scenario files fail at load with the file and key named."""
import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from sea_control.can.config import CanParams
from sea_control.node_params import NODE_LOCAL_NAMES
from sea_control.param_docs import SEA_CONTROL_README, render, sea_control_blocks, update_file
from sea_control.params import ConfigError, config_dir, field_specs, load_layered, \
    load_stack_config, params_file_list, stack_keys
from sea_control.recording.run_info import config_from_metadata, run_metadata
from sea_control.scenario import list_scenarios, load_scenario, load_scenario_param, \
    scenario_path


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
    (lambda d: params(d)["plant"].update(link_inertia=-0.03), ["plant.link_inertia", ">= "]),
    (lambda d: params(d)["plant"].update(link_damping=0.0), ["plant.link_damping", ">= "]),
    (lambda d: params(d)["mpc"].update(output_weight=1e300), ["mpc.output_weight", "<= "]),
    (lambda d: params(d)["plant"].update(gear_ratio=1e300), ["plant.gear_ratio", "<= "]),
    (lambda d: params(d)["ff_pid"].update(kp="abc"), ["ff_pid.kp", "number"]),
    (lambda d: params(d)["ff_pid"].update(q2_form=3), ["ff_pid.q2_form", "string"]),
    (lambda d: params(d)["mpc"].update(squared_weights=1), ["mpc.squared_weights", "true or"]),
    (lambda d: params(d)["dob"].update(q1_cutoff_hz=math.inf), ["dob.q1_cutoff_hz", "finite"]),
    (lambda d: params(d).update(sample_time_s=0.0), ["sample_time_s", ">= "]),
    (lambda d: params(d).update(sample_tme_s=0.001), ["unknown", "sample_tme_s"]),
    (lambda d: params(d).pop("sample_time_s"), ["missing", "sample_time_s"]),
    (lambda d: params(d)["safety"].pop("dob_warmup_s"), ["missing", "safety.dob_warmup_s"]),
    # rules across fields
    (lambda d: params(d)["dob"].update(q1_cutoff_hz=500.0), ["dob.q1_cutoff_hz", "Nyquist"]),
    (lambda d: params(d)["ff_pid"].update(q2_cutoff_hz=600.0), ["ff_pid.q2_cutoff_hz",
                                                                "Nyquist"]),
    (lambda d: params(d)["ff_pid"].update(derivative_filter_hz=500.0),
     ["ff_pid.derivative_filter_hz", "Nyquist"]),
    (lambda d: params(d).update(sample_time_s=0.005), ["dob.q1_cutoff_hz", "Nyquist"]),
    (lambda d: params(d)["mpc"].update(control_horizon=31), ["mpc.control_horizon",
                                                             "mpc.prediction_horizon"]),
    (lambda d: params(d)["safety"].update(state_timeout_s=0.0005),
     ["safety.state_timeout_s", "one period"]),
    (lambda d: params(d)["plant"].update(motor_inertia=math.nan), ["plant.motor_inertia", "finite"]),
    (lambda d: params(d)["mpc"].update(prediction_horizon="30"), ["mpc.prediction_horizon",
                                                                  "integer"]),
    (lambda d: params(d)["mpc"].update(output_unit="furlong"), ["mpc.output_unit", "nm"]),
    (lambda d: params(d)["dob"].update(q1_cutof_hz=150.0), ["unknown", "dob.q1_cutof_hz"]),
    (lambda d: params(d).pop("ff_pid"), ["missing section", "ff_pid"]),
    # the simulator's keys live in their own section, not in the nominal plant's
    (lambda d: params(d).pop("simulator"), ["missing section", "simulator"]),
    (lambda d: params(d)["plant"].update(gravity=9.81), ["unknown", "plant.gravity"]),
    (lambda d: params(d)["simulator"].update(integration_substeps=0),
     ["simulator.integration_substeps", ">= "]),
])
def test_bad_stack_file(tmp_path, mutate, words):
    path = edited_copy(tmp_path, mutate)
    with pytest.raises(ConfigError) as err:
        load_stack_config(path)
    assert str(err.value).startswith(f"{path}: ")
    assert "\n" not in str(err.value)  # one line
    for w in words:
        assert w in str(err.value)


def write(tmp_path, text, name="mine.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def shipped_text():
    return (config_dir() / "sea.yaml").read_text()


@pytest.mark.parametrize("text, words", [
    ("", ["empty file"]),
    ("# only a comment\n", ["empty file"]),
    ("/**:\n  ros__parameters:\n", ["'ros__parameters' is empty"]),
    ("/**:\n  parameters: {}\n", ["missing key 'ros__parameters'"]),
    ("- 1\n- 2\n", ["expected a ROS 2 parameter file"]),
    ("/**:\n  ros__parameters:\n    plant: 3\n", ["'plant' must be a mapping"]),
])
def test_empty_and_misshapen_files_are_refused_clearly(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_stack_config(path)
    assert str(err.value).startswith(f"{path}: ")
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize("written, value", [
    ("1e-3", 1e-3), ("1.0e+2", 100.0), ("1.5e2", 150.0), (".5", 0.5), ("2.", 2.0),
    ("1E1", 10.0),
])
def test_floats_read_as_ros_reads_them(tmp_path, written, value):
    """PyYAML alone reads '1e-3' and '1.5e2' as strings; ROS reads doubles."""
    text = shipped_text().replace("output_weight: 225.0", f"output_weight: {written}")
    assert text != shipped_text()
    cfg = load_stack_config(write(tmp_path, text))
    assert cfg.mpc.output_weight == value
    assert isinstance(cfg.mpc.output_weight, float)


def test_a_huge_float_is_out_of_range_not_a_string(tmp_path):
    text = shipped_text().replace("gear_ratio: 100.0", "gear_ratio: 1.0e300")
    with pytest.raises(ConfigError, match=r"'plant\.gear_ratio' = 1e\+300 must be <="):
        load_stack_config(write(tmp_path, text))


def test_integers_stay_integers(tmp_path, cfg):
    assert isinstance(cfg.mpc.prediction_horizon, int)
    text = shipped_text().replace("prediction_horizon: 30", "prediction_horizon: 3e1")
    with pytest.raises(ConfigError, match="mpc.prediction_horizon.*integer"):
        load_stack_config(write(tmp_path, text))


PARTIAL = """/**:
  ros__parameters:
    mpc:
      output_weight: 100.0
    sample_time_s: 0.0005
"""


def test_a_partial_file_is_refused_alone_and_layered_on_request(tmp_path, cfg):
    partial = write(tmp_path, PARTIAL)
    with pytest.raises(ConfigError) as err:
        load_stack_config(partial)
    assert str(partial) in str(err.value) and "missing" in str(err.value)
    shipped = config_dir() / "sea.yaml"
    for layered in (load_layered([shipped, partial]), load_stack_config(partial, base=shipped)):
        assert layered.mpc.output_weight == 100.0 and layered.sample_time_s == 0.0005
        assert layered.mpc.input_weight == cfg.mpc.input_weight  # the rest from the base
        assert layered.plant == cfg.plant
        assert str(partial) in layered.source
    # the later file wins
    assert load_layered([partial, shipped]).mpc.output_weight == cfg.mpc.output_weight


@pytest.mark.parametrize("text, words", [
    (PARTIAL.replace("output_weight", "output_wieght"), ["unknown", "mpc.output_wieght"]),
    (PARTIAL.replace("100.0", "-1.0"), ["mpc.output_weight", ">= "]),
    (PARTIAL.replace("0.0005", "0.005"), ["Nyquist"]),  # the layers together are checked
    ("", ["empty file"]),
])
def test_a_bad_layer_is_named(tmp_path, text, words):
    partial = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_layered([config_dir() / "sea.yaml", partial])
    assert str(partial) in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_layers_together_must_be_complete(tmp_path):
    a = write(tmp_path, PARTIAL, "a.yaml")
    b = write(tmp_path, PARTIAL.replace("100.0", "50.0"), "b.yaml")
    with pytest.raises(ConfigError) as err:
        load_layered([a, b])
    assert "missing" in str(err.value) and str(a) in str(err.value) and str(b) in str(err.value)


def test_a_params_files_value_names_the_layers_in_order():
    assert params_file_list(["a.yaml", "b/c.yaml"]) == [Path("a.yaml"), Path("b/c.yaml")]
    assert params_file_list("a.yaml, b/c.yaml") == [Path("a.yaml"), Path("b/c.yaml")]
    assert params_file_list("a.yaml") == [Path("a.yaml")]
    assert params_file_list("") == [] and params_file_list([]) == []
    for bad, words in ((5, "not a list"), ([1, "a.yaml"], "not a list"),
                       ("a.yaml,,b.yaml", "empty path")):
        with pytest.raises(ConfigError, match=words) as err:
            params_file_list(bad, "params_files")
        assert str(err.value).startswith("params_files: ")


def test_a_recording_of_layered_files_holds_their_merged_parameters(tmp_path, cfg):
    site = write(tmp_path, PARTIAL, "site.yaml")
    files = [config_dir() / "sea.yaml", site]
    meta = run_metadata("1", "mpc_dob", files)
    assert meta["parameters_file"] == " + ".join(map(str, files))
    recorded = config_from_metadata(meta, "run.mcap")
    assert recorded == dataclasses.replace(load_layered(files), source=recorded.source)
    assert recorded.mpc != cfg.mpc   # the site's layer in it


def test_every_number_has_finite_bounds():
    for key, meta in stack_keys().items():
        if meta["type"] in (int, float):
            lo = meta["ge"] if meta.get("ge") is not None else meta.get("gt")
            hi = meta["le"] if meta.get("le") is not None else meta.get("lt")
            assert lo is not None and hi is not None, key
            assert math.isfinite(lo) and math.isfinite(hi) and lo < hi, key


def test_the_shipped_file_loads_with_table_values(cfg):
    # spot-check that the loader reads what the file says, not defaults
    raw = params(yaml.safe_load((config_dir() / "sea.yaml").read_text()))
    assert cfg.plant.spring_stiffness == raw["plant"]["spring_stiffness"]
    assert cfg.mpc.prediction_horizon == raw["mpc"]["prediction_horizon"]


def test_override_is_validated(cfg):
    with pytest.raises(ConfigError, match="mpc.output_weight"):
        cfg.with_section("mpc", output_weight=-1.0)
    with pytest.raises(ConfigError, match="dob.q1_cutoff_hz.*Nyquist"):
        cfg.with_section("dob", q1_cutoff_hz=600.0)


def test_all_table3_scenarios_present_and_valid():
    names = list_scenarios()
    assert names == ["1", "2", "3", "4", "5.1", "5.2", "5.3", "6.1", "6.2"]
    for n in names:
        assert load_scenario(scenario_path(n)).name == n


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ConfigError, match="5.2.*check_1nm"):
        scenario_path("7")


def test_a_shipped_scenario_other_than_a_row_is_found_by_its_name():
    """robot.launch's first-run check is what a user types as --scenario."""
    assert load_scenario_param("check_1nm").name == "check_1nm"
    assert scenario_path("check_1nm").name == "check_1nm.yaml"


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


# -- the generated parameter tables of the README -------------------------------------
def test_the_readme_parameter_tables_are_current():
    assert update_file(SEA_CONTROL_README, sea_control_blocks(), check=True), \
        "sea_control/README.md: run python -m sea_control.param_docs"


def test_a_stale_table_or_a_lost_block_is_found(tmp_path):
    text = SEA_CONTROL_README.read_text()
    assert "| `plant.gear_ratio` | double | `100.0` | [1.0, 1000.0] |" in text
    stale = tmp_path / "README.md"
    stale.write_text(text.replace("| `plant.gear_ratio` | double | `100.0`",
                                  "| `plant.gear_ratio` | double | `50.0`"))
    assert not update_file(stale, sea_control_blocks(), check=True)
    assert update_file(stale, sea_control_blocks(), check=False) is False  # rewritten...
    assert stale.read_text() == text                                     # ...to the current
    cut = text.replace("<!-- END generated: can -->", "")
    with pytest.raises(ConfigError, match="no generated block can"):
        render(cut.replace("<!-- BEGIN generated: can -->", ""), sea_control_blocks(), "x.md")


def test_every_stack_and_node_key_is_in_a_table():
    text = SEA_CONTROL_README.read_text()
    robot = [k for k in stack_keys() if not k.startswith("simulator.")]
    names = robot + [f"can.{k}" for k in field_specs(CanParams)] + sorted(
        NODE_LOCAL_NAMES - {"expected_subscribers", "lockstep_resend_s", "arming_resend_s",
                            "result_path", "publish_reference", "duration_s",
                            "deflection_fault_offset_rad", "deflection_fault_scale"})  # the plant's
    missing = [n for n in names if f"| `{n}` |" not in text]
    assert not missing, missing
    assert "| `simulator." not in text  # a robot needs none of them


def test_the_node_local_schema_names_every_mode_and_stays_light():
    import subprocess
    import sys

    from sea_control.force_controller import MODES
    from sea_control.node_params import ControllerNodeParams
    text = field_specs(ControllerNodeParams)["mode"]["description"]
    assert all(m in text.replace(",", " ").split() for m in MODES), text
    # every node imports these schemas: not the solver or the CANopen stack with them
    probe = ("import sys, sea_control.node_params, sea_control.can.config; "
             "print(sorted(m for m in ('osqp', 'canopen', 'scipy', 'sea_control.force_controller')"
             " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]", out


def _unbounded(classes):
    out = []
    for cls in classes:
        for name, meta in field_specs(cls).items():
            if meta["type"] in (int, float) and not meta.get("choices") and (
                    (meta.get("gt") is None and meta.get("ge") is None)
                    or (meta.get("lt") is None and meta.get("le") is None)):
                out.append(f"{cls.__name__}.{name}")
    return out


def test_every_number_of_every_robot_schema_has_finite_bounds():
    from sea_control.can.config import Cia402Params
    from sea_control.node_params import NODES
    from sea_control.params import SECTIONS
    classes = [*SECTIONS.values(), CanParams, Cia402Params,
               *{cls for classes in NODES.values() for cls in classes}]
    assert not _unbounded(classes)
