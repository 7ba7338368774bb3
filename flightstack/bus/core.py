"""The bus API both transports share: publish, subscribe, mailboxes for lockstep, statistics.

Delivery contract (both transports):

- ``subscribe(topic, callback)``: ``callback(msg)`` for each message on ``topic``, decoded once per
  topic and shared by that topic's callbacks (treat it as read-only). A payload that fails to
  decode, or decodes to another type than the topic table declares, is counted in
  ``stats[topic].decode_errors`` and dropped; an exception raised by a callback is counted in
  ``stats[topic].callback_errors`` and logged, never propagated into the transport.
- ``mailbox(topic)``: a queue with blocking ``wait_for(predicate, timeout)``; create it before the
  publish that triggers the answer (lockstep: the plant opens its ``actuator_command`` mailbox once,
  then per step publishes the bundle and waits for ``cmd.step == k``).
- ``poller(topic)``: the same messages taken without blocking, ``poll()`` or the busy wait
  ``spin_for(predicate, timeout)``, for a thread that must keep its CPU out of idle between lockstep
  exchanges (a virtual CPU that halts comes back slow: docs/measured.md, "The host").
- ``subscribe_raw(pattern, callback)``: ``callback(topic, payload)`` with the undecoded bytes, for
  loggers and bridges; ``pattern`` may use the key-expression wildcards ``*`` (one chunk) and ``**``.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from flightstack.msg import DecodeError, Message, decode, encode
from flightstack.msg.topics import TOPICS

__all__ = [
    "Bus", "BusClosedError", "BusStats", "TopicStats", "Subscription", "Mailbox", "Poller", "KEY_PREFIX",
    "DEFAULT_VEHICLE", "topic_key", "check_name", "match_topic",
]

log = logging.getLogger("flightstack.bus")

KEY_PREFIX = "tricopter"
DEFAULT_VEHICLE = "default"
_BAD_CHARS = set("*$?#@ ")


class BusClosedError(RuntimeError):
    """The bus (or the mailbox) was closed."""


def check_name(name: str, what: str, *, pattern: bool = False) -> str:
    """Validate a vehicle or topic name for use in a key expression (chunks of [^*$?#@ ])."""
    if not isinstance(name, str) or not name or name.startswith("/") or name.endswith("/") or "//" in name:
        raise ValueError(f"{what} {name!r}: must be a non-empty key like 'sensors' or 'a/b'")
    for chunk in name.split("/"):
        if pattern and chunk in ("*", "**"):
            continue
        if _BAD_CHARS & set(chunk):
            raise ValueError(f"{what} {name!r}: characters {''.join(sorted(_BAD_CHARS))!r} are reserved")
    return name


def topic_key(vehicle: str, topic: str) -> str:
    """The zenoh key of a topic: ``tricopter/<vehicle>/<topic>``."""
    return f"{KEY_PREFIX}/{vehicle}/{topic}"


def match_topic(pattern: str, topic: str) -> bool:
    """Key-expression match of a topic against a pattern with ``*`` (one chunk) and ``**`` (any)."""
    return _match(pattern.split("/"), topic.split("/"))


def _match(p: list[str], t: list[str]) -> bool:
    if not p:
        return not t
    if p[0] == "**":
        return any(_match(p[1:], t[i:]) for i in range(len(t) + 1))
    if not t:
        return False
    return (p[0] == "*" or p[0] == t[0]) and _match(p[1:], t[1:])


class TopicStats:
    """Counters of one topic on one bus (thread-safe increments)."""

    __slots__ = ("published", "received", "decode_errors", "callback_errors", "_lock")

    def __init__(self) -> None:
        self.published = 0
        self.received = 0
        self.decode_errors = 0
        self.callback_errors = 0
        self._lock = threading.Lock()

    def count_published(self) -> None:
        with self._lock:
            self.published += 1

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def add(self, name: str, n: int = 1) -> int:
        with self._lock:
            v = getattr(self, name) + n
            setattr(self, name, v)
            return v

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("published", "received", "decode_errors", "callback_errors")}

    def __repr__(self) -> str:
        return f"TopicStats({self.as_dict()})"


class BusStats:
    """``stats[topic]`` -> TopicStats (zeros for a topic never seen); ``snapshot()`` -> plain dict."""

    def __init__(self) -> None:
        self._topics: dict[str, TopicStats] = {}
        self._lock = threading.Lock()

    def __getitem__(self, topic: str) -> TopicStats:
        s = self._topics.get(topic)
        if s is not None:
            return s
        with self._lock:
            return self._topics.setdefault(topic, TopicStats())

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._topics))

    def snapshot(self) -> dict[str, dict[str, int]]:
        return {k: v.as_dict() for k, v in list(self._topics.items())}


