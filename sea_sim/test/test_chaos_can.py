"""The fault bench's CAN path (sea_sim.bench.chaos, ``--path can``): the trajectory
from the CAN driver's published states, its scoring under "can/<fault>/<mode>" keys,
the driver's counters read by name; one short real run through the CAN driver and
the simulated module over udp_multicast (slow)."""
import math
import os
import shutil

import numpy as np
import pytest

from sea_control.safety import Level
from sea_sim.bench.chaos import (FAULTS, Observed, faults_on, markdown_table, result_key,
                                 score_fault, split_key)
from sea_sim.bench.chaos.graph import driver_counter, traj_from_driver_states

DT = 1e-3
N = 3000
K_FAULT = 2000
RUN = 0xABCD


class Ramp:
    """A scenario stand-in: the reference torque is t [N m]."""

    @staticmethod
    def reference(t):
        return t


def driver_run(k_zero=None, err=0.1, t0=100.0, gaps=(), run_id=RUN):
    """States as the monitor takes them from the CAN driver: seq 0 three times while
    arming, then one per period; spring = reference - err; the torque applied over
    [k, k+1) (reported by state k+1) 1.0, 0 from ``k_zero`` on; every state answered
    0.3 ms later until the controller is gone at K_FAULT (if k_zero is set)."""
    states, commands = [], []
    for i in range(3):
        states.append((t0 - 0.3 + 0.1 * i, 0, run_id, -err, 0.0, 0))
    for k in range(1, N + 1):
        if k in gaps:
            continue
        applied = 0.0 if k_zero is not None and k - 1 >= k_zero else 1.0
        states.append((t0 + k * DT, k, run_id, k * DT - err, applied, k - 1))
    for k in range(N):
        if k_zero is not None and k >= K_FAULT:
            break
        commands.append((t0 + k * DT + 3e-4, k, run_id, "/controller", 1.0))
    return states, commands


def test_the_trajectory_is_the_driver_states_by_seq():
    states, commands = driver_run(gaps={500})
    # the bench's own NaN state (nan_state) and a state of another run are not the run's
    states.insert(1000, (100.4995, 500, RUN, math.nan, 0.0, 0))
    own = {(RUN, 500)}
    traj, summary = traj_from_driver_states(states, commands, Ramp, DT, N, own=own)
    assert traj["seq"][0] == 0 and traj["publish_monotonic_s"][0] == pytest.approx(99.9)
    # sample 499 lacks state 500 (its applied torque), sample 500 lacks state 500
    assert 499 not in traj["seq"] and 500 not in traj["seq"]
    assert summary["samples"] == N - 2 and summary["missed_states"] == 2
    assert np.all(np.isfinite(traj["spring_torque"]))
    assert traj["reference_torque"] - traj["spring_torque"] == pytest.approx(0.1)
    assert traj["received"].all() and summary["fresh_ratio"] == 1.0
    assert traj["latency_s"][1:] == pytest.approx(3e-4)
    other, _ = traj_from_driver_states(states, commands, Ramp, DT, N, run_id=0x1234)
    assert other is None


def test_after_a_restart_the_new_run_is_the_trajectory():
    old, old_cmds = driver_run(run_id=0x1111)
    new, new_cmds = driver_run(run_id=0x2222, t0=200.0, err=0.3)
    traj, summary = traj_from_driver_states(old[:1500] + new, old_cmds + new_cmds, Ramp,
                                            DT, N)
    assert summary["run_id"] == 0x2222
    assert traj["reference_torque"] - traj["spring_torque"] == pytest.approx(0.3)


def test_scoring_a_can_result_controller_kill():
    states, commands = driver_run(k_zero=K_FAULT + 12)
    traj, summary = traj_from_driver_states(states, commands, Ramp, DT, N)
    fault = FAULTS["controller_kill"]
    t_fault = 100.0 + K_FAULT * DT
    k_fault = int(np.searchsorted(traj["publish_monotonic_s"], t_fault))
    obs = Observed(dt=DT, k_fault=k_fault, t_fault=t_fault, zero_bound_ms=14.0,
                   diags=[("/can_driver", Level.ERROR, "command watchdog", t_fault + 0.4)])
    entry = score_fault(fault, traj, 0.2, obs)
    assert entry["passed"], entry["detail"]
    # the last command arrived at (K-1) dt + 0.3 ms; state K+13 reports the zero
    assert entry["zero_torque_ms"] == pytest.approx((14 * DT - 3e-4) * 1e3)
    late = score_fault(fault, traj, 0.2, Observed(dt=DT, k_fault=k_fault, t_fault=t_fault,
                                                  zero_bound_ms=13.0, diags=obs.diags))
    assert not late["passed"] and "zero torque after" in late["detail"]
    key = result_key("can", fault.name, "mpc_dob")
    assert key == "can/controller_kill/mpc_dob" and split_key(key) == ("can", "controller_kill",
                                                                        "mpc_dob")
    assert split_key("dob_kill/mpc_dob") == ("plant", "dob_kill", "mpc_dob")
    text = markdown_table({"faults": {key: entry}, "machine_on_time_ratio": 0.99})
    assert "| can/controller_kill | mpc_dob | PASS |" in text


