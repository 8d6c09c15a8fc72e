"""The ROS side of the schema (sea_control.nodes.ros_params): overrides are checked
against the whole stack schema at start-up, wrong types fail loudly in one line,
a shared params file with other nodes' keys is accepted, and a run-time change
that raises anything is refused without killing the node."""
import os
import pathlib
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.node_params import NODES  # noqa: E402
from sea_control.nodes.ros_params import (DRIVER_SECTIONS, NODE_LOCAL_NAMES,  # noqa: E402
                                          StackParameters)
from sea_control.params import ConfigError, config_dir, stack_keys  # noqa: E402

SEA_YAML = str(config_dir() / "sea.yaml")
ROOT = pathlib.Path(__file__).resolve().parents[2]  # the repository


@pytest.fixture
def make_node(domain, monkeypatch):
    """make_node(ros_args=[...], overrides=[...], argv=None) -> a plain Node in its
    own context; ``argv`` (default: the ROS args) stands in for sys.argv."""
    made = []

    def make(ros_args=(), overrides=None, argv=None):
        ctx = Context()
        rclpy.init(args=["probe", "--ros-args", *ros_args], context=ctx, domain_id=domain)
        monkeypatch.setattr(sys, "argv", argv if argv is not None
                            else ["probe", "--ros-args", *ros_args])
        node = Node("probe", context=ctx, parameter_overrides=overrides)
        made.append((node, ctx))
        return node

    yield make
    for node, ctx in made:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def refused(node, *words, **kwargs):
    with pytest.raises(ConfigError) as err:
        StackParameters(node, **kwargs)
    text = str(err.value)
    assert "\n" not in text and "parameter override" in text, text
    for w in words:
        assert w in text, text
    return text


def test_the_shipped_file_and_node_local_keys_of_other_nodes_are_accepted(make_node, tmp_path):
    shared = tmp_path / "shared.yaml"
    local = ('    scenario: "4"\n    clock_mode: lockstep\n    duration_s: 1.0\n'
             '    autostart: true\n    can:\n      interface: virtual\n'
             '    cia402:\n      boot_timeout_s: 1.0\n')
    text = pathlib.Path(SEA_YAML).read_text().replace("ros__parameters:\n",
                                                     "ros__parameters:\n" + local, 1)
    shared.write_text(text + "/probe:\n  ros__parameters:\n    mode: mpc_dob\n")
    node = make_node(["--params-file", str(shared), "-p", "use_sim_time:=false"])
    cfg = StackParameters(node, sections=("plant", "dob")).config
    assert cfg.plant.gear_ratio == 100.0 and cfg.sample_time_s == 0.001


@pytest.mark.parametrize("name, value, words", [
    ("ff_pid.kpp", 1.0, ["'ff_pid.kpp'", "section 'ff_pid' has: kp"]),
    ("plant.foo", 1.0, ["'plant.foo'"]),
    ("safety.timeout", 1.0, ["'safety.timeout'"]),
    ("scenaro", "4", ["'scenaro'", "no node of the stack declares it"]),
    ("ffpid.kp", 1.0, ["'ffpid.kp'"]),
    ("can.interfac", "virtual", ["'can.interfac'"]),
    ("cia402.eds", "x.eds", ["'cia402.eds'"]),
    ("simulator.gravty", 9.81, ["'simulator.gravty'", "section 'simulator' has: link_length"]),
])
def test_an_unknown_key_is_refused_even_in_a_section_the_node_does_not_declare(
        make_node, name, value, words):
    node = make_node(overrides=[Parameter(name, value=value)])
    refused(node, *words, sections=("plant",))


def test_an_unknown_key_from_the_command_line(make_node):
    refused(make_node(["--params-file", SEA_YAML, "-p", "plant.foo:=1.0"]), "'plant.foo'")


@pytest.mark.parametrize("rule, words", [
    ("ff_pid.kp:=abc", ["'ff_pid.kp' must be a number, got 'abc'"]),
    ("ff_pid.kp:=-1.0", ["'ff_pid.kp' = -1.0 must be >= 0"]),
    ("mpc.prediction_horizon:=30.0", ["'mpc.prediction_horizon' must be an integer"]),
    ("mpc.squared_weights:=1", ["'mpc.squared_weights' must be true or false"]),
    ("sample_time_s:=-1.0", ["'sample_time_s' = -1.0 must be >="]),
    ("dob.q1_cutoff_hz:=1.0e300", ["'dob.q1_cutoff_hz' = 1e+300 must be <="]),
])
def test_a_bad_value_from_the_command_line_is_one_line(make_node, rule, words):
    refused(make_node(["-p", rule]), *words)


def test_a_wrong_typed_rule_that_ros_drops_after_a_params_file_still_fails(make_node):
    node = make_node(["--params-file", SEA_YAML, "-p", "ff_pid.kp:=abc"])
    # what rcl does: the file's double wins, the string rule is gone without a word
    assert node._parameter_overrides["ff_pid.kp"].value == 3.0
    refused(node, "-p ff_pid.kp:=abc", "must be a number")


