"""The fault bench's process start with --rt: each graph process asked for its role's
SCHED_FIFO priority and cores, as bringup --rt asks for them."""
import os
import sys
import time
from pathlib import Path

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


def _environ(pid) -> dict:
    """The child's environment once it has exec'd (before, /proc shows the parent's)."""
    deadline = time.monotonic() + 10.0
    cmdline = Path(f"/proc/{pid}/cmdline")
    while b"time.sleep" not in cmdline.read_bytes() and time.monotonic() < deadline:
        time.sleep(0.005)
    with open(f"/proc/{pid}/environ", "rb") as f:
        items = f.read().split(b"\0")
    return dict(i.decode(errors="replace").partition("=")[::2] for i in items if i)


@pytest.mark.parametrize("role", ["controller", "can_driver", "dob", "can_module"])
def test_with_rt_a_process_is_asked_for_its_roles_priority_and_cores(rt, tmp_path, role):
    # asked by its environment: a node process takes it once its nodes exist
    # (sea_control.processes.realtime_from_env, tested with the runner)
    if rt.use_rt():
        pytest.skip("one CPU: no core of its own for the critical path")
    p = _sleeper(tmp_path, role)
    try:
        node, critical = rt.RT_ROLES[role]
        env = _environ(p.pid)
        cores = rt.RT["critical"] if critical else rt.RT["rest"]
        assert env["SEA_RT_PRIORITY"] == str(RT_PRIORITY[node])
        assert env["SEA_RT_CPUS"] == ",".join(str(c) for c in sorted(cores))
        assert os.sched_getscheduler(p.pid) == os.SCHED_OTHER   # not before it asks
    finally:
        p.kill()
        p.wait()
        processes.LIVE.remove(p)


def test_with_rt_a_node_split_out_of_the_robot_group_runs_off_the_critical_core(rt, tmp_path):
    """graph._start_nodes: the controller split out of the robot group
    keeps its priority, on the other cores (the group has the critical one)."""
    if rt.use_rt():
        pytest.skip("one CPU: no core of its own for the critical path")
    p = processes.popen([sys.executable, "-c", "import time; time.sleep(30)"],
                        dict(os.environ), tmp_path / "controller.log", role="controller",
                        off_critical=True)
    try:
        env = _environ(p.pid)
        assert env["SEA_RT_PRIORITY"] == str(RT_PRIORITY["controller"])
        assert env["SEA_RT_CPUS"] == ",".join(str(c) for c in sorted(rt.RT["rest"]))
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
            assert "SEA_RT_PRIORITY" not in _environ(proc.pid)
    finally:
        for proc in (p, q):
            proc.kill()
            proc.wait()
            processes.LIVE.remove(proc)


def _may_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def test_with_rt_a_timed_injection_runs_above_the_loop_then_back(rt):
    if not _may_use_fifo():
        pytest.skip("SCHED_FIFO not permitted here")
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    rt.RT["on"] = True
    with processes.above_the_loop():
        inside = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert inside == (os.SCHED_FIFO, max(RT_PRIORITY.values()) + 1)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    rt.RT["on"] = False
    with processes.above_the_loop():
        assert os.sched_getscheduler(0) == before[0]


HUNG_CASE = """
import time
from sea_sim.bench.chaos.isolated import bounded
print("case started", flush=True)
with bounded(0.5):
    time.sleep(60)   # a case stuck past its limit (in C: a Fast DDS deadlock)
print("not reached", flush=True)
"""


