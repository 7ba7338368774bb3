"""A zenoh session in router mode (there is no zenohd binary here): ``tricopter router``.

For set-ups across machines: run a router on one machine, then start the buses with
``router="tcp/<router-host>:7447"`` (as peers, which also connect to each other through the
router's gossip, or as clients, which route everything through it).
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

import zenoh

from flightstack.bus.zenoh_bus import zenoh_config

__all__ = ["ZenohRouter", "run_router", "main", "DEFAULT_ROUTER_LISTEN"]

log = logging.getLogger("flightstack.bus.router")

DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"


class ZenohRouter:
    """A zenoh router session listening on ``listen`` and connecting to ``connect`` (other
    routers); multicast scouting off unless asked. ``close()`` (or the context manager) ends it."""

    def __init__(self, listen: Sequence[str] = (DEFAULT_ROUTER_LISTEN,), connect: Sequence[str] = (),
                 multicast_scouting: bool = False, extra: dict[str, Any] | None = None) -> None:
        if not listen:
            raise ValueError("a router needs at least one listen endpoint")
        self.listen = list(listen)
        self.connect = list(connect)
        cfg = zenoh_config("router", self.listen, self.connect, multicast_scouting, extra)
        self._session = zenoh.open(cfg)
        self.zid = str(self._session.zid())
        log.info("zenoh router %s listening on %s%s", self.zid, ", ".join(self.listen),
                 f", connecting to {', '.join(self.connect)}" if self.connect else "")

    def clients_and_peers(self) -> list[str]:
        """Zenoh ids of the sessions connected to this router (peers and clients)."""
        return [str(t.zid) for t in self._session.info.transports()]

    def close(self) -> None:
        if not self._session.is_closed():
            self._session.close()
            log.info("zenoh router %s stopped", self.zid)

    def __enter__(self) -> ZenohRouter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_router(listen: Sequence[str] = (DEFAULT_ROUTER_LISTEN,), connect: Sequence[str] = (),
               multicast_scouting: bool = False, stop: threading.Event | None = None) -> int:
    """Run a router until SIGINT or SIGTERM (or until ``stop`` is set); returns the exit code 0.

    Signal handlers are installed only when called from the main thread."""
    stop = stop or threading.Event()
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("received %s, stopping", signal.Signals(signum).name)
            stop.set()

        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, on_signal)
    try:
        with ZenohRouter(listen, connect, multicast_scouting):
            while not stop.wait(0.5):
                pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def main(args: Any) -> int:
    """``tricopter router``: args.listen (list or None: the default), args.connect (list)."""
    import sys

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="router: %(message)s")
    zenoh.try_init_log_from_env()
    try:
        return run_router(args.listen or [DEFAULT_ROUTER_LISTEN], args.connect or [])
    except zenoh.ZError as e:
        log.error("cannot start the router: %s", e)
        return 1
