"""Header stamps from simulated time, and the tracing mode's stamps of each hop.

Lockstep runs stamp headers with k * T_s (``set_stamp``). Tracing (``--trace
DIR`` of bring-up, i.e. ``SEA_TRACE_DIR`` in a node's environment) adds, per
sample ``seq`` of each control topic, host-monotonic stamps (CLOCK_MONOTONIC is
one clock for every process of a host) taken around the rclpy calls:

* publish: before and after ``Publisher.publish`` (serialise + hand to DDS);
* take: when the receiving process's executor loop was last free to take work
  (``free``), when the callback started (``entry``) and ended (``exit``);
* tick: the plant's real-time tick (the executor loop calls it).

A hop S --topic--> R for sample k then splits into: publish (S's publish call:
its CPU cost to S), queued (R busy with other work after S began to publish),
delivery (from the later of the two to R's callback: serialisation, DDS transport
and the executor's wake-up; counted from the publish call's start because R
can run before S's call has returned; with the EventsExecutor rclpy gives no
per-message middleware stamps, so transport and wake-up come as one interval:
the same hop inside one process, composed, has no inter-process transport, and
the difference is the transport), callback (R's callback), compute (R's callback
less its own publish calls). ``breakdown`` computes that per hop from the files
the processes wrote.

The stamps are recorded without touching the nodes: ``install`` wraps rclpy's
``Node.create_publisher`` and ``Node.create_subscription`` for the control
topics in this process (only when tracing). It costs a few microseconds per
message itself; compare traced runs with traced runs.
"""
from __future__ import annotations

import bisect
import os
import time
from pathlib import Path

import numpy as np

from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE

__all__ = ["set_stamp", "stamp_parts", "TRACE_ENV", "TRACED_TOPICS", "Tracer", "install", "uninstall",
           "active_tracer",
           "load_traces", "breakdown"]

TRACE_ENV = "SEA_TRACE_DIR"
TRACED_TOPICS = (STATE, REFERENCE, COMMAND, DISTURBANCE)
TICK = "tick"


