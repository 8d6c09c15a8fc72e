"""The node runner: its teardown watchdog (a hang inside C code that holds the GIL,
what rclpy's teardown was seen to do, still ends the process) and its timing loop's
order (the answers to a tick run before the next one)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.processes import TEARDOWN_HUNG_RETURNCODE  # noqa: E402

HANGING_TEARDOWN = """
import ctypes
from sea_control.nodes import runner

class Node:
    def close(self):
        # libc sleep through PyDLL keeps the GIL, as the hung rclpy calls did
        ctypes.PyDLL(None).sleep(60)

class Executor:
    def shutdown(self):
        pass

runner.TEARDOWN_LIMIT_S = 1
runner._teardown([Node()], Executor())
"""


def test_a_teardown_hung_with_the_gil_held_is_ended_with_its_stacks():
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", HANGING_TEARDOWN], capture_output=True,
                          text=True, timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == TEARDOWN_HUNG_RETURNCODE, proc.stderr
    assert took < 20  # not the 60 s of the hang
    assert "Timeout" in proc.stderr and "in close" in proc.stderr, proc.stderr


def test_a_clean_teardown_leaves_no_alarm_behind():
    code = """
import time
from sea_control.nodes import runner
import rclpy
rclpy.init()
class Executor:
    def shutdown(self):
        pass
runner.TEARDOWN_LIMIT_S = 1
runner._teardown([], Executor())
time.sleep(3)  # past the limit and the alarm
print("still here")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "still here" in proc.stdout and "Timeout" not in proc.stderr


# -- the timing loop's order --------------------------------------------------------------
BEHIND_LOOP = """
import json, math, sys
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Int64
from sea_control.nodes.runner import run_nodes

TICKS = 300
QOS = QoSProfile(depth=1000)

class Ticker(Node):
    # a real-time tick that is always due: the process has fallen behind for good
    def __init__(self):
        super().__init__("ticker")
        self.pub = self.create_publisher(Int64, "probe_tick", QOS)
        self.create_subscription(Int64, "probe_answer", self.on_answer, QOS)
        self.k, self.answered, self.lags, self.finished = 0, -1, [], False

    def on_answer(self, msg):
        self.answered = max(self.answered, msg.data)

    def next_deadline(self):
        return -math.inf if not self.finished else math.inf

    def on_deadline(self):
        if self.finished:
            return
        if self.k > 0:
            self.lags.append(self.k - 1 - self.answered)  # 0: tick k-1 answered in time
        if self.k == TICKS:
            self.finished = True
            print(json.dumps(self.lags), flush=True)
            return
        self.pub.publish(Int64(data=self.k))
        self.k += 1

class Answerer(Node):
    def __init__(self):
        super().__init__("answerer")
        self.pub = self.create_publisher(Int64, "probe_answer", QOS)
        self.create_subscription(Int64, "probe_tick", lambda m: self.pub.publish(m), QOS)

sys.exit(run_nodes([Ticker, Answerer], ["--ros-args"], until=lambda nodes: nodes[0].finished))
"""


