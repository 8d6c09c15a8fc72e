"""Nodes of one process talk without DDS (sea_control.nodes.intra): each local
subscriber gets each message once, as the object; DDS carries it only for an
outside subscriber (another rclpy Context here: another DDS participant), which
gets every message; off installs nothing."""
import json
import os
import subprocess
import sys
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_msgs.msg import ActuatorState  # noqa: E402

from sea_control.nodes import intra  # noqa: E402
from sea_control.topics import STATE, control_qos  # noqa: E402


def test_an_unknown_intra_mode_is_refused():
    with pytest.raises(ValueError, match="on or off"):
        intra.install("zerocopy")


def test_off_installs_nothing():
    from rclpy.node import Node
    before = (Node.create_publisher, Node.create_subscription, Node.destroy_subscription)
    assert intra.install("off") is None
    assert intra.active() is None
    assert (Node.create_publisher, Node.create_subscription, Node.destroy_subscription) == before


def _state(k: int, run_id: int = 7) -> ActuatorState:
    msg = ActuatorState(seq=k, run_id=run_id, deflection=k * 1e-3)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, k * 1_000_000
    return msg


def test_local_subscribers_get_each_message_once_and_an_outside_one_gets_every_message(domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    inside, outside = rclpy.Context(), rclpy.Context()
    dom = domain % 100 + 1
    rclpy.init(context=inside, domain_id=dom)
    rclpy.init(context=outside, domain_id=dom)
    reg = intra.install("on")
    assert reg is not None
    try:
        plant = Node("plant", context=inside)
        pub = plant.create_publisher(ActuatorState, STATE, control_qos())
        got = {"a": [], "b": [], "knee": [], "outside": []}
        objects = []
        a = Node("a", context=inside)
        sub_a = a.create_subscription(ActuatorState, STATE,
                                      lambda m: (got["a"].append(m.seq), objects.append(m)),
                                      control_qos())
        b = Node("b", context=inside)
        sub_b = b.create_subscription(ActuatorState, STATE,
                                      lambda m: got["b"].append(m.seq), control_qos())
        knee = Node("b", namespace="knee", context=inside)   # /knee/state is not /state
        knee.create_subscription(ActuatorState, STATE, lambda m: got["knee"].append(m.seq),
                                 control_qos())
        ex_in = SingleThreadedExecutor(context=inside)
        for n in (plant, a, b, knee):
            ex_in.add_node(n)
        ex_out = SingleThreadedExecutor(context=outside)

        def turn(t=0.01):
            reg.deliver()
            ex_in.spin_once(timeout_sec=0.0 if reg.pending else t)
            ex_out.spin_once(timeout_sec=0.0)

        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
            turn()
        assert pub.get_subscription_count() == 2   # a and b, over DDS too

        # 1. only local subscribers: nothing on DDS, the object itself, once each
        sent = [_state(k) for k in range(20)]
        for burst in (sent[:10], sent[10:]):   # a burst of at most the depth (10)
            for m in burst:
                pub.publish(m)
            assert reg.pending and len(got["a"]) == burst[0].seq   # not inside publish
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                turn()
        assert got["a"] == got["b"] == list(range(20))
        assert all(x is y for x, y in zip(objects, sent))
        assert reg.counts["dds_publishes"] == 0
        assert reg.counts["local_only_publishes"] == 20
        assert got["knee"] == []

        # 2. an outside subscriber: DDS once per message, its copy dropped locally
        watcher = Node("recorder", context=outside)
        sub_w = watcher.create_subscription(ActuatorState, STATE,
                                            lambda m: got["outside"].append(m.seq), control_qos())
        ex_out.add_node(watcher)
        deadline = time.monotonic() + 30
        # matching is seen from each side at its own time: wait for both ends
        while (pub.get_subscription_count() < 3 or sub_w.get_publisher_count() < 1) and \
                time.monotonic() < deadline:
            turn()
        assert pub.get_subscription_count() == 3
        for k in range(20, 60):   # one at a time: depth 10 on every reader
            pub.publish(_state(k))
            n = k - 19
            while (len(got["outside"]) < n or reg.counts["dds_copies_dropped"] < 2 * n) and \
                    time.monotonic() < deadline:
                turn()
        end = time.monotonic() + 0.5   # anything late would come now
        while time.monotonic() < end:
            turn()
        assert got["outside"] == list(range(20, 60))
        assert got["a"] == got["b"] == list(range(60))
        assert reg.counts["dds_publishes"] == 40
        assert reg.counts["dds_copies_dropped"] == 80   # a's and b's DDS copies
        assert got["knee"] == []

        # 3. an outside publisher still reaches the local subscribers (over DDS)
        deadline = time.monotonic() + 20
        other_plant = Node("other_plant", context=outside)
        other = other_plant.create_publisher(ActuatorState, STATE, control_qos())
        while (other.get_subscription_count() < 3 or sub_a.get_publisher_count() < 2
               or sub_b.get_publisher_count() < 2) and time.monotonic() < deadline:
            turn()
        other.publish(_state(5, run_id=99))   # a seq this process sent, another run
        while min(len(got["a"]), len(got["b"])) < 61 and time.monotonic() < deadline:
            turn()
        assert got["a"][-1] == got["b"][-1] == 5 and len(got["a"]) == 61

        ex_in.shutdown()
        ex_out.shutdown()
    finally:
        intra.uninstall()
        rclpy.try_shutdown(context=inside)
        rclpy.try_shutdown(context=outside)


def test_dds_inputs_tells_whether_a_local_subscription_has_a_publisher_outside(domain):
    """The runner's quiet turns rest on it (False only while every control input of
    the process has its publisher here), the controller's state watch on local_only."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    inside, outside = rclpy.Context(), rclpy.Context()
    dom = domain % 100 + 1
    rclpy.init(context=inside, domain_id=dom)
    rclpy.init(context=outside, domain_id=dom)
    reg = intra.install("on")
    try:
        plant = Node("plant", context=inside)
        plant.create_publisher(ActuatorState, STATE, control_qos())
        controller = Node("controller", context=inside)
        sub = controller.create_subscription(ActuatorState, STATE, lambda m: None,
                                             control_qos())
        ex = SingleThreadedExecutor(context=inside)
        ex.add_node(plant)
        ex.add_node(controller)
        deadline = time.monotonic() + 20
        while sub.get_publisher_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        assert not reg.dds_inputs()
        assert not reg.dds_inputs([plant, controller])
        assert intra.local_only(sub)        # the controller's state watch stands down
        from std_msgs.msg import Int64
        probe = controller.create_subscription(Int64, "probe", lambda m: None, 10)
        assert reg.dds_inputs([plant, controller])   # another topic: only over DDS
        controller.destroy_subscription(probe)
        knee = Node("controller", namespace="knee", context=inside)   # /knee/state: nobody here
        knee_sub = knee.create_subscription(ActuatorState, STATE, lambda m: None, control_qos())
        assert reg.dds_inputs()
        assert not intra.local_only(knee_sub)   # no publisher here: it would come over DDS
        knee.destroy_subscription(knee_sub)
        assert not reg.dds_inputs()
        # a subscriber outside (a recorder, a tool): what is published goes on DDS too,
        # and its copies come back to the local subscription's DDS reader, an executor
        # event each: input from DDS until a look finds nothing published since
        tool = Node("tool", context=outside)   # raw: not entered as a local one
        tool.create_subscription(ActuatorState, STATE, lambda m: None, control_qos(), raw=True)
        state_pub = next(p for p in plant.publishers if p.topic_name == "/state")
        while state_pub.get_subscription_count() < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        assert not reg.dds_inputs()      # nothing published yet
        state_pub.publish(_state(1))
        assert reg.dds_inputs()
        assert not reg.dds_inputs()      # nothing published since that look
        other = Node("other_plant", context=outside)
        other.create_publisher(ActuatorState, STATE, control_qos())
        while sub.get_publisher_count() < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        assert reg.dds_inputs()
        assert not intra.local_only(sub)
        ex.shutdown()
    finally:
        intra.uninstall()
        rclpy.try_shutdown(context=inside)
        rclpy.try_shutdown(context=outside)


def test_a_local_keep_last_depth_holds_the_newest():
    reg = intra.Registry()
    s = intra._Local(depth=1, node="controller")
    s.callback = []
    got = []
    s.callback = got.append
    for k in range(5):
        reg.enqueue([s], k)
    assert reg.deliver() == 1 and got == [4]
    assert reg.counts["local_overflow"] == 4 and not reg.pending


TICK_LOOP = """
import json, math, sys
from rclpy.node import Node
from sea_msgs.msg import ActuatorState, MotorTorqueCommand
from sea_control.nodes import runner
from sea_control.topics import COMMAND, STATE, control_qos

spins = [0]
make = runner.make_executor
class Counting:
    def __init__(self, ex): self.ex = ex
    def __getattr__(self, name): return getattr(self.ex, name)
    def spin_once(self, timeout_sec=None):
        spins[0] += 1
        return self.ex.spin_once(timeout_sec=timeout_sec)
runner.make_executor = lambda kind="events": Counting(make(kind))

TICKS = 300

class Ticker(Node):
    # a real-time tick that is always due: the process has fallen behind for good
    def __init__(self):
        super().__init__("plant")
        self.pub = self.create_publisher(ActuatorState, STATE, control_qos())
        self.create_subscription(MotorTorqueCommand, COMMAND, self.on_answer, control_qos())
        self.k, self.answered, self.lags, self.finished = 0, -1, [], False

    def on_answer(self, msg):
        self.answered = max(self.answered, msg.seq)

    def next_deadline(self):
        return -math.inf if not self.finished else math.inf

    def on_deadline(self):
        if self.finished:
            return
        if self.k > 0:
            self.lags.append(self.k - 1 - self.answered)  # 0: tick k-1 answered in time
        if self.k == TICKS:
            self.finished = True
            print(json.dumps({"lags": self.lags, "spins": spins[0]}), flush=True)
            return
        self.pub.publish(ActuatorState(seq=self.k))
        self.k += 1

class Answerer(Node):
    def __init__(self):
        super().__init__("controller")
        self.pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        self.create_subscription(ActuatorState, STATE,
                                 lambda m: self.pub.publish(MotorTorqueCommand(seq=m.seq)),
                                 control_qos())

sys.exit(runner.run_nodes([Ticker, Answerer], ["--ros-args"],
                          until=lambda nodes: nodes[0].finished))
"""


@pytest.mark.parametrize("switch", ["on", "off"])
def test_a_tick_runs_only_after_the_answers_to_the_one_before_locally(switch, tmp_path, domain):
    """runner's order holds with local delivery: the answers to tick k (state ->
    controller -> command -> plant, in the queue) before tick k + 1; nothing on DDS.
    With every input local, the loop ticks without spinning DDS each period (a spin
    every runner.HOUSEKEEPING_S); without local delivery it spins at least once a tick."""
    proc = subprocess.run([sys.executable, "-c", TICK_LOOP], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, ROS_DOMAIN_ID=str(domain),
                                               ROS_AUTOMATIC_DISCOVERY_RANGE="OFF",
                                               SEA_INTRA=switch, SEA_INTRA_STATS=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    lags = out["lags"]
    assert len(lags) == 300
    assert max(lags) == 0, lags
    if switch == "on":
        assert out["spins"] < 100, out["spins"]
    else:
        assert out["spins"] >= 300, out["spins"]
    stats = list(tmp_path.glob("intra-*.json"))
    if switch == "off":
        assert stats == []
        return
    counts = json.loads(stats[0].read_text())
    assert counts["local_deliveries"] == 600
    assert counts["dds_publishes"] == 0 and counts["local_only_publishes"] == 600


@pytest.mark.parametrize("which", ["controller", "dob"])
def test_a_message_handed_over_does_not_change_after_its_publish(which, domain):
    """The controller and the DOB once reused one message for every answer: handed
    over by reference, a subscriber's message would change under it."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from sea_control.nodes.controller_node import ControllerNode
    from sea_control.nodes.dob_node import DobNode
    from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE
    from sea_msgs.msg import DisturbanceEstimate, ForceReference, MotorTorqueCommand
    from rclpy.parameter import Parameter

    context = rclpy.Context()
    rclpy.init(args=["--ros-args"], context=context, domain_id=domain % 100 + 1)
    reg = intra.install("on")
    try:
        ns = f"/intra_{which}_{os.getpid()}"
        lockstep = [Parameter("clock_mode", value="lockstep")]
        if which == "controller":
            node = ControllerNode(namespace=ns, context=context, parameter_overrides=[
                Parameter("mode", value="mpc_dob"), *lockstep])
            out_type, out_topic = MotorTorqueCommand, COMMAND
        else:
            node = DobNode(namespace=ns, context=context, parameter_overrides=lockstep)
            out_type, out_topic = DisturbanceEstimate, DISTURBANCE
        io = rclpy.create_node("io", namespace=ns, context=context)
        q = control_qos()
        ref_pub = io.create_publisher(ForceReference, REFERENCE, q)
        est_pub = io.create_publisher(DisturbanceEstimate, DISTURBANCE, q)
        state_pub = io.create_publisher(ActuatorState, STATE, q)
        kept = []
        io.create_subscription(out_type, out_topic,
                               lambda m: kept.append((m, m.seq, m.header.stamp.nanosec)), q)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        ex.add_node(io)
        for k in range(30):
            if which == "controller":
                ref_pub.publish(ForceReference(seq=k, run_id=3, deflection=1e-3))
                est_pub.publish(DisturbanceEstimate(seq=k, run_id=3, valid=True))
            state = _state(k, run_id=3)
            state.valid = True
            state_pub.publish(state)
            deadline = time.monotonic() + 10
            while len(kept) <= k and time.monotonic() < deadline:
                reg.deliver()
                ex.spin_once(timeout_sec=0.0 if reg.pending else 0.01)
        assert reg.counts["dds_publishes"] == 0 and reg.counts["local_deliveries"] > 0
        assert [s for _, s, _ in kept] == list(range(30))
        assert [(m.seq, m.header.stamp.nanosec) for m, _, _ in kept] == \
            [(s, ns_) for _, s, ns_ in kept]
        assert len({id(m) for m, _, _ in kept}) == 30
        ex.shutdown()
        node.destroy_node()
        io.destroy_node()
    finally:
        intra.uninstall()
        rclpy.try_shutdown(context=context)


