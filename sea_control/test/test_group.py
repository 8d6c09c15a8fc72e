"""The group entry point's arguments (sea_control.nodes.group): node names with a
namespace, and the process's ``__ns`` remap put in front of each node's own."""
import pytest

group = pytest.importorskip("sea_control.nodes.group")


def test_a_node_name_may_carry_a_namespace_and_a_bad_one_is_named():
    assert group.parse_nodes(["knee/dob=sea_control.nodes.dob_node",
                              "legs/hip/dob=sea_control.nodes.dob_node"]) == [
        ("knee/dob", "sea_control.nodes.dob_node"),
        ("legs/hip/dob", "sea_control.nodes.dob_node")]
    for bad in ("/knee/dob=m", "knee//dob=m", "knee/=m", "1knee/dob=m", "kn-ee/dob=m"):
        with pytest.raises(ValueError, match="is not a node name"):
            group.parse_nodes([bad])


@pytest.mark.parametrize("ros, outer, rest", [
    (["-r", "__ns:=/legs", "--params-file", "a.yaml"], "/legs", ["--params-file", "a.yaml"]),
    (["--params-file", "a.yaml", "--remap", "__ns:=/legs/"], "/legs",
     ["--params-file", "a.yaml"]),
    (["-r", "state:=s2", "-p", "x:=1"], "", ["-r", "state:=s2", "-p", "x:=1"]),
    (["--ros-args"], "", ["--ros-args"]),
])
def test_the_process_namespace_is_taken_out_of_the_ros_arguments(ros, outer, rest):
    assert group.take_namespace(ros) == (outer, rest)


@pytest.mark.parametrize("name, outer, namespace", [
    ("knee/controller", "", "knee"),
    ("knee/controller", "/legs", "/legs/knee"),
    ("controller", "/legs", "/legs"),
    ("controller", "", None),
])
def test_each_node_is_built_under_its_namespace(name, outer, namespace):
    made = {}

    class Fake:
        def __init__(self, **kwargs):
            made.update(kwargs)
    make = group._factory(name, Fake, {"mode": "mpc"}, outer)
    make()
    assert make.node_name == name
    assert made.get("namespace") == namespace
    assert [(p.name, p.value) for p in made["parameter_overrides"]] == [("mode", "mpc")]


def test_local_delivery_off_under_a_profile_that_ignores_local_endpoints_is_refused(tmp_path):
    """Nodes of one process with local delivery off talk over DDS, which such a
    profile would not let them do: one line naming both, exit 2, no node started."""
    import os
    import subprocess
    import sys

    from sea_control.params import config_dir
    from sea_control.processes import DDS_PROFILE_ENV
    profile = str(config_dir() / "fastdds_local_delivery.xml")
    proc = subprocess.run(
        [sys.executable, "-m", "sea_control.nodes.group",
         "--node", "dob=sea_control.nodes.dob_node",
         "--node", "reference=sea_control.nodes.reference_node",
         "--ros-args", "--params-file", str(config_dir() / "sea.yaml")],
        capture_output=True, text=True, timeout=60,
        env={**os.environ, "SEA_INTRA": "off", DDS_PROFILE_ENV: profile})
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "SEA_INTRA=off" in lines[0] and profile in lines[0], lines
    assert "started" not in proc.stdout + proc.stderr
