"""CAN driver node: a real SEA module (or the simulated one) behind the actuator topics.

A thin rclpy adapter around ``sea_control.can.driver.CanDriver``, a drop-in
for the plant node in real time: it publishes sea_msgs/ActuatorState on
``state`` (seq k, run_id, applied_motor_torque, answered_command_seq), takes
sea_msgs/MotorTorqueCommand on ``command``, and follows the same safety rules,
from the same code (sea_control.safety via the driver core) and the same values
(the ``safety`` section of sea.yaml): commands of another run id are dropped,
the controller that armed the run is followed and any other writer reported at
ERROR (as is more than one publisher on ``command``), zero torque and
STATUS_STALE_COMMAND from ``safety.command_timeout_s`` + one period without a
valid command, a spring torque outside the envelope latches zero torque.
Beyond the plant node: latched faults (limits, module faults) with the
``~/reset_fault`` service (std_srvs/Trigger), bus faults in the 1 Hz
diagnostics.

A lifecycle node (sea_control.nodes.lifecycle.ManagedNode):

* unconfigured: parameters declared, no bus;
* configure: parameters validated (the CAN ones with the safety ones), bus opened;
  a CiA 402 drive brought up and left SWITCHED ON in PRE-OPERATIONAL, no host
  heartbeat yet (its consumer starts at activate);
* activate: a new run (new run_id, the states carry it), armed by the first
  valid command answering its state 0, torque enabled from then on (CiA 402: NMT
  start and the host heartbeat first);
* deactivate: the driver's stop (``stop_run``): the module or drive disabled at
  zero torque at once (DBC: zero-torque frames with Enable = 0; CiA 402: quick
  stop, then NMT pre-operational), disarmed, the exchange stops (no states
  published while inactive; a CiA 402 host keeps its heartbeat once a run
  started it: ``CanDriver.housekeeping``);
* cleanup / shutdown / a stop signal (``close``, from sea_control.nodes.runner) /
  any failed transition (on_error): the driver's ``shutdown``: the same stop
  (unless deactivate already made it), then the bus closed.

``autostart`` (default true) runs configure + activate at start, so
``ros2 run sea_control can_driver`` drives the module at once.

The 1 kHz exchange runs on absolute deadlines in the executor loop itself
(``next_deadline``/``on_deadline``, called by sea_control.nodes.runner, as for
the plant node): send the command frame, wait up to ``can.response_timeout_s``
for the answer, publish it. One thread for timing and callbacks, so nothing
waits for the GIL. After an overrun of more than a period the schedule
restarts instead of sending a burst of frames: the module lives in real time.

    can_driver --ros-args --params-file config/sea.yaml --params-file config/can.yaml
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from std_srvs.srv import Trigger

from sea_control.can.bus import open_bus, socketcan_bitrate
from sea_control.can.codec import SeaCodec
from sea_control.can.cia402 import Cia402Driver, Cia402Error
from sea_control.can.cia402_config import Cia402Params, load_cia402_config
from sea_control.can.config import CanParams, dbc_path, load_can_config
from sea_control.can.driver import DRIVER_LOG, CanDriver, StateRecord, check_driver_params
from sea_control.loop_stats import LoopStats
from sea_control.nodes import intra
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import LEVEL_WATCH_PERIOD_S
from sea_control.nodes.joint_state import JointStateOutput
from sea_control.nodes.lifecycle import ManagedNode, TransitionFailed
from sea_control.node_params import CanDriverNodeParams
from sea_control.nodes.ros_params import StackParameters, check_change, declare_params
from sea_control.nodes.runner import run_node
from sea_control.nodes.said_after import SaidAfter
from sea_control.nodes.timers import steady_timer
from sea_control.params import StackConfig, field_specs
from sea_control.safety import Level, is_valid_answer
from sea_control.topics import COMMAND, DIAGNOSTICS, STATE, control_qos, control_writer_qos
from sea_msgs.msg import ActuatorState, MotorTorqueCommand

__all__ = ["CanDriverNode", "main", "record_to_msg"]

_PREFIX = "can."
_CIA402_NAMES = tuple(f"cia402.{k}" for k in field_specs(Cia402Params))
# parameters that moved to the stack's safety section: a params file still setting
# them would otherwise be ignored without a word (undeclared)
_MOVED = {"can.command_timeout_s": "safety.command_timeout_s"}
# the plant node's rule: these answers carry zero torque and neither arm nor feed


def record_to_msg(record: StateRecord, frame_id: str, msg: ActuatorState | None = None
                  ) -> ActuatorState:
    """The ActuatorState of ``record``, stamped with the status frame's bus time."""
    msg = msg if msg is not None else ActuatorState()
    stamp = record.rx_timestamp if record.rx_timestamp > 0 else time.time()
    msg.header.stamp.sec = int(stamp)
    msg.header.stamp.nanosec = min(int(round((stamp - int(stamp)) * 1e9)), 999_999_999)
    msg.header.frame_id = frame_id
    msg.seq = record.seq
    msg.deflection = record.deflection
    msg.spring_torque = record.spring_torque
    msg.motor_angle = record.motor_angle
    msg.motor_velocity = record.motor_velocity
    msg.link_angle = record.link_angle
    msg.link_velocity = record.link_velocity
    msg.applied_motor_torque = record.applied_motor_torque
    msg.answered_command_seq = record.answered_command_seq
    msg.run_id = record.run_id
    msg.valid = record.valid
    msg.status = record.status
    msg.controller_id = record.controller_id
    return msg