UNMATCHED = """
import json, sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sea_msgs.msg import ActuatorState
from sea_control.nodes import intra
from sea_control.processes import discovery_profile, ignores_local_endpoints
from sea_control.topics import STATE, control_qos

profile = discovery_profile(local_delivery=True)
reg = intra.install("on", local_matched=not ignores_local_endpoints(profile))
inside, outside = rclpy.Context(), rclpy.Context()
rclpy.init(context=inside)
rclpy.init(context=outside)
plant = Node("plant", context=inside)
pub = plant.create_publisher(ActuatorState, STATE, control_qos())
got = {"a": [], "b": [], "outside": []}
a = Node("a", context=inside)
sub_a = a.create_subscription(ActuatorState, STATE, lambda m: got["a"].append(m.seq),
                              control_qos())
b = Node("b", context=inside)
b.create_subscription(ActuatorState, STATE, lambda m: got["b"].append(m.seq), control_qos())
watcher = Node("recorder", context=outside)
sub_w = watcher.create_subscription(ActuatorState, STATE,
                                    lambda m: got["outside"].append(m.seq), control_qos())
ex_in, ex_out = SingleThreadedExecutor(context=inside), SingleThreadedExecutor(context=outside)
for n in (plant, a, b):
    ex_in.add_node(n)
ex_out.add_node(watcher)

def turn():
    reg.deliver()
    ex_in.spin_once(timeout_sec=0.0 if reg.pending else 0.005)
    ex_out.spin_once(timeout_sec=0.0)

deadline = time.monotonic() + 30
while (pub.get_subscription_count() < 1 or sub_w.get_publisher_count() < 1) and \\
        time.monotonic() < deadline:
    turn()
for k in range(40):
    m = ActuatorState()
    m.seq = k
    pub.publish(m)
    while len(got["outside"]) < k + 1 and time.monotonic() < deadline:
        turn()
end = time.monotonic() + 0.5   # a copy that came back would come now
while time.monotonic() < end:
    turn()
print(json.dumps({"got": got, "counts": reg.counts, "local_matched": reg.local_matched,
                  "matched": pub.get_subscription_count(),
                  "reached": intra.matched_subscriptions(pub),
                  "publishers_of_a": intra.matched_publishers(sub_a)}))
"""


