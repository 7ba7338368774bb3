"""The in-process transport: synchronous delivery in the publisher's thread.

By default every message goes through the codec (encode, then one decode per topic), so an
in-process run exercises exactly what crosses zenoh and subscribers never share arrays with the
publisher. ``serialize=False`` hands the publisher's object to the subscribers as it is (faster;
the publisher must then not mutate it afterwards).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from flightstack.bus.core import DEFAULT_VEHICLE, Bus, Subscription, match_topic
from flightstack.bus.query import InProcessQueries
from flightstack.msg import Message

__all__ = ["InProcessBus"]


class InProcessBus(Bus):
    """A bus inside one process (tests, in-process scenarios). Thread-safe; callbacks run in the
    publishing thread, so a callback that publishes delivers nested, depth first."""

    def __init__(self, vehicle: str = DEFAULT_VEHICLE, *, serialize: bool = True) -> None:
        super().__init__(vehicle)
        self.serialize = serialize
        self._subs: dict[str, list[Callable[[Any], None]]] = {}  # topic -> callbacks (copy on write)
        self._raw: list[tuple[str, Callable[[str, bytes], None]]] = []
        self._slock = threading.Lock()
        self._queries = InProcessQueries()

    def _publish_bytes(self, topic: str, payload: bytes, msg: Message | None) -> None:
        cbs = self._subs.get(topic)
        if cbs:
            if msg is not None and not self.serialize:
                self.stats[topic].count_received()
                self._dispatch(topic, list(cbs), msg)
            else:
                decoded = self._decode_for(topic, payload)
                if decoded is not None:
                    self._dispatch(topic, list(cbs), decoded)
        if self._raw:
            raws = [cb for pat, cb in list(self._raw) if match_topic(pat, topic)]
            if raws:
                self._dispatch_raw(topic, raws, payload)

    def _subscribe(self, topic: str, callback: Callable[[Any], None]) -> Subscription:
        def entry(msg: Any) -> None:  # a distinct object per subscription
            callback(msg)

        with self._slock:
            self._subs[topic] = [*self._subs.get(topic, []), entry]

        def close() -> None:
            with self._slock:
                cbs = [c for c in self._subs.get(topic, []) if c is not entry]
                if cbs:
                    self._subs[topic] = cbs
                else:
                    self._subs.pop(topic, None)

        return Subscription(topic, close)

    def _subscribe_raw(self, pattern: str, callback: Callable[[str, bytes], None]) -> Subscription:
        entry = (pattern, callback)
        with self._slock:
            self._raw = [*self._raw, entry]

        def close() -> None:
            with self._slock:
                self._raw = [e for e in self._raw if e is not entry]

        return Subscription(pattern, close)

    def _declare_queryable(self, name: str, handler) -> Subscription:
        return Subscription(name, self._queries.declare(name, handler))

    def _get(self, name: str, payload: bytes, timeout: float) -> bytes:
        return self._queries.get(name, payload, timeout)

    def wait_subscribed(self, topic: str, timeout: float = 5.0) -> bool:
        return bool(self._subs.get(topic)) or any(match_topic(p, topic) for p, _ in self._raw)

    def _close_transport(self) -> None:
        self._queries.clear()
        with self._slock:
            self._subs.clear()
            self._raw = []