def test_a_rule_for_another_node_is_not_ours(make_node):
    node = make_node(["--params-file", SEA_YAML, "-p", "other:ff_pid.kp:=abc"])
    assert StackParameters(node).config.ff_pid.kp == 3.0


def test_an_integer_for_a_float_is_that_float(make_node):
    node = make_node(["--params-file", SEA_YAML, "-p", "ff_pid.kp:=4", "-p",
                      "sample_time_s:=0.0005"])
    cfg = StackParameters(node).config
    assert cfg.ff_pid.kp == 4.0 and isinstance(cfg.ff_pid.kp, float)
    assert node.get_parameter("ff_pid.kp").value == 4.0


def test_overrides_are_checked_together_across_sections(make_node):
    # valid only together: the faster period lifts Nyquist above the new cut-off
    node = make_node(["--params-file", SEA_YAML, "-p", "sample_time_s:=0.0005",
                      "-p", "dob.q1_cutoff_hz:=800.0"])
    assert StackParameters(node, sections=("plant", "dob")).config.dob.q1_cutoff_hz == 800.0
    node = make_node(["--params-file", SEA_YAML, "-p", "dob.q1_cutoff_hz:=800.0"])
    with pytest.raises(ConfigError, match="dob.q1_cutoff_hz.*Nyquist"):
        StackParameters(node, sections=("plant",))  # a section it does not declare


def test_a_node_console_script_refuses_a_wrong_type_in_one_line(domain):
    proc = subprocess.run(
        [sys.executable, "-m", "sea_control.nodes.dob_node", "--ros-args",
         "--params-file", SEA_YAML, "-p", "ff_pid.kp:=abc"],
        capture_output=True, text=True, timeout=60,
        env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if "ff_pid.kp" in ln]
    assert len(lines) == 1 and "must be a number" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr


PARTIAL = "/**:\n  ros__parameters:\n    ff_pid:\n      kp: 4.5\n"