@pytest.mark.parametrize("profile", ["local_delivery", "exported_discovery"])
def test_under_the_local_delivery_profile_nothing_published_comes_back(profile, domain):
    """config/fastdds_local_delivery.xml (processes.discovery_profile(local_delivery=
    True)): DDS does not match the process's own endpoints, so an outside subscriber
    still gets every message, once, the local ones get theirs locally, and no DDS
    copy comes back to be dropped. With the discovery profile exported in its place
    (the user's wins) the copies come back and are dropped, as before."""
    from sea_control.params import config_dir
    from sea_control.processes import DDS_PROFILE_ENV
    env = {k: v for k, v in os.environ.items() if k != DDS_PROFILE_ENV}
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if profile == "exported_discovery":
        env[DDS_PROFILE_ENV] = str(config_dir() / "fastdds_discovery.xml")
    proc = subprocess.run([sys.executable, "-c", UNMATCHED], capture_output=True, text=True,
                          timeout=90, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    got, counts = out["got"], out["counts"]
    assert got["outside"] == got["a"] == got["b"] == list(range(40))
    assert counts["dds_publishes"] == 40
    assert out["reached"] == 3 and out["publishers_of_a"] == 1
    if profile == "local_delivery":
        assert out["local_matched"] is False
        assert out["matched"] == 1                  # the outside reader only
        assert counts["dds_copies_dropped"] == 0
    else:
        assert out["local_matched"] is True
        assert out["matched"] == 3                  # a, b and the outside reader
        assert counts["dds_copies_dropped"] == 80   # a's and b's copies