@dataclass(eq=False)
class Subscription:
    """Handle of one ``subscribe``/``subscribe_raw``; ``close()`` (idempotent) stops delivery."""

    topic: str
    _close: Callable[[], None]
    closed: bool = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Mailbox:
    """A bounded FIFO of the messages of one topic, with blocking waits (no busy spinning).

    ``depth`` messages are kept; when full the oldest is dropped and counted in ``dropped``.
    Waiting threads sleep on a condition variable and wake on ``put`` or ``close``.
    """

    def __init__(self, topic: str, depth: int = 64) -> None:
        if depth < 1:
            raise ValueError("depth must be >= 1")
        self.topic = topic
        self.depth = depth
        self.dropped = 0
        self.skipped = 0
        self._q: collections.deque = collections.deque()
        self._cv = threading.Condition(threading.Lock())
        self._closed = False
        self._sub: Subscription | None = None
        self._on_close: Callable[[], None] | None = None

    # producer side (the bus)
    def put(self, msg: Any) -> None:
        with self._cv:
            if self._closed:
                return
            if len(self._q) >= self.depth:
                self._q.popleft()
                self.dropped += 1
            self._q.append(msg)
            self._cv.notify()

    # consumer side
    def wait_for(self, predicate: Callable[[Any], bool] | None = None,
                 timeout: float | None = None) -> Any | None:
        """The oldest queued message for which ``predicate(msg)`` is true (any message when None),
        waiting up to ``timeout`` seconds (None: forever). Messages before it that fail the
        predicate are discarded (counted in ``skipped``). Returns None on timeout; raises
        BusClosedError once the mailbox or its bus is closed."""
        deadline = None if timeout is None else time.monotonic() + timeout
        q = self._q
        with self._cv:
            while True:
                while q:
                    msg = q.popleft()
                    if predicate is None or predicate(msg):
                        return msg
                    self.skipped += 1
                if self._closed:
                    raise BusClosedError(f"mailbox {self.topic!r} closed")
                if deadline is None:
                    self._cv.wait()
                else:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        return None
                    self._cv.wait(remaining)

    def latest(self, timeout: float | None = None) -> Any | None:
        """The newest message (older queued ones are discarded), waiting up to ``timeout`` for one."""
        with self._cv:
            if self._q:
                msg = self._q.pop()
                self.skipped += len(self._q)
                self._q.clear()
                return msg
        return self.wait_for(None, timeout)

    def poll(self) -> Any | None:
        """The oldest queued message, or None at once."""
        with self._cv:
            return self._q.popleft() if self._q else None

    def __len__(self) -> int:
        return len(self._q)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Unsubscribe and wake every waiter (they raise BusClosedError once the queue is empty)."""
        if self._sub is not None:
            self._sub.close()
        if self._on_close is not None:
            self._on_close()
        with self._cv:
            self._closed = True
            self._cv.notify_all()


_yield = getattr(os, "sched_yield", lambda: time.sleep(0))  # gives the CPU (and the GIL) to waiting threads


# a Poller's busy wait: hot (sched_yield between polls) for this long, then asleep between polls
SPIN_HOT_S = 0.02
SPIN_BACKOFF_S = 1e-4


class Poller:
    """The messages of one topic, taken without blocking.

    ``poll()`` returns the oldest decodable message or None at once; ``spin_for`` busy-waits for
    one, yielding the CPU between polls (``sched_yield``, which also releases the GIL) so the
    transport's threads and this process' other threads still run. A spinning thread keeps its
    CPU out of idle: on these virtual machines a blocking wait between 2 kHz exchanges made every
    wake-up slow and the code after it slower (docs/measured.md, "The host"). It costs a CPU at
    100 % while it waits, for the first ``SPIN_HOT_S`` of a wait; a wait that lasts longer (a slow
    or dead peer) polls every ``SPIN_BACKOFF_S`` asleep, giving the CPU back to the machine's other
    work. ``depth`` payloads are kept; when full the oldest is dropped.
    Malformed payloads are counted in ``bus.stats[topic].decode_errors`` and skipped.
    """

    def __init__(self, bus: Bus, topic: str, pop: Callable[[], bytes | None],
                 close: Callable[[], None]) -> None:
        self.topic = topic
        self.skipped = 0
        self._bus = bus
        self._pop = pop
        self._close = close
        self._closed = False

    def poll(self) -> Any | None:
        """The oldest queued message that decodes, or None at once."""
        if self._closed or self._bus.closed:
            raise BusClosedError(f"poller {self.topic!r} closed")
        while (payload := self._pop()) is not None:
            msg = self._bus._decode_for(self.topic, payload)
            if msg is not None:
                return msg
        return None

    def latest(self) -> Any | None:
        """The newest queued message that decodes (older ones are discarded, counted in
        ``skipped``), or None at once: a real-time consumer that fell behind takes the freshest."""
        newest = None
        while (msg := self.poll()) is not None:
            if newest is not None:
                self.skipped += 1
            newest = msg
        return newest

    def spin_for(self, predicate: Callable[[Any], bool] | None = None,
                 timeout: float | None = None) -> Any | None:
        """Busy-wait up to ``timeout`` s (None: forever) for the oldest message with
        ``predicate(msg)`` true (any when None); earlier ones that fail it are discarded (counted in
        ``skipped``). None on timeout; BusClosedError once the poller or its bus is closed."""
        now = time.perf_counter()
        deadline = None if timeout is None else now + timeout
        hot_until = now + SPIN_HOT_S
        while True:
            msg = self.poll()
            if msg is not None:
                if predicate is None or predicate(msg):
                    return msg
                self.skipped += 1
                continue
            now = time.perf_counter()
            if deadline is not None and now >= deadline:
                return None
            if now < hot_until:
                _yield()
            else:
                time.sleep(SPIN_BACKOFF_S)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close()

    def __enter__(self) -> Poller:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Bus(ABC):
    """Typed publish/subscribe on ``tricopter/<vehicle>/<topic>``; see the module doc."""

    def __init__(self, vehicle: str = DEFAULT_VEHICLE) -> None:
        self.vehicle = check_name(vehicle, "vehicle")
        self.stats = BusStats()
        self._closed = False
        self._mailboxes: set[Mailbox] = set()
        self._lock = threading.RLock()
        self._err_logged: dict[tuple[str, str], int] = {}

    # --- API ---------------------------------------------------------------------------------
    def publish(self, topic: str, msg: Message) -> None:
        """Encode and publish ``msg`` on ``topic`` (TypeError if the topic table declares another type)."""
        expected = _expected(topic)
        if expected is not None and type(msg) is not expected:
            raise TypeError(f"topic {topic!r} carries {expected.__name__}, got {type(msg).__name__}")
        self._check_open()
        self._publish_bytes(topic, encode(msg), msg)
        self.stats[topic].count_published()

    def publish_raw(self, topic: str, payload: bytes) -> None:
        """Publish bytes as they are (bridges, log replay, tests of malformed input)."""
        self._check_open()
        check_name(topic, "topic")
        self._publish_bytes(topic, bytes(payload), None)
        self.stats[topic].count_published()

    def subscribe(self, topic: str, callback: Callable[[Any], None]) -> Subscription:
        """``callback(msg)`` for every decoded message on ``topic``; returns the Subscription."""
        self._check_open()
        check_name(topic, "topic")
        return self._subscribe(topic, callback)

    def subscribe_raw(self, pattern: str, callback: Callable[[str, bytes], None]) -> Subscription:
        """``callback(topic, payload)`` with the raw bytes of every message matching ``pattern``."""
        self._check_open()
        check_name(pattern, "topic pattern", pattern=True)
        return self._subscribe_raw(pattern, callback)

    def mailbox(self, topic: str, depth: int = 64) -> Mailbox:
        """A Mailbox fed by a subscription to ``topic`` (closed with the bus)."""
        mb = Mailbox(topic, depth)
        mb._sub = self.subscribe(topic, mb.put)
        with self._lock:
            self._mailboxes.add(mb)
        mb._on_close = lambda: self._discard_mailbox(mb)
        return mb

    def poller(self, topic: str, depth: int = 64) -> Poller:
        """A Poller of ``topic`` (non-blocking or busy-waiting reception; see Poller)."""
        self._check_open()
        check_name(topic, "topic")
        if depth < 1:
            raise ValueError("depth must be >= 1")
        pop, close = self._poll_source(topic, depth)
        return Poller(self, topic, pop, close)

    def _poll_source(self, topic: str, depth: int) -> tuple[Callable[[], bytes | None], Callable[[], None]]:
        """(pop, close) of a bounded queue of the raw payloads of ``topic``; transports may override
        it with a native queue (zenoh's ring channel: no GIL on the receiving side)."""
        q: collections.deque = collections.deque(maxlen=depth)
        sub = self._subscribe_raw(topic, lambda _topic, payload: q.append(payload))

        def pop() -> bytes | None:
            try:
                return q.popleft()
            except IndexError:
                return None

        return pop, sub.close

    def _discard_mailbox(self, mb: Mailbox) -> None:
        with self._lock:
            self._mailboxes.discard(mb)

    def wait_subscribed(self, topic: str, timeout: float = 5.0) -> bool:
        """Block until some subscriber (anywhere on the bus) matches ``topic``; False on timeout."""
        return True

    # --- queries (typed layer and errors: flightstack.bus.query) ---------------------------------
    def declare_queryable(self, name: str, handler: Callable[[bytes, Callable[[bytes], None]], None]
                          ) -> Subscription:
        """Serve the query ``name``: ``handler(payload, reply)``, ``reply(bytes)`` once, from any thread."""
        self._check_open()
        check_name(name, "query")
        return self._declare_queryable(name, handler)

    def get(self, name: str, payload: bytes, timeout: float) -> bytes:
        """The reply payload of the query ``name`` (flightstack.bus.query's QueryTimeout, NoResponder)."""
        self._check_open()
        check_name(name, "query")
        return self._get(name, payload, timeout)

    def _declare_queryable(self, name: str, handler: Callable[[bytes, Callable[[bytes], None]], None]
                           ) -> Subscription:
        raise NotImplementedError(f"{type(self).__name__} has no queries")

    def _get(self, name: str, payload: bytes, timeout: float) -> bytes:
        raise NotImplementedError(f"{type(self).__name__} has no queries")

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop all subscriptions, wake mailbox waiters (BusClosedError) and release the transport."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            boxes = list(self._mailboxes)
            self._mailboxes.clear()
        for mb in boxes:
            with mb._cv:
                mb._closed = True
                mb._cv.notify_all()
        self._close_transport()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- shared delivery -------------------------------------------------------------------
    def _decode_for(self, topic: str, payload: bytes) -> Any | None:
        """Decoded message, or None after counting (and rate-limited logging) a decode error."""
        st = self.stats[topic]
        try:
            msg = decode(payload)
            expected = _expected(topic)
            if expected is not None and type(msg) is not expected:
                raise DecodeError(f"topic carries {expected.__name__}, got {type(msg).__name__}")
        except DecodeError as e:
            n = st.add("decode_errors")
            self._log_rate_limited(topic, "decode", n, "dropped a message on %r that failed to decode: %s",
                                   topic, e)
            return None
        st.count_received()
        return msg

    def _dispatch(self, topic: str, callbacks: list[Callable[[Any], None]], msg: Any) -> None:
        for cb in callbacks:
            try:
                cb(msg)
            except Exception:  # noqa: BLE001 - a subscriber's bug must not reach the transport
                n = self.stats[topic].add("callback_errors")
                if self._should_log(topic, "callback", n):
                    log.exception("subscriber callback on %r raised (error %d)", topic, n)

    def _dispatch_raw(self, topic: str, callbacks: list[Callable[[str, bytes], None]],
                      payload: bytes) -> None:
        for cb in callbacks:
            try:
                cb(topic, payload)
            except Exception:  # noqa: BLE001
                n = self.stats[topic].add("callback_errors")
                if self._should_log(topic, "callback", n):
                    log.exception("raw subscriber callback on %r raised (error %d)", topic, n)

    def _should_log(self, topic: str, kind: str, n: int) -> bool:
        return n <= 10 or n % 1000 == 0

    def _log_rate_limited(self, topic: str, kind: str, n: int, fmt: str, *args: Any) -> None:
        if self._should_log(topic, kind, n):
            log.warning(fmt + " (error %d)", *args, n)

    def _check_open(self) -> None:
        if self._closed:
            raise BusClosedError("bus is closed")

    # --- transport ---------------------------------------------------------------------------
    @abstractmethod
    def _publish_bytes(self, topic: str, payload: bytes, msg: Message | None) -> None: ...

    @abstractmethod
    def _subscribe(self, topic: str, callback: Callable[[Any], None]) -> Subscription: ...

    @abstractmethod
    def _subscribe_raw(self, pattern: str, callback: Callable[[str, bytes], None]) -> Subscription: ...

    @abstractmethod
    def _close_transport(self) -> None: ...


def _expected(topic: str) -> type[Message] | None:
    t = TOPICS.get(topic)
    return t.type if t is not None else None