def test_scoring_a_can_result_tracking_fault():
    states, commands = driver_run(err=0.2)
    traj, _ = traj_from_driver_states(states, commands, Ramp, DT, N)
    fault = FAULTS["dob_kill"]
    obs = Observed(dt=DT, k_fault=K_FAULT, t_fault=10.0,
                   diags=[("/controller", Level.WARN, "DOB stale", 10.3)])
    assert score_fault(fault, traj, 0.2, obs)["passed"]
    assert not score_fault(fault, traj, 0.2, Observed(**{**vars(obs), "rejected": 2}))["passed"]


def test_the_faults_of_the_can_path():
    assert {f.name for f in faults_on("can")} == {
        "controller_kill", "controller_stall_1s", "duplicate_controller", "nan_state",
        "nan_reference", "driver_restart", "dob_kill", "dob_stall_1s", "can_bus_off",
        "can_adapter_loss", "clock_jump"}
    plant = {f.name for f in faults_on("plant")}
    assert not plant & {"driver_restart", "can_bus_off", "can_adapter_loss"}


def test_the_driver_counters_are_read_by_name():
    assert driver_counter({"commands_total": "9", "nonfinite_commands_total": "3"},
                          "nonfinite") == 3
    assert driver_counter({"commands_total": "9"}, "nonfinite") == 0  # listed once non-zero
    assert driver_counter({}, "nonfinite") is None                     # no counters at all
    assert driver_counter(None, "other_writer") is None


@pytest.mark.ros
@pytest.mark.slow  # the graph in real time, five processes: ~20-40 s on 2 loaded cores
@pytest.mark.skipif(not os.environ.get("SEA_ENV"), reason="ROS env not sourced (scripts/run.sh)")
@pytest.mark.skipif(not os.environ.get("SEA_REALTIME_TESTS"),
                    reason="a 1 kHz CAN-path run (its node processes, the simulated module, "
                           "the bench) needs a quiet host: "
                           "beside the parallel suite it falls behind; SEA_REALTIME_TESTS=1 "
                           "runs it (make chaos runs the same path)")
def test_a_real_can_path_run_is_scored(tmp_path):
    """controller_kill through the CAN driver and the simulated module: the run arms,
    the driver's states give a trajectory, the watchdog's zero torque is measured,
    nothing is left behind. (Pass/fail of the timing bound is not asserted: a loaded
    host misses it.)"""
    import can

    from sea_control.params import config_dir, load_stack_config
    from sea_control.scenario import load_scenario_param
    from sea_sim.bench.chaos import ChaosRun, score_case
    from sea_sim.bench.chaos.processes import ChannelAllocator, DomainAllocator
    from sea_sim.bench.chaos.runner import run_case

    channels = ChannelAllocator()
    group, port = channels()
    try:
        can.Bus(interface="udp_multicast", channel=group, port=port,
                ignore_config=True).shutdown()
    except (can.CanError, OSError) as err:
        pytest.skip(f"udp_multicast unusable here: {err}")
    run = ChaosRun(cfg=load_stack_config(), scenario=load_scenario_param("3"),
                   params_file=config_dir() / "sea.yaml", logs=tmp_path,
                   domains=DomainAllocator(), channels=channels,
                   can_params_file=config_dir() / "can.yaml", duration=2.0, fault_at=1.0)
    fault = FAULTS["controller_kill"]
    res = run_case(fault, "mpc_dob", run, "can")
    assert res.t_arm is not None, res.notes
    assert res.traj is not None and res.traj["spring_torque"].size > 100
    entry = score_case(fault, res, 20.0, run)
    assert entry["zero_torque_ms"] is not None, entry["detail"]
    assert entry["orphans"] == 0 and "bench error" not in entry["detail"]
    assert any(n == "/can_driver" for n, *_ in res.diags)


