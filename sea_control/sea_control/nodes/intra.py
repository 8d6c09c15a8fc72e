"""Nodes of one process talk without DDS: a message goes to the local subscribers'
callbacks as the object itself, as rclcpp's intra-process communication does (rclpy
has none).

``install`` (``SEA_INTRA=on|off`` in a node's environment; default on) wraps
rclpy's ``Node.create_publisher`` and ``Node.create_subscription`` for the control
topics (``topics.py``: state, reference, command, disturbance_estimate) of this
process. Every typed subscription to one of them is entered in a per-process
registry under its resolved topic name (``/knee/state`` is not ``/state``) and its
rclpy Context (another Context is another DDS participant: outside, as another
process). ``publish(msg)`` then

* queues ``(msg, subscription)`` for each local subscription; the runner's loop
  delivers the queue (``deliver``) before each ``spin_once``, FIFO, including what
  the callbacks publish, at most ``LOCAL_LIMIT`` per call, and spins with timeout 0
  while the queue is not empty (``sea_control.nodes.runner``). Never inline inside
  ``publish``: no re-entrancy. A subscription's QoS depth holds as on DDS (KEEP_LAST:
  a newer message for it replaces the oldest still queued, ``local_overflow``).
* publishes on DDS only when the publisher has a matched subscription outside
  this process: a recorder, a tool, a node in another process or on another host.
  Then once, not per local subscriber.

The local subscriptions keep their DDS subscriptions, so an outside publisher still
reaches them (a second controller in another process is still seen, and refused, by
the plant). Whether DDS matches this process's own endpoints with each other is the
process's Fast DDS profile's choice (``Registry.local_matched``, from
``processes.ignores_local_endpoints``):

* unmatched (``config/fastdds_local_delivery.xml``, what ``python -m
  sea_control.nodes.group`` runs under): a publisher's matched subscriptions are
  all outside, and nothing this process publishes on DDS comes back to it;
* matched (Fast DDS's default; a process of one node, or a profile of the user's):
  ``get_subscription_count`` includes the local subscriptions, so DDS is used when
  it outnumbers them, and the DDS copy of a message this process published comes
  back to each of its own readers of the topic. There it is dropped: each topic
  keeps a ring of the identities of its last ``RING`` messages published on DDS
  (seq, run_id, controller_id, header stamp) and a DDS message whose identity is in
  it is dropped (``dds_copies_dropped``). Those copies are events of the process's
  executor: ``Registry.dds_inputs`` counts them as input from DDS, so the runner's
  loop spins for them (no quiet turns while a subscriber outside is served).

A message handed over by reference must not change after ``publish``: the nodes
allocate a new message per publish.

With ``SEA_WIRE=raw`` as well, local delivery passes the typed object; the DDS side
stays raw (the publisher encodes only what goes to DDS, the DDS copy is decoded by
wire's flat decoder before its identity is read). With tracing (``SEA_TRACE_DIR``)
a local delivery is stamped as a take (its "delivery" is the time in the queue); a
dropped DDS copy is stamped too (the tracer sits inside).

``off`` installs nothing: today's behaviour exactly.
"""
from __future__ import annotations

import json
import operator
import os
from collections import deque

from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE

__all__ = ["INTRA_ENV", "INTRA_STATS_ENV", "INTRA_TOPICS", "LOCAL_LIMIT", "RING", "DEFAULT",
           "Registry", "install", "uninstall", "active", "mode", "local_only",
           "matched_subscriptions", "matched_publishers", "save_stats"]

INTRA_ENV = "SEA_INTRA"
INTRA_STATS_ENV = "SEA_INTRA_STATS"   # a folder: each process's counts at its end (tests)
INTRA_TOPICS = (STATE, REFERENCE, COMMAND, DISTURBANCE)
DEFAULT = "on"
LOCAL_LIMIT = 64   # deliveries per call at most: a lockstep chain still lets the loop spin
RING = 128         # identities per topic of the messages published on DDS


