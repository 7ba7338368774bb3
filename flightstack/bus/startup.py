"""A SITL node's start-up on the bus: its starting heartbeat, and the wait for its peer's.

Plant and stack each publish a ``StartupStatus`` on ``startup`` about twice a second from the moment
their bus is open: STARTING with the warm-up stage they are in (``flightstack.jit``), then READY
once nothing is left to compile. The plant begins the lockstep exchange only when both are READY,
so neither side's dead-peer timeout (2 s) can fire while the other is still compiling. During the
start a peer that was heard and then falls silent for ``STALE_S`` is reported as failed, naming the
stage it was in; either side may start first (on one machine or on two).

Once both are READY they agree on the per-sample exchange (``ExchangeOffer``, ``ExchangeAnswer``):
the plant offers a shared-memory mailbox (``flightstack.bus.shm``) with its host's boot id, the
mailbox's nonce and the schema fingerprints; the stack attaches it when its boot id is the same and
it reads the nonce back from the segment, and answers. A stack on another host, or either side asked
for zenoh, keeps the exchange on zenoh; a schema mismatch is refused on both sides.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable

from flightstack.msg import messages as msg
from flightstack.msg.topics import STARTUP

__all__ = ["StartupBeacon", "PeerStartup", "STALE_S", "PeerStartupError", "EXCHANGES", "ExchangeOffer",
           "ExchangeAnswer", "ExchangeError", "ExchangeSchemaError", "NEGOTIATE_S"]

log = logging.getLogger("flightstack.startup")

#: wall seconds without a peer's starting heartbeat before it counts as failed
STALE_S = 10.0
#: heartbeat period [s]
PERIOD_S = 0.5


class PeerStartupError(RuntimeError):
    """The peer failed to start (silent, failed, or never heard from)."""


class StartupBeacon:
    """Publishes this process' StartupStatus every ``PERIOD_S`` from a daemon thread."""

    def __init__(self, bus, process: str) -> None:
        self.bus = bus
        self.process = process
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._status = msg.StartupStatus(t=0.0, process=process, state=msg.StartupState.STARTING,
                                         stage="starting", k=0, n=0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"{process}-startup", daemon=True)
        self._thread.start()

    def _set(self, **kw) -> None:
        with self._lock:
            s = self._status
            fields = {"process": s.process, "state": s.state, "stage": s.stage, "k": s.k, "n": s.n}
            fields.update(kw)
            self._status = msg.StartupStatus(t=time.monotonic() - self._t0, **fields)
        self._publish()

    def stage(self, k: int, n: int, name: str) -> None:
        """The warm-up's progress (``flightstack.jit.compile_stages``' progress callback)."""
        self._set(stage=name, k=k, n=n)

    def ready(self, stage: str = "ready") -> None:
        self._set(state=msg.StartupState.READY, stage=stage)

    def failed(self, why: str) -> None:
        self._set(state=msg.StartupState.FAILED, stage=why)

    def _publish(self) -> None:
        with self._lock:
            s = self._status
            s = msg.StartupStatus(t=time.monotonic() - self._t0, process=s.process, state=s.state,
                                  stage=s.stage, k=s.k, n=s.n)
        try:
            self.bus.publish(STARTUP, s)
        except Exception as exc:  # noqa: BLE001 - a closing bus ends the heartbeat, nothing else
            log.debug("startup heartbeat not sent: %s", exc)

    def _loop(self) -> None:
        while not self._stop.wait(PERIOD_S):
            self._publish()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class PeerStartup:
    """The other process' starting heartbeats, as they arrive."""

    def __init__(self, bus, peer: str) -> None:
        self.peer = peer
        self._cond = threading.Condition()
        self.last: msg.StartupStatus | None = None
        self.last_wall: float | None = None
        self._sub = bus.subscribe(STARTUP, self._on_status)

    def _on_status(self, s: msg.StartupStatus) -> None:
        if s.process != self.peer:
            return
        with self._cond:
            self.last, self.last_wall = s, time.monotonic()
            self._cond.notify_all()

    def describe(self) -> str:
        s = self.last
        if s is None:
            return "never heard from"
        where = f"{s.k}/{s.n} {s.stage}" if s.n else s.stage
        return f"{s.state.name.lower()}: {where}"

    def wait_ready(self, never_seen_s: float, stale_s: float = STALE_S,
                   stop: threading.Event | None = None,
                   on_progress: Callable[[msg.StartupStatus], None] | None = None) -> None:
        """Block until the peer says READY. Raises PeerStartupError when it says FAILED, when it was
        heard and then is silent for ``stale_s``, or when it is never heard within ``never_seen_s``."""
        t0 = time.monotonic()
        shown = None
        with self._cond:
            while True:
                s, now = self.last, time.monotonic()
                if s is not None and s.state == msg.StartupState.READY:
                    return
                if stop is not None and stop.is_set():
                    raise PeerStartupError(f"stopped while waiting for the {self.peer}")
                if s is not None and s.state == msg.StartupState.FAILED:
                    raise PeerStartupError(f"the {self.peer} failed to start: {s.stage}")
                if s is not None and now - self.last_wall > stale_s:
                    raise PeerStartupError(
                        f"the {self.peer} failed during its start-up: no starting heartbeat for "
                        f"{stale_s:.0f} s (last stage: {s.k}/{s.n} {s.stage})")
                if s is None and now - t0 > never_seen_s:
                    raise PeerStartupError(f"no {self.peer} process found within {never_seen_s:.0f} s")
                if s is not None and on_progress is not None and (s.k, s.stage) != shown:
                    shown = (s.k, s.stage)
                    on_progress(s)
                self._cond.wait(0.1)

    def close(self) -> None:
        self._sub.close()