def test_every_node_of_a_run_gets_bringups_parameters(tmp_path):
    """A run's bringup arguments (runner._new_case) carry every argument bringup's
    node_parameters reads: a bench whose arguments lack one fails every run."""
    from sea_control.params import config_dir, load_stack_config
    from sea_sim.bench.chaos.context import ChaosRun
    from sea_sim.bench.chaos.graph import node_parameters_of
    from sea_sim.bench.chaos.runner import _new_case
    run = ChaosRun(cfg=load_stack_config(), scenario=None, params_file=config_dir() / "sea.yaml",
                   logs=tmp_path, domains=lambda: 7)
    case = _new_case(run, FAULTS["recorder_kill"], "mpc_dob", "plant")
    shutil.rmtree(case.tmp)
    for name in ("plant", "reference", "dob", "controller", "recorder"):
        assert node_parameters_of(name, case.args)
    assert node_parameters_of("controller", case.args)["reference_source"] == "scenario"


def test_the_injection_waits_for_the_tap_to_have_seen_the_run():
    # the CAN path's trajectory is the tap's: a fault injected before it saw the run
    # would be scored on the states after it only
    from types import SimpleNamespace
    from sea_sim.bench.chaos.graph import TAP_LEAD_S, tap_shift

    def case(path, first):
        return SimpleNamespace(path=path, monitor=SimpleNamespace(states=[(first, 0)]))
    assert tap_shift(case("can", 100.0), 102.0) == 0.0          # seen 2 s before
    assert tap_shift(case("can", 101.8), 102.0) == pytest.approx(TAP_LEAD_S - 0.2)
    assert tap_shift(case("plant", 105.0), 102.0) == 0.0       # the plant's own file


def test_a_reset_the_drivers_log_shows_done_counts_though_its_answer_was_lost(tmp_path):
    """can_faults.reset_in_log: an accepted reset (INFO) stamped after the request is
    found; one before it, or a refused one (WARN), is not."""
    import time

    from sea_sim.bench.chaos.can_faults import reset_in_log
    now_wall, now = time.time(), time.monotonic()
    log = tmp_path / "can_driver.log"
    log.write_text(
        f"[INFO] [{now_wall - 5:.9f}] [can_driver]: reset_fault: fault cleared (was: old)\n"
        f"[WARN] [{now_wall + 1:.9f}] [can_driver]: reset_fault: not reset: spring torque\n"
        f"[INFO] [{now_wall + 2:.9f}] [can_driver]: reset_fault: fault cleared (was: "
        "starved; bus-off)\n")
    assert reset_in_log(log, now) == "fault cleared (was: starved; bus-off)"
    assert reset_in_log(log, now + 3.0) is None
    assert reset_in_log(tmp_path / "missing.log", now) is None


@pytest.mark.parametrize("path", ["plant", "can"])
def test_the_robot_layout_groups_the_four_nodes_but_the_ones_a_fault_signals(path):
    """graph.node_processes: the robot layout's one process, each node a kill, stall or
    restart acts on split out (its signal must not take the others with it); the
    separate layout one process per node; another layout refused by name."""
    from sea_sim.bench.chaos.faults import SIGNALLED
    from sea_sim.bench.chaos.graph import GROUPS, node_processes, split_out
    nodes = GROUPS[path]
    assert node_processes(None, path, "robot") == [nodes]
    for fault in faults_on(path):
        procs = node_processes(fault, path, "robot")
        assert sorted(n for p in procs for n in p) == sorted(nodes), fault.name
        if fault.action in SIGNALLED and fault.target in nodes and not fault.whole_process:
            assert procs[1] == (fault.target,) and len(procs) == 2, fault.name
        elif not fault.parts:
            assert procs == [nodes], fault.name
    assert node_processes(FAULTS["dob_kill"], path, "separate") == [(n,) for n in nodes]
    # --rt: only a node split out of the robot group runs off the critical core
    robot = node_processes(FAULTS["controller_stall_1s"], path, "robot")
    assert [split_out("robot", robot, p) for p in robot] == [False, True]
    separate = node_processes(FAULTS["controller_stall_1s"], path, "separate")
    assert not any(split_out("separate", separate, p) for p in separate)
    with pytest.raises(ValueError, match=f"--{path}-layout 'robots'"):
        node_processes(None, path, "robots")


