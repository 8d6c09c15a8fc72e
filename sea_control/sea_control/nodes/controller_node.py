"""Force controller node: a thin adapter around sea_control.control_loop.

Event-driven: every ActuatorState sample k is answered by one MotorTorqueCommand
with seq k. The reference and the DOB estimate come on their own topics. How a
sample's inputs are paired (``clock_mode``: lockstep waits for reference k and
estimate k, realtime takes the newest), supervised, switched, bridged and
stepped, and how a new run is followed, is ``ControlLoop``'s (its docstring);
this node turns messages into its calls and its commands into messages.

``mode`` may change at run time (``ros2 param set /controller mode ff_pid_dob``);
the switch is bumpless and an unknown mode is refused with the list of valid ones.
A run-time change of the laws' parameters, or a mode switch, whose loop fails the
stability gate (sea_control.analysis.stability; docs/safety.md) is refused with one
line naming the value and the margin it would leave; the running law is untouched.
The parameter services answer from a thread of their own, which judges a change
before the executor thread applies it (nodes/parameter_service.py): the gate does
not hold up the loop. ``mode`` is what was asked for; each command's ``mode`` is
what ran. Each command is signed with the controller's identity (docs/safety.md,
"Who may drive the motor").
A controller whose states name another controller (``ActuatorState.controller_id``,
the one the actuator follows) stands by (``safety.CommanderStandby``): it takes no
state into its laws and publishes nothing, reporting ERROR, until a new run it may
arm. A controller alone in its process (``realtime_once_driving``: the node runner
leaves that process's scheduling to it) takes the real-time scheduling asked for
(``$SEA_RT_PRIORITY``, bringup --rt) only once it drives, and leaves it while it
stands by (``processes.in_background``: normal priority, off the loop's cores), so
that neither a newcomer's start (its discovery work) nor its standing by takes the
loop's cores and priorities from the controller that drives.

A lifecycle node (sea_control.nodes.lifecycle.ManagedNode): configure builds the
laws (the QP) from the validated parameters; only while ``active`` does it
drive the motor. Outside ``active`` every state is answered with zero torque
(status STALE_STATE, which arms nothing and feeds no watchdog); activate starts
the laws from zero torque. Real time: a timer checks every
``safety.state_timeout_s`` for a missing state (one zero-torque command).
``autostart`` (default true) configures and activates at start, as ``ros2 run``
expects; bringup sets it false and drives the transitions.
"""
from __future__ import annotations

import math
import time

from sea_control.control_loop import Command, ControlLoop
from sea_control.force_controller import MODES, check_mode
from sea_control.loop_stats import LoopStats
from sea_control.nodes import intra, messages
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.nodes.lifecycle import ManagedNode
from sea_control.nodes.parameter_service import ParametersOffLoop
from sea_control.node_params import ControllerNodeParams
from sea_control.nodes.ros_params import StackParameters, declare_params
from sea_control.nodes.runner import run_node
from sea_control.nodes.said_after import SaidAfter
from sea_control.nodes.timers import steady_timer
from sea_control.safety import CommanderStandby, Level, sole_publisher, writer_identity
from sea_control.nodes.reference_inputs import ReferenceInputs
from sea_control.processes import in_background, realtime_again
from sea_control.topics import (COMMAND, DISTURBANCE, REFERENCE, STATE, control_writer_qos,
                                input_qos)
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, MotorTorqueCommand

__all__ = ["ControllerNode", "main"]

# the state watch's period while every state publisher is in this process [s]: it has
# no link to guard then, and an outside publisher appearing is seen within it
LOCAL_WATCH_PERIOD_S = 0.1