# --- the per-sample exchange: a shared-memory mailbox when both run on one host -------------------------
#: how the SensorBundle and the ActuatorCommand travel: ``auto`` (a mailbox on one host, else zenoh),
#: ``shm`` (a mailbox or an error) or ``zenoh``
EXCHANGES = ("auto", "shm", "zenoh")
OFFER = "exchange/offer"  # plant -> stack, JSON (raw topics: not in the lockstep topic table)
ANSWER = "exchange/answer"  # stack -> plant, JSON
#: wall seconds for the other side's offer or answer once both are READY
NEGOTIATE_S = 10.0
_OFFER_EVERY_S = 0.2


class ExchangeError(RuntimeError):
    """Plant and stack cannot agree on the per-sample exchange (the message says why)."""


class ExchangeSchemaError(ExchangeError):
    """The plant's messages have another schema than the stack's."""


def _check_exchange(mode: str) -> str:
    if mode not in EXCHANGES:
        raise ValueError(f"exchange {mode!r}: one of {', '.join(EXCHANGES)}")
    return mode


def _json(payload: bytes) -> dict | None:
    try:
        d = json.loads(payload)
    except ValueError:
        return None
    return d if isinstance(d, dict) else None


class ExchangeOffer:
    """The plant's side: creates the mailbox (``exchange`` auto or shm, this host able to), offers it
    over zenoh with this host's boot id, the mailbox's nonce and the schema fingerprints, and waits
    for the stack's answer. ``zenoh_only``: why this plant cannot use a mailbox (its commands come
    from another process: the hardware bench's devices bridge)."""

    def __init__(self, bus, exchange: str = "auto", zenoh_only: str | None = None) -> None:
        self.bus = bus
        self.exchange = _check_exchange(exchange)
        self.zenoh_only = zenoh_only
        self.why: str | None = None  # why the exchange is zenoh (None: shared memory)
        self._answer: dict | None = None
        self._cond = threading.Condition()
        self._sub = bus.subscribe_raw(ANSWER, self._on_answer)

    def _on_answer(self, _topic: str, payload: bytes) -> None:
        d = _json(payload)
        if d is not None:
            with self._cond:
                self._answer = d
                self._cond.notify_all()

    def negotiate(self, timeout: float = NEGOTIATE_S, stop: threading.Event | None = None):
        """The agreed ShmMailbox, or None for zenoh (``why`` says why); ExchangeError when they cannot
        agree (a schema mismatch, a forced ``shm`` that cannot be, no answer to a forced ``shm``)."""
        from flightstack.bus import shm

        mb = None
        why = None
        if self.exchange == "zenoh":
            why = "zenoh asked for (--exchange zenoh)"
        elif self.zenoh_only:
            why = self.zenoh_only
        elif (why := shm.shm_supported()) is None:
            try:
                mb = shm.ShmMailbox.create()
            except (shm.MailboxError, OSError) as exc:
                why = f"no mailbox: {exc}"
        if why is not None and self.exchange == "shm":
            raise ExchangeError(f"--exchange shm: {why}")
        nonce = mb.nonce if mb is not None else secrets.token_hex(8)
        offer = {"v": 1, "mode": "shm" if mb is not None else "zenoh", "why": why, "nonce": nonce,
                 "boot_id": shm.boot_id(), "segment": mb.name if mb is not None else None,
                 "layout": shm.LAYOUT_VERSION, "wake": mb.wake if mb is not None else None,
                 "schema": shm.schema_fingerprints(), "pid": os.getpid()}
        payload = json.dumps(offer).encode()
        deadline = time.monotonic() + timeout
        answer = None
        try:
            with self._cond:
                while True:
                    a = self._answer
                    if a is not None and a.get("nonce") == nonce:
                        answer = a
                        break
                    if stop is not None and stop.is_set():
                        raise ExchangeError("stopped while agreeing on the exchange")
                    if time.monotonic() >= deadline:
                        break
                    self.bus.publish_raw(OFFER, payload)
                    self._cond.wait(_OFFER_EVERY_S)
            if answer is None:
                if self.exchange == "shm":
                    raise ExchangeError(f"--exchange shm: no answer from the stack to the mailbox offer "
                                        f"within {timeout:.0f} s")
                self.why = why or f"no answer to the mailbox offer within {timeout:.0f} s"
                log.warning("exchange over zenoh: %s", self.why)
                if mb is not None:
                    mb.close()
                return None
            mode = answer.get("mode")
            if mode == "refused":
                raise ExchangeError(f"the stack refused the exchange: {answer.get('why')}")
            if mode == "shm" and mb is not None:
                self.why = None
                log.info("exchange over shared memory: mailbox %s (%s wake-ups)", mb.name, mb.wake)
                return mb
            self.why = why or answer.get("why") or "the stack answered zenoh"
            if self.exchange == "shm":
                raise ExchangeError(f"--exchange shm: the stack answered zenoh: {self.why}")
            log.info("exchange over zenoh: %s", self.why)
            if mb is not None:
                mb.close()
            return None
        except BaseException:
            if mb is not None:
                mb.close()
            raise

    def close(self) -> None:
        self._sub.close()


