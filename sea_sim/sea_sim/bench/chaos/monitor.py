"""The bench's own ROS node, ``/chaos_monitor``: an rclpy node in the bench's process
on the run's domain, spun in a thread. It records /diagnostics (every status, and
each node's last values), taps state, command and disturbance estimate when asked,
publishes the NaN injections and calls SetParameters and Trigger services (a driver's
``~/reset_fault``).

Its own statuses never count for a fault (scoring excludes ``/chaos_monitor``).
"""
from __future__ import annotations

import threading
import time

from sea_control.processes import discovery_profile
from sea_control.topics import COMMAND, DIAGNOSTICS, DISTURBANCE, STATE, control_qos, input_qos

__all__ = ["Monitor", "TAP_DEPTH"]

TAP_DEPTH = 2000   # a complete tap (every state and command): reliable, this deep


class Monitor:
    """An rclpy node in this process on the run's domain, spun in a thread.

    ``destroy_on_close``: False in a run's own process (``isolated``): ``close`` then
    only stops the spinning and puts the monitor in ``deferred``, and the process
    destroys it once its result is out, since destroying DDS entities is where
    Fast DDS can deadlock (eProsima/Fast-DDS#6502)."""

    destroy_on_close = True
    deferred: list = []   # closed, not yet destroyed (destroy_on_close False)

    def __init__(self, domain_id: int, state=False, command=False, estimate=False,
                 complete=False):
        """``complete``: take every state and command (reliable, TAP_DEPTH deep) for a
        trajectory from them; else the newest only (best effort), as a control node."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        from sea_msgs.msg import ActuatorState, DisturbanceEstimate, MotorTorqueCommand
        self._rclpy = rclpy
        discovery_profile()   # its tap hears a newcomer as soon as the nodes do
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("chaos_monitor", context=self.ctx)
        self.diags, self.states, self.commands, self.estimates = [], [], [], []
        self.last_state = None
        self.values: dict[str, dict] = {}   # node -> the last value of each of its keys
        self.own_states: set = set()   # (run_id, seq) of the states this node published
        qos = control_qos(TAP_DEPTH) if complete else input_qos("realtime")
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, 50)
        if state:
            self.node.create_subscription(ActuatorState, STATE, self._on_state, qos)
        if command:
            self.node.create_subscription(MotorTorqueCommand, COMMAND, lambda m: self.commands
                                          .append((time.monotonic(), m.seq,
                                                   getattr(m, "run_id", 0),
                                                   getattr(m, "controller_id", ""),
                                                   m.motor_torque)), qos)
        if estimate:
            self.node.create_subscription(DisturbanceEstimate, DISTURBANCE, lambda m:
                                          self.estimates.append((time.monotonic(), m.seq,
                                                                 getattr(m, "run_id", 0))),
                                          qos)
        self._pubs = {}
        # the events executor: a complete tap takes 2000 messages a second in Python
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._halt.is_set() and self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                break

    def _on_diag(self, msg) -> None:
        now = time.monotonic()
        for s in msg.status:
            self.diags.append((s.name, int.from_bytes(s.level, "little")
                               if isinstance(s.level, bytes) else int(s.level), s.message, now))
            # merged: a status without some values (a node shutting down) keeps the last
            self.values.setdefault(s.name, {}).update({kv.key: kv.value for kv in s.values})

    def _on_state(self, msg) -> None:
        self.last_state = msg
        self.states.append((time.monotonic(), msg.seq, getattr(msg, "run_id", 0),
                            msg.spring_torque, msg.applied_motor_torque,
                            msg.answered_command_seq))

    def publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def publish(self, topic: str, msg) -> None:
        """Publish ``msg`` on ``topic`` (its state tap hears it too: ``own_states``)."""
        if topic == STATE:
            self.own_states.add((getattr(msg, "run_id", 0), msg.seq))
        if topic not in self._pubs:
            self._pubs[topic] = self.node.create_publisher(type(msg), topic, control_qos())
        self._pubs[topic].publish(msg)

    def set_parameters(self, node: str, params, timeout_s: float = 2.0) -> list:
        """SetParameters on ``node``; [(name, successful, reason)], reason 'timeout'."""
        from rcl_interfaces.srv import SetParameters
        client = self.node.create_client(SetParameters, f"{node}/set_parameters")
        out = []
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return [(p.name, False, "service not available") for p in params]
            for p in params:
                fut = client.call_async(SetParameters.Request(parameters=[p.to_parameter_msg()]))
                t_end = time.monotonic() + timeout_s
                while not fut.done() and time.monotonic() < t_end:
                    time.sleep(0.005)
                if not fut.done():
                    out.append((p.name, False, "timeout"))
                    continue
                r = fut.result().results[0]
                out.append((p.name, r.successful, r.reason))
        finally:
            self.node.destroy_client(client)
        return out

    def trigger(self, service: str, timeout_s: float = 2.0) -> tuple[bool, str]:
        """Call the std_srvs/Trigger ``service``: (success, message); (False, why) when
        it is not there or does not answer within ``timeout_s``."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return False, f"{service} not available"
            fut = client.call_async(Trigger.Request())
            t_end = time.monotonic() + timeout_s
            while not fut.done() and time.monotonic() < t_end:
                time.sleep(0.005)
            if not fut.done():
                return False, f"{service}: no answer within {timeout_s:g} s"
            r = fut.result()
            return bool(r.success), r.message
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Stop spinning, and destroy the node and its participant (unless
        ``destroy_on_close`` is False: then ``destroy`` is left to the caller, in
        ``deferred``)."""
        self._halt.set()
        self._thread.join(timeout=2)
        if not self.destroy_on_close:
            Monitor.deferred.append(self)
            return
        self.destroy()

    def destroy(self) -> None:
        try:
            self.ex.shutdown(timeout_sec=1)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.ctx)
