"""An application commanding one SEA through the controller's setpoint interface.

Two phases, each ``phase_s`` long, from the first state the application hears:

1. **sine**: a force setpoint, ``amplitude_nm`` sin(2 pi ``frequency_hz`` t), on
   ``controller/setpoint`` (sea_msgs/ActuatorSetpoint, MODE_FORCE);
2. **wall**: the same sine as the feed-forward, and a virtual wall at ``wall_rad`` of the
   link: while the link is past it, MODE_IMPEDANCE with ``wall_stiffness``
   [N m/rad] and ``wall_damping`` [N m s/rad] about the wall (the controller evaluates
   the spring-damper on every 1 kHz state); before it, MODE_FORCE.

Setpoints go out at ``rate_hz`` from this node's own timer, asynchronous to the 1 kHz
loop (docs/ros-host.md, section 5). Then it sends MODE_TRANSPARENT once, prints one
JSON line (the sine's RMS force error, the link's largest angle in each phase against
the wall) and exits.

Against the simulator, in one command (bring-up runs plant, DOB and controller with
``--reference-source setpoint`` in one process; this node joins them):

    scripts/run.sh python examples/wall_and_sine.py --simulate

Against a running stack (a controller with ``reference_source:=setpoint``), e.g. the
actuator under ``/knee``:

    scripts/run.sh python examples/wall_and_sine.py --ros-args -r __ns:=/knee -p wall_rad:=0.2
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from sea_control.processes import discovery_profile
from sea_msgs.msg import ActuatorSetpoint, ActuatorState

PARAMETERS = {                 # name: (default, unit)
    "rate_hz": (200.0, "Hz"),
    "phase_s": (4.0, "s"),
    "amplitude_nm": (2.0, "N m"),
    "frequency_hz": (0.25, "Hz"),
    "wall_rad": (0.15, "rad"),
    "wall_stiffness": (200.0, "N m/rad"),   # inside safety.setpoint_max_stiffness_share
    "wall_damping": (1.0, "N m s/rad"),     # and setpoint_max_damping_nm_s_per_rad
}


class WallAndSine(Node):
    def __init__(self):
        super().__init__("wall_and_sine")
        for name, (default, _) in PARAMETERS.items():
            setattr(self, name, float(self.declare_parameter(name, default).value))
        self._pub = self.create_publisher(ActuatorSetpoint, "controller/setpoint", 10)
        # the newest state only, as the controller reads it
        self.create_subscription(ActuatorState, "state", self._on_state,
                                 QoSProfile(depth=1,
                                            reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_timer(1.0 / self.rate_hz, self._tick)
        self.state: ActuatorState | None = None
        self.t0: float | None = None          # when the first state came [s, monotonic]
        self.errors: list[float] = []         # sine phase: setpoint - spring torque [N m]
        self.max_link_rad = {"sine": -math.inf, "wall": -math.inf}
        self.done = False

    def _on_state(self, msg: ActuatorState) -> None:
        self.state = msg
        if self.t0 is None:
            self.t0 = time.monotonic()
            self.get_logger().info("first state: sine phase")

    def _tick(self) -> None:
        if self.t0 is None or self.done:
            return
        t = time.monotonic() - self.t0
        s = self.state
        torque = self.amplitude_nm * math.sin(2.0 * math.pi * self.frequency_hz * t)
        msg = ActuatorSetpoint()
        msg.header.stamp = self.get_clock().now().to_msg()
        if t >= 2.0 * self.phase_s:
            msg.mode = ActuatorSetpoint.MODE_TRANSPARENT
            self._pub.publish(msg)
            self.done = True
            return
        phase = "sine" if t < self.phase_s else "wall"
        self.max_link_rad[phase] = max(self.max_link_rad[phase], s.link_angle)
        msg.spring_torque = torque
        if phase == "wall" and s.link_angle >= self.wall_rad:
            msg.mode = ActuatorSetpoint.MODE_IMPEDANCE
            msg.link_angle, msg.link_velocity = self.wall_rad, 0.0
            msg.stiffness, msg.damping = self.wall_stiffness, self.wall_damping
        else:
            msg.mode = ActuatorSetpoint.MODE_FORCE
            if phase == "sine" and t > 0.5:   # after the reference's first rise
                self.errors.append(torque - s.spring_torque)
        self._pub.publish(msg)

    def report(self) -> dict:
        rms = math.sqrt(sum(e * e for e in self.errors) / len(self.errors)) \
            if self.errors else math.nan
        return {"sine_rms_force_error_nm": rms, "wall_rad": self.wall_rad,
                "max_link_angle_rad": self.max_link_rad,
                "wall_penetration_rad": self.max_link_rad["wall"] - self.wall_rad}


def start_simulator(duration_s: float) -> subprocess.Popen:
    """Bring-up of plant, DOB and controller (one process) taking setpoints."""
    cmd = [sys.executable, "-m", "sea_sim.sim.bringup", "--reference-source", "setpoint",
           "--clock", "realtime", "--scenario", "check_1nm", "--mode", "mpc_dob",
           "--duration", f"{duration_s:g}", "--group", "plant,controller,dob"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    simulate = "--simulate" in argv
    if simulate:
        argv.remove("--simulate")
    # the stack's discovery profile (announcements every 0.1 s; docs/ros-host.md,
    # "Discovery"): this node is up before the nodes it talks to, which on Fast DDS's
    # defaults matched it only at its next announcement, seconds into their run
    discovery_profile()
    rclpy.init(args=argv)
    node = WallAndSine()
    sim = start_simulator(2.0 * node.phase_s + 1.0) if simulate else None
    try:
        deadline = time.monotonic() + 2.0 * node.phase_s + 60.0
        while rclpy.ok() and not node.done and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
            if sim is not None and sim.poll() is not None:
                break   # the simulator ended (or failed) first
        report = node.report()
        report["completed"] = node.done
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if sim is not None:
        out, _ = sim.communicate(timeout=60)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        report["simulator"] = json.loads(lines[-1]) if lines else {"ok": False}
    print(json.dumps(report), flush=True)
    return 0 if node.done and (sim is None or report["simulator"].get("ok")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