def test_a_tick_runs_only_after_the_answers_to_the_one_before_even_when_behind():
    """A process holding a tick and the nodes that answer it (composed, the robot
    layout) runs every message already there before the next tick: with one event
    per tick, as the loop once had it, a process that fell behind never caught up
    (the answers lagged more with every tick)."""
    proc = subprocess.run([sys.executable, "-c", BEHIND_LOOP], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="0",
                                               ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"))
    assert proc.returncode == 0, proc.stderr
    lags = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(lags) == 300
    assert max(lags) == 0, lags


MIDDLEWARE_ABOVE = """
import json, os, threading
from sea_control.processes import middleware_above_executor, set_realtime
assert middleware_above_executor() is None  # not real time: nothing changes
try:
    set_realtime(0, priority=10)
except PermissionError:
    print(json.dumps("not permitted"))
    raise SystemExit(0)
go = threading.Event()
t = threading.Thread(target=go.wait)
t.start()
above = middleware_above_executor()
prio = {"main": os.sched_getparam(0).sched_priority,
        "other": os.sched_getparam(t.native_id).sched_priority,
        "other_policy": os.sched_getscheduler(t.native_id) == os.SCHED_FIFO, "above": above}
go.set()
t.join()
print(json.dumps(prio))
"""


def test_a_real_time_process_puts_its_other_threads_above_its_executor():
    """At one SCHED_FIFO priority on one core a message from another process waited
    for the executor thread to block; the middleware's threads go one above it."""
    proc = subprocess.run([sys.executable, "-c", MIDDLEWARE_ABOVE], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    prio = json.loads(proc.stdout.strip().splitlines()[-1])
    if prio == "not permitted":
        pytest.skip("SCHED_FIFO not permitted here")
    assert prio == {"main": 10, "other": 11, "other_policy": True, "above": 11}


def test_a_process_whose_named_parent_is_gone_stops_at_once():
    """die_with_parent with a $SEA_PARENT_PID that is not the parent (it died before
    the child asked): SIGTERM at once; without the variable nothing happens."""
    code = ("import time; from sea_control.processes import die_with_parent; "
            "print(die_with_parent(), flush=True); time.sleep(10)")
    gone = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=30, env={**os.environ, "SEA_PARENT_PID": "1"})
    assert gone.returncode == -signal.SIGTERM, gone
    plain = {k: v for k, v in os.environ.items() if k != "SEA_PARENT_PID"}
    quick = ("from sea_control.processes import die_with_parent; "
             "print(die_with_parent())")
    kept = subprocess.run([sys.executable, "-c", quick], capture_output=True, text=True,
                          timeout=30, env=plain)
    assert kept.returncode == 0 and kept.stdout.strip() == "False", kept


def test_a_short_scheduler_slice_is_asked_for_by_the_environment():
    """$SEA_SCHED_SLICE_US: every thread of the process gets that slice (EEVDF, no
    privilege needed); a bad value is one line naming the variable."""
    code = ("import os; from sea_control.processes import slice_from_env; "
            "print(slice_from_env()); "
            "print(open('/proc/self/sched').read().split('se.slice')[1].split()[1])")
    env = {**os.environ, "SEA_SCHED_SLICE_US": "250"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=30, env=env)
    if out.returncode != 0 and "IndexError" in out.stderr:
        pytest.skip("this kernel shows no se.slice (no EEVDF custom slices)")
    why, slice_ns = out.stdout.split()
    if why != "None":
        pytest.skip(f"not granted here: {why}")
    assert int(slice_ns) == 250_000
    from sea_control.processes import slice_from_env
    assert "SEA_SCHED_SLICE_US '5'" in slice_from_env({"SEA_SCHED_SLICE_US": "5"})
    assert "microseconds" in slice_from_env({"SEA_SCHED_SLICE_US": "fast"})
    assert slice_from_env({}) is None


def test_real_time_scheduling_is_taken_from_the_environment():
    """$SEA_RT_PRIORITY / $SEA_RT_CPUS (``rt_environment``): every thread of the
    process gets that SCHED_FIFO priority and those CPUs when it asks
    (``realtime_from_env``, the runner's call once its nodes exist), not before; a
    bad value is one line naming the variable."""
    from sea_control.processes import realtime_from_env, rt_environment
    cpu = min(os.sched_getaffinity(0))
    code = ("import os, threading, time, json; "
            "from sea_control.processes import realtime_from_env; "
            "before = os.sched_getscheduler(0); "
            "t = threading.Thread(target=time.sleep, args=(1,)); t.start(); "
            "why = realtime_from_env(); "
            "print(json.dumps([before == os.SCHED_OTHER, why, "
            "os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority, "
            "os.sched_getparam(t.native_id).sched_priority, sorted(os.sched_getaffinity(0))]))")
    env = rt_environment(os.environ, 12, {cpu})
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=30, env=env)
    assert out.returncode == 0, out.stderr
    normal_before, why, fifo, prio, thread_prio, cpus = json.loads(out.stdout)
    assert normal_before
    if why is not None:
        assert "not set" in why and "SEA_RT_PRIORITY" in why
        pytest.skip(f"SCHED_FIFO not permitted here: {why}")
    assert fifo and prio == thread_prio == 12 and cpus == [cpu]
    assert "SEA_RT_PRIORITY '0'" in realtime_from_env({"SEA_RT_PRIORITY": "0"})
    assert "SEA_RT_CPUS 'one'" in realtime_from_env({"SEA_RT_CPUS": "one"})
    assert realtime_from_env({}) is None


