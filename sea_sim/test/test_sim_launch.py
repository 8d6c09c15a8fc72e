"""sim.launch.py's structure, read with ast (``launch``/``launch_ros`` are not on
PyPI, so the file cannot be run here): the arguments, every node in the
namespace with the parameter file, clock_mode to every node that has one (the
plant, the DOB, the controller), and a Shutdown when the plant's run ends."""
from pathlib import Path

from launch_structure import launch_problems, read_launch_file
from sea_control.node_params import NODES
from sea_control.params import field_specs

SIM = Path(__file__).resolve().parents[1]                 # sea_sim/
CONTROL = SIM.parent / "sea_control"
LAUNCH = SIM / "launch" / "sim.launch.py"


def test_sim_launch_declares_every_argument_and_ends_with_the_run():
    s = read_launch_file(LAUNCH)
    assert launch_problems(s, {"sea_sim": SIM, "sea_control": CONTROL},
                           ["plant", "controller", "driver", "module"],
                           {n: {f for c in classes for f in field_specs(c)}
                            for n, classes in NODES.items()}) == []
    assert "driver" in s.arguments
    by_exe = {n.executable: n for n in s.nodes}
    assert {e for e, n in by_exe.items() if "clock_mode" in n.parameter_keys} == \
        {"plant", "dob", "controller"}
    # driver:=can: the CAN driver and the simulated module share the node id
    assert by_exe["can_module"].kind == "ExecuteProcess"
    assert "can.node_id" in by_exe["can_driver"].parameter_keys
    assert by_exe["plant"].keyword_names.get("condition") == "use_plant"
    assert by_exe["can_driver"].keyword_names.get("condition") == "use_can"


def test_sim_launch_builds_where_launch_is_installed():
    """On a ROS 2 host (skipped here: launch is not on PyPI): the description builds."""
    import importlib.util

    import pytest
    pytest.importorskip("launch_ros")
    spec = importlib.util.spec_from_file_location("sim_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    kinds = [type(e).__name__ for e in module.generate_launch_description().entities]
    assert kinds.count("DeclareLaunchArgument") == len(read_launch_file(LAUNCH).arguments)
    assert kinds.count("Node") == 5 and kinds.count("RegisterEventHandler") == 4
