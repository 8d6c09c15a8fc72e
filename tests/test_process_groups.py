"""Process groups of bring-up (--group), its one-host DDS profile, serialised messages
(--wire raw), the tracing mode: the partition rules, and one lockstep run with all of
them that equals the in-process run (~30-50 s on a loaded host: one graph start)."""
import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.params import config_dir  # noqa: E402
from sea_sim.sim import bringup  # noqa: E402
from sea_sim.sim.inprocess import simulate  # noqa: E402

NAMES = ["plant", "reference", "dob", "controller"]


def test_groups_partition_the_nodes_and_the_rest_run_alone():
    assert bringup.partition(["controller,plant,dob"], NAMES) == \
        [["plant", "dob", "controller"], ["reference"]]
    assert bringup.partition(None, NAMES) == [[n] for n in NAMES]
    assert bringup.partition(["reference", "dob,controller"], NAMES) == \
        [["plant"], ["reference"], ["dob", "controller"]]


@pytest.mark.parametrize("groups, needle", [
    (["plant,planet"], "unknown node 'planet'"),
    (["plant,dob", "dob"], "dob is already in another group"),
    ([","], "no node named"),
    (["recorder,plant"], "this run starts no recorder"),
])
def test_a_bad_group_is_refused_naming_it(groups, needle):
    with pytest.raises(ValueError, match=needle) as err:
        bringup.partition(groups, NAMES)
    assert groups[-1] in str(err.value) or groups[0] in str(err.value)


def test_the_recorder_keeps_a_process_of_its_own():
    with pytest.raises(ValueError, match="process of its own"):
        bringup.partition(["recorder,plant"], NAMES + ["recorder"])


@pytest.mark.parametrize("argv, needle", [
    (["--group", "plant,dob", "--composed"], "exclude each other"),
    (["--group", "plant,reference", "--reference-from-plant"], "starts no reference"),
    (["--dds-profile", "/nonexistent.xml"], "no such file"),
])
def test_bringup_refuses_bad_group_arguments_with_one_line(argv, needle, capsys):
    assert bringup.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


def test_a_group_gets_each_nodes_own_parameters():
    class Args:
        clock, scenario, duration, result, reference_from_plant = "realtime", "3", 1.0, "r", False
        reference_source = "scenario"
        record, mode, params_file = None, "ff_pid_dob", config_dir() / "sea.yaml"
    cmd = bringup.group_command(["plant", "controller"], Args)
    assert cmd[1:3] == ["-m", "sea_control.nodes.group"]
    params = json.loads(cmd[cmd.index("--params") + 1])
    assert params["controller"]["mode"] == "ff_pid_dob" and "mode" not in params["plant"]
    assert params["plant"]["scenario"] == "3" and params["plant"]["autostart"] is False
    # a node alone runs its own executable, as without groups
    assert bringup.group_command(["dob"], Args)[-2:] == ["-p", 'clock_mode:="realtime"']


def test_every_fast_dds_profile_announces_every_tenth_of_a_second_with_one_lease():
    """The node processes' default profile (processes.discovery_profile), the one of a
    process of several nodes (local delivery) and the one that replaces them for one
    host say the same announcement period and lease; the discovery and local-delivery
    profiles keep Fast DDS's transports (a graph may span hosts); only the
    local-delivery profile leaves a process's own endpoints unmatched."""
    import xml.etree.ElementTree as ET
    from sea_control.processes import ignores_local_endpoints
    ns = {"d": "http://www.eprosima.com"}

    def seconds(node):
        return int(node.find("d:sec", ns).text) + int(node.find("d:nanosec", ns).text) / 1e9
    for name in ("fastdds_discovery.xml", "fastdds_local_delivery.xml", "fastdds_one_host.xml"):
        root = ET.parse(config_dir() / name).getroot()
        (participant,) = root.iterfind(".//d:participant", ns)
        assert participant.get("is_default_profile") == "true", name
        discovery = participant.find("d:rtps/d:builtin/d:discovery_config", ns)
        assert seconds(discovery.find("d:leaseAnnouncement", ns)) == 0.1, name
        assert seconds(discovery.find("d:leaseDuration", ns)) == 1.5, name
        assert ignores_local_endpoints(str(config_dir() / name)) == \
            (name == "fastdds_local_delivery.xml"), name
    for name in ("fastdds_discovery.xml", "fastdds_local_delivery.xml"):
        root = ET.parse(config_dir() / name).getroot()
        assert root.find(".//d:userTransports", ns) is None, name
        assert root.find(".//d:useBuiltinTransports", ns) is None, name


def test_ignoring_local_endpoints_is_read_from_the_default_participant_only(tmp_path):
    from sea_control.processes import ignores_local_endpoints

    def profile(default: str, value: str) -> str:
        path = tmp_path / f"p_{default}_{value}.xml"
        path.write_text(
            '<dds xmlns="http://www.eprosima.com"><profiles>'
            f'<participant profile_name="p" is_default_profile="{default}"><rtps>'
            '<propertiesPolicy><properties><property>'
            f'<name>fastdds.ignore_local_endpoints</name><value>{value}</value>'
            '</property></properties></propertiesPolicy></rtps></participant>'
            '</profiles></dds>')
        return str(path)
    assert ignores_local_endpoints(profile("true", "true"))
    assert not ignores_local_endpoints(profile("true", "false"))
    assert not ignores_local_endpoints(profile("false", "true"))   # not the default one
    (tmp_path / "bad.xml").write_text("<dds")
    assert not ignores_local_endpoints(str(tmp_path / "bad.xml"))
    assert not ignores_local_endpoints(str(tmp_path / "missing.xml"))
    assert not ignores_local_endpoints(None)


def test_the_one_host_profile_is_fast_dds_xml_with_shared_memory_only():
    import xml.etree.ElementTree as ET
    root = ET.parse(config_dir() / "fastdds_one_host.xml").getroot()
    ns = {"d": "http://www.eprosima.com"}
    kinds = [t.text for t in root.iterfind(".//d:transport_descriptor/d:type", ns)]
    assert kinds == ["SHM"]
    assert root.find(".//d:participant/d:rtps/d:useBuiltinTransports", ns).text == "false"


@pytest.mark.ros
def test_lockstep_through_the_robot_layout_raw_on_shared_memory_equals_inprocess_and_traces(
        cfg, scenario, domain, tmp_path):
    result, trace = tmp_path / "r.npz", tmp_path / "trace"
    proc = subprocess.run(
        [sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", "1", "--mode", "mpc_dob",
         "--clock", "lockstep", "--duration", "0.3", "--group", "plant,controller,dob",
         "--domain-id", str(domain), "--result", str(result), "--timeout", "90",
         "--trace", str(trace), "--dds-profile", str(config_dir() / "fastdds_one_host.xml"),
         "--wire", "raw"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-4000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["processes"] == [["plant", "dob", "controller"], ["reference"]]
    ref = simulate(cfg, dataclasses.replace(scenario("1"), duration_s=0.3), "mpc_dob")
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)
    hops = summary["trace"]["hops_us"]
    for hop in ("plant>dob:state", "plant>controller:state", "plant>reference:state",
                "dob>controller:disturbance_estimate", "reference>controller:reference",
                "controller>plant:command"):
        assert hops[hop]["n"] >= 250, (hop, hops[hop])
        parts = hops[hop]
        assert 0 <= parts["compute"]["median"] <= parts["callback"]["median"], parts
    assert sorted(p.name.split("-")[0] for p in trace.iterdir()) == \
        ["plant+dob+controller", "reference"]
