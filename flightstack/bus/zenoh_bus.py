"""The zenoh transport (eclipse-zenoh 1.x): one session per bus, keys ``tricopter/<vehicle>/<topic>``.

Defaults (docs/architecture.md, "Messages and topics"): peer mode, multicast scouting off, no
endpoint unless given: a peer listens on the endpoints in ``listen`` and connects to those in
``connect`` (and to ``router``).
Lockstep topics of the topic table (``sensors``, ``actuator_command``, ...) are published express
(no batching), congestion control BLOCK (never dropped) at priority REAL_TIME; telemetry topics
DROP under congestion. Subscriber callbacks run directly in zenoh's receive thread by default
(``direct_callbacks=True``, one thread hop less on the 2 kHz exchange): keep callbacks short.
A callback's exception and a payload that fails to decode are caught, counted and logged there.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from flightstack.bus.core import DEFAULT_VEHICLE, KEY_PREFIX, Bus, Subscription, topic_key
from flightstack.bus.query import NoResponderError, QueryError, QueryTimeoutError
from flightstack.msg import Message
from flightstack.msg.topics import TOPICS

__all__ = ["ZenohBus", "zenoh_config", "LOW_LATENCY"]

log = logging.getLogger("flightstack.bus")

MODES = ("peer", "client", "router")

#: zenoh config of the low-latency unicast transport (it requires QoS off).
LOW_LATENCY: dict[str, Any] = {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}


def zenoh_config(mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast_scouting: bool = False, extra: dict[str, Any] | None = None) -> zenoh.Config:
    """A zenoh Config: ``mode``, explicit listen/connect endpoints (e.g. ``tcp/127.0.0.1:7447``),
    multicast scouting on/off, and ``extra`` JSON5 insertions ({"path/in/config": value})."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {MODES}")
    for ep in (*listen, *connect):
        if not isinstance(ep, str) or "/" not in ep:
            raise ValueError(f"endpoint {ep!r}: expected '<proto>/<address>', e.g. tcp/127.0.0.1:7447")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    for k, v in (extra or {}).items():
        cfg.insert_json5(k, json.dumps(v))
    return cfg


class _TopicSub:
    __slots__ = ("callbacks", "zsub")

    def __init__(self) -> None:
        self.callbacks: list[Callable[[Any], None]] = []
        self.zsub: Any = None


