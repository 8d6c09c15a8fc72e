"""The tracing mode's stamps (sea_control.nodes.stamps) and the process-group entry
point's argument rules (sea_control.nodes.group)."""
import os
import time

import pytest

from sea_control.nodes import stamps

US = 1000  # ns


def test_breakdown_splits_a_hop_into_its_parts():
    # plant publishes state 5 from t=0 to 30 us; the controller's loop was busy
    # until 50 us, its callback ran 80..200 us, of which 40 us publishing command 5
    pubs = [("plant", "state", 5, 0, 30 * US), ("controller", "command", 5, 150 * US, 190 * US)]
    takes = [("controller", "state", 5, 50 * US, 80 * US, 200 * US),
             ("plant", "command", 5, 100 * US, 260 * US, 270 * US),
             ("plant", stamps.TICK, 5, -10 * US, -5 * US, 40 * US)]
    out = stamps.breakdown(pubs, takes)
    hop = out["hops_us"]["plant>controller:state"]
    assert hop["publish"]["median"] == 30 and hop["queued"]["median"] == 50
    assert hop["delivery"]["median"] == 30 and hop["callback"]["median"] == 120
    assert hop["compute"]["median"] == 80 and hop["total"]["median"] == 200 and hop["n"] == 1
    back = out["hops_us"]["controller>plant:command"]
    assert back["queued"]["median"] == 0 and back["delivery"]["median"] == 110
    # the plant's tick: 45 us, of which its 30 us state publish
    assert out["compute_us"]["plant:tick"]["median"] == 15


def test_breakdown_leaves_out_start_up_and_unmatched_samples():
    pubs = [("plant", "state", 0, 0, 10), ("plant", "state", 1, 100, 110)]
    takes = [("dob", "state", 0, 0, 20, 30), ("dob", "state", 1, 0, 120, 130),
             ("dob", "state", 2, 0, 220, 230)]   # seq 2 never published: not joined
    assert stamps.breakdown(pubs, takes, skip=1)["hops_us"]["plant>dob:state"]["n"] == 1


@pytest.mark.skipif(not os.environ.get("SEA_ENV"), reason="needs the ROS env")
def test_install_stamps_every_publish_and_callback_of_a_control_topic(tmp_path):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from sea_msgs.msg import ActuatorState

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")) % 100 + 1)
    tracer = stamps.install(tmp_path)
    try:
        node = Node("tracee", context=context)
        got = []
        pub = node.create_publisher(ActuatorState, "state", 10)
        node.create_subscription(ActuatorState, "state", lambda m: got.append(m.seq), 10)
        untraced = node.create_publisher(ActuatorState, "elsewhere", 10)
        ex = EventsExecutor(context=context)
        ex.add_node(node)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for k in range(3):
            pub.publish(ActuatorState(seq=k))
            untraced.publish(ActuatorState(seq=k))
        while len(got) < 3 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        node.destroy_node()
    finally:
        stamps.uninstall()
        rclpy.try_shutdown(context=context)
    assert got == [0, 1, 2]
    assert [(r[0], r[1], r[2]) for r in tracer.pubs] == [("tracee", "state", k) for k in range(3)]
    assert [r[2] for r in tracer.takes] == [0, 1, 2]
    assert all(t0 <= t1 for *_, t0, t1 in tracer.pubs)
    assert all(entry <= exit_ for *_, entry, exit_ in tracer.takes)
    path = tracer.save(tmp_path, "tracee")
    pubs, takes = stamps.load_traces(path.parent)
    assert stamps.breakdown(pubs, takes)["hops_us"]["tracee>tracee:state"]["n"] == 3
    assert Node.create_publisher.__name__ == "create_publisher"  # uninstalled


def test_group_arguments():
    group = pytest.importorskip("sea_control.nodes.group")
    assert group.parse_nodes(["dob=sea_control.nodes.dob_node"]) == \
        [("dob", "sea_control.nodes.dob_node")]
    for bad, needle in ((["dob"], "NAME=MODULE"), (["a=x", "a=y"], "twice"), ([], "no --node")):
        with pytest.raises(ValueError, match=needle):
            group.parse_nodes(bad)
    assert group.main(["--node", "x=sea_control.processes"]) == 2  # no node class in it