def mode(value: str | None = None) -> str:
    """``value`` (default: ``SEA_INTRA``, else DEFAULT) checked: on or off."""
    value = value or os.environ.get(INTRA_ENV) or DEFAULT
    if value not in ("on", "off"):
        raise ValueError(f"{INTRA_ENV}={value!r}: on or off")
    return value


_IDENTITY_FIELDS = ("seq", "run_id", "controller_id", "header.stamp.sec",
                    "header.stamp.nanosec")
_identities: dict = {}


def _identity(msg_type):
    """A function msg -> the identity of a message of this type."""
    get = _identities.get(msg_type)
    if get is None:
        fields = msg_type.get_fields_and_field_types()
        get = _identities[msg_type] = operator.attrgetter(
            *[f for f in _IDENTITY_FIELDS if f.split(".")[0] in fields])
    return get


class _Ring:
    """The last ``size`` identities (an ordered set)."""
    __slots__ = ("keys", "size")

    def __init__(self, size: int = RING):
        self.keys: dict = {}
        self.size = size

    def add(self, key) -> None:
        keys = self.keys
        keys.pop(key, None)
        keys[key] = None
        if len(keys) > self.size:
            del keys[next(iter(keys))]

    def __contains__(self, key) -> bool:
        return key in self.keys


class _Local:
    """One local subscription: its callback, its queue entries, its depth."""
    __slots__ = ("key", "callback", "depth", "pending", "alive", "node", "subscription")

    def __init__(self, depth: int, node: str):
        self.key = None
        self.callback = None
        self.subscription = None  # the rclpy Subscription (its DDS side)
        self.depth = depth        # 0: no limit (KEEP_ALL)
        self.pending: deque = deque()
        self.alive = True
        self.node = node


class Registry:
    """This process's local subscriptions, the delivery queue and the counts."""

    def __init__(self, local_matched: bool = True):
        # whether DDS matches this process's endpoints with each other (its profile)
        self.local_matched = local_matched
        self.subs: dict = {}     # (context, resolved topic) -> [_Local]
        self.rings: dict = {}    # (context, resolved topic) -> _Ring
        self.queue: deque = deque()   # [local, msg, live]
        self.publishers: dict = {}    # (context, resolved topic) -> local publishers
        # a message published on DDS since dds_inputs last looked: its copies come back
        # to this process's own DDS readers of the topic (to be dropped), one event
        # each in the executor, so the process is not quiet
        self.echoing = False
        self.counts = {"local_deliveries": 0, "dds_publishes": 0, "local_only_publishes": 0,
                       "dds_copies_dropped": 0, "local_overflow": 0}

    @property
    def pending(self) -> bool:
        return bool(self.queue)

    def enqueue(self, subs, msg) -> None:
        q = self.queue
        for s in subs:
            e = [s, msg, True]
            if s.depth and len(s.pending) >= s.depth:
                s.pending.popleft()[2] = False
                self.counts["local_overflow"] += 1
            s.pending.append(e)
            q.append(e)

    def deliver(self, limit: int = LOCAL_LIMIT, before_each=None) -> int:
        """Run the queued deliveries, FIFO, what they queue included, up to ``limit``;
        how many ran."""
        q, n = self.queue, 0
        while q and n < limit:
            s, msg, live = q.popleft()
            if not live:
                continue
            s.pending.popleft()
            if not s.alive:
                continue
            n += 1
            if before_each is not None:
                before_each()
            s.callback(msg)
        self.counts["local_deliveries"] += n
        return n

    def dds_inputs(self, nodes=()) -> bool:
        """Whether something of this process comes over DDS: a subscription of
        ``nodes`` that is not a local one (another topic), a local subscription
        with a publisher outside this process matched (its DDS publisher count above
        this process's publishers of the topic) or none here at all, or the copies of
        what this process published on DDS since the last call (for a subscriber
        outside: a recorder, a tool), which its local subscriptions' DDS readers
        receive too."""
        if self.echoing:
            self.echoing = False
            return True
        for node in nodes:
            if any(id(s) not in _by_sub for s in node.subscriptions):
                return True
        for key, subs in self.subs.items():
            here = self.publishers.get(key, 0)
            for s in subs:
                if s.subscription is None or here == 0 or \
                        s.subscription.get_publisher_count() > self.own(here):
                    return True
        return False

    def own(self, n: int) -> int:
        """How many of a matched count are this process's own, ``n`` of them here."""
        return n if self.local_matched else 0

    def ring(self, key) -> _Ring:
        r = self.rings.get(key)
        if r is None:
            r = self.rings[key] = _Ring()
        return r

    def add(self, local: _Local) -> None:
        self.subs.setdefault(local.key, []).append(local)

    def remove(self, local: _Local) -> None:
        local.alive = False
        subs = self.subs.get(local.key, [])
        if local in subs:
            subs.remove(local)
        if not subs:
            self.subs.pop(local.key, None)