BACKGROUND = """
import json, os, threading, time
from sea_control.processes import in_background, realtime_again, realtime_from_env
why = realtime_from_env()
t = threading.Thread(target=time.sleep, args=(2,))
t.start()
def seen():
    return [[os.sched_getscheduler(i) == os.SCHED_FIFO, os.sched_getparam(i).sched_priority,
             sorted(os.sched_getaffinity(i))] for i in (0, t.native_id)]
rt = seen()
changed = in_background()
background = seen()
again = realtime_again()
print(json.dumps([why, rt, changed, background, again, seen()]))
"""


def test_a_process_out_of_the_loop_for_a_while_leaves_its_real_time_scheduling_and_takes_it_back():
    """A real-time process standing by (a second controller): every thread at normal
    priority, off the CPU it asked for (the loop's), then back to what it asked for,
    its middleware threads one above its executor as the runner gives them. A
    process that asked for nothing is left as it is."""
    from sea_control.processes import in_background, rt_environment
    assert in_background({}) is False
    online = sorted(os.sched_getaffinity(0))
    if len(online) < 2:
        pytest.skip("one CPU: nothing to move off")
    cpu = online[-1]
    out = subprocess.run([sys.executable, "-c", BACKGROUND], capture_output=True, text=True,
                         timeout=30, env=rt_environment(os.environ, 12, {cpu}))
    assert out.returncode == 0, out.stderr
    why, rt, changed, background, again, restored = json.loads(out.stdout)
    if why is not None:
        pytest.skip(f"SCHED_FIFO not permitted here: {why}")
    assert rt == [[True, 12, [cpu]], [True, 12, [cpu]]]
    assert changed is True
    others = [c for c in online if c != cpu]
    assert background == [[False, 0, others], [False, 0, others]]
    assert again is None
    assert restored == [[True, 12, [cpu]], [True, 13, [cpu]]]


SCHEDULING_OF = """
import json, os, sys
from rclpy.node import Node
from sea_control.nodes.runner import run_nodes

class Probe(Node):
    realtime_once_driving = {once}
    def __init__(self):
        super().__init__("probe")
        self.done = False
        self.create_timer(0.05, self.look)
    def look(self):
        if not self.done:
            self.done = True
            print(json.dumps([os.sched_getscheduler(0) == os.SCHED_FIFO,
                              getattr(self, "scheduling_owned", None),
                              sorted(os.sched_getaffinity(0))]), flush=True)

sys.exit(run_nodes([Probe] * {count}, ["--ros-args"],
                   until=lambda nodes: all(n.done for n in nodes)))
"""


