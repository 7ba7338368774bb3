"""PX4's log transfer: LOG_REQUEST_LIST -> LOG_ENTRY, LOG_REQUEST_DATA -> LOG_DATA, LOG_REQUEST_END and
LOG_ERASE. The files are the stack logger's, asked for over the bus (``log/request``,
flightstack.logger.files): the bridge does not read the disk.

- LOG_REQUEST_LIST (start, end): one LOG_ENTRY per log in [start, end] (0xFFFF: the last), ids from 0,
  oldest first; ``time_utc`` in s since 1970 (0: unknown), ``size`` in bytes. The log being written is
  the last entry, with its size at the moment of the list. No logs: one LOG_ENTRY with num_logs 0.
- LOG_REQUEST_DATA (id, ofs, count): LOG_DATA from ofs, 90 bytes each (fewer in the last), until count
  bytes or the end of the log; past the end, one LOG_DATA with count 0. A new request replaces the one
  being served (how QGroundControl asks again for the chunks it missed).
- LOG_DATA is paced: :data:`RATE_GROUND` messages per second on the ground, :data:`RATE_ARMED` while
  armed, so a download in flight leaves the link to the telemetry.
- LOG_REQUEST_END stops the transfer; LOG_ERASE removes every finished log (the one being written stays).

A worker thread of its own serves them (each request waits on the stack's reply; the socket loop and the
telemetry do not).
"""

from __future__ import annotations

import base64
import queue
import threading
import time
from collections.abc import Callable

from flightstack.mavlink.link import Link, Links
from flightstack.mavlink.vehicle import Severity, Telemetry, VehicleUnavailableError
from flightstack.msg import messages as msgs

__all__ = ["Logs", "RATE_GROUND", "RATE_ARMED", "DATA_LEN"]

#: [LOG_DATA/s] on the ground (90 kB/s)
RATE_GROUND = 1000.0
#: [LOG_DATA/s] while armed (9 kB/s)
RATE_ARMED = 100.0
#: bytes in one LOG_DATA
DATA_LEN = 90
#: [s] the worker's pacing tick
_TICK_S = 0.01


class _Transfer:
    def __init__(self, link: Link, addr: tuple[str, int], log_id: int, ofs: int, count: int) -> None:
        self.link, self.addr, self.id = link, addr, int(log_id)
        self.ofs = int(ofs)
        self.end = int(ofs) + int(count)
        self.buf = b""
        self.buf_ofs = int(ofs)
        self.eof = False