class _RosLogHandler(logging.Handler):
    """The driver core logs with ``logging``; in the node that goes to the ROS log.
    While ``later`` (a SaidAfter) is set, the lines are held there: an exchange's
    lines are said once its states are out."""

    def __init__(self, logger):
        super().__init__()
        self._logger = logger
        self.later: SaidAfter | None = None

    def emit(self, record: logging.LogRecord) -> None:
        text = self.format(record)
        out = self.later if self.later is not None else self._logger
        if record.levelno >= logging.ERROR:
            out.error(text)
        elif record.levelno >= logging.WARNING:
            out.warn(text)
        else:
            out.info(text)


def driver_log(node) -> logging.Logger:
    """The driver core's logger for ``node``: a child of DRIVER_LOG of its own per
    node (its fully qualified name), forwarded to the node's ROS logger, so that each
    driver of a process (several actuators in one) logs under its own node's name."""
    log = logging.getLogger(f"{DRIVER_LOG}.{node.get_fully_qualified_name().strip('/')}"
                            .replace("/", "."))
    log.handlers = [h for h in log.handlers if not isinstance(h, _RosLogHandler)]
    log.addHandler(_RosLogHandler(node.get_logger()))
    log.setLevel(logging.INFO)
    log.propagate = False
    return log


class _DownBus(can.BusABC):
    """Stands in for a bus that could not be opened: every call fails, so the
    driver's error path (back-off, reopen) brings the real one up later."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        raise can.CanOperationError(f"bus not open: {self.reason}")

    def _recv_internal(self, timeout):
        raise can.CanOperationError(f"bus not open: {self.reason}")


class CanDriverNode(ManagedNode):
    node_name = "can_driver"   # what sea_control.nodes.runner calls it in errors

    def __init__(self, **kwargs):
        super().__init__("can_driver", **kwargs)
        self._stack = StackParameters(self, sections=("plant", "safety"),
                                      on_change=self._on_stack_change,
                                      node_parameters=_CIA402_NAMES)
        self.dt = self._stack.config.sample_time_s
        local = declare_params(self, CanDriverNodeParams)
        self.frame_id, self.expected_subscribers = local.frame_id, local.expected_subscribers
        self._driver_log = driver_log(self)
        # an exchange's log lines, said once its states are out (nodes/said_after)
        self._later = SaidAfter(self)
        self._log_handler = next(h for h in self._driver_log.handlers
                                 if isinstance(h, _RosLogHandler))
        # can.* from config/can.yaml's values, checked across fields at configure
        self.params = declare_params(self, CanParams, _PREFIX, defaults=load_can_config())
        # cia402.* (config/cia402.yaml): read when can.protocol is cia402
        self.cia402 = declare_params(self, Cia402Params, "cia402.",
                                     defaults=load_cia402_config())
        self.driver: CanDriver | None = None
        self.add_on_set_parameters_callback(self._on_set)

        qos = control_qos()
        self._state_pub = self.create_publisher(ActuatorState, STATE, control_writer_qos())
        command_sub = self.create_subscription(MotorTorqueCommand, COMMAND, self._on_command,
                                               qos)
        # commands are needed while active (a run is open)
        self._inputs = watch_inputs(self, [command_sub], started=False)
        self._command_topic = command_sub.topic_name
        self.joint_states = JointStateOutput(self, self.dt, self.frame_id)
        self.create_service(Trigger, "~/reset_fault", self._on_reset)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        steady_timer(self, 1.0, self._publish_diagnostics)
        # a rise of the guard's level (a watchdog trip, another writer) is said within
        # LEVEL_WATCH_PERIOD_S, not up to a report later, as DiagnosticsPublisher does
        steady_timer(self, LEVEL_WATCH_PERIOD_S, self._watch_level)
        self._published_level = int(Level.OK)
        self._faults_published = 0   # the guard's faults_latched count last reported
        self.loop_stats = LoopStats()
        self.overruns = 0
        self._deadline: float | None = None   # monotonic time of the next exchange
        self._idle_due = -math.inf   # monotonic time of the driver's next housekeeping
        self._closed = False
        p = self.params
        announce(self, "realtime", [command_sub], [
            x for x in (self._state_pub, self.joint_states.publisher) if x is not None],
            **{"can.node_id": p.node_id, "can.interface": p.interface,
               "can.channel": p.channel, "sample_time_s": self.dt,
               "joint_state_rate_hz": self.joint_states.actual_rate_hz,
               "autostart": self.autostart})
        self.autostart_if_requested()

    # -- lifecycle -------------------------------------------------------------------------
    def do_configure(self) -> None:
        moved = [k for k in _MOVED if k in getattr(self, "_parameter_overrides", {})]
        if moved:
            raise TransitionFailed("; ".join(f"'{k}' was replaced by '{_MOVED[k]}' "
                                             "(config/sea.yaml)" for k in moved))
        p, safety = self.params, self._stack.config.safety
        self._faults_published = 0   # a new driver, a new guard
        if p.protocol == "cia402":
            self.driver = self._configure_cia402(p, safety)
            return
        try:
            codec = SeaCodec(p.node_id, dbc_path(p))
            check_driver_params(p, safety, self.dt, codec)
        except (ValueError, OSError) as err:
            raise TransitionFailed(str(err)) from None
        factory = lambda: open_bus(self.params, codec.receive_filters())  # noqa: E731
        try:
            bus = factory()
        except Exception as err:  # noqa: BLE001 - python-can raises many kinds here
            if not p.reopen_after_errors:
                raise TransitionFailed(f"cannot open {p.interface} channel {p.channel!r}: "
                                       f"{err}") from None
            self.get_logger().error(f"cannot open {p.interface} channel {p.channel!r}: "
                                    f"{err}; retrying")
            bus = _DownBus(str(err))
        self._check_bitrate()
        plant = self._stack.config.plant
        try:
            driver = CanDriver(bus, codec, p, plant.spring_stiffness, plant.gear_ratio,
                               bus_factory=factory, safety=safety, period_s=self.dt,
                               plant=plant, log=self._driver_log)
        except ValueError as err:     # this node id is another driver's here
            raise TransitionFailed(str(err)) from None
        self._refuse_if_not_alone(driver)
        self.driver = driver
        self.get_logger().info(
            f"node {codec.node_id} on {p.interface}:{p.channel}, {1.0 / self.dt:.0f} Hz, "
            f"envelope +-{self.driver.envelope.limit_nm:g} N m, watchdog "
            f"{safety.command_timeout_s * 1e3:g} ms, DBC {codec.path}")

    def _configure_cia402(self, p: CanParams, safety) -> Cia402Driver:
        """Open the bus and bring the CiA 402 drive up (NMT, SDO, PDOs, SWITCHED ON; left
        PRE-OPERATIONAL: activate's ``start_run`` starts it)."""
        plant = self._stack.config.plant
        try:
            driver = Cia402Driver.open(p, self.cia402, plant.spring_stiffness,
                                       plant.gear_ratio, safety=safety, period_s=self.dt,
                                       plant=plant, log=self._driver_log)
        except ValueError as err:
            raise TransitionFailed(str(err)) from None
        except Exception as err:  # noqa: BLE001 - python-can raises many kinds here
            raise TransitionFailed(f"cannot open {p.interface} channel {p.channel!r}: "
                                   f"{err}") from None
        self._check_bitrate()
        self._refuse_if_not_alone(driver)
        try:
            driver.bring_up()
        except Cia402Error as err:
            driver.close()
            raise TransitionFailed(str(err)) from None
        self.get_logger().info(
            f"CiA 402 drive {p.node_id} on {p.interface}:{p.channel}, SYNC at "
            f"{1.0 / self.dt:.0f} Hz, envelope +-{driver.envelope.limit_nm:g} N m, watchdog "
            f"{safety.command_timeout_s * 1e3:g} ms, EDS {driver.codec.path}")
        return driver

    @staticmethod
    def _refuse_if_not_alone(driver: CanDriver) -> None:
        """Configure is refused when another host already sends what only this driver
        may (another driver runs this actuator; docs/can.md, several actuators)."""
        why = driver.heard_another_host()
        if why:
            driver.close()
            raise TransitionFailed(why)

    def do_activate(self) -> None:
        try:
            self.driver.start_run()
        except Cia402Error as err:
            raise TransitionFailed(str(err)) from None
        self._deadline = None   # the exchange starts at once
        self._inputs.start()

    def do_deactivate(self) -> None:
        self._inputs.stop()
        self.driver.stop_run()
        self._idle_due = -math.inf

    def do_cleanup(self) -> None:
        self._release()

    def do_shutdown(self) -> None:
        self._release()

    def do_error(self) -> None:
        self._release()

    def _release(self) -> None:
        """The driver's shutdown: the device disabled, the bus closed."""
        driver, self.driver = self.driver, None
        if driver is not None:
            driver.shutdown()

    # -- parameters ---------------------------------------------------------------------
    def _check(self, params: CanParams, stack: StackConfig) -> None:
        """ValueError unless the driver could run with these values."""
        if self.driver is not None:
            self.driver.update_params(params, stack.safety)
        else:
            check_driver_params(params, stack.safety, self.dt,
                                SeaCodec(params.node_id, dbc_path(params)))

    def _on_stack_change(self, cfg: StackConfig) -> None:
        if cfg.plant != self._stack.config.plant:
            raise ValueError("the plant parameters are fixed while the node runs: restart it")
        self._check(self.params, cfg)

    def _on_set(self, changes) -> SetParametersResult:
        specs = field_specs(CanParams)
        updates = {}
        for p in changes:
            if not p.name.startswith(_PREFIX):
                continue
            name = p.name[len(_PREFIX):]
            meta = specs.get(name)
            if meta is None:
                hint = f" (now '{_MOVED[p.name]}')" if p.name in _MOVED else ""
                return SetParametersResult(successful=False,
                                           reason=f"unknown parameter {p.name}{hint}")
            try:
                updates[name] = check_change(p.name, p.value, meta)
            except ValueError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not updates:
            return SetParametersResult(successful=True)
        new = dataclasses.replace(self.params, **updates)
        try:
            self._check(new, self._stack.config)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.params = new
        return SetParametersResult(successful=True)

    def _check_bitrate(self) -> None:
        if self.params.interface != "socketcan":
            return
        actual = socketcan_bitrate(self.params.channel)
        if actual is not None and actual != self.params.bitrate:
            self.get_logger().error(
                f"{self.params.channel} runs at {actual} bit/s but can.bitrate is "
                f"{self.params.bitrate}: no module will be heard (see README: ip link)")

    # -- controller side ---------------------------------------------------------------------
    def _on_command(self, msg: MotorTorqueCommand) -> None:
        self._inputs.heard(self._command_topic)
        driver = self.driver
        if driver is None or not self.is_active:
            self.loop_stats.count("inactive_command")
            return
        # matched (DDS, or local in this process), not only seen in the graph: a
        # late-matching link loses samples
        if not driver.armed and \
                intra.matched_subscriptions(self._state_pub) < self.expected_subscribers:
            self.loop_stats.count("unarmed_command")   # the graph is not all there yet
            return
        if driver.command(msg.seq, msg.motor_torque, run_id=msg.run_id,
                          controller_id=msg.controller_id,
                          valid=is_valid_answer(msg.solver_status),
                          planned=msg.planned_motor_torque):
            return
        log = self.get_logger()
        if not (math.isfinite(msg.motor_torque)
                and all(map(math.isfinite, msg.planned_motor_torque))):
            log.warn("non-finite command rejected", throttle_duration_sec=1.0)
        elif driver.gate.writer.owner is not None and msg.controller_id != \
                driver.gate.writer.owner and msg.run_id == driver.run_id:
            log.error(f"command from {msg.controller_id!r} ignored: following "
                      f"{driver.gate.writer.owner!r} (only one controller may drive the motor)",
                      throttle_duration_sec=1.0)

    def _on_reset(self, request, response):
        if self.driver is None:
            response.success, response.message = False, f"not configured ({self.lifecycle_state})"
        else:
            response.success, response.message = self.driver.reset()
        # one call site per severity: rclpy refuses a second severity at one site
        # ("Logger severity cannot be changed between calls"), which ended the node
        if response.success:
            self.get_logger().info(f"reset_fault: {response.message}")
        else:
            self.get_logger().warn(f"reset_fault: {response.message}")
        return response

    # -- the 1 kHz exchange ------------------------------------------------------------------
    def next_deadline(self) -> float:
        """Monotonic time [s] of the next exchange; while inactive, of the driver's
        next housekeeping (inf without a driver)."""
        if self._closed or self.driver is None:
            return math.inf
        if not self.is_active:
            return self._idle_due
        if self._deadline is None:
            self._deadline = time.monotonic()
        return self._deadline

    def on_deadline(self) -> None:
        """Run the exchange (or, inactive, the housekeeping) whose deadline has passed."""
        if time.monotonic() < self.next_deadline():
            return
        if not self.is_active:
            self._idle_due = self.driver.housekeeping()
            return
        self.exchange()
        self._deadline += self.dt
        if time.monotonic() - self._deadline > self.dt:
            self.overruns += 1
            self.loop_stats.count("overrun")
            self._deadline = time.monotonic()

    def exchange(self) -> None:
        """One period: command frame out, the module's answer in, states published."""
        self.loop_stats.tick()
        self._log_handler.later = self._later
        try:
            self.driver.tick()
            for record in self.driver.poll(self.params.response_timeout_s):
                try:
                    # a new message per publish: one handed to a subscriber of this
                    # process (nodes/intra.py) must not change after publish
                    msg = record_to_msg(record, self.frame_id)
                    self._state_pub.publish(msg)
                    if record.valid:
                        self.joint_states.sample(record.seq, msg.header.stamp,
                                                 record.motor_angle, record.motor_velocity,
                                                 record.link_angle, record.link_velocity,
                                                 record.spring_torque)
                except Exception as err:  # noqa: BLE001 - rclpy raises RCLError
                    self.loop_stats.count("publish_error")
                    self.get_logger().error(f"publishing the state failed: {err}",
                                            throttle_duration_sec=1.0)
        finally:
            self._log_handler.later = None
            self._later.say()
        self.loop_stats.done()
        # a fault the guard latched (a bus-off, the envelope, a wrong deflection...) is
        # said now, not up to a diagnostics period later: it holds until a reset
        latched = self.driver.guard.counts["faults_latched"]
        if latched > self._faults_published:
            self._faults_published = latched
            self._publish_diagnostics()

    # -- diagnostics -------------------------------------------------------------------------
    def _watch_level(self) -> None:
        if self.driver is not None and self.is_active and \
                self.driver.level_now() > self._published_level:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        state = self.lifecycle_state
        if self.driver is not None:
            d = self.driver.diagnostics(command_publishers=self.count_publishers(COMMAND))
            level, message, extra = d.level, d.message, d.values
        else:
            level, message, extra = int(Level.WARN), f"{state}: bus closed, no torque", {}
        values = {k: f"{v:.1f}" for k, v in self.loop_stats.summary().items()}
        self.loop_stats.reset_window()
        values.update({k: str(v) for k, v in extra.items()})
        values["lifecycle_state"] = state
        values["overruns_total"] = str(self.overruns)
        self._published_level = int(level)
        status = DiagnosticStatus(level=bytes([level]),
                                  name=self.get_fully_qualified_name(), message=message,
                                  hardware_id=f"{self.params.interface}:{self.params.channel}/"
                                              f"node{self.params.node_id}",
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    def close(self) -> None:
        """Teardown (sea_control.nodes.runner): the shutdown transition, so an
        active driver sends its zero-torque frames before the bus closes."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.lifecycle_state in ("unconfigured", "inactive", "active"):
                self.trigger_shutdown()
        except Exception:  # noqa: BLE001 - teardown goes on regardless
            pass
        self._release()


def main(args=None) -> int:
    return run_node(CanDriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
