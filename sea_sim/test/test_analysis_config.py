"""The analysis files (config/sweep.yaml, config/tuning.yaml) go through the schema:
every error names the file and the dotted key, and the command lines exit 2 with
that one line."""
import subprocess
import sys

import pytest
import yaml

from sea_control.params import ConfigError, check_value, config_dir, stack_keys
from sea_sim.analysis import sweep, tuning
from sea_sim.paper.readings import CHOICES


def edited(tmp_path, name, section, mutate):
    doc = yaml.safe_load((config_dir() / name).read_text())
    mutate(doc[section])
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def refused_in_one_line(path, load, words):
    """``load(path)`` raises one line that starts with the file and holds ``words``."""
    with pytest.raises(ConfigError) as err:
        load(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    for w in words:
        assert w in text, text


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(samples=0), ["'sweep.samples' = 0 must be >= 1"]),
    (lambda d: d.update(samples=2.5), ["'sweep.samples'", "integer"]),
    (lambda d: d.update(modes=["lqr"]), ["'sweep.modes' = 'lqr' is not one of"]),
    (lambda d: d.update(modes=[]), ["'sweep.modes'", "non-empty list"]),
    (lambda d: d.update(seeed=1), ["unknown key(s) sweep.seeed"]),
    (lambda d: d.pop("method"), ["missing key 'sweep.method'"]),
    (lambda d: d.update(duration_s=-1.0), ["'sweep.duration_s' = -1.0 must be > 0.0 s"]),
    (lambda d: d["unstable"].update(rms_nm=float("nan")), ["'sweep.unstable.rms_nm'", "finite"]),
    (lambda d: d["unstable"].pop("force_bound_nm"), ["missing key 'sweep.unstable.force_bound"]),
    (lambda d: d["parameters"]["link_inertia_scale"].update(distribution="normal"),
     ["'sweep.parameters.link_inertia_scale.distribution' = 'normal'"]),
    (lambda d: d["parameters"]["link_inertia_scale"].pop("low"),
     ["missing key 'sweep.parameters.link_inertia_scale.low' for log_uniform"]),
    (lambda d: d["parameters"]["link_inertia_scale"].update(low=0.0),
     ["'sweep.parameters.link_inertia_scale.low' must be > 0"]),
    (lambda d: d["parameters"]["link_inertia_scale"].update(high=1e9),
     ["'sweep.parameters.link_inertia_scale.high' = 1000000000.0 must be <= 1000.0"]),
    (lambda d: d["parameters"]["link_inertia_scale"].update(sigma=1.0),
     ["unknown key(s) sweep.parameters.link_inertia_scale.sigma"]),
])
def test_a_bad_sweep_file_names_file_and_key(tmp_path, mutate, words):
    refused_in_one_line(edited(tmp_path, "sweep.yaml", "sweep", mutate),
                        sweep.load_sweep_config, words)


def test_the_shipped_sweep_and_null_duration_load(tmp_path):
    assert sweep.load_sweep_config().samples >= 1
    path = edited(tmp_path, "sweep.yaml", "sweep", lambda d: d.update(duration_s=None))
    assert sweep.load_sweep_config(path).duration_s is None


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["optimizer"].update(popsize=0), ["'tuning.optimizer.popsize' = 0 must be >= 1"]),
    (lambda d: d["optimizer"].update(method="bfgs"), ["'tuning.optimizer.method' = 'bfgs'"]),
    (lambda d: d["constraints"].pop("force_bound_nm"),
     ["missing key 'tuning.constraints.force_bound_nm'"]),
    (lambda d: d["constraints"].update(with_extra_delay=1),
     ["'tuning.constraints.with_extra_delay'", "true or false"]),
    (lambda d: d.update(duration_s=0.0), ["'tuning.duration_s' = 0.0 must be > 0.0 s"]),
    (lambda d: d["training"].update({"1": 0.0}), ["'tuning.training.1' = 0.0 must be > 0.0"]),
    (lambda d: d["modes"]["mpc_dob"]["dob.q1_cutoff_hz"].update(high=1e6),
     ["'tuning.modes.<mode>.dob.q1_cutoff_hz.high' = 1000000.0 must be <= 10000.0 Hz"]),
    (lambda d: d["modes"]["mpc_dob"]["dob.q1_cutoff_hz"].update(low=400.0),
     ["low must be below high"]),
    (lambda d: d["modes"]["mpc_dob"]["dob.q1_cutoff_hz"].update(scale="cubic"),
     ["'tuning.modes.<mode>.dob.q1_cutoff_hz.scale' = 'cubic'"]),
])
def test_a_bad_tuning_file_names_file_and_key(tmp_path, mutate, words):
    refused_in_one_line(edited(tmp_path, "tuning.yaml", "tuning", mutate),
                        tuning.load_tuning_config, words)


@pytest.mark.parametrize("module, option, name, section, mutate, key", [
    ("sea_sim.analysis.sweep", "--sweep", "sweep.yaml", "sweep",
     lambda d: d.update(samples=0), "sweep.samples"),
    ("sea_sim.analysis.tuning", "--tuning", "tuning.yaml", "tuning",
     lambda d: d["optimizer"].update(workers=0), "tuning.optimizer.workers"),
])
def test_the_command_line_exits_2_with_one_line(tmp_path, module, option, name, section,
                                                mutate, key):
    path = edited(tmp_path, name, section, mutate)
    proc = subprocess.run([sys.executable, "-m", module, option, str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and key in lines[0], proc.stderr


def test_every_level_of_the_readings_search_is_a_value_the_schema_accepts():
    keys = stack_keys()
    stack_choices = {k: v for k, v in CHOICES.items() if k != "scoring"}
    assert stack_choices and set(stack_choices) <= set(keys)
    for key, levels in stack_choices.items():
        for level in levels:
            check_value(key, level, keys[key])  # raises if the schema refuses it


def test_every_number_of_the_analysis_schemas_has_finite_bounds():
    from sea_control.params import field_specs
    from sea_sim.paper import stress
    bad = []
    for cls in (sweep.SweepParams, sweep.UnstableParams, sweep.DistributionParams,
                tuning.Constraints, tuning.OptimizerParams, tuning.RangeParams,
                tuning.RobustTuningParams, stress.StressParams, stress.StressPlantParams):
        for name, meta in field_specs(cls).items():
            if meta["type"] in (int, float) and not (
                    (meta.get("gt") is not None or meta.get("ge") is not None)
                    and (meta.get("lt") is not None or meta.get("le") is not None)):
                bad.append(f"{cls.__name__}.{name}")
    assert not bad