_REGISTRY: Registry | None = None
_SAVED = None
_by_sub: dict = {}   # id(Subscription) -> _Local


def active() -> Registry | None:
    """The registry when installed, else None."""
    return _REGISTRY


def _depth(qos_profile) -> int:
    from rclpy.qos import HistoryPolicy
    if isinstance(qos_profile, int):
        return qos_profile
    if qos_profile.history == HistoryPolicy.KEEP_ALL:
        return 0
    return qos_profile.depth


def install(value: str | None = None, local_matched: bool = True) -> Registry | None:
    """Local delivery on this process's control topics unless ``value`` (default:
    ``SEA_INTRA``, else DEFAULT) is ``off``; the registry, else None. ValueError for
    another value. ``local_matched``: whether DDS matches this process's endpoints
    with each other (its Fast DDS profile: ``processes.ignores_local_endpoints``).
    Before the nodes exist; after ``stamps.install``, before ``wire.install`` (so a
    publish reaches it typed, after the tracer's stamp)."""
    global _REGISTRY, _SAVED
    if mode(value) == "off":
        return None
    if _REGISTRY is not None:
        return _REGISTRY
    from rclpy.node import Node
    from rclpy.publisher import Publisher

    from sea_control.nodes import stamps, wire
    reg = _REGISTRY = Registry(local_matched)
    create_publisher = Node.create_publisher
    create_subscription = Node.create_subscription
    destroy_subscription = Node.destroy_subscription
    destroy_publisher = Node.destroy_publisher
    counts = reg.counts

    def intra_publisher(self, msg_type, topic, qos_profile, **kw):
        if topic in INTRA_TOPICS:
            context = self.context
            identity = _identity(msg_type)

            class IntraPublisher(kw.get("publisher_class", Publisher)):
                _intra_key = None

                def publish(self, msg):
                    key = self._intra_key
                    if key is None:
                        key = self._intra_key = (context, self.topic_name)
                    subs = reg.subs.get(key)
                    if not subs or isinstance(msg, bytes):
                        super().publish(msg)
                        return
                    reg.enqueue(subs, msg)
                    if self.get_subscription_count() > reg.own(len(subs)):
                        if reg.local_matched:   # its copies come back here
                            reg.ring(key).add(identity(msg))
                            reg.echoing = True
                        counts["dds_publishes"] += 1
                        super().publish(msg)
                    else:
                        counts["local_only_publishes"] += 1
            kw["publisher_class"] = IntraPublisher
            pub = create_publisher(self, msg_type, topic, qos_profile, **kw)
            key = pub._intra_key = (context, pub.topic_name)
            reg.publishers[key] = reg.publishers.get(key, 0) + 1
            return pub
        return create_publisher(self, msg_type, topic, qos_profile, **kw)

    def intra_subscription(self, msg_type, topic, callback, qos_profile, **kw):
        decoding = isinstance(callback, wire._Decoding)
        if topic not in INTRA_TOPICS or (kw.get("raw") and not decoding):
            return create_subscription(self, msg_type, topic, callback, qos_profile, **kw)
        typed = callback.callback if decoding else callback
        local = _Local(_depth(qos_profile), self.get_name())
        identity = _identity(msg_type)
        rings = reg.rings

        def from_dds(msg):
            ring = rings.get(local.key)
            if ring is not None and identity(msg) in ring:
                counts["dds_copies_dropped"] += 1
                return
            typed(msg)
        if decoding:
            callback.callback = from_dds
        else:
            callback = from_dds
        sub = create_subscription(self, msg_type, topic, callback, qos_profile, **kw)
        local.key = (self.context, sub.topic_name)
        local.subscription = sub
        tracer = stamps.active_tracer()
        local.callback = typed if tracer is None else \
            tracer.wrap_callback(self.get_name(), topic, typed)
        reg.add(local)
        _by_sub[id(sub)] = local
        return sub

    def intra_destroy_subscription(self, subscription):
        local = _by_sub.pop(id(subscription), None)
        if local is not None:
            reg.remove(local)
        return destroy_subscription(self, subscription)

    def intra_destroy_publisher(self, publisher):
        if type(publisher).__name__ == "IntraPublisher":
            key = (self.context, publisher.topic_name)
            n = reg.publishers.get(key, 0) - 1
            if n > 0:
                reg.publishers[key] = n
            else:
                reg.publishers.pop(key, None)
        return destroy_publisher(self, publisher)

    Node.create_publisher = intra_publisher
    Node.create_subscription = intra_subscription
    Node.destroy_subscription = intra_destroy_subscription
    Node.destroy_publisher = intra_destroy_publisher
    _SAVED = (create_publisher, create_subscription, destroy_subscription, destroy_publisher)
    return reg


