"""Two actuators in one robot process (``ros2 run sea_control group``, each actuator's
nodes as robot.launch.py ``layout:=robot`` plans them): for each of ``knee`` and ``hip`` a CAN driver, reference, DOB and
controller under its namespace, one process, against the simulated module serving
node ids 1 and 2 over udp_multicast in another process. Each actuator arms its own
module, tracks its own reference, and a SIGINT stops the group cleanly. A few
seconds of real time; conditions awaited with generous deadlines, no timing
assertions.
"""
import os
import signal
import subprocess
import time

import pytest
from shared_fixtures import installed_script

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402

from sea_control.nodes.robot_layout import group_arguments, node_parameters  # noqa: E402
from sea_control.params import config_dir  # noqa: E402
from sea_control.topics import STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState  # noqa: E402

ACTUATORS = {"knee": 1, "hip": 2}    # namespace: CAN node id


@pytest.fixture(scope="module")
def ros(new_domain_id):
    domain = new_domain_id()
    rclpy.init(domain_id=domain)
    yield domain
    rclpy.try_shutdown()


class Listener(Node):
    """The states of every actuator of the robot process."""

    def __init__(self, root):
        super().__init__(f"robot_listener_{os.getpid()}")
        self.states = {ns: [] for ns in ACTUATORS}
        for ns in ACTUATORS:
            self.create_subscription(ActuatorState, f"{root}/{ns}/{STATE}",
                                     self.states[ns].append, control_qos())


def group_command(root: str, channel: str, port: int, mode: str) -> list[str]:
    """The robot process for ACTUATORS: each actuator's nodes with the parameters
    robot.launch.py ``layout:=robot`` gives them (``robot_layout.node_parameters``),
    under its namespace, in one group."""
    nodes = {}
    for ns, node_id in ACTUATORS.items():
        values = {"node_id": str(node_id), "mode": mode, "clock_mode": "realtime",
                  "reference_source": "scenario", "autostart": "true",
                  "scenario": str(config_dir() / "scenarios" / "check_1nm.yaml")}
        nodes |= {f"{ns}/{n}": p for n, p in node_parameters(values).items()}
    cmd = [installed_script("sea_control", "group")] + group_arguments(nodes)
    return cmd + ["--ros-args",
                  "--params-file", str(config_dir() / "sea.yaml"),
                  "--params-file", str(config_dir() / "can.yaml"),
                  "-p", "can.interface:=udp_multicast", "-p", f"can.channel:={channel}",
                  "-p", f"can.udp_port:={port}", "-r", f"__ns:={root}",
                  # eight nodes and two buses' listeners beside the test suite: the
                  # starvation stop would latch on a loaded host (tested elsewhere)
                  "-p", "safety.stop_watchdog_trips:=0"]


def test_two_actuators_run_in_one_robot_process(ros, cfg):
    channel, port = "239.74.163.7", 44800 + os.getpid() % 500
    try:
        probe = can.Bus(interface="udp_multicast", channel=channel, port=port,
                        ignore_config=True)
        probe.shutdown()
    except (can.CanError, OSError) as err:
        pytest.skip(f"udp_multicast unusable here: {err}")
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros))
    root = f"/robot_{os.getpid()}"
    module = subprocess.Popen(
        [installed_script("sea_sim", "can_module"), "--interface", "udp_multicast",
         "--channel", channel, "--port", str(port), "--node-id", "1,2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    group = subprocess.Popen(group_command(root, channel, port, "ff_pid_dob"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env)
    listener = Listener(root)

    def tracking(ns):
        # armed and tracking the check's reference: torque applied, the spring loaded
        s = listener.states[ns][-300:]
        return len(s) == 300 and all(m.valid for m in s) and \
            max(abs(m.spring_torque) for m in s) > 0.2
    try:
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline and not all(tracking(ns) for ns in ACTUATORS):
            assert group.poll() is None, group.communicate()[1][-3000:]
            assert module.poll() is None, module.communicate()[1][-3000:]
            rclpy.spin_once(listener, timeout_sec=0.05)
        assert all(tracking(ns) for ns in ACTUATORS), {
            ns: [(m.seq, m.valid, m.status, round(m.spring_torque, 3)) for m in s[-3:]]
            for ns, s in listener.states.items()}
    finally:
        listener.destroy_node()
        for proc in (group, module):
            proc.send_signal(signal.SIGINT)
        (_, group_err), (module_out, _) = [p.communicate(timeout=20) for p in (group, module)]
    assert group.returncode == 0 and "Traceback" not in group_err, group_err[-3000:]
    # each actuator its own module (node id) and its own run
    runs = {ns: {m.run_id for m in s[-300:]} for ns, s in listener.states.items()}
    assert all(len(r) == 1 for r in runs.values()) and runs["knee"] != runs["hip"], runs
    assert module.returncode == 0 and '"commands"' in module_out