def test_a_case_past_its_limit_ends_the_bench_with_every_threads_stack():
    """isolated.bounded: a hang no Python handler can interrupt still ends the run's
    process (exit 1, the stacks on stderr) instead of keeping `make chaos` forever."""
    import subprocess
    # the 60 s sleep would outlast this timeout: ended early, or the test fails
    out = subprocess.run([sys.executable, "-c", HUNG_CASE], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 1, out
    assert "case started" in out.stdout and "not reached" not in out.stdout
    assert "Timeout" in out.stderr and "Thread" in out.stderr, out.stderr


# -- each run in a process of its own (sea_sim.bench.chaos.isolated) ---------------------
def _answer(x):
    from sea_sim.bench.chaos.monitor import Monitor
    return {"x": x, "pid": os.getpid(), "destroys_on_close": Monitor.destroy_on_close}


def _shm_files() -> set:
    return {p.name for p in Path("/dev/shm").glob("fastrtps_*")}


def _mapped_shm_files() -> set:
    """The Fast DDS files of /dev/shm this process has mapped (its own participant's
    segment among them); other processes' files (the parallel suite) are not."""
    text = Path("/proc/self/maps").read_text()
    return {line.rsplit("/", 1)[1] for line in text.splitlines() if "/dev/shm/fastrtps_" in line}


def _monitor_closed():
    """A monitor as a run makes one, closed as a run closes it: the shared-memory files
    it made and mapped (its participant's segment)."""
    from sea_sim.bench.chaos.monitor import Monitor
    before = _shm_files()
    Monitor(processes.DomainAllocator()(), state=True).close()
    return sorted((_shm_files() - before) & _mapped_shm_files())


def _raise():
    raise ValueError("a bench bug")


def _hang_in_python():
    time.sleep(60)


def _hang_beyond_help(sleeper_log):
    """A node process of its own and a busy loop (cpu_contention's), then a hang not
    even faulthandler's thread can end (the whole process stopped)."""
    import signal
    processes.popen([sys.executable, "-c", SLEEPER], dict(os.environ), Path(sleeper_log))
    [busy] = processes.busy_processes(1)
    Path(sleeper_log).with_suffix(".busy").write_text(str(busy.pid))
    os.kill(os.getpid(), signal.SIGSTOP)


SLEEPER = ("import os, time; from sea_control.processes import die_with_parent; "
           "die_with_parent(); print(os.getpid(), flush=True); time.sleep(60)")


def test_a_run_in_its_own_process_answers_before_it_destroys_its_dds_entities():
    from sea_sim.bench.chaos import isolated
    out = isolated.call(_answer, 7)
    assert out["x"] == 7 and out["pid"] != os.getpid()
    assert out["destroys_on_close"] is False
    from sea_sim.bench.chaos.monitor import Monitor
    assert Monitor.destroy_on_close is True   # in-process runs (the tests) still do


@pytest.mark.ros
def test_a_run_in_its_own_process_leaves_no_shared_memory_segment_behind():
    # os._exit alone would leave the monitor's Fast DDS segment in /dev/shm, every run
    from sea_sim.bench.chaos import isolated
    made = isolated.call(_monitor_closed)
    assert made, "the monitor made no shared-memory files: nothing to check"
    assert not set(made) & _shm_files(), made


def test_a_run_that_raises_or_hangs_is_a_bench_error_and_the_next_run_goes_on():
    from sea_sim.bench.chaos import isolated
    with pytest.raises(isolated.RunFailed, match="ValueError: a bench bug"):
        isolated.call(_raise)
    t = time.monotonic()
    with pytest.raises(isolated.RunFailed, match="without a result"):
        isolated.call(_hang_in_python, limit_s=0.5)
    assert time.monotonic() - t < 20.0   # ended by its own limit, not the 60 s sleep
    assert isolated.call(_answer, 1)["x"] == 1


def test_a_run_past_all_help_is_killed_and_its_node_processes_end_with_it(monkeypatch,
                                                                           tmp_path):
    from sea_sim.bench.chaos import isolated
    monkeypatch.setattr(isolated, "ANSWER_GRACE_S", 1.0)
    log = tmp_path / "sleeper.log"
    with pytest.raises(isolated.RunFailed, match="no answer within"):
        isolated.call(_hang_beyond_help, str(log), limit_s=2.0)
    for pid in (int(log.read_text().split()[0]), int(log.with_suffix(".busy").read_text())):
        deadline = time.monotonic() + 10.0
        while _running(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(pid), processes.cmdline(pid)


def _running(pid: int) -> bool:
    """Alive and not a zombie (a reaped or never-reaped exit is not running)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_bench_tells_its_node_processes_to_end_with_it(tmp_path):
    p = processes.popen([sys.executable, "-c",
                         "import os; print(os.environ['SEA_PARENT_PID'])"],
                        dict(os.environ), tmp_path / "child.log")
    p.wait(timeout=30)
    processes.LIVE.remove(p)
    assert (tmp_path / "child.log").read_text().strip() == str(os.getpid())


def test_the_reference_which_has_no_stand_in_outranks_the_dob_which_has_one():
    # a late reference zeroes the torque, a late estimate brings in the standby
    # observer; they share the cores off the critical path (bringup.RT_PRIORITY)
    assert RT_PRIORITY["reference"] > RT_PRIORITY["dob"]
    assert RT_PRIORITY["controller"] > RT_PRIORITY["reference"]


def test_a_domains_dead_shared_memory_ports_are_removed_and_a_held_one_kept(tmp_path):
    import fcntl
    base = 7400 + 250 * 5
    dead, held, orphan, other = base + 11, base + 13, base + 15, base + 250 + 11
    for port in (dead, held, other):
        for name in (f"fastrtps_port{port}", f"fastrtps_port{port}_el",
                     f"sem.fastrtps_port{port}_mutex"):
            (tmp_path / name).write_bytes(b"")
    # a port whose lock file is gone (Fast DDS's own clean-up leaves it)
    (tmp_path / f"fastrtps_port{orphan}").write_bytes(b"")
    (tmp_path / f"sem.fastrtps_port{orphan}_mutex").write_bytes(b"")
    (tmp_path / "fastrtps_0123456789abcdef").write_bytes(b"")   # a segment: not a port
    with open(tmp_path / f"fastrtps_port{held}_el", "ab") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # a live participant's listener
        assert processes.clear_dead_ports(5, tmp_path) == [dead, orphan]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([f"fastrtps_port{held}", f"fastrtps_port{held}_el",
                           f"sem.fastrtps_port{held}_mutex", f"fastrtps_port{other}",
                           f"fastrtps_port{other}_el", f"sem.fastrtps_port{other}_mutex",
                           "fastrtps_0123456789abcdef"])


def test_orphans_are_the_runs_and_a_benchs_on_its_domain_never_anothers(tmp_path):
    """What a run left behind carries its marker (or a bench's, on its domain): a
    process on the same domain that no fault bench started (a test, a user's graph)
    is not the run's to kill."""
    import subprocess
    base = {k: v for k, v in os.environ.items() if not k.startswith("SEA_CHAOS")}
    sleep = [sys.executable, "-c", "import time; time.sleep(30)"]
    procs = {name: subprocess.Popen(sleep, env={**base, **extra})
             for name, extra in (("run", {"SEA_CHAOS_RUN": "chaos-aaaa", "ROS_DOMAIN_ID": "77"}),
                                 ("bench_on_domain", {"SEA_CHAOS_RUN": "chaos-bbbb",
                                                      "ROS_DOMAIN_ID": "77"}),
                                 ("foreign_on_domain", {"ROS_DOMAIN_ID": "77"}),
                                 ("other_domain", {"SEA_CHAOS_RUN": "chaos-cccc",
                                                   "ROS_DOMAIN_ID": "78"}))}
    try:
        time.sleep(0.2)
        found = set(processes.find_orphans("chaos-aaaa", 77))
        pids = {name: p.pid for name, p in procs.items()}
        assert pids["run"] in found and pids["bench_on_domain"] in found
        assert pids["foreign_on_domain"] not in found and pids["other_domain"] not in found
    finally:
        for p in procs.values():
            p.kill()
            p.wait()
