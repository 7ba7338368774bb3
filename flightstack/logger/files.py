"""The logger's files served to the MAVLink bridge (PX4's log transfer): the query ``log/request``.

The bridge does not read the disk: it asks the stack's logger, which answers from its log folder in the
transport's thread (a file read, never on the stack's loop):

- LIST: every ``*.ulg`` under the folder (``YYYY-MM-DD/HH_MM_SS[_N].ulg``), oldest first, ids from 0;
  ``time_utc`` is the start the name encodes (seconds since 1970, UTC), 0 for a name that encodes none
  (those sort first, by name). The log being written is listed like the others, as the newest, with
  ``writing`` set and its size at the moment of the list: it grows, and a download of it gets the bytes
  written (flushed) so far.
- DATA: up to :data:`BLOCK_BYTES` bytes of one log from an offset (fewer at its end, none past it). The
  ids are those of the last LIST (a new list may renumber them after an erase).
- ERASE: every finished log (the one being written stays, and keeps logging).
"""

from __future__ import annotations

import base64
import calendar
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path

from flightstack.bus.query import Query, serve
from flightstack.msg import messages as m
from flightstack.msg.topics import LOG_REQUEST

__all__ = ["LogFiles", "LogServer", "BLOCK_BYTES", "log_time_utc"]

log = logging.getLogger("flightstack.logger")

#: the most bytes one DATA reply carries (50 LOG_DATA messages)
BLOCK_BYTES = 4500
_NAME = re.compile(r"(\d{4})-(\d{2})-(\d{2})/(\d{2})_(\d{2})_(\d{2})(?:_\d+)?\.ulg$")


def log_time_utc(rel: str) -> int:
    """The UTC start [s since 1970] a log's path under the folder encodes (0: none)."""
    g = _NAME.search(rel.replace(os.sep, "/"))
    if g is None:
        return 0
    y, mo, d, h, mi, s = (int(x) for x in g.groups())
    try:
        return calendar.timegm((y, mo, d, h, mi, s, 0, 0, 0))
    except (ValueError, OverflowError):
        return 0


class LogFiles:
    """The log folder ``root``; ``current()`` names the log being written (or None)."""

    def __init__(self, root: str | os.PathLike, current: Callable[[], Path | None] = lambda: None) -> None:
        self.root = Path(root)
        self.current = current
        self._lock = threading.Lock()
        self._listed: list[Path] = []

    def _writing(self) -> Path | None:
        p = self.current()
        return Path(p).resolve() if p else None

    def list(self) -> list[m.LogEntryRecord]:
        files = [p for p in self.root.rglob("*.ulg") if p.is_file()] if self.root.is_dir() else []
        keyed = []
        for p in files:
            rel = str(p.relative_to(self.root))
            keyed.append((log_time_utc(rel), rel, p))
        keyed.sort()
        writing = self._writing()
        out = []
        with self._lock:
            self._listed = [p for _, _, p in keyed]
        for i, (utc, rel, p) in enumerate(keyed):
            try:
                size = p.stat().st_size
            except OSError:
                size = 0
            out.append(m.LogEntryRecord(id=i, name=rel, time_utc=utc, size=size,
                                        writing=writing is not None and p.resolve() == writing))
        return out

    def read(self, log_id: int, offset: int, count: int) -> tuple[m.LogEntryRecord, bytes]:
        with self._lock:
            listed = list(self._listed)
        if not listed:
            self.list()
            with self._lock:
                listed = list(self._listed)
        if not 0 <= log_id < len(listed):
            raise KeyError(f"no log {log_id} (there are {len(listed)})")
        p = listed[log_id]
        with open(p, "rb") as f:
            f.seek(offset)
            data = f.read(max(0, min(int(count), BLOCK_BYTES)))
        size = p.stat().st_size
        rel = str(p.relative_to(self.root))
        return m.LogEntryRecord(id=log_id, name=rel, time_utc=log_time_utc(rel), size=size), data

    def erase(self) -> int:
        """Remove every finished log (and emptied day folders); how many were removed."""
        writing = self._writing()
        n = 0
        for p in list(self.root.rglob("*.ulg")) if self.root.is_dir() else []:
            if writing is not None and p.resolve() == writing:
                continue
            try:
                p.unlink()
                n += 1
            except OSError as exc:
                log.warning("log erase: %s: %s", p, exc)
        for d in sorted((d for d in self.root.rglob("*") if d.is_dir()), reverse=True):
            try:
                d.rmdir()
            except OSError:
                pass
        with self._lock:
            self._listed = []
        return n


class LogServer:
    """Serves ``log/request`` on ``bus`` from ``files`` (see the module doc)."""

    def __init__(self, bus, files: LogFiles) -> None:
        self.files = files
        self.counters = {"list": 0, "data": 0, "erase": 0, "bytes": 0, "errors": 0}
        self._sub = serve(bus, LOG_REQUEST, self._serve)

    def close(self) -> None:
        self._sub.close()

    def _serve(self, q: Query) -> None:
        r: m.LogRequest = q.request
        t0 = time.monotonic()
        try:
            if r.op == m.LogOp.LIST:
                self.counters["list"] += 1
                q.reply(m.LogReply(ok=True, entries=self.files.list()))
            elif r.op == m.LogOp.DATA:
                self.counters["data"] += 1
                entry, data = self.files.read(int(r.id), int(r.offset), int(r.count))
                self.counters["bytes"] += len(data)
                q.reply(m.LogReply(ok=True, entries=[entry], offset=int(r.offset),
                                   data=base64.b64encode(data).decode("ascii")))
            elif r.op == m.LogOp.ERASE:
                self.counters["erase"] += 1
                n = self.files.erase()
                q.reply(m.LogReply(ok=True, reason=f"{n} logs erased"))
            else:
                q.reply(m.LogReply(ok=False, reason=f"unknown request {int(r.op)}"))
        except (KeyError, OSError) as exc:
            self.counters["errors"] += 1
            q.reply(m.LogReply(ok=False, reason=str(exc).strip("'\"")))
        if time.monotonic() - t0 > 0.5:
            log.warning("log/request %s took %.2f s", r.op.name, time.monotonic() - t0)
