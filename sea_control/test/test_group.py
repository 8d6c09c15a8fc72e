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