def test_a_fault_made_of_two_splits_out_both_nodes_it_signals():
    from sea_sim.bench.chaos.faults import signalled_nodes
    from sea_sim.bench.chaos.graph import node_processes
    fault = FAULTS["dob_stall_during_controller_restart"]
    assert signalled_nodes(fault) == {"dob", "controller"}
    assert node_processes(fault, "plant", "robot") == [("plant", "reference"), ("dob",),
                                                        ("controller",)]
    assert signalled_nodes(FAULTS["nan_state"]) == frozenset()


def test_a_restart_starts_the_killed_process_again_as_it_ran(tmp_path, monkeypatch):
    """graph.restart: driver_restart (whole_process) kills the process that runs the
    driver, in the robot layout the group, and starts the group again on the
    critical core; in separate processes the driver alone. plant_restart splits the
    plant out, and its new plant starts off the group's core under --rt, as the
    killed one ran. The killed group's followers are lost with it (the scoring's
    ``followers_lost``), a split node's are not."""
    import types
    from sea_sim.bench.chaos import graph, processes, runner
    from sea_sim.bench.chaos.context import ChaosRun, Measurements
    driver, plant = FAULTS["driver_restart"], FAULTS["plant_restart"]
    assert graph.node_processes(driver, "can", "robot") == [graph.GROUPS["can"]]
    assert graph.node_processes(driver, "can", "separate") == [
        (n,) for n in graph.GROUPS["can"]]
    assert graph.node_processes(plant, "plant", "robot")[1] == ("plant",)
    started = []
    monkeypatch.setattr(processes, "popen", lambda cmd, env, log, role=None,
                        off_critical=False: started.append((cmd, role, off_critical, log.name))
                        or types.SimpleNamespace(pid=0, wait=lambda timeout: 0))
    monkeypatch.setattr(graph, "_driver_cmd", lambda case: ["driver"])
    monkeypatch.setattr(graph, "_group_cmd", lambda case, nodes, args=None: ["group", *nodes])
    monkeypatch.setattr(graph, "_node_cmd", lambda node, args: [node, args.result.name])
    args = types.SimpleNamespace(result=tmp_path / "result.npz")
    cases = [("can", driver, "robot",
              (["group", *graph.GROUPS["can"]], "can_driver", False,
               "can_driver2+reference2+dob2+controller2.log")),
             ("can", driver, "separate", (["driver"], "can_driver", False, "can_driver2.log")),
             ("plant", plant, "robot", (["plant", "result2.npz"], "plant", True, "plant2.log")),
             ("plant", plant, "separate",
              (["plant", "result2.npz"], "plant", False, "plant2.log"))]
    for path, fault, layout, want in cases:
        run = ChaosRun(cfg=None, scenario=None, params_file=None, logs=None, domains=None,
                       can_layout=layout, plant_layout=layout)
        case = types.SimpleNamespace(run=run, path=path, fault=fault, logs=tmp_path, env={},
                                     args=args, procs={})
        graph.restart(case, fault.target)
        assert started[-1] == want, (path, layout)
        assert case.procs[f"{fault.target}2"] is not None
    # who is lost with the killed process
    monkeypatch.setattr(graph, "restart", lambda case, node: tmp_path / "new.log")
    monkeypatch.setattr(graph, "wait_armed", lambda *a: None)
    monkeypatch.setattr(runner, "_recovery", lambda *a: None)
    for grouped in (True, False):
        group = types.SimpleNamespace(pid=0, wait=lambda timeout: 0)
        procs = {n: group if grouped else types.SimpleNamespace(pid=0, wait=lambda timeout: 0)
                 for n in graph.GROUPS["can"]}
        procs["can_driver2"] = None
        case = types.SimpleNamespace(res=Measurements(name="driver_restart", mode="mpc_dob"),
                                     monitor=types.SimpleNamespace(last_state=None),
                                     procs=procs, signal=lambda node, sig: 0.0,
                                     run=types.SimpleNamespace(arm_timeout=1.0))
        runner._restart(case, "can_driver")
        assert case.res.followers_lost is grouped


def test_a_group_takes_the_scheduling_of_its_highest_member():
    from sea_sim.bench.chaos.processes import group_role
    assert group_role(("can_driver", "reference", "dob", "controller")) == "can_driver"
    assert group_role(("reference", "dob", "controller")) == "controller"
    assert group_role(("dob",)) == "dob"


