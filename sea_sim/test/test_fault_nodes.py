"""Deterministic fault cases, node by node, driven by hand with a fixed sequence of
messages in this process: a stale DOB estimate, a new run, lost timing, a second
command writer, commands of another run, the spring-torque envelope.

(The timing-dependent cases, in real time through separate processes, are in the
fault-injection bench: ``make chaos``.)"""
import math
import os
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.dob import DisturbanceObserver  # noqa: E402
from sea_control.force_controller import ForceController, SolverStatus  # noqa: E402
from sea_control.nodes import controller_node  # noqa: E402
from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.nominal_model import NominalPlant  # noqa: E402
from sea_control.safety import Level, without_dob  # noqa: E402
from sea_control.topics import (COMMAND, DIAGNOSTICS, DISTURBANCE, REFERENCE,  # noqa: E402
                                STATE, control_qos)
from sea_msgs.msg import (ActuatorState, DisturbanceEstimate, ForceReference,  # noqa: E402
                          MotorTorqueCommand)
from sea_sim.sim.inprocess import build_plant  # noqa: E402
from sea_sim.sim.nodes.plant_node import PlantNode  # noqa: E402

pytestmark = pytest.mark.ros

RUN_A, RUN_B = 0x1111, 0x2222


def spin_until(ex, cond, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        ex.spin_once(timeout_sec=0.01)


class Harness:
    """Plays plant, reference and DOB for a controller node, one sample at a time,
    with the core's plant and observer behind it."""

    def __init__(self, ex, nodes, cfg, scenario, mode="mpc_dob", overrides=()):
        self.ctl = ControllerNode(parameter_overrides=[
            Parameter("mode", value=mode), Parameter("clock_mode", value="realtime"),
            # this harness takes a few ms a sample: the controller's own state
            # watchdog must not fire between them
            Parameter("safety.state_timeout_s", value=1.0), *overrides])
        self.io = rclpy.create_node("harness")
        nodes += [self.ctl, self.io]
        ex.add_node(self.ctl)
        ex.add_node(self.io)
        self.ex, self.cfg = ex, cfg
        q = control_qos()
        self.state_pub = self.io.create_publisher(ActuatorState, STATE, q)
        self.ref_pub = self.io.create_publisher(ForceReference, REFERENCE, q)
        self.est_pub = self.io.create_publisher(DisturbanceEstimate, DISTURBANCE, q)
        self.commands = {}
        self.io.create_subscription(MotorTorqueCommand, COMMAND, self._on_command, q)
        self.reports = []   # (stamp [s, the node's clock], level) of the controller's
        diagnostics = self.io.create_subscription(DiagnosticArray, DIAGNOSTICS,
                                                  self._on_diagnostics, 10)
        self.created_s = self.now_s()
        spin_until(ex, lambda: all(p.get_subscription_count() >= 1 for p in
                                   (self.state_pub, self.ref_pub, self.est_pub))
                   and self.ctl.count_subscribers(COMMAND) >= 1
                   and diagnostics.get_publisher_count() >= 1)
        self.plant = build_plant(cfg, scenario)
        self.dob = DisturbanceObserver(NominalPlant.from_params(cfg.plant),
                                       cfg.dob.q1_cutoff_hz, cfg.sample_time_s)
        self.reference_nm = 5.0
        self.spring_disturbance_nm = 0.0
        self.force_error_nm = []  # |reference - spring torque| after each step
        self.estimate_seq = -1
        self.plant_states = []  # (deflection, applied torque) of each state sent

    def _on_command(self, msg):
        self.commands[(msg.run_id, msg.seq)] = msg

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == self.ctl.get_fully_qualified_name():
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                self.reports.append((stamp, status.level[0]))

    def now_s(self) -> float:
        """The controller's clock [s], as its reports are stamped."""
        return self.ctl.get_clock().now().nanoseconds * 1e-9

    def level_since(self, t0: float) -> int:
        """The controller's diagnostics level: the worst of its level now and of the
        reports it published from ``t0`` (``now_s``) on. A report closes the window the
        level counts over, and a rise is reported within LEVEL_WATCH_PERIOD_S, so a
        level read now alone depends on when the reports fell. The level now is read
        before spinning (a report the spin lets out closes its window), then the
        reports already out are taken."""
        now = int(self.ctl._diag_level()[0])
        for _ in range(5):
            self.ex.spin_once(timeout_sec=0.01)
        return max([now, *(level for stamp, level in self.reports if stamp >= t0)])

    def step(self, k, run_id=RUN_A, estimate=True, answered=None, reference=True, named=""):
        """Sample k: reference k and (if ``estimate``) estimate k-1, then state k
        (naming ``named`` as the controller followed); returns command k.
        ``answered``: seq the state reports as applied."""
        s = self.plant.state()
        self.plant_states.append((s.deflection, self.plant.applied_torque))
        ref = ForceReference(seq=k, run_id=run_id, spring_torque=self.reference_nm,
                             deflection=self.reference_nm / self.cfg.plant.spring_stiffness)
        if reference:
            self.ref_pub.publish(ref)
        estimate = estimate and k > 0
        if estimate:
            d_hat = self.dob.step(s.deflection, self.plant.applied_torque)
            self.estimate_seq = k - 1
            self.est_pub.publish(DisturbanceEstimate(seq=k - 1, run_id=run_id, valid=True,
                                                     disturbance_torque=d_hat))
        def arrived(newest, seq):  # taken, or kept for a run whose first state is next
            return newest[0] == seq or any(m.seq == seq and m.run_id == run_id
                                           for m, _ in self.ctl.loop.early_inputs)
        spin_until(self.ex, lambda: (not reference or arrived(self.ctl.loop.newest_reference, k)) and
                   (not estimate or arrived(self.ctl.loop.newest_estimate, k - 1)))
        self.state_pub.publish(ActuatorState(
            seq=k, run_id=run_id, deflection=s.deflection, spring_torque=s.spring_torque,
            applied_motor_torque=self.plant.applied_torque, valid=True,
            answered_command_seq=max(k - 1, 0) if answered is None else answered,
            controller_id=named))
        spin_until(self.ex, lambda: (run_id, k) in self.commands)
        cmd = self.commands[(run_id, k)]
        self.plant.step(cmd.motor_torque, self.spring_disturbance_nm)
        self.force_error_nm.append(abs(self.reference_nm - self.plant.state().spring_torque))
        return cmd


def test_stale_estimate_runs_mpc_dob_as_mpc_bumplessly_and_takes_it_back(
        ros, cfg, scenario):
    """Without the standby observer (or while it warms up)."""
    h = Harness(*ros, cfg, scenario("3"), overrides=[Parameter("safety.dob_standby",
                                                                value=False)])
    h.spring_disturbance_nm = 10.0  # what the DOB compensates: d_hat (motor side) well away from 0
    cmds = [h.step(k) for k in range(200)]
    take_back = round(cfg.safety.dob_warmup_s / cfg.sample_time_s)
    # no estimate yet at k = 0: without the DOB until it has been fresh for take_back
    assert {c.mode for c in cmds[take_back + 1:]} == {"mpc_dob"} and cmds[0].mode == "mpc"
    # the DOB stalls at k = 200: its last estimate (sent with state 199) is for 198
    t_stall = h.now_s()
    cmds += [h.step(k, estimate=False) for k in range(200, 260)]
    max_age = round(cfg.safety.estimate_max_age_s / cfg.sample_time_s)
    first_mpc = next(k for k in range(200, 260) if cmds[k].mode == "mpc")
    assert first_mpc == 198 + max_age + 1  # the first sample the estimate is too old for
    # what the law did not take up (the compensation's last move) ramps out
    ramp = round(cfg.safety.dob_ramp_in_s / cfg.sample_time_s)
    left = [abs(cmds[k].disturbance_compensation) for k in range(first_mpc, first_mpc + ramp)]
    assert left[0] < 0.05 * abs(cmds[first_mpc - 1].disturbance_compensation)
    assert cmds[first_mpc + ramp].disturbance_compensation == 0.0
    assert h.level_since(t_stall) == Level.WARN
    # bumpless: dropping the compensation does not step the torque by it (the law
    # takes over from the torque last sent)
    d_hat = cmds[first_mpc - 1].disturbance_compensation
    assert abs(d_hat) > 0.05
    handover = abs(cmds[first_mpc].motor_torque - cmds[first_mpc - 1].motor_torque)
    assert handover < 0.1 * abs(d_hat), (handover, d_hat)
    # the DOB is back: the controller takes it back after a fresh run, bumplessly
    cmds += [h.step(k) for k in range(260, 330)]
    back = next(k for k in range(260, 330) if cmds[k].mode == "mpc_dob")
    take_back = round(cfg.safety.dob_warmup_s / cfg.sample_time_s)
    assert back == 260 + take_back - 1
    assert abs(cmds[back].motor_torque - cmds[back - 1].motor_torque) < 0.1 * abs(d_hat)
    # ... its compensation moving from the one the law took up at the drop (the
    # compensation low-passed, here within 2 % of the last one) to the estimate
    assert cmds[back].disturbance_compensation == pytest.approx(d_hat, rel=0.02)
    assert cmds[back + ramp].disturbance_compensation == pytest.approx(
        cmds[back + ramp + 1].disturbance_compensation, abs=0.01)
    # the force error during and after the stall stays within the one before it
    before, after = max(h.force_error_nm[100:200]), max(h.force_error_nm[200:330])
    assert after <= before + 0.1, (before, after)


def test_a_stale_estimate_is_replaced_by_the_standby_observers_and_the_dob_kept(
        ros, cfg, scenario):
    """safety.dob_standby (default): the controller's own observer, fed the states
    it answers, gives the estimate while the DOB node's is stale; it is the same
    sea_control.dob on the same states, so the compensation is the one the DOB node
    would have sent, and the mode never changes."""
    h = Harness(*ros, cfg, scenario("3"))
    h.spring_disturbance_nm = 10.0
    cmds = [h.step(k) for k in range(200)]
    assert {c.mode for c in cmds[1:]} == {"mpc_dob"}   # state 0: the standby's own
    own = DisturbanceObserver(NominalPlant.from_params(cfg.plant), cfg.dob.q1_cutoff_hz,
                              cfg.sample_time_s)
    for k in range(200):   # the harness's DOB, as the node's: sample k's estimate
        own.step(h.plant_states[k][0], h.plant_states[k][1])
    stalled = []
    t_stall = h.now_s()
    for k in range(200, 260):          # the DOB node stalls
        h.step(k, estimate=False)
        stalled.append((h.commands[(RUN_A, k)], own.step(*h.plant_states[k])))
    assert {c.mode for c, _ in stalled} == {"mpc_dob"}
    # the last estimate (sent with state 199) is for 198: the standby's from the
    # first sample it is too old for
    first = 198 + round(cfg.safety.estimate_max_age_s / cfg.sample_time_s) + 1
    for c, d_hat in stalled[first - 200:]:
        assert c.disturbance_compensation == pytest.approx(d_hat, rel=1e-9, abs=1e-12)
    assert h.ctl.stats.totals.get("standby_estimate") == 1 + 260 - first  # and state 0
    assert h.level_since(t_stall) == Level.WARN
    cmds += [h.step(k) for k in range(260, 330)]
    before, after = max(h.force_error_nm[100:200]), max(h.force_error_nm[200:330])
    assert after <= before + 0.1, (before, after)


def test_a_new_run_is_followed_and_the_old_runs_messages_dropped(ros, cfg, scenario):
    h = Harness(*ros, cfg, scenario("1"), mode="ff_pid_dob")
    for k in range(50):
        assert h.step(k).run_id == RUN_A
    h.plant = build_plant(cfg, scenario("1"))  # the plant restarts
    # the old run silent for the state timeout: a restart, not a second plant, once
    # the new run's states have lasted as long (the new plant resends its state 0)
    epoch = h.ctl.loop.epoch
    time.sleep(epoch.hold_s)
    h.state_pub.publish(ActuatorState(seq=0, run_id=RUN_B, valid=True))
    spin_until(h.ex, lambda: epoch.pending_run == RUN_B)
    assert epoch.run_id == RUN_A and not any(run == RUN_B for run, _ in h.commands)
    time.sleep(epoch.hold_s)
    cmd = h.step(0, run_id=RUN_B)
    assert cmd.run_id == RUN_B and cmd.seq == 0 and math.isfinite(cmd.motor_torque)
    for k in range(1, 20):
        h.step(k, run_id=RUN_B)
    # a late state of the old run is dropped, not answered
    n = len(h.commands)
    h.state_pub.publish(ActuatorState(seq=60, run_id=RUN_A, valid=True))
    for _ in range(20):
        h.ex.spin_once(timeout_sec=0.01)
    assert len(h.commands) == n and h.ctl.stats.totals.get("stale_run_state") == 1


def test_a_second_state_publisher_is_refused_and_reported_at_error(ros, cfg, scenario):
    """A second plant on ``state`` (another run id, while the followed one is live):
    its states get no answer, the followed run is still answered, and the controller
    reports ERROR, from the publisher count as for ``command`` and the reference."""
    h = Harness(*ros, cfg, scenario("1"), mode="ff_pid_dob")
    for k in range(20):
        h.step(k)
    assert h.level_since(h.created_s) != Level.ERROR
    intruder = rclpy.create_node("second_plant")
    ros[1].append(intruder)
    h.ex.add_node(intruder)
    pub = intruder.create_publisher(ActuatorState, STATE, control_qos())
    spin_until(h.ex, lambda: h.ctl.count_publishers(STATE) >= 2)
    level, text = h.ctl._diag_level()
    assert level == Level.ERROR and f"publishers on {STATE}" in text, text
    n = len(h.commands)
    for k in range(20, 40):
        pub.publish(ActuatorState(seq=k, run_id=RUN_B, valid=True))
        assert h.step(k).run_id == RUN_A          # the followed plant is still answered
    assert not any(run == RUN_B for run, _ in h.commands)
    assert len(h.commands) == n + 20
    assert h.ctl.loop.epoch.run_id == RUN_A
    assert h.ctl.stats.window.get("other_run_state", 0) >= 1
    intruder.destroy_publisher(pub)
    spin_until(h.ex, lambda: h.ctl.count_publishers(STATE) == 1)
    level, text = h.ctl._diag_level()                # the refused states, in the window
    assert level == Level.ERROR and "refused" in text, text


def counting_law_steps(monkeypatch):
    """Count the calls of the laws' steps (ForceController.step and catch_up, which
    run the MPC), by every controller of this process."""
    calls = []
    for name in ("step", "catch_up"):
        real = getattr(ForceController, name)

        def counted(self, *args, _real=real, **kwargs):
            calls.append(self)
            return _real(self, *args, **kwargs)
        monkeypatch.setattr(ForceController, name, counted)
    return calls


def test_a_controller_whose_states_name_another_stands_by_then_takes_a_new_run(
        ros, cfg, scenario, monkeypatch):
    """States naming another controller: no law step, no command, ERROR; the same run
    closed (nobody named): still standing by; a new run naming nobody while another
    publisher of command is in the graph: still standing by; once this is the only
    one: it answers from its sample 0, its laws from zero torque as a fresh
    controller's."""
    steps = counting_law_steps(monkeypatch)
    scheduling = []   # a real-time one stands by off the loop's scheduling, then back
    monkeypatch.setattr(controller_node, "in_background",
                        lambda: scheduling.append("background") or True)
    monkeypatch.setattr(controller_node, "realtime_again",
                        lambda: scheduling.append("realtime") and None)
    h = Harness(*ros, cfg, scenario("1"), mode="mpc")
    h.ctl.scheduling_owned = True   # as the node runner leaves it to a process of its own
    K = cfg.plant.spring_stiffness
    for k in range(30):
        for named in ("/controller#a", "") if k == 29 else ("/controller#a",):
            h.ref_pub.publish(ForceReference(seq=k, run_id=RUN_A, spring_torque=5.0,
                                             deflection=5.0 / K))
            h.state_pub.publish(ActuatorState(seq=k, run_id=RUN_A, valid=True,
                                              deflection=1e-3, controller_id=named))
            spin_until(h.ex, lambda: h.ctl.stats.totals.get("standby_state", 0)
                       >= k + 1 + (named == ""))
    assert h.commands == {} and steps == []
    assert scheduling == []   # it never drove: still in the background the runner left it in
    level, text = h.ctl._diag_level()
    assert level == Level.ERROR and "another controller drives" in text \
        and "/controller#a" in text, text

    # a new run while the controller it stood by for is still in the graph: left to it
    first = h.io.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
    spin_until(h.ex, lambda: h.ctl.count_publishers(COMMAND) >= 2)
    n = h.ctl.stats.totals["standby_state"]
    h.state_pub.publish(ActuatorState(seq=0, run_id=RUN_B, valid=True, deflection=1e-3))
    spin_until(h.ex, lambda: h.ctl.stats.totals["standby_state"] > n)
    assert h.commands == {} and steps == []
    assert "not armed yet" in h.ctl._diag_level()[1]
    h.io.destroy_publisher(first)                     # gone: this one takes the new run
    spin_until(h.ex, lambda: h.ctl.count_publishers(COMMAND) == 1)

    core = ForceController(cfg, "mpc")
    core.hold_zero(SolverStatus.STALE_STATE)
    for k in range(20):
        cmd = h.step(k, run_id=RUN_B, estimate=False)
        assert cmd.controller_id == h.ctl.controller_id
        want = core.step(h.reference_nm / K, h.plant_states[-1][0], 0.0)
        assert (cmd.motor_torque, cmd.solver_status) == (want.motor_torque,
                                                         int(want.solver_status)), k
    assert not h.ctl.standby.standing_by and len(steps) >= 20
    assert scheduling == ["realtime"]   # never driven before: background since its start
    h.step(20, run_id=RUN_B, estimate=False, named=h.ctl.controller_id)   # armed with it
    # a later run another controller armed: it stands by again, off the loop's scheduling
    h.state_pub.publish(ActuatorState(seq=0, run_id=RUN_B + 1, valid=True, deflection=1e-3,
                                      controller_id="/controller#a"))
    spin_until(h.ex, lambda: h.ctl.standby.standing_by)
    assert scheduling == ["realtime", "background"]


def test_a_standing_by_controller_sends_the_plant_nothing(ros, scenario, monkeypatch):
    """A second controller node (real time, with references) appears once the plant
    armed with the first: it steps no law and the plant sees none of its commands."""
    steps = counting_law_steps(monkeypatch)
    ex, nodes = ros
    plant = PlantNode(parameter_overrides=[
        Parameter("clock_mode", value="lockstep"), Parameter("scenario", value="1"),
        Parameter("expected_subscribers", value=1), Parameter("duration_s", value=0.3),
        Parameter("publish_reference", value=True)])
    io = rclpy.create_node("first_controller")
    nodes += [plant, io]
    ex.add_node(plant)
    ex.add_node(io)
    pub = io.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
    states = []
    io.create_subscription(ActuatorState, STATE, states.append, control_qos())
    done = [0]

    def answer():
        for s in states[done[0]:]:
            done[0] += 1
            pub.publish(MotorTorqueCommand(seq=s.seq, run_id=s.run_id,
                                           controller_id="/controller#a", motor_torque=0.05,
                                           solver_status=MotorTorqueCommand.SOLVER_OK))
        return plant.finished
    spin_until(ex, lambda: answer() or plant.k >= 20)
    assert plant.armed and states[-1].controller_id == "/controller#a"
    second = ControllerNode(
        cli_args=["--ros-args", "-r", "__node:=controller2"], parameter_overrides=[
            Parameter("mode", value="mpc"), Parameter("clock_mode", value="realtime"),
            Parameter("safety.state_timeout_s", value=1.0)])
    nodes.append(second)
    ex.add_node(second)
    spin_until(ex, lambda: answer() or plant.count_publishers(COMMAND) >= 2)
    spin_until(ex, answer, timeout_s=30)
    assert plant.guard.other_writers == {} and steps == []
    assert second.stats.totals.get("standby_state", 0) >= 10
    assert set(plant.trajectory[2, :plant.n].tolist()) == {0.05}
    assert second._diag_level()[0] == Level.ERROR


def test_a_stale_reference_gives_zero_torque_not_the_last_one_held(ros, cfg, scenario):
    h = Harness(*ros, cfg, scenario("1"), mode="ff_pid_dob")
    for k in range(50):
        h.step(k)
    # the reference source dies after reference 49, which came after state 48: the
    # command for state 48 + limit is the first zero (the command watchdog's count)
    t_stale = h.now_s()
    cmds = [h.step(k, reference=False) for k in range(50, 70)]
    limit = round(cfg.safety.reference_max_age_s / cfg.sample_time_s)
    torques = [c.motor_torque for c in cmds]
    first_zero = 48 + limit - 50
    assert first_zero >= 1
    assert all(t != 0.0 for t in torques[:first_zero])  # a late reference is used a while
    assert all(t == 0.0 for t in torques[first_zero:])
    assert cmds[-1].solver_status == MotorTorqueCommand.SOLVER_INVALID_INPUT
    assert h.level_since(t_stale) == Level.WARN


def test_lost_timing_runs_the_fallback_mode_at_error(ros, cfg, scenario):
    h = Harness(*ros, cfg, scenario("1"))
    window = round(cfg.safety.timing_window_s / cfg.sample_time_s)
    for k in range(window):
        assert h.step(k).mode == "mpc_dob" or k <= 20
    # every state now says our command came a period late
    t_late = h.now_s()
    modes = [h.step(k, answered=k - 2).mode for k in range(window, window + 60)]
    # the most late periods a window may hold and keep its share; modes[i] comes
    # with i + 1 of them
    late_allowed = math.floor(window * (1 - cfg.safety.min_fresh_share) + 1e-9)
    fallback = cfg.safety.timing_fallback_mode
    expected = without_dob("mpc_dob") if fallback == "without_dob" else fallback
    assert modes[late_allowed - 1] == "mpc_dob" and modes[late_allowed] == expected
    assert h.level_since(t_late) == Level.ERROR


class PlantHarness:
    """Plays two controllers for a lockstep plant node."""

    def __init__(self, ex, nodes, scenario="1", autostart=True):
        self.plant = PlantNode(parameter_overrides=[
            Parameter("clock_mode", value="lockstep"), Parameter("scenario", value=scenario),
            Parameter("expected_subscribers", value=1), Parameter("duration_s", value=0.3),
            Parameter("autostart", value=autostart)])
        self.io = rclpy.create_node("controllers")
        nodes += [self.plant, self.io]
        ex.add_node(self.plant)
        ex.add_node(self.io)
        self.ex = ex
        self.pub = self.io.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        self.states = []
        self.io.create_subscription(ActuatorState, STATE, self.states.append, control_qos())

    def answer(self, torque_of, writers=("/controller#a",), run_id=None, until=100_000):
        """Answer every state (resends too) with a command from each writer, in order."""
        answered = set()
        done = [0]

        def pump():
            for s in self.states[done[0]:]:
                done[0] += 1
                answered.add(s.seq)
                for w in writers:
                    self.pub.publish(MotorTorqueCommand(
                        seq=s.seq, run_id=s.run_id if run_id is None else run_id,
                        controller_id=w, motor_torque=torque_of(w, s.seq),
                        solver_status=MotorTorqueCommand.SOLVER_OK))
            return self.plant.finished or done[0] >= until
        spin_until(self.ex, pump, timeout_s=30)


def test_the_plant_follows_the_controller_it_armed_with(ros):
    h = PlantHarness(*ros)
    # the first writer arms; a second one asks for the full torque limit every period
    # (0.1 N m at the motor holds ~9 N m in the spring, inside the envelope)
    h.answer(lambda w, k: 0.1 if w.endswith("a") else 10.0,
             writers=("/controller#a", "/controller#b"))
    assert h.plant.finished
    applied = h.plant.trajectory[2, :h.plant.n]
    assert set(applied.tolist()) == {0.1}
    assert h.plant.guard.owner == "/controller#a"
    assert h.plant.guard.other_writers["/controller#b"] >= h.plant.n - 1  # the last after the end
    assert any("other writers" in f for f in h.plant.summary()["faults"])
    assert h.plant._diag_level()[0] == Level.ERROR


def test_the_plant_drops_commands_of_another_run(ros):
    h = PlantHarness(*ros)
    h.answer(lambda w, k: 1.0, run_id=12345, until=5)
    assert not h.plant.armed and h.plant.k == 0
    assert h.plant.guard.counts["other_run_commands"] >= 1


def test_the_spring_torque_envelope_latches_zero_torque(ros, cfg):
    h = PlantHarness(*ros, scenario="1")
    h.answer(lambda w, k: 10.0)  # full motor torque: the spring winds up past the envelope
    assert h.plant.finished
    spring = h.plant.trajectory[1, :h.plant.n]
    motor = h.plant.trajectory[2, :h.plant.n]
    limit = cfg.safety.spring_torque_limit_nm
    crossed = int(next(i for i, t in enumerate(spring) if abs(t) > limit))
    assert (motor[crossed:] == 0.0).all() and (motor[:crossed - 1] == 10.0).all()
    assert h.states[-1].status & ActuatorState.STATUS_FAULT
    assert any("envelope" in f for f in h.plant.summary()["faults"])
    assert h.plant._diag_level()[0] == Level.ERROR


def test_safety_values_set_at_run_time_reach_the_watch_and_the_standby(ros, cfg, scenario):
    """A new state timeout re-arms the controller's state watch; dob_standby off
    removes the standby observer, on builds it again (from rest)."""
    h = Harness(*ros, cfg, scenario("3"))
    for k in range(5):
        h.step(k)
    assert h.ctl.loop.standby is not None and h.ctl.loop.standby.last_seq == 4
    assert h.ctl.set_parameters([Parameter("safety.state_timeout_s", value=0.5)])[0].successful
    assert h.ctl.loop.state_timeout_s == 0.5
    assert h.ctl.set_parameters([Parameter("safety.dob_standby", value=False)])[0].successful
    assert h.ctl.loop.standby is None
    assert h.ctl.set_parameters([Parameter("safety.dob_standby", value=True)])[0].successful
    assert h.ctl.loop.standby is not None and h.ctl.loop.standby.last_seq == -1


def test_a_deflection_offset_latches_zero_torque_and_is_reported(ros, cfg):
    """The plant's deflection sensor reads 5 N m of spring torque too much from state
    100 on (deflection_fault_offset_rad, set at run time as the chaos bench sets it):
    the guard finds it against the encoders within its window and latches zero
    torque to the end of the run; the states carry the wrong deflection and
    STATUS_FAULT, the diagnostics an ERROR naming it; the true spring stays inside
    the envelope."""
    h = PlantHarness(*ros, scenario="3")
    reported = []   # (sample, level) of every diagnostics report
    publish = h.plant._diagnostics.publish
    h.plant._diagnostics.publish = lambda: (reported.append(
        (h.plant.k, h.plant._diag_level()[0])), publish())
    k_spring = cfg.plant.spring_stiffness
    offset_rad = 5.0 / k_spring
    window = round(cfg.safety.deflection_check_window_s / cfg.sample_time_s)

    def torque_of(w, k):
        if k == 100 and not h.plant._fault_offset:
            h.plant.set_parameters([Parameter("deflection_fault_offset_rad",
                                              value=offset_rad)])
        return 0.05

    h.answer(torque_of)
    assert h.plant.finished
    k0 = h.plant.summary()["deflection_fault_sample"]
    assert k0 is not None and 100 <= k0 <= 101
    motor = h.plant.trajectory[2, :h.plant.n]
    assert (motor[:k0] == 0.05).all()
    zero = int(next(i for i in range(k0, h.plant.n) if motor[i] == 0.0))
    assert zero <= k0 + window and (motor[zero:] == 0.0).all()
    by_seq = {s.seq: s for s in h.states}
    true = h.plant.trajectory[1, :h.plant.n]
    assert by_seq[k0 + 5].spring_torque - true[k0 + 5] == pytest.approx(5.0)
    assert by_seq[h.plant.n - 1].status & ActuatorState.STATUS_FAULT
    assert not by_seq[k0 - 1].status & ActuatorState.STATUS_FAULT
    assert any("deflection sensor inconsistent" in f for f in h.plant.summary()["faults"])
    level, message = h.plant._diag_level()
    assert level == Level.ERROR and "deflection sensor inconsistent" in message
    assert (abs(true) <= cfg.safety.spring_torque_limit_nm).all()
    # reported in the tick that latched it, not up to a diagnostics period later
    assert (zero, Level.ERROR) in reported
