"""Queries with replies on the bus (zenoh queryables): a request message in, one reply message out.

A query is declared in the query table (flightstack.msg.topics.QUERIES: name, request and reply types,
who serves it). The server declares it with :func:`serve` (``Bus.declare_queryable``); its callback gets
a :class:`Query` and may answer at once or later, from any thread (``Query.reply``), as the stack's
vehicle service does at its commander's rate. A client asks with :func:`ask` (``Bus.get``), which waits
at most ``timeout`` seconds:

- :class:`QueryTimeoutError`: a server took the query but did not answer in time;
- :class:`NoResponderError`: nobody serves the query (the server's process is gone or not started);
- :class:`QueryError`, their base: also a reply that fails to decode or has the wrong type.

On zenoh the key is ``tricopter/<vehicle>/<name>`` (``Bus.get`` targets one queryable, the first reply
wins); in process the call reaches the callback directly and waits for its reply on an event.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from flightstack.msg import DecodeError, Message, decode, encode
from flightstack.msg.topics import QUERIES

__all__ = ["Query", "QueryError", "QueryTimeoutError", "NoResponderError", "serve", "ask", "RawHandler",
           "InProcessQueries"]

log = logging.getLogger("flightstack.bus")

#: a transport's handler of one query: (request payload, reply(payload))
RawHandler = Callable[[bytes, Callable[[bytes], None]], None]


class QueryError(RuntimeError):
    """A query got no usable reply (see the module doc for the subclasses)."""


class QueryTimeoutError(QueryError):
    """The query was taken but not answered within its timeout."""


class NoResponderError(QueryError):
    """Nobody serves this query."""


def _types(name: str) -> tuple[type[Message], type[Message]]:
    q = QUERIES.get(name)
    if q is None:
        raise KeyError(f"query {name!r} is not declared in flightstack.msg.topics.QUERIES")
    return q.request, q.reply


class Query:
    """One request being served: ``request`` (decoded), ``arrived`` (monotonic seconds on the server's
    host), ``reply(msg)`` once (a second reply is ignored), ``expired(timeout_s)``."""

    __slots__ = ("name", "request", "arrived", "_reply", "_lock", "replied", "_type")

    def __init__(self, name: str, request: Message, reply_type: type[Message],
                 reply: Callable[[bytes], None]) -> None:
        self.name = name
        self.request = request
        self.arrived = time.monotonic()
        self.replied = False
        self._reply = reply
        self._type = reply_type
        self._lock = threading.Lock()

    def expired(self, timeout_s: float) -> bool:
        """The client stopped waiting ``timeout_s`` after its send (no later than after our arrival)."""
        return timeout_s > 0.0 and time.monotonic() - self.arrived > timeout_s

    def reply(self, msg: Message) -> None:
        if type(msg) is not self._type:
            raise TypeError(f"query {self.name!r} replies {self._type.__name__}, got {type(msg).__name__}")
        with self._lock:
            if self.replied:
                return
            self.replied = True
        self._reply(encode(msg))


def serve(bus, name: str, callback: Callable[[Query], None]):
    """Declare the queryable ``name``: ``callback(Query)`` for each request that decodes to the
    declared type (others are counted in ``bus.stats[name].decode_errors`` and not answered).
    Returns a Subscription (``close()`` undeclares it)."""
    req_type, rep_type = _types(name)

    def handler(payload: bytes, reply: Callable[[bytes], None]) -> None:
        try:
            req = decode(payload)
            if type(req) is not req_type:
                raise DecodeError(f"query carries {req_type.__name__}, got {type(req).__name__}")
        except DecodeError as exc:
            n = bus.stats[name].add("decode_errors")
            if n <= 10:
                log.warning("dropped a query on %r that failed to decode: %s", name, exc)
            return
        bus.stats[name].count_received()
        try:
            callback(Query(name, req, rep_type, reply))
        except Exception:  # noqa: BLE001 - a server's bug must not reach the transport
            bus.stats[name].add("callback_errors")
            log.exception("queryable %r raised", name)

    return bus.declare_queryable(name, handler)


def ask(bus, name: str, request: Message, timeout: float) -> Any:
    """Send ``request`` to the queryable ``name`` and return its decoded reply, waiting at most
    ``timeout`` seconds; QueryTimeoutError, NoResponderError or QueryError otherwise."""
    req_type, rep_type = _types(name)
    if type(request) is not req_type:
        raise TypeError(f"query {name!r} takes {req_type.__name__}, got {type(request).__name__}")
    if not timeout > 0.0:
        raise ValueError(f"query timeout must be positive, got {timeout!r}")
    bus.stats[name].count_published()
    payload = bus.get(name, encode(request), float(timeout))
    try:
        rep = decode(payload)
    except DecodeError as exc:
        raise QueryError(f"the reply to {name!r} failed to decode: {exc}") from None
    if type(rep) is not rep_type:
        raise QueryError(f"the reply to {name!r} is a {type(rep).__name__}, not a {rep_type.__name__}")
    return rep


class InProcessQueries:
    """The in-process transport's queryables: a direct call of the handler, the reply awaited on an
    event (the handler may answer later, from another thread)."""

    def __init__(self) -> None:
        self._handlers: dict[str, RawHandler] = {}
        self._lock = threading.Lock()

    def declare(self, name: str, handler: RawHandler) -> Callable[[], None]:
        with self._lock:
            if name in self._handlers:
                raise ValueError(f"query {name!r} is already served on this bus")
            self._handlers[name] = handler

        def close() -> None:
            with self._lock:
                if self._handlers.get(name) is handler:
                    del self._handlers[name]

        return close

    def get(self, name: str, payload: bytes, timeout: float) -> bytes:
        handler = self._handlers.get(name)
        if handler is None:
            raise NoResponderError(f"nobody serves {name!r}")
        done = threading.Event()
        box: list[bytes] = []

        def reply(data: bytes) -> None:
            if not done.is_set():
                box.append(data)
                done.set()

        handler(payload, reply)
        if not done.wait(timeout):
            raise QueryTimeoutError(f"no reply to {name!r} within {timeout:g} s")
        return box[0]

    def clear(self) -> None:
        with self._lock:
            self._handlers.clear()
