"""A SITL node's start-up on the bus: its starting heartbeat, and the wait for its peer's.

Plant and stack each publish a ``StartupStatus`` on ``startup`` about twice a second from the moment
their bus is open: STARTING with the warm-up stage they are in (``flightstack.jit``), then READY
once nothing is left to compile. The plant begins the lockstep exchange only when both are READY,
so neither side's dead-peer timeout (2 s) can fire while the other is still compiling. During the
start a peer that was heard and then falls silent for ``STALE_S`` is reported as failed, naming the
stage it was in; either side may start first (on one machine or on two).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from flightstack.msg import messages as msg
from flightstack.msg.topics import STARTUP

__all__ = ["StartupBeacon", "PeerStartup", "STALE_S", "PeerStartupError"]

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