def stamp_parts(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a stamp at ``t`` >= 0 seconds, the nanoseconds rounded."""
    sec = int(t)
    return sec, min(int(round((t - sec) * 1e9)), 999_999_999)


def set_stamp(header, t: float) -> None:
    """Set ``header.stamp`` to ``t`` seconds."""
    header.stamp.sec, header.stamp.nanosec = stamp_parts(t)


_now = time.monotonic_ns


class Tracer:
    """The stamps of one process, in monotonic nanoseconds."""

    def __init__(self):
        self.pubs: list[tuple] = []    # (node, topic, seq, t0, t1)
        self.takes: list[tuple] = []   # (node, topic, seq, free, entry, exit)
        self.free = _now()             # when the executor loop last became free

    # -- recording --------------------------------------------------------------
    def loop_free(self) -> None:
        """The executor loop is about to wait for (or take) its next piece of work."""
        self.free = _now()

    def wrap_callback(self, node: str, topic: str, callback):
        takes = self.takes

        def traced(msg):
            entry = _now()
            free = self.free
            try:
                callback(msg)
            finally:
                # a raw subscription's bytes: the seq its decoding callback read
                seq = getattr(msg, "seq", None)
                takes.append((node, topic, getattr(callback, "last_seq", -1) if seq is None
                              else seq, free, entry, _now()))
        return traced

    def tick(self, node: str, seq: int, entry: int) -> None:
        self.takes.append((node, TICK, seq, self.free, entry, _now()))

    def publisher_class(self, base, node: str, topic: str):
        pubs = self.pubs

        class TracedPublisher(base):
            def publish(self, msg):
                t0 = _now()
                super().publish(msg)
                pubs.append((node, topic, getattr(msg, "seq", -1), t0, _now()))
        return TracedPublisher

    # -- saving ------------------------------------------------------------------
    def save(self, folder, label: str) -> Path:
        path = Path(folder) / f"{label}-{os.getpid()}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, pubs=_table(self.pubs, 5), takes=_table(self.takes, 6))
        return path


def _table(rows, width: int) -> np.ndarray:
    return np.array(rows, dtype=object).reshape(-1, width)


_TRACER: Tracer | None = None


def active_tracer() -> Tracer | None:
    return _TRACER


def install(folder=None) -> Tracer | None:
    """Start tracing this process's control topics when ``folder`` (default: the
    ``SEA_TRACE_DIR`` environment variable) is set; the tracer, else None."""
    global _TRACER
    folder = folder or os.environ.get(TRACE_ENV)
    if not folder:
        return None
    if _TRACER is not None:
        return _TRACER
    from rclpy.node import Node
    from rclpy.publisher import Publisher
    tracer = _TRACER = Tracer()
    tracer.folder = folder
    create_publisher, create_subscription = Node.create_publisher, Node.create_subscription

    def traced_publisher(self, msg_type, topic, qos_profile, **kw):
        if topic in TRACED_TOPICS:
            kw["publisher_class"] = tracer.publisher_class(
                kw.get("publisher_class", Publisher), self.get_name(), topic)
        return create_publisher(self, msg_type, topic, qos_profile, **kw)

    def traced_subscription(self, msg_type, topic, callback, qos_profile, **kw):
        if topic in TRACED_TOPICS:
            callback = tracer.wrap_callback(self.get_name(), topic, callback)
        return create_subscription(self, msg_type, topic, callback, qos_profile, **kw)

    Node.create_publisher = traced_publisher
    Node.create_subscription = traced_subscription
    tracer.restore = lambda: (setattr(Node, "create_publisher", create_publisher),
                              setattr(Node, "create_subscription", create_subscription))
    return tracer


def uninstall() -> None:
    """Stop tracing nodes created from now on (tests; a node process never needs it)."""
    global _TRACER
    if _TRACER is not None:
        _TRACER.restore()
        _TRACER = None


# -- analysis -----------------------------------------------------------------------
def load_traces(folder) -> tuple[list, list]:
    """(publish rows, take rows) of every process that wrote to ``folder``."""
    pubs, takes = [], []
    for path in sorted(Path(folder).glob("*.npz")):
        with np.load(path, allow_pickle=True) as data:
            pubs += [tuple(r) for r in data["pubs"]]
            takes += [tuple(r) for r in data["takes"]]
    return pubs, takes


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if not v.size:
        return {"median": float("nan"), "p99": float("nan")}
    return {"median": round(float(np.median(v)), 1), "p99": round(float(np.percentile(v, 99)), 1)}


def breakdown(pubs, takes, skip: int = 0) -> dict:
    """Per hop ``"S>R:topic"`` the medians and p99 [us] of publish, queued,
    delivery, callback and compute (see the module's docstring), and ``n`` (the
    samples joined); per node its tick or callback ``compute`` [us]. Samples with
    seq < ``skip`` (start-up) are left out. A sample published twice (a resend)
    counts with its last publish before the callback."""
    pub_at: dict = {}
    for node, topic, seq, t0, t1 in pubs:
        if seq >= skip:
            pub_at.setdefault((topic, seq), []).append((t0, t1, node))
    by_node: dict = {}   # node -> (sorted publish starts, their ends)
    for node, topic, seq, t0, t1 in sorted(pubs, key=lambda r: r[3]):
        starts, ends = by_node.setdefault(node, ([], []))
        starts.append(t0)
        ends.append(t1)
    hops: dict = {}
    compute: dict = {}
    for node, topic, seq, free, entry, exit_ in takes:
        if seq < skip:
            continue
        inside = 0   # this callback's own publish calls
        starts, ends = by_node.get(node, ((), ()))
        i = bisect.bisect_left(starts, entry)
        while i < len(starts) and ends[i] <= exit_:
            inside += ends[i] - starts[i]
            i += 1
        kind = "tick" if topic == TICK else topic
        compute.setdefault(f"{node}:{kind}", []).append((exit_ - entry - inside) / 1e3)
        if topic == TICK:
            continue
        sent = [p for p in pub_at.get((topic, seq), ()) if p[0] <= entry]
        if not sent:
            continue
        t0, t1, sender = sent[-1]
        row = hops.setdefault(f"{sender}>{node}:{topic}",
                              {k: [] for k in ("publish", "queued", "delivery", "callback",
                                               "compute", "total")})
        row["publish"].append((t1 - t0) / 1e3)
        row["queued"].append(max(0, free - t0) / 1e3)
        row["delivery"].append((entry - max(t0, free)) / 1e3)
        row["callback"].append((exit_ - entry) / 1e3)
        row["compute"].append((exit_ - entry - inside) / 1e3)
        row["total"].append((exit_ - t0) / 1e3)
    out = {"hops_us": {h: {**{k: _stats(v) for k, v in row.items()}, "n": len(row["publish"])}
                       for h, row in sorted(hops.items())},
           "compute_us": {k: _stats(v) for k, v in sorted(compute.items())}}
    return out