class ExchangeAnswer:
    """The stack's side: takes the plant's offer, attaches the mailbox when it is on this host (the
    same boot id, and the offer's nonce read back from the segment) and answers. It keeps answering a
    repeated offer with the same answer until closed. ``zenoh_only``: why this stack cannot use a
    mailbox (its commands go to hardware)."""

    def __init__(self, bus, exchange: str = "auto", zenoh_only: str | None = None) -> None:
        self.bus = bus
        self.exchange = _check_exchange(exchange)
        self.zenoh_only = zenoh_only
        self.why: str | None = None
        self._offer: dict | None = None
        self._answers: dict[str, bytes] = {}
        self._cond = threading.Condition()
        self._sub = bus.subscribe_raw(OFFER, self._on_offer)

    def _on_offer(self, _topic: str, payload: bytes) -> None:
        d = _json(payload)
        if d is None:
            return
        with self._cond:
            again = self._answers.get(str(d.get("nonce")))
            if again is None:
                self._offer = d
                self._cond.notify_all()
        if again is not None:
            self.bus.publish_raw(ANSWER, again)

    def _answer(self, offer: dict, mode: str, why: str | None) -> None:
        payload = json.dumps({"v": 1, "nonce": offer.get("nonce"), "mode": mode, "why": why}).encode()
        with self._cond:
            self._answers[str(offer.get("nonce"))] = payload
        self.bus.publish_raw(ANSWER, payload)

    def negotiate(self, timeout: float = NEGOTIATE_S, stop: threading.Event | None = None):
        """The attached ShmMailbox, or None for zenoh (``why`` says why); ExchangeError (or its
        subclass for a schema mismatch, refused whatever the mode) when they cannot agree."""
        from flightstack.bus import shm

        deadline = time.monotonic() + timeout
        with self._cond:
            while self._offer is None:
                if stop is not None and stop.is_set():
                    raise ExchangeError("stopped while agreeing on the exchange")
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                self._cond.wait(min(left, 0.1))
            offer = self._offer
        if offer is None:
            if self.exchange == "shm":
                raise ExchangeError(f"--exchange shm: no mailbox offer from the plant within {timeout:.0f} s")
            self.why = f"no exchange offer from the plant within {timeout:.0f} s"
            log.warning("exchange over zenoh: %s", self.why)
            return None
        try:
            shm.check_schema(offer.get("schema") or {}, shm.schema_fingerprints(), "the plant's messages")
        except shm.SchemaMismatchError as exc:
            self._answer(offer, "refused", str(exc))
            raise ExchangeSchemaError(str(exc)) from None
        why = None
        mb = None
        if offer.get("mode") != "shm":
            why = f"the plant offers zenoh: {offer.get('why')}"
        elif self.exchange == "zenoh":
            why = "zenoh asked for (--exchange zenoh)"
        elif self.zenoh_only:
            why = self.zenoh_only
        elif offer.get("boot_id") is None or offer.get("boot_id") != shm.boot_id():
            why = "plant and stack run on different hosts (boot ids differ)"
        elif (why := shm.shm_supported()) is None:
            try:
                mb = shm.ShmMailbox.attach(str(offer.get("segment")), str(offer.get("nonce")),
                                           wake=str(offer.get("wake") or "semaphore"))
            except shm.SchemaMismatchError as exc:
                self._answer(offer, "refused", str(exc))
                raise ExchangeSchemaError(str(exc)) from None
            except (shm.MailboxError, OSError) as exc:
                why = f"the plant's mailbox is not readable here: {exc}"
        if mb is None and self.exchange == "shm":
            self._answer(offer, "refused", f"the stack needs shared memory (--exchange shm): {why}")
            raise ExchangeError(f"--exchange shm: {why}")
        self.why = why
        self._answer(offer, "shm" if mb is not None else "zenoh", why)
        if mb is not None:
            log.info("exchange over shared memory: mailbox %s (%s wake-ups)", mb.name, mb.wake)
        else:
            log.info("exchange over zenoh: %s", why)
        return mb

    def close(self) -> None:
        self._sub.close()