class Logs:
    """The log-transfer protocol (see the module doc); ``start()`` its worker, ``stop()`` it."""

    def __init__(self, vehicle, links: Links, telemetry: Callable[[], Telemetry | None]) -> None:
        self.vehicle = vehicle
        self.links = links
        self.telemetry = telemetry
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counters = {"lists": 0, "requests": 0, "log_data": 0, "bytes": 0, "erases": 0}
        self.rate_ground, self.rate_armed = RATE_GROUND, RATE_ARMED

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-logs", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    # ---------------------------------------------------------------------- the receive thread
    def request_list(self, link: Link, addr: tuple[str, int], m: object) -> None:
        self._requests.put(("list", link, addr, m))

    def request_data(self, link: Link, addr: tuple[str, int], m: object) -> None:
        self._requests.put(("data", link, addr, m))

    def request_end(self, link: Link, addr: tuple[str, int], m: object) -> None:
        self._requests.put(("end", link, addr, m))

    def erase(self, link: Link, addr: tuple[str, int], m: object) -> None:
        self._requests.put(("erase", link, addr, m))

    # ---------------------------------------------------------------------------- the worker
    def _ask(self, op: msgs.LogOp, **kw) -> msgs.LogReply:
        ask = getattr(self.vehicle, "log_request", None)
        if ask is None:
            return msgs.LogReply(ok=False, reason="this vehicle keeps no logs")
        return ask(msgs.LogRequest(op=op, **kw))

    def _run(self) -> None:
        tr: _Transfer | None = None
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                req = self._requests.get(timeout=_TICK_S if tr is not None else 0.1)
            except queue.Empty:
                req = None
            try:
                if req is not None:
                    kind, link, addr, m = req
                    if kind == "data":
                        self.counters["requests"] += 1
                        tr = _Transfer(link, addr, m.id, m.ofs, m.count)
                        next_t = time.monotonic()
                    elif kind == "end":
                        tr = None
                    elif kind == "list":
                        self._list(link, addr, m)
                    elif kind == "erase":
                        self._erase(link, addr)
                    continue
                if tr is not None:
                    now = time.monotonic()
                    tel = self.telemetry()
                    rate = self.rate_armed if tel is not None and tel.armed else self.rate_ground
                    n = 0
                    while tr is not None and next_t <= now and n < 64:
                        tr = self._send_one(tr)
                        next_t += 1.0 / rate
                        n += 1
                    if next_t < now - 0.1:
                        next_t = now  # no burst after a stall
            except VehicleUnavailableError as exc:
                if tr is not None:
                    self.links.statustext(f"Log transfer failed: {exc}", Severity.ERROR, tr.link, tr.addr)
                tr = None
            except Exception as exc:  # noqa: BLE001 - the worker never dies
                self.links.statustext(f"Log transfer failed: {exc!r}"[:200], Severity.ERROR)
                tr = None

    def _list(self, link: Link, addr: tuple[str, int], m: object) -> None:
        self.counters["lists"] += 1
        rep = self._ask(msgs.LogOp.LIST)
        entries = rep.entries if rep.ok else []
        n = len(entries)
        if n == 0:
            self.links.send(link, link.mav.log_entry_encode(0, 0, 0, 0, 0), addr)
            return
        last = n - 1
        start = max(0, int(m.start))
        end = last if int(m.end) >= 0xFFFF else min(int(m.end), last)
        for e in entries[start:end + 1]:
            self.links.send(link, link.mav.log_entry_encode(int(e.id), n, last, int(e.time_utc), int(e.size)),
                            addr)

    def _erase(self, link: Link, addr: tuple[str, int]) -> None:
        self.counters["erases"] += 1
        rep = self._ask(msgs.LogOp.ERASE)
        self.links.statustext(rep.reason if rep.ok else f"Log erase failed: {rep.reason}",
                              Severity.INFO if rep.ok else Severity.WARNING, link, addr)

    def _send_one(self, tr: _Transfer) -> _Transfer | None:
        """One LOG_DATA of the transfer (a block fetched when needed); the transfer, or None when done."""
        if tr.ofs >= tr.end:
            return None
        have = tr.buf_ofs + len(tr.buf)
        if tr.ofs >= have and not tr.eof:
            rep = self._ask(msgs.LogOp.DATA, id=tr.id, offset=tr.ofs, count=max(tr.end - tr.ofs, DATA_LEN))
            if not rep.ok:
                self.links.statustext(f"Log {tr.id}: {rep.reason}", Severity.WARNING, tr.link, tr.addr)
                return None
            tr.buf, tr.buf_ofs = base64.b64decode(rep.data), int(rep.offset)
            tr.eof = len(tr.buf) == 0
            have = tr.buf_ofs + len(tr.buf)
        k = tr.ofs - tr.buf_ofs
        chunk = tr.buf[k:k + min(DATA_LEN, tr.end - tr.ofs)] if 0 <= k < len(tr.buf) else b""
        lk = tr.link
        self.links.send(lk, lk.mav.log_data_encode(tr.id, tr.ofs, len(chunk), chunk.ljust(DATA_LEN, b"\0")),
                        tr.addr)
        self.counters["log_data"] += 1
        self.counters["bytes"] += len(chunk)
        if not chunk:
            return None  # past the end: the one empty LOG_DATA says so
        tr.ofs += len(chunk)
        if len(chunk) < DATA_LEN and tr.ofs < tr.end and tr.ofs >= have:
            # a short block: the end of the log unless more was written since (the log being written)
            rep_end = tr.ofs
            tr.buf, tr.buf_ofs, tr.eof = b"", rep_end, False
        return tr
