"""The node graph as real processes (Fast DDS, a private ROS_DOMAIN_ID per test)."""
import dataclasses
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.params import config_dir  # noqa: E402
from sea_control.processes import stop_processes  # noqa: E402
from sea_sim.sim.bringup import node_command, ros_args  # noqa: E402
from sea_sim.sim.inprocess import simulate  # noqa: E402

def bringup(domain, tmp_path, *extra, timing_faults_ok=False):
    """Run bringup; a non-zero exit fails the test with its whole story, except,
    with ``timing_faults_ok``, a real-time run that only reports timing faults
    (watchdog trips, timing lost, the starvation stop): on a busy host those are
    the safety layer doing its job, and the test checks what it is about."""
    result = tmp_path / "result.npz"
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--domain-id", str(domain),
           "--result", str(result), "--timeout", "90", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    timing = ("command watchdog", "timing lost", "starved")
    if timing_faults_ok and proc.returncode == 1 and summary.get("faults") and \
            all(f.startswith(timing) for f in summary["faults"]) and \
            summary.get("failure", "").startswith("safety fault"):
        return 0, summary, result
    if proc.returncode != 0:  # the whole story, not pytest's shortened repr
        pytest.fail(f"bringup exited {proc.returncode}: {json.dumps(summary)}\n"
                    f"--- its stderr (tail) ---\n{proc.stderr[-6000:]}")
    return proc.returncode, summary, result


# FF+PID+DOB on scenario 1: a reference that starts at +10 N m, where the node's
# start from a zero-torque hold once left FF+PID 12x worse than in-process
@pytest.mark.parametrize("mode, name", [("mpc", "4"), ("mpc_dob", "4"), ("ff_pid_dob", "1")])
def test_lockstep_through_separate_nodes_equals_inprocess(cfg, scenario, domain, tmp_path, mode,
                                                          name):
    rc, summary, result = bringup(domain, tmp_path, "--scenario", name, "--mode", mode,
                                  "--clock", "lockstep", "--duration", "0.6")
    assert rc == 0, summary
    ref = simulate(cfg, dataclasses.replace(scenario(name), duration_s=0.6), mode)
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)
        np.testing.assert_allclose(run["motor_torque"], ref.motor_torque, rtol=0, atol=1e-12)
    assert abs(summary["rms_nm"] - ref.rms_error) < 1e-6
    assert summary["fresh_ratio"] == 1.0


def test_lockstep_with_the_plant_publishing_the_reference_equals_inprocess(
        cfg, scenario, domain, tmp_path):
    rc, summary, result = bringup(domain, tmp_path, "--scenario", "1", "--mode", "mpc_dob",
                                  "--clock", "lockstep", "--duration", "0.6",
                                  "--reference-from-plant")
    assert rc == 0, summary
    ref = simulate(cfg, dataclasses.replace(scenario("1"), duration_s=0.6), "mpc_dob")
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)


def test_lockstep_composed_equals_inprocess(cfg, scenario, domain, tmp_path):
    rc, summary, result = bringup(domain, tmp_path, "--scenario", "2", "--mode", "mpc_dob",
                                  "--clock", "lockstep", "--duration", "0.6", "--composed")
    assert rc == 0, summary
    ref = simulate(cfg, dataclasses.replace(scenario("2"), duration_s=0.6), "mpc_dob")
    assert abs(summary["rms_nm"] - ref.rms_error) < 1e-6
    with np.load(result) as run:
        np.testing.assert_allclose(run["spring_torque"], ref.spring_torque, rtol=0, atol=1e-12)


def test_realtime_run_completes_and_accounts_for_every_period(domain, tmp_path):
    rc, summary, result = bringup(domain, tmp_path, "--scenario", "3", "--mode", "ff_pid_dob",
                                  "--clock", "realtime", "--duration", "1.0",
                                  timing_faults_ok=True)
    assert rc == 0, summary
    assert summary["samples"] == 1000
    with np.load(result) as run:
        assert np.all(np.isfinite(run["motor_torque"]))
        assert run["fresh"].mean() == pytest.approx(summary["fresh_ratio"])
        assert run["received"].sum() > 0  # the controller did answer
    assert math.isfinite(summary["arming_s"])


