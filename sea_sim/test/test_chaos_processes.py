"""The fault bench's process start with --rt: each graph process at its role's
SCHED_FIFO priority and cores, as bringup --rt gives them."""
import os
import sys

import pytest

from sea_sim.bench.chaos import processes
from sea_sim.sim.bringup import RT_PRIORITY


@pytest.fixture
def rt():
    saved = dict(processes.RT)
    yield processes
    processes.RT.clear()
    processes.RT.update(saved)


def _sleeper(tmp_path, role):
    return processes.popen([sys.executable, "-c", "import time; time.sleep(30)"],
                           dict(os.environ), tmp_path / f"{role}.log", role=role)


@pytest.mark.parametrize("role", ["controller", "can_driver", "dob", "can_module"])
def test_with_rt_a_process_gets_its_roles_priority_and_cores(rt, tmp_path, role):
    if rt.use_rt():
        pytest.skip("one CPU: no core of its own for the critical path")
    p = _sleeper(tmp_path, role)
    try:
        node, critical = rt.RT_ROLES[role]
        if rt.RT["problems"]:    # not permitted here: said, and the process runs anyway
            assert any("SCHED_FIFO not set" in x for x in rt.RT["problems"])
            assert p.poll() is None
            return
        assert os.sched_getscheduler(p.pid) == os.SCHED_FIFO
        assert os.sched_getparam(p.pid).sched_priority == RT_PRIORITY[node]
        assert os.sched_getaffinity(p.pid) == (rt.RT["critical"] if critical else rt.RT["rest"])
    finally:
        p.kill()
        p.wait()
        processes.LIVE.remove(p)


def test_without_rt_or_a_role_a_process_runs_at_normal_priority(rt, tmp_path):
    processes.RT["on"] = False
    p = _sleeper(tmp_path, "controller")
    rt.use_rt()
    q = processes.popen([sys.executable, "-c", "import time; time.sleep(30)"],
                        dict(os.environ), tmp_path / "tap.log")
    try:
        for proc in (p, q):
            assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
    finally:
        for proc in (p, q):
            proc.kill()
            proc.wait()
            processes.LIVE.remove(proc)


def test_with_rt_the_busy_processes_may_run_on_every_core(rt):
    # cpu_contention's load is the host's other software: on the critical core too,
    # though the bench keeps itself off it
    if rt.use_rt():
        pytest.skip("one CPU")
    every = rt.RT["every"]
    os.sched_setaffinity(0, rt.RT["rest"])
    try:
        busy = processes.busy_processes(1)
        try:
            assert os.sched_getaffinity(busy[0].pid) == every
        finally:
            for p in busy:
                p.kill()
                p.wait()
                processes.LIVE.remove(p)
    finally:
        os.sched_setaffinity(0, every)