def test_the_drivers_run_values_win_over_its_files_in_either_layout(tmp_path):
    """The driver's multicast group reaches it alone (-p after both files: a file
    after a -p overrides it, and can.yaml says socketcan) and grouped (in its own
    --params, not given to the other nodes)."""
    import json

    from sea_control.params import config_dir, load_stack_config
    from sea_sim.bench.chaos.context import ChaosRun
    from sea_sim.bench.chaos.graph import _driver_cmd, _group_cmd
    from sea_sim.bench.chaos.runner import _new_case
    run = ChaosRun(cfg=load_stack_config(), scenario=None, params_file=config_dir() / "sea.yaml",
                   can_params_file=config_dir() / "can.yaml", logs=tmp_path, domains=lambda: 7)
    case = _new_case(run, FAULTS["nan_state"], "mpc_dob", "can")
    shutil.rmtree(case.tmp)
    case.channel = ("239.74.0.1", 43999)
    alone = _driver_cmd(case)
    files = [i for i, a in enumerate(alone) if a == "--params-file"]
    overrides = [i for i, a in enumerate(alone) if a == "-p"]
    assert [alone[i + 1] for i in files] == [str(run.params_file), str(run.can_params_file)]
    assert max(files) < min(overrides)
    assert "can.interface:=\"udp_multicast\"" in alone and "can.udp_port:=43999" in alone
    grouped = _group_cmd(case, ("can_driver", "reference", "dob", "controller"))
    assert "-p" not in grouped
    params = json.loads(grouped[grouped.index("--params") + 1])
    assert params["can_driver"]["can.channel"] == "239.74.0.1"
    assert all("can.channel" not in params[n] for n in ("reference", "dob", "controller"))
    assert params["controller"]["mode"] == "mpc_dob"


def test_a_baselines_cpu_is_read_per_process_a_group_once():
    """graph.process_pids labels a group by its nodes and reads it once;
    graph.cpu_cores turns two /proc readings into cores per process and their total."""
    import os
    from types import SimpleNamespace

    from sea_sim.bench.chaos.graph import cpu_cores, process_pids
    group, alone = SimpleNamespace(pid=101), SimpleNamespace(pid=102)
    module = SimpleNamespace(pid=103, args=["python", "-m", "sea_sim.sim.can_module"])
    case = SimpleNamespace(
        procs={"can_driver": group, "reference": group, "controller": group, "dob": alone},
        logs_of={n: "can_driver+reference+controller.log"
                 for n in ("can_driver", "reference", "controller")} | {"dob": "dob.log"},
        extra=[module])
    assert process_pids(case) == {"can_driver+reference+controller": 101, "dob": 102,
                                  "can_module": 103, "bench": os.getpid()}
    start = {"t": 10.0, "processes": {"a": {"pid": 1, "cpu_s": 1.0, "threads": {}},
                                      "b": {"pid": 2, "cpu_s": 0.5, "threads": {}}}}
    end = {"t": 12.0, "processes": {"a": {"pid": 1, "cpu_s": 2.2, "threads": {}},
                                    "b": {"pid": 2, "cpu_s": 0.9, "threads": {}}}}
    assert cpu_cores(start, end) == {"a": 0.6, "b": 0.2, "total": 0.8}


@pytest.mark.parametrize("layout, groups", [("robot", ["plant,reference,dob,controller"]),
                                            ("separate", [])])
def test_the_bringup_faults_run_bringup_in_their_baselines_layout(layout, groups):
    """The bring-up faults are scored against the plant path's baseline: bringup runs
    the same graph (its --group for the robot layout, which bringup accepts)."""
    import types
    from sea_sim.bench.chaos.context import ChaosRun
    from sea_sim.bench.chaos.graph import bringup_cmd
    from sea_sim.sim import bringup
    run = ChaosRun(cfg=None, scenario=None, params_file=None, logs=None, domains=None,
                   plant_layout=layout)
    case = types.SimpleNamespace(run=run, path="plant", mode="mpc_dob",
                                 res=types.SimpleNamespace(domain=7),
                                 args=types.SimpleNamespace(result="r.npz"))
    cmd = bringup_cmd(case)
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--group"] == groups
    names = ["plant", "reference", "dob", "controller"]
    assert sorted(n for g in bringup.partition(groups, names) for n in g) == sorted(names)