def test_realtime_clock_waits_for_the_whole_loop(domain, tmp_path):
    """The reference node comes 1 s late: the plant's clock must not start (it
    would run at zero torque, for want of a reference) until a valid command
    answers state 0; then the run is a normal one."""
    result = tmp_path / "r.npz"
    g = Graph(domain, {
        # it counts dob and controller only, so arming begins without a reference
        "plant": {"clock_mode": "realtime", "scenario": "1", "duration_s": 1.0,
                  "result_path": str(result), "expected_subscribers": 2},
        "dob": {"clock_mode": "realtime"},
        "controller": {"clock_mode": "realtime", "mode": "mpc_dob"}})
    try:
        deadline = time.monotonic() + 60
        while "samples, realtime" not in _peek(g.procs["plant"]):  # arming begins
            assert time.monotonic() < deadline, "plant never started"
        time.sleep(1.0)
        late = Graph(domain, {"reference": {"scenario": "1"}})
        try:
            g.procs["plant"].wait(timeout=60)
        finally:
            late.stop()
    finally:
        g.stop()
    with np.load(result) as run:
        summary = json.loads(str(run["summary"]))
        torque = run["motor_torque"]
    assert summary["arming_s"] > 1.0, summary  # it did wait for the reference
    # and then the controller drove it: without arming the whole 1 s run is at zero
    # torque (every answer "no reference"). How well it tracks depends on the
    # host's timing, which is the benches' business, not this test's.
    assert np.count_nonzero(torque) > 10, summary