class ControllerNode(ParametersOffLoop, ManagedNode):
    node_name = "controller"   # what sea_control.nodes.runner calls it in errors
    # a process holding this controller alone: the runner leaves its real-time
    # scheduling to it (``scheduling_owned``), taken once it drives (``_drives``)
    realtime_once_driving = True
    scheduling_owned = False

    def __init__(self, **kwargs):
        super().__init__("controller", start_parameter_services=False, **kwargs)
        self.params = StackParameters(self, on_change=self._on_stack_change,
                                      unused=(
                                          "safety.command_timeout_s",
                                          "safety.degraded_late_share",
                                          "safety.spring_torque_limit_nm"))
        local = declare_params(self, ControllerNodeParams)
        self.clock_mode, mode = local.clock_mode, local.mode
        self.reference_source = local.reference_source
        self.stats = LoopStats()
        self._warned: dict[str, float] = {}
        # what the loop says while it makes a command, said once the command is out:
        # the zero command on a stale input must not wait for a log line (said_after)
        self._later = SaidAfter(self)
        # a bad start-up mode (or setpoints in lockstep) is fatal (ValueError)
        self.loop = ControlLoop(self.params.config, mode, self.clock_mode, self.stats,
                                warn=self._warn, info=self._info,
                                reference_source=self.reference_source)
        self.controller_id = writer_identity(self.get_fully_qualified_name())
        self.standby = CommanderStandby(self.controller_id)
        self._realtime = False   # (scheduling_owned) the real-time scheduling asked for taken
        self.params.add_check(self._check_mode_param)
        self.add_post_set_parameters_callback(self._apply_mode)

        self._pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_writer_qos())
        qos = input_qos(self.clock_mode)
        self._state_sub = self.create_subscription(ActuatorState, STATE, self._on_state, qos)
        subs = [self._state_sub]
        self._reference = ReferenceInputs(
            self, self.loop, self.reference_source, qos,
            heard=lambda: self._heard(self._reference_topic), publish=self._publish)
        self._reference_sub = self._reference.subscription
        subs += [self._reference_sub,
                 self.create_subscription(DisturbanceEstimate, DISTURBANCE, self._on_estimate,
                                          qos)]
        # a silent input is said (the estimate only while a DOB mode is asked for)
        self._inputs = watch_inputs(self, subs)
        self._heard = self._inputs.heard
        self._state_topic, self._reference_topic, self._estimate_topic = self._inputs.names
        self._inputs.need(self._estimate_topic, MODES[mode].use_dob)
        # the last command answering a state (a new message per answer: one handed to
        # a subscriber of this process, nodes/intra.py, must not change after publish)
        self._msg = MotorTorqueCommand()
        self._sent: Command | None = None  # ... as the loop made it
        DiagnosticsPublisher(self, self.stats, extra=self._diag_extra, level=self._diag_level)
        self._state_timer = self._retired_timer = None
        self._arm_state_watch()
        cfg = self.params.config
        announce(self, self.clock_mode, subs, [self._pub], mode=mode,
                 sample_time_s=cfg.sample_time_s,
                 **{"mpc.prediction_horizon": cfg.mpc.prediction_horizon,
                    "mpc.control_horizon": cfg.mpc.control_horizon,
                    "ff_pid.kp": cfg.ff_pid.kp, "autostart": self.autostart})
        # a change's gate and laws prepared off the loop's thread (nodes/parameter_service)
        self.serve_parameters(self._prepare_parameters)
        self.autostart_if_requested()

    def _warn(self, key: str, text: str) -> None:
        """A warning of the loop's, at most once a second per kind (said by ``_say``)."""
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= 1.0:
            self._warned[key] = now
            self._later.warn(text)

    def _info(self, text: str) -> None:
        self._later.info(text)

    def _say(self) -> None:
        """Log what the loop said since the last command went out."""
        self._later.say()

    # -- lifecycle ----------------------------------------------------------------
    def do_configure(self) -> None:
        self.loop.configure(self.params.config)   # the laws (and the MPC's QP) as set now

    def do_activate(self) -> None:
        self.loop.activate()

    def do_deactivate(self) -> None:
        self._publish(self.loop.hold_zero(), now=True)

    do_error = do_deactivate

    def _arm_state_watch(self, local: bool = False) -> None:
        """Real time: check every state_timeout_s for a missing state; while every
        state publisher is in this process (``local``), only every
        LOCAL_WATCH_PERIOD_S for one outside appearing."""
        if self.clock_mode != "realtime":
            return
        if self._retired_timer is not None:
            self.destroy_timer(self._retired_timer)
            self._retired_timer = None
        if self._state_timer is not None:
            # cancelled, destroyed at the next arming: this may run inside its callback
            self._state_timer.cancel()
            self._retired_timer = self._state_timer
        self._armed_timeout_s, self._watch_local = self.loop.state_timeout_s, local
        period_s = max(self._armed_timeout_s, LOCAL_WATCH_PERIOD_S) if local \
            else self._armed_timeout_s
        self._state_timer = steady_timer(self, period_s, self._watch_state)

    def _watch_state(self) -> None:
        # the watch guards the link to the plant; a plant in this process (composed,
        # the robot layout) has none to lose, and a gap there is this process not
        # being scheduled, which stalls the plant's tick as much as this timer
        local = intra.local_only(self._state_sub)
        if local != self._watch_local:
            self._arm_state_watch(local)
        if local:
            return
        if self.is_active and not self.standby.standing_by \
                and (cmd := self.loop.check_state_timeout()) is not None:
            self._publish(cmd, now=True)
        self._say()

    # -- parameters -----------------------------------------------------------
    def _prepare_parameters(self, groups) -> None:
        """On the parameter services' thread, before a set request runs here: the
        stability gate's verdicts and the laws of each change it would make."""
        for cfg, so_far in self.params.each_would_be(groups):
            mode = next((p.value for p in reversed(so_far) if p.name == "mode"), None)
            self.loop.prepare(cfg, mode)

    def _check_mode_param(self, params) -> str | None:
        """An unknown mode, or one whose loops fail the stability gate with the
        parameters this change would leave, is refused (nothing changes)."""
        try:
            for p in params:
                if p.name == "mode":
                    check_mode(p.value)
                    self.loop.check_mode_request(p.value, self.params.would_be(params))
        except ValueError as err:
            return str(err)
        return None

    def _apply_mode(self, params) -> None:
        for p in params:
            if p.name == "mode":
                old = self.loop.requested_mode
                self._inputs.need(self._estimate_topic, MODES[p.value].use_dob)
                self.loop.request_mode(p.value)
                self._say()
                self.get_logger().info(f"mode {old} -> {p.value}")

    def _on_stack_change(self, cfg) -> None:
        # gains and weights define the laws' matrices: rebuilt, taking over from the
        # torque last sent, once the stability gate passed them (it raises a one-line
        # UnstableChange, which refuses the change); a new state timeout re-arms the watch
        self.loop.reconfigure(cfg)
        self._say()
        if self._state_timer is not None and self.loop.state_timeout_s != self._armed_timeout_s:
            self._arm_state_watch(self._watch_local)

    # -- messages ----------------------------------------------------------------
    def _on_estimate(self, msg: DisturbanceEstimate) -> None:
        self._heard(self._estimate_topic)
        self._publish(self.loop.offer_estimate(msg.seq, msg.disturbance_torque, msg.run_id,
                                               msg.valid))

    def _on_state(self, msg: ActuatorState) -> None:
        self._heard(self._state_topic)
        was_standing_by = self.standby.standing_by
        if not self.standby.drives(msg.run_id, msg.controller_id, self._sole_commander):
            self.stats.count("standby_state")
            if not was_standing_by:
                # from zero torque when it drives again (a new run restarts the laws
                # too); and no state-timeout zero command meanwhile
                self.loop.hold_zero()
                self._drives(False)
                self._say()
                self.get_logger().error(self.standby.health()[1], throttle_duration_sec=1.0)
            return
        if was_standing_by:
            self.get_logger().info(f"run {msg.run_id:08x}: no other controller left, "
                                   "answering its states", throttle_duration_sec=1.0)
        if not self.is_active:
            self.stats.count("inactive_state")
            self._publish(self.loop.hold_zero(msg.seq, msg.run_id), now=True)
            return
        self._drives(True)
        self._publish(self.loop.offer_state(
            msg.seq, msg.deflection, msg.applied_motor_torque, msg.answered_command_seq,
            msg.valid, msg.run_id, tag=msg.header, link_angle_rad=msg.link_angle,
            link_velocity_rad_s=msg.link_velocity))

    def _drives(self, driving: bool) -> None:
        """With ``scheduling_owned``: the real-time scheduling asked for while this
        controller drives the actuator, normal priority off the loop's cores while it
        does not (it stands by, or it has not driven yet)."""
        if not self.scheduling_owned or driving == self._realtime:
            return
        self._realtime = driving
        if not driving:
            in_background()
        elif (why := realtime_again()) is not None:
            self.get_logger().warn(why)

    def _sole_commander(self) -> bool:
        return self.count_publishers(COMMAND) <= 1

    def _publish(self, c: Command | None, now: bool = False) -> None:
        """Send the loop's command: an answer to a state (stamped as it), the same
        answer again (a resent state), or ``now`` a zero-torque one stamped now.
        Nothing while standing by: the actuator follows another controller."""
        if c is None or self.standby.standing_by:
            self._say()
            return
        if c is self._sent:
            self._pub.publish(self._msg)
            self._say()
            return
        # stamped as the state it answers (the tag: that state's header)
        hdr = messages.header(c.tag.stamp, c.tag.frame_id) if not now else \
            messages.header(self.get_clock().now().to_msg(), "")
        cmd = messages.motor_torque_command(
            hdr, c.seq, c.run_id, self.controller_id, c.motor_torque, c.planned_motor_torque,
            c.controller_output, c.disturbance_compensation, c.mode, c.saturated,
            int(c.solver_status), c.solve_time_us)
        if not now:
            self._sent, self._msg = c, cmd
        self._pub.publish(cmd)
        self._say()

    # -- diagnostics ----------------------------------------------------------------
    def _diag_extra(self) -> dict:
        # matched (DDS), not just seen in the graph: a link that never matched shows here
        return {**self.loop.report(), "controller_id": self.controller_id,
                "standing_by_for": self.standby.followed or "",
                "reference_publishers_matched": intra.matched_publishers(self._reference_sub),
                "reference_publishers_in_graph": self.count_publishers(REFERENCE)}

    def _diag_level(self):
        """ERROR: standing by (``CommanderStandby.health``: another controller drives
        the actuator), more than one publisher on ``command``, ``state`` or the
        reference (``sole_publisher``), or the loop's ERROR (timing lost, states of another run
        refused); WARN: inactive, or degraded (ControlLoop.health); OK otherwise.
        Counts are over the 1 s diagnostics window."""
        for extra in (
                self.standby.health(),
                sole_publisher(self.count_publishers(COMMAND), COMMAND,
                               "only one controller may drive the motor"),
                sole_publisher(self.count_publishers(STATE), STATE,
                               "only one plant or driver may be measured; following run "
                               f"{self.loop.epoch.run_id or 0:08x}, other runs refused"),
                sole_publisher(self._reference.writers(),
                               f"the reference ({self._reference_sub.topic_name})",
                               "their values would be mixed; stop all but one")):
            if extra is not None:
                return extra
        if not self.is_active:
            return Level.WARN, f"{self.lifecycle_state}: zero torque"
        return self.loop.health()


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