class ZenohBus(Bus):
    """A bus over a zenoh session.

    vehicle: key chunk of this vehicle; mode: "peer" (default) or "client"; listen / connect:
    zenoh endpoints; router: a router endpoint to connect to (added to ``connect``; a client needs
    one); multicast_scouting: off by default; direct_callbacks: run callbacks in zenoh's thread;
    low_latency: zenoh's low-latency unicast transport (no tx queues, batching or priorities;
    measured p50 round trip about half of the default's on loopback); a link is low latency only
    when both ends ask for it (a mixed pair silently uses the default transport); under DROP
    congestion control (telemetry topics) a large message is then more likely to be dropped;
    extra: more zenoh config insertions. Opening a peer never waits for its connect endpoints
    (zenoh keeps retrying in the background); a client fails at once if no router answers.
    ``sibling(vehicle)``: another vehicle's bus on this one's session (the multi-vehicle world).
    """

    def __init__(self, vehicle: str = DEFAULT_VEHICLE, *, mode: str = "peer",
                 listen: Sequence[str] | None = (), connect: Sequence[str] | None = (),
                 router: str | None = None, multicast_scouting: bool = False,
                 direct_callbacks: bool = True, low_latency: bool = False,
                 extra: dict[str, Any] | None = None) -> None:
        super().__init__(vehicle)
        listen, connect = list(listen or ()), list(connect or ())
        if mode not in ("peer", "client"):
            raise ValueError(f"mode {mode!r}: a bus is a 'peer' or a 'client' (see ZenohRouter for a router)")
        connect = [*connect, *([router] if router else [])]
        if mode == "client" and not connect:
            raise ValueError("a client needs a router endpoint (router= or connect=)")
        self.mode = mode
        self.listen = list(listen)
        self.connect = connect
        self.direct_callbacks = direct_callbacks
        self.low_latency = low_latency
        if low_latency:
            extra = {**LOW_LATENCY, **(extra or {})}
        self._session = zenoh.open(zenoh_config(mode, self.listen, connect, multicast_scouting, extra))
        self._owner: ZenohBus | None = None  # a sibling's: the bus whose session it shares
        self._pubs: dict[str, Any] = {}
        self._subs: dict[str, _TopicSub] = {}
        self._raw_subs: list[Any] = []
        self._zlock = threading.Lock()
        log.info("zenoh %s %s: vehicle %r, listen %s, connect %s, multicast scouting %s", mode, self.zid,
                 vehicle, self.listen or "-", connect or "-", "on" if multicast_scouting else "off")

    def sibling(self, vehicle: str) -> ZenohBus:
        """A bus of another vehicle (keys ``tricopter/<vehicle>/...``) on this bus' zenoh session: one
        process serving several vehicles (``tricopter world``) is one peer with one set of endpoints.
        Closing it undeclares its own publishers and subscriptions only; the session closes with this
        bus."""
        bus = object.__new__(ZenohBus)
        Bus.__init__(bus, vehicle)
        bus.mode, bus.listen, bus.connect = self.mode, self.listen, self.connect
        bus.direct_callbacks, bus.low_latency = self.direct_callbacks, self.low_latency
        bus._session, bus._owner = self._session, self
        bus._pubs, bus._subs, bus._raw_subs = {}, {}, []
        bus._zlock = threading.Lock()
        return bus

    # --- info ------------------------------------------------------------------------------
    @property
    def zid(self) -> str:
        """This session's zenoh id."""
        return str(self._session.zid())

    def peers(self) -> list[str]:
        """Zenoh ids of the peers this session is connected to."""
        return [str(z) for z in self._session.info.peers_zid()]

    def routers(self) -> list[str]:
        """Zenoh ids of the routers this session is connected to."""
        return [str(z) for z in self._session.info.routers_zid()]

    def wait_connected(self, n: int = 1, timeout: float = 5.0) -> bool:
        """Block (sleeping 2 ms between checks) until at least ``n`` peers or routers are connected."""
        deadline = time.monotonic() + timeout
        while len(self.peers()) + len(self.routers()) < n:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    def wait_subscribed(self, topic: str, timeout: float = 5.0) -> bool:
        """Block (sleeping 2 ms between checks) until a subscriber anywhere matches ``topic``
        (zenoh's matching status of this bus' publisher of the topic); False on timeout."""
        pub = self._publisher(topic)
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    # --- transport ---------------------------------------------------------------------------
    def _publisher(self, topic: str) -> Any:
        pub = self._pubs.get(topic)
        if pub is None:
            with self._zlock:
                pub = self._pubs.get(topic)
                if pub is None:
                    self._check_open()
                    t = TOPICS.get(topic)
                    if t is not None and t.lockstep:
                        qos = dict(express=True, congestion_control=zenoh.CongestionControl.BLOCK,
                                   priority=zenoh.Priority.REAL_TIME)
                    else:
                        qos = dict(express=False, congestion_control=zenoh.CongestionControl.DROP,
                                   priority=zenoh.Priority.DATA)
                    pub = self._session.declare_publisher(topic_key(self.vehicle, topic), **qos)
                    self._pubs[topic] = pub
        return pub

    def _publish_bytes(self, topic: str, payload: bytes, msg: Message | None) -> None:
        self._publisher(topic).put(payload)

    def _handler(self, fn: Callable[[Any], None]) -> Any:
        return zenoh.handlers.Callback(fn, indirect=not self.direct_callbacks)

    def _subscribe(self, topic: str, callback: Callable[[Any], None]) -> Subscription:
        def entry(msg: Any) -> None:  # a distinct object per subscription
            callback(msg)

        with self._zlock:
            self._check_open()
            ts = self._subs.get(topic)
            if ts is None:
                ts = _TopicSub()
                ts.zsub = self._session.declare_subscriber(topic_key(self.vehicle, topic),
                                                           self._handler(self._on_sample(topic, ts)))
                self._subs[topic] = ts
            ts.callbacks = [*ts.callbacks, entry]

        def close() -> None:
            last = False
            with self._zlock:
                ts.callbacks = [c for c in ts.callbacks if c is not entry]
                if not ts.callbacks and self._subs.get(topic) is ts:
                    del self._subs[topic]
                    last = not self._closed
            if last:  # outside the lock: undeclaring may wait for a callback that needs it
                ts.zsub.undeclare()

        return Subscription(topic, close)

    def _on_sample(self, topic: str, ts: _TopicSub) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                if self._closed or sample.kind != zenoh.SampleKind.PUT:
                    return
                msg = self._decode_for(topic, sample.payload.to_bytes())
                if msg is not None:
                    self._dispatch(topic, ts.callbacks, msg)
            except Exception:  # noqa: BLE001 - nothing may propagate into zenoh's thread
                log.exception("zenoh delivery on %r failed", topic)

        return on_sample

    def _poll_source(self, topic: str, depth: int) -> tuple[Callable[[], bytes | None], Callable[[], None]]:
        # zenoh's ring channel: the receive thread queues samples in Rust, without the GIL (a
        # thread spinning on the queue holds it), dropping the oldest when full
        with self._zlock:
            self._check_open()
            zsub = self._session.declare_subscriber(topic_key(self.vehicle, topic),
                                                    zenoh.handlers.RingChannel(depth))
            self._raw_subs.append(zsub)
        put = zenoh.SampleKind.PUT

        def pop() -> bytes | None:
            while (sample := zsub.try_recv()) is not None:
                if sample.kind == put:
                    return sample.payload.to_bytes()
            return None

        def close() -> None:
            self._undeclare_raw(zsub)

        return pop, close

    def _subscribe_raw(self, pattern: str, callback: Callable[[str, bytes], None]) -> Subscription:
        prefix = f"{KEY_PREFIX}/{self.vehicle}/"

        def on_sample(sample: Any) -> None:
            try:
                if self._closed or sample.kind != zenoh.SampleKind.PUT:
                    return
                key = str(sample.key_expr)
                topic = key[len(prefix):] if key.startswith(prefix) else key
                self.stats[topic].count_received()
                self._dispatch_raw(topic, [callback], sample.payload.to_bytes())
            except Exception:  # noqa: BLE001
                log.exception("zenoh raw delivery on %r failed", pattern)

        with self._zlock:
            self._check_open()
            key = topic_key(self.vehicle, pattern)
            zsub = self._session.declare_subscriber(key, self._handler(on_sample))
            self._raw_subs.append(zsub)

        def close() -> None:
            self._undeclare_raw(zsub)

        return Subscription(pattern, close)

    def _declare_queryable(self, name: str, handler: Callable[[bytes, Callable[[bytes], None]], None]
                           ) -> Subscription:
        key = topic_key(self.vehicle, name)

        def on_query(query: Any) -> None:
            try:
                if self._closed:
                    return
                payload = query.payload.to_bytes() if query.payload is not None else b""
                # the query object is kept until answered: zenoh sends the reply then (any thread)
                def reply(data: bytes) -> None:
                    query.reply(key, data)
                    query.drop()  # the final answer: the client's get ends now, not at its timeout

                handler(payload, reply)
            except Exception:  # noqa: BLE001 - nothing may propagate into zenoh's thread
                log.exception("zenoh query on %r failed", name)

        with self._zlock:
            self._check_open()
            zq = self._session.declare_queryable(key, self._handler(on_query))
            self._raw_subs.append(zq)
        return Subscription(name, lambda: self._undeclare_raw(zq))

    def _get(self, name: str, payload: bytes, timeout: float) -> bytes:
        replies = self._session.get(topic_key(self.vehicle, name), payload=payload, timeout=timeout,
                                    target=zenoh.QueryTarget.BEST_MATCHING,
                                    consolidation=zenoh.ConsolidationMode.NONE)
        for r in replies:
            if r.ok is not None:
                return r.ok.payload.to_bytes()
            err = r.err.payload.to_bytes().decode(errors="replace") if r.err is not None else "?"
            if err.lower().startswith("timeout"):
                raise QueryTimeoutError(f"no reply to {name!r} within {timeout:g} s")
            raise QueryError(f"query {name!r} failed: {err}")
        raise NoResponderError(f"nobody serves {name!r}")

    def _undeclare_raw(self, zsub: Any) -> None:
        with self._zlock:
            mine = zsub in self._raw_subs and not self._closed
            if mine:
                self._raw_subs.remove(zsub)
        if mine:
            zsub.undeclare()

    def _close_transport(self) -> None:
        with self._zlock:
            subs = [ts.zsub for ts in self._subs.values()] + self._raw_subs
            pubs = list(self._pubs.values())
            self._subs.clear()
            self._raw_subs = []
            self._pubs.clear()
        for z in (*subs, *pubs):
            try:
                z.undeclare()
            except Exception:  # noqa: BLE001 - undeclaring on a dying session is best effort
                log.debug("undeclare failed", exc_info=True)
        if self._owner is not None:
            return  # a sibling: the session is its owner's
        self._session.close()
        log.info("zenoh %s closed", self.zid)