def test_bad_arguments_are_refused():
    proc = subprocess.run([sys.executable, "-m", "sea_sim.sim.bringup", "--mode", "lqr"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "valid modes" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "sea_sim.sim.bringup", "--scenario", "9.9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "no scenario" in proc.stderr


class Graph:
    """Node processes started by hand, so a test can poke and kill them."""

    def __init__(self, domain, params):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
        self.procs = {}
        for name, p in params.items():
            cmd = node_command(name) + ros_args(p, config_dir() / "sea.yaml")
            self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE,
                                                stderr=subprocess.STDOUT, text=True,
                                                start_new_session=True)

    def stop(self):
        stop_processes(self.procs.values())
        for p in self.procs.values():
            if p.stdout is not None:
                p.stdout.close()


def test_controller_killed_plant_goes_to_zero_torque(domain, tmp_path):
    result = tmp_path / "r.npz"
    # 50 ms, not the 5 ms default: on a loaded 2-core VM a real-time controller can
    # lag several periods, and the test needs it driving the plant before the kill
    timeout_s = 0.05
    # 3 s: killed 1.5 s after the start, the plant runs on for ~1.5 s (1500 periods)
    # without commands, far more than the 100 the assertions need after the last
    # command plus the timeout; what is checked (zero torque from the timeout on,
    # every later period counted stale) holds for any length past that
    g = Graph(domain, {
        "plant": {"clock_mode": "realtime", "scenario": "5.1", "duration_s": 3.0,
                  "result_path": str(result), "safety.command_timeout_s": timeout_s},
        "reference": {"scenario": "5.1"},
        "dob": {"clock_mode": "realtime"},
        "controller": {"clock_mode": "realtime", "mode": "ff_pid_dob"}})
    try:
        deadline = time.monotonic() + 60
        while "realtime run started" not in _peek(g.procs["plant"]):
            assert time.monotonic() < deadline, "plant never started"
        time.sleep(1.5)
        g.procs["controller"].kill()
        g.procs["plant"].wait(timeout=60)
    finally:
        g.stop()
    with np.load(result) as run:
        received = np.flatnonzero(run["received"])
        torque = run["motor_torque"]
        summary = json.loads(str(run["summary"]))
    assert received.size > 100, "the controller never drove the plant"
    last = received[-1]
    assert last < len(torque) - 100, "the kill did not stop the commands"
    assert np.any(torque[:last] != 0.0)
    # the timeout after the last command, plus the period that notices it
    settle = last + int(math.ceil(timeout_s / 1e-3)) + 2
    assert np.all(torque[settle:] == 0.0)
    assert summary["stale_command_periods"] >= len(torque) - settle


def _peek(proc):
    """One line of a node's output (blocks until there is one)."""
    line = proc.stdout.readline()
    if not line and proc.poll() is not None:
        raise AssertionError(f"node exited with {proc.returncode}")
    return line


def test_mode_switch_at_run_time_and_refused_parameters(domain, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from sea_control.topics import COMMAND, control_qos
    from sea_msgs.msg import MotorTorqueCommand

    g = Graph(domain, {
        "plant": {"clock_mode": "lockstep", "scenario": "3", "duration_s": 60.0,
                  "expected_subscribers": 3},
        "reference": {"scenario": "3"}, "dob": {"clock_mode": "lockstep"},
        "controller": {"clock_mode": "lockstep", "mode": "mpc_dob"}})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("test_probe", context=ctx)
        modes = []
        node.create_subscription(MotorTorqueCommand, COMMAND,
                                 lambda m: modes.append((m.seq, m.mode, m.motor_torque)),
                                 control_qos())
        diagnostics = {}
        node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: diagnostics.update({st.hardware_id: {kv.key: kv.value for kv in st.values}
                                          for st in m.status}), 10)
        bad_command = node.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        client = node.create_client(SetParameters, "/controller/set_parameters")
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)

        def spin_until(pred, timeout=60.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
                if pred():
                    return True
            return False

        def set_param(name, value):
            req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
            fut = client.call_async(req)
            assert spin_until(fut.done, 30), f"no answer setting {name}"
            return fut.result().results[0]

        assert spin_until(lambda: len(modes) > 200), "no commands from the controller"
        assert modes[-1][1] == "mpc_dob"
        assert client.wait_for_service(timeout_sec=10)
        res = set_param("mode", "ff_pid_dob")
        assert res.successful, res.reason
        n = len(modes)
        assert spin_until(lambda: len(modes) > n + 200)
        assert modes[-1][1] == "ff_pid_dob"
        switch = next(i for i in range(n - 5, len(modes)) if modes[i][1] == "ff_pid_dob")
        assert all(m == "mpc_dob" for _, m, _ in modes[:switch])

        res = set_param("mode", "bogus")
        assert not res.successful and "valid modes" in res.reason
        res = set_param("mpc.output_weight", -1.0)
        assert not res.successful and "output_weight" in res.reason
        res = set_param("mpc.prediction_horizon", 40)
        assert not res.successful  # read-only: structure needs a restart
        n = len(modes)
        assert spin_until(lambda: len(modes) > n + 200), "the controller stopped"
        assert modes[-1][1] == "ff_pid_dob"
        assert all(math.isfinite(t) for _, _, t in modes)
        assert g.procs["controller"].poll() is None

        # every node reports at 1 Hz; a NaN command is refused and counted by the plant.
        # Sent once the plant is matched, and again each second until it is counted: the
        # writer can see the reader before the reader has matched the writer (one CI run
        # lost the single message), and a report lags its count by up to a second of sim
        # time (~2 s of wall time here). Never more counted than sent.
        assert spin_until(lambda: bad_command.get_subscription_count() >= 1, 30)
        sent_at = []  # wall times of the NaN commands sent

        def nan_counted():
            rejected = int(diagnostics.get("plant", {}).get("nonfinite_commands_total", "0"))
            if rejected == 0 and (not sent_at or time.monotonic() > sent_at[-1] + 1.0):
                bad_command.publish(MotorTorqueCommand(seq=modes[-1][0] + 1,
                                                       motor_torque=math.nan))
                sent_at.append(time.monotonic())
            return rejected >= 1
        assert spin_until(nan_counted, 30), diagnostics.get("plant")
        assert 1 <= int(diagnostics["plant"]["nonfinite_commands_total"]) <= len(sent_at)
        # (at 1 Hz of sim time the controller's last report may still predate the switch)
        assert spin_until(lambda: {"plant", "controller", "dob", "reference"} <= diagnostics.keys()
                          and diagnostics["controller"].get("mode") == "ff_pid_dob", 30), \
            {k: diagnostics.get(k) for k in ("plant", "controller")}
        # a report whose window held no state (lockstep: the plant waiting on a period)
        # says 0 Hz; the controller runs if a later one counts states
        assert spin_until(lambda: float(diagnostics["controller"]["rate_hz"]) > 0, 30), \
            diagnostics["controller"]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        g.stop()


def test_ros2_run_reaches_the_installed_executable_and_refuses_a_bad_mode():
    """`ros2 run sea_control controller` (the stand-in here, the CLI on a ROS host)
    runs the installed console script; a bad start-up mode is fatal with a reason."""
    proc = subprocess.run(["ros2", "run", "sea_control", "controller", "--ros-args",
                           "-p", "mode:=lqr"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2  # a configuration error
    assert "unknown mode 'lqr'; valid modes: mpc, mpc_dob, ff_pid_dob" in proc.stderr
