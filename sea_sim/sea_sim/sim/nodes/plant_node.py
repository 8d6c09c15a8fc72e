"""SEA plant simulator node: the core's SeaPlant behind the actuator topics.

Publishes ActuatorState k on ``state`` and applies the MotorTorqueCommand that
answers it over the period [k, k+1). Two clocks:

* ``lockstep`` — sample k+1 is computed only once command k has arrived; /clock
  carries the simulated time. Deterministic: equals sea_sim.sim.inprocess.simulate.
* ``realtime`` — ticks on absolute deadlines (no drifting timer), run by the
  executor loop itself (see ``next_deadline``).
  At tick k+1 the plant advances over [k, k+1) with command k if it arrived
  ("fresh"), else holds the last command (late); with no command for
  ``command_timeout_s`` it applies zero torque and flags STATUS_STALE_COMMAND.

Either clock starts only once the loop is proven end to end ("armed"): state 0
is resent every ``arming_resend_s`` until a valid command answers it, i.e. the
controller has state and reference. A DDS link that matches late (seen here:
~2.4 s, in some starts) would otherwise leave a real-time run at zero torque, or
stall a lockstep one until the slow resend; ``run_wall_s`` counts from the
arming on, ``arming_s`` says how long it took.

What the plant does with a command and which torque it applies each period is
decided by ``sea_control.actuator_guard.ActuatorGuard``, the same code the CAN
drivers run (command checks, arming, single writer, run ids, watchdog, late
commands, starvation stop, envelope; docs/safety.md). Each start draws a new
``run_id`` that the states carry. Every fault is listed in the summary's
``faults``. The guard judges the state as published (``ActuatorGuard.measured``:
the envelope, the deflection against the encoders and the motor side), as a
driver judges the module's; the trajectory keeps the true spring torque.

A sensor fault can be injected (``deflection_fault_offset_rad``,
``deflection_fault_scale``, changeable at run time): the published deflection
and spring torque are then wrong, the encoders true; the summary's
``deflection_fault_sample`` is the first state that carried it.

A lifecycle node like the CAN driver (sea_control.nodes.lifecycle.ManagedNode):
the run starts (and arms) only once ``active``; deactivate disables the torque
(zero for the rest of the run, as a drive's disable would); ``autostart``
(default true) configures and activates at start.
The run ends after the scenario's duration; ``result_path`` (.npz) keeps the
trajectory and timing counters for scoring.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
from rosgraph_msgs.msg import Clock

from sea_control.actuator_guard import ActuatorGuard, Source, Verdict
from sea_control.loop_stats import LoopStats
from sea_control.nodes import messages
from sea_control.nodes.announce import announce, watch_inputs
from sea_control.nodes.diagnostics import DiagnosticsPublisher
from sea_control.nodes.joint_state import JointStateOutput
from sea_control.nodes.lifecycle import ManagedNode
from sea_control.nodes.reference_node import reference_message
from sea_control.node_params import PlantNodeParams
from sea_control.nodes.ros_params import StackParameters, declare_params, refuse_changes
from sea_control.nodes.runner import run_nodes
from sea_control.nodes.said_after import SaidAfter
from sea_control.nodes.timers import steady_timer
from sea_control.processes import check_duration
from sea_control.safety import Level, is_valid_answer, new_run_id, sole_publisher
from sea_control.scenario import load_scenario_param
from sea_control.topics import CLOCK, COMMAND, REFERENCE, STATE, control_writer_qos, input_qos
from sea_msgs.msg import ActuatorState, ForceReference, MotorTorqueCommand
from sea_sim.sim.inprocess import build_plant
from sea_sim.sim.plant import PlantState

__all__ = ["PlantNode", "main"]

class PlantNode(ManagedNode):
    node_name = "plant"   # what sea_control.nodes.runner calls it in errors

    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        self._later = SaidAfter(self)   # what a tick logs, said once its state is out
        self.params = StackParameters(self, sections=("plant", "simulator", "safety"),
                                      on_change=refuse_changes)
        cfg = self.params.config
        local = declare_params(self, PlantNodeParams)
        self.scenario = load_scenario_param(local.scenario)
        self.clock_mode = local.clock_mode
        self.expected_subscribers = local.expected_subscribers
        self.resend_s = local.lockstep_resend_s
        self.arming_resend_s = local.arming_resend_s
        self.result_path = local.result_path
        self.frame_id = local.frame_id
        self.publish_reference = local.publish_reference
        duration = local.duration_s
        self.dt = cfg.sample_time_s
        # the per-sample arrays below must fit: refused with one line before them
        self.n = check_duration(duration if duration > 0 else self.scenario.duration_s, self.dt,
                                name="duration_s")
        self.plant = build_plant(cfg, self.scenario)
        self.spring_stiffness = cfg.plant.spring_stiffness
        self.run_id = new_run_id()
        # the run opens at activate (start_run); deactivate closes it
        self.guard = ActuatorGuard(cfg.safety, self.dt, plant=cfg.plant)
        # the deflection sensor's fault (none by default); the first state carrying it
        self._fault_offset = local.deflection_fault_offset_rad
        self._fault_scale = local.deflection_fault_scale
        self.deflection_fault_sample: int | None = None
        self._measured: tuple[int, PlantState] | None = None   # (k, state k as published)
        self.add_post_set_parameters_callback(self._on_fault_params)
        self._guard_window: dict[str, int] = {}

        self._state_pub = self.create_publisher(ActuatorState, STATE, control_writer_qos())
        self._clock_pub = self.create_publisher(Clock, CLOCK, 10) \
            if self.clock_mode == "lockstep" else None
        self._reference_pub = self.create_publisher(
            ForceReference, REFERENCE, control_writer_qos()) if self.publish_reference else None
        command_sub = self.create_subscription(MotorTorqueCommand, COMMAND, self._on_command,
                                               input_qos(self.clock_mode))
        # commands are needed once the run is armed (before, the arming warns)
        self._inputs = watch_inputs(self, [command_sub], started=False)
        self._command_topic = command_sub.topic_name
        self.joint_states = JointStateOutput(self, self.dt, self.frame_id)

        n = self.n
        self.trajectory = np.full((4, n), np.nan)  # t, spring torque, motor torque, reference
        self.fresh = np.zeros(n, dtype=bool)
        self.received = np.zeros(n, dtype=bool)
        self.latency_s = np.full(n, np.nan)
        self._publish_time = np.zeros(n)
        self.k = 0
        self.finished = False
        self.started = False
        self.armed = False  # a valid command has answered state 0
        self._arming_since = None
        self.arming_s = math.nan  # from the first state 0 to its valid answer [s]
        self._applied_seq = -1
        self._stale = False  # zero torque for want of a command (STATUS_STALE_COMMAND)
        self._sent_at = 0.0
        self._run_started = self._run_ended = None
        self.stats = LoopStats()
        self._diagnostics = DiagnosticsPublisher(self, self.stats, extra=self._diag_extra,
                                                 level=self._diag_level)
        self._startup_timer = steady_timer(self, 0.01, self._try_start)
        self._t0 = None     # real time: monotonic time of tick 0
        self._tick = 0      # real time: next tick to run
        self._losses_reported = self._faults_reported = 0
        self.torque_enabled = False  # only while active
        announce(self, self.clock_mode, [command_sub], [
            p for p in (self._state_pub, self._reference_pub, self._clock_pub,
                        self.joint_states.publisher) if p is not None],
            scenario=self.scenario.name, samples=self.n, sample_time_s=self.dt,
            joint_state_rate_hz=self.joint_states.actual_rate_hz,
            expected_subscribers=self.expected_subscribers, autostart=self.autostart)
        self.autostart_if_requested()

    # -- lifecycle ------------------------------------------------------------------
    def do_activate(self) -> None:
        self.torque_enabled = True

    def do_deactivate(self) -> None:
        self.torque_enabled = False
        self.guard.stop_run()  # zero torque from the next period on, for the rest of the run

    def do_error(self) -> None:
        self.torque_enabled = False
        self.guard.stop_run()

    # -- start-up -----------------------------------------------------------------
    def _try_start(self) -> None:
        if self.started or not self.is_active:
            return
        if self.count_subscribers(STATE) < self.expected_subscribers or \
                (self.expected_subscribers and self.count_publishers(COMMAND) < 1):
            return
        self.started = True
        self.guard.start_run(self.run_id)
        self._run_started = time.monotonic()
        self._startup_timer.cancel()
        self.get_logger().info(f"scenario {self.scenario.name}: {self.n} samples, "
                               f"{self.clock_mode}")
        self._publish_state(0)
        self._arming_since = time.monotonic()
        self._arming_timer = steady_timer(self, self.arming_resend_s, self._arm)

    def _arm(self) -> None:
        """Before the run: resend state 0 (the reference node answers a resend
        with reference 0 again) until a valid command has answered it."""
        waited = time.monotonic() - self._arming_since
        if waited > 1.0:
            self.get_logger().warn(
                f"run not started after {waited:.1f} s: no valid command answers "
                "state 0 yet (is the controller's reference or state link matched? see its "
                "diagnostics)", throttle_duration_sec=2.0)
        self.stats.count("arming_resend")
        self._publish_state(0)

    def _armed(self, now: float) -> None:
        self.armed = True
        self._inputs.start()
        self._arming_timer.cancel()
        if self.clock_mode == "lockstep":  # from now on the slow resend covers losses
            steady_timer(self, self.resend_s, self._resend)
        self.arming_s = now - self._arming_since
        self._run_started = now
        if self.clock_mode == "realtime":
            # sample 0 is timed again from tick 0 on, like every other sample
            self.received[0], self.latency_s[0] = False, math.nan
        self.get_logger().info(f"armed after {self.arming_s * 1e3:.0f} ms: "
                               f"{self.clock_mode} run started")

    # -- the deflection sensor ---------------------------------------------------------
    def _on_fault_params(self, params) -> None:
        for p in params:
            if p.name == "deflection_fault_offset_rad":
                self._fault_offset = float(p.value)
            elif p.name == "deflection_fault_scale":
                self._fault_scale = float(p.value)

    def _measure(self, k: int) -> PlantState:
        """State ``k`` as the sensors read it: the deflection sensor's fault applied
        (its spring torque K times what it reads), the encoders true."""
        s = self.plant.state()
        if self._fault_offset or self._fault_scale != 1.0:
            if self.deflection_fault_sample is None:
                self.deflection_fault_sample = k
            d = self._fault_scale * s.deflection + self._fault_offset
            s = PlantState(s.motor_angle, s.motor_velocity, s.link_angle, s.link_velocity,
                           d, self.plant.params.spring_stiffness * d)
        self._measured = (k, s)
        return s

    # -- state out -------------------------------------------------------------------
    def _publish_state(self, k: int) -> None:
        m = self._measured[1] if self._measured and self._measured[0] == k \
            else self._measure(k)
        t = k * self.dt
        msg = messages.actuator_state(
            messages.header(messages.stamp(t), self.frame_id), k, self.run_id,
            m.deflection, m.spring_torque, m.motor_angle, m.motor_velocity, m.link_angle,
            m.link_velocity, self.plant.applied_torque, max(self._applied_seq, 0), True,
            (ActuatorState.STATUS_STALE_COMMAND if self._stale else 0) |
            (ActuatorState.STATUS_FAULT if self.guard.fault else 0),
            self.guard.owner or "")
        # the true spring torque (what the bench scores), not the sensor's
        self.trajectory[:, k] = (t, self.plant.params.spring_stiffness * self.plant.deflection,
                                 math.nan, self.scenario.reference(t))
        self._publish_time[k] = time.monotonic()
        self._sent_at = self._publish_time[k]
        if self._reference_pub is not None:
            # reference k+1 goes out with state k (and reference 0 with state 0), as
            # the reference node would send it
            for seq in ((0, 1) if k == 0 else (k + 1,)):
                self._reference_pub.publish(reference_message(
                    self.scenario, self.dt, self.spring_stiffness, seq, self.run_id))
        self._state_pub.publish(msg)
        self.joint_states.sample(k, msg.header.stamp, m.motor_angle, m.motor_velocity,
                                 m.link_angle, m.link_velocity, m.spring_torque)
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=msg.header.stamp))

    def _advance(self, k: int, now: float) -> None:
        """Apply the guard's torque for the period opened by state ``k`` and step the
        plant over it."""
        decision = self.guard.period(now, k)
        if decision.fresh:
            self.fresh[k] = True
            self._applied_seq = decision.command_seq
        stale = decision.source is Source.WATCHDOG
        if stale and not self._stale:
            self._later.warn("no command within the timeout: zero torque")
        self._stale = stale if stale or decision.fresh else self._stale
        torque = decision.torque_nm
        self.plant.step(torque, self.scenario.spring_disturbance, self.scenario.link_disturbance)
        self.trajectory[2, k] = torque
        self.k = k + 1
        # state k + 1 as it will be published (built once per tick), judged as a
        # driver judges the module's
        m = self._measure(k + 1)
        self.guard.measured(k + 1, m.deflection, m.spring_torque, m.motor_velocity,
                            self.plant.applied_torque, m.motor_angle, m.link_angle)
        self._report_guard()

    def _report_guard(self) -> None:
        """Say a fault the guard latched or a timing loss the moment it happens."""
        c = self.guard.counts
        if c["faults_latched"] > self._faults_reported:
            self._faults_reported = c["faults_latched"]
            self._later.error(f"{self.guard.latest}: zero torque, latched")
            # at once, not up to a diagnostics period later: the fault holds to the end
            self._diagnostics.publish()
        if c["timing_losses"] > self._losses_reported:
            self._losses_reported = c["timing_losses"]
            self._later.error(f"timing lost: on-time share {self.guard.on_time.share:.2f} "
                                    f"< {self.guard.on_time.min_share:g}")

    # -- commands in -----------------------------------------------------------------
    def _on_command(self, msg: MotorTorqueCommand) -> None:
        now = time.monotonic()
        self._inputs.heard(self._command_topic)
        verdict = self.guard.command(now, msg.seq, msg.motor_torque, msg.planned_motor_torque,
                                     msg.run_id, msg.controller_id,
                                     is_valid_answer(msg.solver_status))
        if verdict is Verdict.NONFINITE:
            self.get_logger().warn("non-finite command rejected", throttle_duration_sec=1.0)
            return
        if verdict is Verdict.OTHER_WRITER:
            self.get_logger().error(
                f"command from {msg.controller_id!r} ignored: following "
                f"{self.guard.owner!r} (only one controller may drive the motor)",
                throttle_duration_sec=1.0)
            return
        # a deactivated plant still answers in lockstep, at zero torque (STOPPED)
        if not (verdict.accepted or verdict is Verdict.STOPPED):
            return
        k = msg.seq
        if 0 <= k < self.n and not self.received[k]:
            self.received[k] = True
            self.latency_s[k] = now - self._publish_time[k]
        if verdict is Verdict.ARMED and self.started:
            self._armed(now)
            if self.clock_mode == "realtime":
                return  # the clock starts now; tick 0 sends state 0 again
        if self.clock_mode == "lockstep" and not self.finished and k == self.k \
                and self.armed:
            self.stats.tick()
            self._advance(k, now)
            if self.k >= self.n:
                self._finish()
            else:
                self._publish_state(self.k)
            self._later.say()
            self.stats.done()

    def _resend(self) -> None:
        if not self.finished and time.monotonic() - self._sent_at > self.resend_s:
            # start-up race (a subscriber matched late) or a lost message
            self.stats.count("resent_state")
            self._publish_state(self.k)

    # -- real time -----------------------------------------------------------------------
    # The timing loop is the executor loop itself (sea_control.nodes.runner): it
    # sleeps in spin_once until next_deadline() and then calls on_deadline(). One
    # thread for timing and callbacks: nothing waits on the GIL, and composed
    # nodes run strictly in turn.
    def next_deadline(self) -> float:
        """Monotonic time [s] of the next real-time tick (inf when none is due)."""
        if self.clock_mode != "realtime" or not self.armed or self.finished:
            return math.inf
        if self._t0 is None:  # armed just now: tick 0 at once (the loop is ready)
            self._t0 = time.monotonic()
        return self._t0 + self._tick * self.dt

    def on_deadline(self) -> None:
        """Run the tick whose deadline has passed, if any (one per call: the loop
        calls again at once, so an overrun is caught up period by period)."""
        deadline = self.next_deadline()
        if time.monotonic() < deadline:
            return
        k = self._tick
        self._tick += 1
        if k == 0:
            self._publish_state(0)
            return
        self.stats.tick()
        self._advance(k - 1, time.monotonic())
        if k < self.n:
            self._publish_state(k)
        else:
            self._finish()
        self._later.say()   # what the tick logged, once its state is out
        self.stats.done()

    # -- end of run ---------------------------------------------------------------------
    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self._inputs.stop()
        self._run_ended = time.monotonic()
        summary = self.summary()
        self.get_logger().info("run done: " + json.dumps(summary))
        if self.result_path:
            path = Path(self.result_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, time_s=self.trajectory[0], spring_torque=self.trajectory[1],
                     motor_torque=self.trajectory[2], reference_torque=self.trajectory[3],
                     fresh=self.fresh, received=self.received, latency_s=self.latency_s,
                     publish_monotonic_s=self._publish_time, summary=json.dumps(summary))
            os.replace(tmp, path)  # readers never see a half-written file

    def summary(self) -> dict:
        n = self.k if self.clock_mode == "lockstep" else self.n
        err = self.trajectory[3, :n] - self.trajectory[1, :n]
        lat = self.latency_s[np.isfinite(self.latency_s)]
        return {
            "scenario": self.scenario.name, "clock_mode": self.clock_mode, "samples": int(n),
            "rms_nm": float(np.sqrt(np.mean(err ** 2))) if n else math.nan,
            "fresh_ratio": float(self.fresh[:n].mean()) if n else 0.0,
            "never_answered": int((~self.received[:n]).sum()),
            "latency_us_median": float(np.median(lat) * 1e6) if lat.size else math.nan,
            "latency_us_p99": float(np.percentile(lat, 99) * 1e6) if lat.size else math.nan,
            "rejected_commands": self.guard.counts["nonfinite_commands"],
            "stale_command_periods": self.guard.counts["watchdog_periods"],
            "run_wall_s": (self._run_ended - self._run_started)
            if self._run_ended and self._run_started else math.nan,
            "arming_s": self.arming_s,
            "run_id": self.run_id,
            "deflection_fault_sample": self.deflection_fault_sample,
            "faults": self.faults(),
        }

    def faults(self) -> list[str]:
        """Every safety bound crossed in this run, one line each (empty: none)."""
        return self.guard.faults()

    def _diag_extra(self) -> dict:
        return {"sample": self.k, "of": self.n, "clock_mode": self.clock_mode,
                "fresh_ratio": f"{self.fresh[:max(self.k, 1)].mean():.4f}",
                "run_id": f"{self.run_id:08x}", "following": self.guard.owner or "",
                "on_time_share": f"{self.guard.on_time.share:.3f}",
                **{f"{k}_total": v for k, v in self.guard.counts.items()}}

    def _diag_level(self):
        """The guard's verdict over the 1 s window (ActuatorGuard.health: ERROR for a
        latched fault, a watchdog trip, another writer; WARN when
        degraded or not armed), ERROR for more than one publisher on ``command``,
        and the timing monitor's verdict on its own periods now (OnTimeMonitor.health:
        ERROR lost, WARN recovering); OK otherwise."""
        window = self.guard.since(self._guard_window)
        self._guard_window = dict(self.guard.counts)
        health = self.guard.health(window) if self.started else []
        if extra := sole_publisher(self.count_publishers(COMMAND), COMMAND,
                                   f"following {self.guard.owner!r}, others ignored"):
            health.append(extra)
        if (timing := self.guard.on_time.health()) is not None:
            health.append(timing)
        if not health:
            return Level.OK, "ok" if self.armed else "waiting for the graph"
        level = max(lvl for lvl, _ in health)
        return level, "; ".join(m for lvl, m in health if lvl == level)

    def close(self) -> None:
        self.finished = True


def main(args=None) -> int:
    return run_nodes([PlantNode], args, until=lambda nodes: nodes[0].finished)


if __name__ == "__main__":
    raise SystemExit(main())