def test_a_partial_params_file_must_be_layered_on_a_complete_one(make_node, tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text(PARTIAL)
    refused_file(make_node(["--params-file", str(mine)]), str(mine), "missing key",
                 "--params-file config/sea.yaml --params-file")
    node = make_node(["--params-file", SEA_YAML, "--params-file", str(mine)])
    assert StackParameters(node).config.ff_pid.kp == 4.5


def test_a_robot_file_needs_no_simulator_section_but_the_plant_does(make_node, tmp_path):
    doc = pathlib.Path(SEA_YAML).read_text()
    head, sep, _tail = doc.partition("\n    simulator:")
    assert sep, "config/sea.yaml has no simulator section"
    robot = tmp_path / "robot.yaml"
    robot.write_text(head + "\n")
    node = make_node(["--params-file", str(robot)])
    cfg = StackParameters(node).config  # controller's sections: everything but the simulator
    assert cfg.plant.gear_ratio == 100.0 and not node.has_parameter("simulator.gravity")
    refused_file(make_node(["--params-file", str(robot)]), str(robot),
                 "missing key 'simulator.", sections=("plant", "simulator", "safety"))
    # a robot file that starts the simulator's section must complete it
    (tmp_path / "half.yaml").write_text(head + "\n    simulator:\n      gravity: 1.0\n")
    refused_file(make_node(["--params-file", str(tmp_path / "half.yaml")]),
                 str(tmp_path / "half.yaml"), "missing key 'simulator.")


@pytest.mark.parametrize("text, words", [
    ("", ["empty file"]),
    (PARTIAL.replace("kp:", "kpp:"), ["'ff_pid.kpp'"]),
    (PARTIAL.replace("4.5", "-4.5"), ["'ff_pid.kp' = -4.5 must be >= 0"]),
    (PARTIAL + "    sample_tme_s: 0.001\n", ["'sample_tme_s'"]),
])
def test_a_bad_params_file_is_named(make_node, tmp_path, text, words):
    mine = tmp_path / "mine.yaml"
    mine.write_text(text)
    node = make_node(["--params-file", SEA_YAML, "--params-file", str(mine)])
    refused_file(node, str(mine), *words)


def refused_file(node, path, *words, **kwargs):
    with pytest.raises(ConfigError) as err:
        StackParameters(node, **kwargs)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    for w in words:
        assert w in text, text


# -- run time ------------------------------------------------------------------------
def test_a_run_time_change_that_raises_anything_is_refused_and_the_node_lives(make_node):
    calls = []

    def on_change(cfg):
        calls.append(cfg)
        if cfg.ff_pid.kp == 7.0:
            raise RuntimeError("solver exploded")
        if cfg.ff_pid.kp == 8.0:
            raise ZeroDivisionError("division by zero")

    node = make_node(["--params-file", SEA_YAML])
    params = StackParameters(node, on_change=on_change)
    for value, reason in ((7.0, "RuntimeError: solver exploded"),
                          (8.0, "ZeroDivisionError: division by zero"),
                          (-1.0, "ff_pid.kp")):  # rclpy's range check, then ours
        [result] = node.set_parameters([Parameter("ff_pid.kp", value=value)])
        assert not result.successful and reason in result.reason
        assert node.get_parameter("ff_pid.kp").value == 3.0 and params.config.ff_pid.kp == 3.0
    [result] = node.set_parameters([Parameter("dob.q1_cutoff_hz", value=600.0)])
    assert not result.successful and "Nyquist" in result.reason
    [result] = node.set_parameters([Parameter("ff_pid.kp", value=5.0)])
    assert result.successful and params.config.ff_pid.kp == 5.0
    assert len(calls) == 3


def test_an_extra_check_that_raises_is_a_refusal(make_node):
    node = make_node(["--params-file", SEA_YAML])
    params = StackParameters(node)
    params.add_check(lambda ps: 1 / 0)
    [result] = node.set_parameters([Parameter("ff_pid.kp", value=5.0)])
    assert not result.successful and "ZeroDivisionError" in result.reason


# -- the list of node-local names ----------------------------------------------------
_DECLARED = re.compile(r'declare_parameter\(\s*"([A-Za-z_.]+)"')
_SCHEMA = re.compile(r'declare_params\(\s*(?:self|node)\s*,\s*(\w+)')


def test_every_name_a_node_declares_is_known_to_the_override_check():
    sources = [*(ROOT / "sea_control" / "sea_control").rglob("*.py"),
               *(ROOT / "sea_sim" / "sea_sim").rglob("*.py")]
    texts = {p: p.read_text() for p in sources}
    declared = {m.group(1): p for p, t in texts.items() for m in _DECLARED.finditer(t)}
    schemas = {m.group(1): p for p, t in texts.items() for m in _SCHEMA.finditer(t)}
    # the scan does find them: every node declares its own parameters from the schema
    assert {"ControllerNodeParams", "PlantNodeParams", "CanParams"} <= set(schemas)
    unknown = {n: str(p.relative_to(ROOT)) for n, p in declared.items()
               if n not in NODE_LOCAL_NAMES and n not in stack_keys()}
    assert not unknown, f"declare these from sea_control.node_params: {unknown}"
    known = {cls.__name__ for classes in NODES.values() for cls in classes} | {
        cls.__name__ for cls in DRIVER_SECTIONS.values()}
    stray = {c: str(p.relative_to(ROOT)) for c, p in schemas.items() if c not in known}
    assert not stray, f"add these to sea_control.node_params.NODES: {stray}"


# -- params_files: the stack's files layered by the one loader (robot.launch.py's list) --

MODEL = """/**:
  ros__parameters:
    plant:
      spring_stiffness: 4800.0
      gear_ratio: 90.0
"""
SITE = """/**:
  ros__parameters:
    plant:
      gear_ratio: 95.0
    safety:
      spring_torque_limit_nm: 20.0
"""


def _layers(tmp_path):
    (tmp_path / "model.yaml").write_text(MODEL)
    (tmp_path / "site.yaml").write_text(SITE)
    return [SEA_YAML, str(tmp_path / "model.yaml"), str(tmp_path / "site.yaml")]


def test_params_files_are_layered_in_order_by_the_stack_loader(make_node, tmp_path):
    from sea_control.params import load_layered
    files = _layers(tmp_path)
    expected = load_layered(files)
    assert (expected.plant.spring_stiffness, expected.plant.gear_ratio) == (4800.0, 95.0)
    for value in (files, ",".join(files)):    # a launch argument's list, or one string
        node = make_node(overrides=[Parameter("params_files", value=value)])
        cfg = StackParameters(node).config
        assert (cfg.plant, cfg.safety, cfg.mpc) == (expected.plant, expected.safety,
                                                    expected.mpc)
        assert node.get_parameter("plant.gear_ratio").value == 95.0   # what ros2 param says
        assert node.get_parameter("params_files").value == value
    # single keys on top: -p, and a partial --params-file after the complete layers
    node = make_node(overrides=[Parameter("params_files", value=files[:2]),
                                Parameter("plant.gear_ratio", value=80.0)])
    assert StackParameters(node).config.plant.gear_ratio == 80.0
    node = make_node(ros_args=["--params-file", files[2]],
                     overrides=[Parameter("params_files", value=files[:2])])
    cfg = StackParameters(node).config
    assert (cfg.plant.gear_ratio, cfg.plant.spring_stiffness) == (95.0, 4800.0)


def test_a_bad_params_files_layer_is_named(make_node, tmp_path):
    files = _layers(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text(SITE.replace("gear_ratio", "gear_ratoi"))
    for value, words in (([SEA_YAML, str(bad)], [str(bad), "gear_ratoi"]),
                         (files[1:], ["missing", "in none of"]),   # no complete layer under them
                         ([str(tmp_path / "none.yaml")], ["none.yaml", "cannot read"]),
                         (5, ["params_files", "not a list"])):
        node = make_node(overrides=[Parameter("params_files", value=value)])
        with pytest.raises(ConfigError) as err:
            StackParameters(node)
        text = str(err.value)
        assert "\n" not in text and all(w in text for w in words), text
