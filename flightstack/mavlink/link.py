"""The bridge's links and sending: one UDP endpoint per link (ground station, offboard API), the address
book of the peers that wrote to it, its MAVLink encoder and stream table, and STATUSTEXT.

Every peer that wrote to a link within ``peer_timeout`` (wall time), and the link's default remote, gets
that link's telemetry; answers go to the peer that asked. STATUSTEXT over 50 characters is chunked
(MAVLink 2 ``id`` / ``chunk_seq``); the severity, unless given, follows from the text.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink import streams
from flightstack.mavlink.vehicle import text_severity

MAV = mavlink2

__all__ = ["Link", "Links", "REACHED_REPEATS", "text_severity"]

#: how many MISSION_CURRENTs repeat the last MISSION_ITEM_REACHED (PX4's MavlinkMissionManager::send)
REACHED_REPEATS = 10


class Link:
    """One UDP endpoint: socket, default remote, peers that wrote to it, parsers, stream table."""

    def __init__(
        self,
        name: str,
        bind: str,
        listen: int,
        default: tuple[str, int] | None,
        rates: dict[str, float],
        sysid: int,
        compid: int,
    ) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((bind, listen))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.default = default
        self.peers: dict[tuple[str, int], float] = {}
        self.parsers: dict[tuple[str, int], MAV.MAVLink] = {}
        self.mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.send_lock = threading.Lock()
        self.default_rates = {streams.ID[k]: float(v) for k, v in rates.items()}
        self.interval: dict[int, float] = {
            k: (1.0 / v if v > 0 else 0.0) for k, v in self.default_rates.items()
        }
        self.next_due: dict[int, float] = {}
        self.heartbeat_wall: float | None = None  # wall time of the last HEARTBEAT (see Bridge._streams)
        # PX4's mission manager (one per link) repeats the last MISSION_ITEM_REACHED with each of the
        # next REACHED_REPEATS MISSION_CURRENTs, so a ground station that missed it, or reset its
        # progress on a heartbeat timeout (MAVSDK), still learns it
        self.reached_seq = -1
        self.reached_repeats = REACHED_REPEATS
        self.tx = 0
        self.rx = 0

    def targets(self, now_wall: float, timeout: float) -> list[tuple[str, int]]:
        out = [a for a, t in self.peers.items() if now_wall - t <= timeout]
        if self.default is not None and self.default not in out:
            out.append(self.default)
        return out


class Links:
    """The bridge's links with the lock and counters its threads share; sending and STATUSTEXT.

    ``lock`` guards the bridge's shared state (the protocols' included), ``counters`` its statistics;
    each link's encoder has its own ``send_lock``.
    """

    def __init__(
        self,
        links: list[Link],
        peer_timeout: float,
        lock: threading.RLock,
        counters: dict[str, int],
    ) -> None:
        self.links = links
        self.peer_timeout = peer_timeout
        self.lock = lock
        self.counters = counters
        self._text_id = 0

    def __iter__(self):
        return iter(self.links)

    def send(self, link: Link, msg: object, addr: tuple[str, int] | None = None) -> None:
        """Send to one peer, or to every peer of the link (telemetry)."""
        with link.send_lock:
            buf = msg.pack(link.mav)
            link.mav.seq = (link.mav.seq + 1) % 256
        if addr is None:
            targets = link.targets(time.monotonic(), self.peer_timeout)
        else:
            targets = [addr]
        for a in targets:
            try:
                link.sock.sendto(buf, a)
                link.tx += 1
            except OSError:
                pass
        with self.lock:
            self.counters["tx"] += len(targets)

    def send_all(self, build: Callable[[Link], object]) -> None:
        for lk in self.links:
            self.send(lk, build(lk))

    def statustext(
        self,
        text: str,
        severity: int | None = None,
        link: Link | None = None,
        addr: tuple[str, int] | None = None,
    ) -> None:
        """STATUSTEXT to every link (or one peer); texts over 50 characters are chunked (MAVLink 2)."""
        sev = text_severity(text) if severity is None else int(severity)
        data = text.encode("utf-8", "replace")
        if len(data) <= 50:
            chunks, tid = [data], 0
        else:
            with self.lock:
                self._text_id = self._text_id % 65535 + 1
                tid = self._text_id
            chunks = [data[i : i + 50] for i in range(0, len(data), 50)]
            if len(chunks[-1]) == 50:
                chunks.append(b"")
        for seq, ch in enumerate(chunks):

            def build(lk: Link, ch: bytes = ch, seq: int = seq) -> object:
                return lk.mav.statustext_encode(sev, ch, id=tid, chunk_seq=seq)

            if link is not None:
                self.send(link, build(link), addr)
            else:
                self.send_all(build)