@pytest.mark.ros
def test_a_process_of_a_controller_alone_is_left_its_scheduling_until_it_drives(domain):
    """The runner gives a node process the real-time scheduling asked for once its
    nodes exist, except a process whose one node takes it once it drives
    (``realtime_once_driving``, the controller): that one stays at normal priority,
    off the CPUs asked for, and its node owns the switch (``scheduling_owned``); two
    such nodes in one process do not (one could stand by while the other drives)."""
    from sea_control.processes import rt_environment
    online = sorted(os.sched_getaffinity(0))
    cpu = online[-1]
    env = rt_environment({**os.environ, "ROS_DOMAIN_ID": str(domain),
                          "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, 12, {cpu})
    seen = {}
    for once, count in ((False, 1), (True, 1), (True, 2)):
        code = SCHEDULING_OF.format(once=once, count=count)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, env=env)
        assert out.returncode == 0, out.stderr
        if "not set" in out.stderr:
            pytest.skip(f"SCHED_FIFO not permitted here: {out.stderr.strip()}")
        seen[once, count] = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen[False, 1] == [True, None, [cpu]]
    assert seen[True, 1][:2] == [False, True]
    if len(online) > 1:
        assert cpu not in seen[True, 1][2]
    assert seen[True, 2] == [True, None, [cpu]]   # two: the runner's, as any process


def test_a_node_started_by_its_console_script_runs_blas_on_one_thread_unless_told():
    """entry (every console script) sets OPENBLAS_NUM_THREADS=1 before numpy loads,
    keeping a value the user exported."""
    code = "import os, sea_control.nodes.entry; print(os.environ['OPENBLAS_NUM_THREADS'])"
    plain = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for env, want in ((plain, "1"), ({**plain, "OPENBLAS_NUM_THREADS": "2"}, "2")):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=30, env=env)
        assert out.stdout.strip() == want, out


PROFILE_PROBE = """
import os, sys
from rclpy.node import Node
from sea_control.nodes.runner import run_nodes

class Probe(Node):
    def __init__(self):
        super().__init__("profile_probe")
        print(os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "-"), flush=True)
        self.done = True

sys.exit(run_nodes([Probe], ["--ros-args"], until=lambda nodes: nodes[0].done))
"""


def test_a_node_process_takes_the_discovery_profile_unless_given_one(tmp_path):
    """runner makes config/fastdds_discovery.xml the process's Fast DDS default
    profile before rclpy.init; a profile the user exported is kept."""
    from sea_control.params import config_dir
    from sea_control.processes import DDS_PROFILE_ENV
    plain = {k: v for k, v in os.environ.items() if k != DDS_PROFILE_ENV}
    own = tmp_path / "mine.xml"
    own.write_text((config_dir() / "fastdds_discovery.xml").read_text())
    for env, want in ((plain, str(config_dir() / "fastdds_discovery.xml")),
                      ({**plain, DDS_PROFILE_ENV: str(own)}, str(own))):
        out = subprocess.run([sys.executable, "-c", PROFILE_PROBE], capture_output=True,
                             text=True, timeout=60, env=env)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip().splitlines()[-1] == want, out


DEAD_READER = """
import os, sys, rclpy
from sea_control.processes import discovery_profile
from sea_control.topics import control_qos
from sea_msgs.msg import ActuatorState
discovery_profile()
rclpy.init(args=["--ros-args"])
node = rclpy.create_node("dead_reader")
node.create_subscription(ActuatorState, "state", lambda m: None, control_qos())
print("ready", flush=True)
rclpy.spin(node)
"""


def test_a_sigkilled_participant_is_dropped_within_the_shipped_profiles_lease(domain):
    """Under config/fastdds_discovery.xml a writer drops the reader of a SIGKILLed
    process within about the lease (1.5 s; Fast DDS's default is 20 s): while a dead
    shared-memory reader stays matched, every publish of a 1 kHz writer costs several
    times as much once the buffers it holds have filled the writer's segment."""
    import rclpy
    from sea_control.processes import DDS_PROFILE_ENV, discovery_profile
    from sea_control.topics import control_qos
    from sea_msgs.msg import ActuatorState
    env = {k: v for k, v in os.environ.items() if k != DDS_PROFILE_ENV}
    env["ROS_DOMAIN_ID"] = str(domain)
    reader = subprocess.Popen([sys.executable, "-c", DEAD_READER], stdout=subprocess.PIPE,
                              text=True, env=env)
    saved = os.environ.pop(DDS_PROFILE_ENV, None)
    try:
        assert reader.stdout.readline().strip() == "ready"
        discovery_profile()
        rclpy.init(args=["--ros-args"], domain_id=domain)
        node = rclpy.create_node("live_writer")
        pub = node.create_publisher(ActuatorState, "state", control_qos())
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the reader never matched"
            pub.publish(ActuatorState())
            time.sleep(0.01)
        reader.send_signal(signal.SIGKILL)
        reader.wait(timeout=10)
        killed = time.monotonic()
        while pub.get_subscription_count() > 0 and time.monotonic() - killed < 8.0:
            pub.publish(ActuatorState())
            time.sleep(0.001)
        dropped_after_s = time.monotonic() - killed
        # the lease counts from the last announcement (every 0.1 s) and is checked by
        # a timer: a second beyond it is slack, far below the default's 20 s
        assert dropped_after_s < 3.0, dropped_after_s
    finally:
        if reader.poll() is None:
            reader.kill()
        reader.wait(timeout=10)
        reader.stdout.close()
        rclpy.try_shutdown()
        if saved is None:
            os.environ.pop(DDS_PROFILE_ENV, None)
        else:
            os.environ[DDS_PROFILE_ENV] = saved