def local_only(subscription) -> bool:
    """Whether every publisher matched to ``subscription`` is in this process (it is a
    local subscription, this process publishes its topic, and DDS matches no other
    publisher): what it takes cannot be lost between processes."""
    reg, local = _REGISTRY, _by_sub.get(id(subscription))
    if reg is None or local is None:
        return False
    here = reg.publishers.get(local.key, 0)
    return here > 0 and subscription.get_publisher_count() <= reg.own(here)


def matched_publishers(subscription) -> int:
    """The publishers that reach ``subscription``: DDS's matched count, and this
    process's publishers of its topic where DDS does not match them (as
    ``matched_subscriptions``)."""
    n = subscription.get_publisher_count()
    reg, local = _REGISTRY, _by_sub.get(id(subscription))
    if reg is None or reg.local_matched or local is None:
        return n
    return n + reg.publishers.get(local.key, 0)


def matched_subscriptions(publisher) -> int:
    """The subscriptions ``publisher`` reaches: DDS's matched count, and this
    process's local subscriptions of its topic where DDS does not match them
    (``Registry.local_matched`` false). Outside local delivery: DDS's count."""
    n = publisher.get_subscription_count()
    reg = _REGISTRY
    if reg is None or reg.local_matched:
        return n
    key = getattr(publisher, "_intra_key", None)
    return n + len(reg.subs.get(key, ())) if key is not None else n


def save_stats() -> None:
    """Write the counts to ``intra-<pid>.json`` in the folder ``SEA_INTRA_STATS``
    names, when it is set (tests: every process of a run writes its own)."""
    folder = os.environ.get(INTRA_STATS_ENV)
    if folder and _REGISTRY is not None:
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, f"intra-{os.getpid()}.json"), "w",
                  encoding="utf-8") as f:
            json.dump(_REGISTRY.counts, f)


def uninstall() -> None:
    """Back to DDS for nodes created from now on (tests)."""
    global _REGISTRY, _SAVED
    if _SAVED is not None:
        from rclpy.node import Node
        (Node.create_publisher, Node.create_subscription, Node.destroy_subscription,
         Node.destroy_publisher) = _SAVED
        _SAVED = None
    _REGISTRY = None
    _by_sub.clear()