REAL_TIME_SLEEPER = """
import threading, time
from sea_control.processes import set_realtime
try:
    set_realtime(0, priority=10)
except PermissionError:
    print("not permitted", flush=True)
    raise SystemExit(0)
threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
print("ready", flush=True)
time.sleep(60)
"""


def test_a_killed_process_that_does_not_end_is_taken_out_of_real_time(monkeypatch):
    """A SIGKILLed process whose threads cannot run to exit (a real-time thread of it
    spinning on their core) would be waited for forever: after KILLED_WAIT_S every
    thread of it still there is put at SCHED_OTHER, then it is waited for."""
    from sea_control import processes
    child = subprocess.Popen([sys.executable, "-c", REAL_TIME_SLEEPER],
                             stdout=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline().strip()
        if line == "not permitted":
            pytest.skip("SCHED_FIFO not permitted here")
        assert line == "ready"
        tids = processes._threads(child.pid)
        assert len(tids) >= 2 and all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids)
        seen = {}

        class Stuck:   # the killed process as the wait sees it: not gone in time
            pid, calls = child.pid, 0

            def wait(self, timeout=None):
                self.calls += 1
                if self.calls == 1:
                    assert timeout == processes.KILLED_WAIT_S
                    raise subprocess.TimeoutExpired("child", timeout)
                seen.update({t: os.sched_getscheduler(t) for t in processes._threads(child.pid)})
                return 0

        processes._killed_wait(Stuck())
        assert seen and set(seen.values()) == {os.SCHED_OTHER}, seen
    finally:
        child.kill()
        child.wait()
        child.stdout.close()


FROZEN_PROBE = """
import gc, json, sys
from rclpy.node import Node
from sea_control.nodes.runner import run_nodes

class Probe(Node):
    def __init__(self):
        super().__init__("heap_probe")
        self.done = False
        self.create_timer(0.05, self.look)
    def look(self):
        if not self.done:
            self.done = True
            print(json.dumps([gc.get_freeze_count(), len(gc.get_objects())]), flush=True)

sys.exit(run_nodes([Probe], ["--ros-args"], until=lambda nodes: nodes[0].done))
"""


@pytest.mark.ros
def test_a_node_process_starts_its_loop_with_the_start_up_heap_frozen(domain):
    """Once its nodes exist, the runner freezes what the collector tracks
    (sea_control.heap.settle): a collection in the loop walks only what the run
    allocated since, not the tens of thousands of objects rclpy, numpy and the node
    left from start-up."""
    out = subprocess.run([sys.executable, "-c", FROZEN_PROBE], capture_output=True,
                         text=True, timeout=60,
                         env=dict(os.environ, ROS_DOMAIN_ID=str(domain),
                                  ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"))
    assert out.returncode == 0, out.stderr
    frozen, tracked = json.loads(out.stdout.strip().splitlines()[-1])
    assert frozen > 20000, frozen        # rclpy and numpy alone leave more than this
    assert tracked < frozen / 10, (tracked, frozen)
