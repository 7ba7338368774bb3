"""PX4's log transfer from the ground station: list the vehicle's logs, download one, erase them.

- :meth:`Logs.log_list`: LOG_REQUEST_LIST, then one LOG_ENTRY per log (ids from 0, oldest first;
  ``time_utc`` in s since 1970, 0 if unknown; sizes in bytes); the whole list is asked again when an
  entry is missing.
- :meth:`Logs.log_download`: as QGroundControl does, the log in chunks of 512 LOG_DATA bins (46 080
  bytes): each chunk is requested (LOG_REQUEST_DATA), the bins that arrive are kept, and when the data
  stop (:data:`GAP_S` without one) the range from the first to the last missing bin is asked for again,
  until the chunk is whole; then LOG_REQUEST_END. A progress bar (bytes) when ``progress``.
- :meth:`Logs.log_erase`: LOG_ERASE (the vehicle keeps the log it is writing).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

from gcs.errors import GcsTimeoutError
from gcs.link import Link
from gcs.progress import progress_bar

__all__ = ["Logs", "LogEntry", "CHUNK_BINS", "BIN", "GAP_S"]

#: bytes in one LOG_DATA
BIN = 90
#: LOG_DATA bins per chunk (QGroundControl's kTableBins)
CHUNK_BINS = 512
#: [s] without LOG_DATA before the missing bins are asked for again
GAP_S = 0.25
#: passes over one chunk that bring nothing before the download fails
_STALLS = 20


@dataclass(frozen=True)
class LogEntry:
    """One log on the vehicle: id (from 0, oldest first), time_utc [s since 1970, 0 unknown], size [B]."""

    id: int
    time_utc: int
    size: int


class Logs(Link):
    """A link that lists, downloads and erases the vehicle's logs (see the module doc)."""

    def log_list(self, timeout: float = 3.0) -> list[LogEntry]:
        """Every log on the vehicle, oldest first. Entries lost on a lossy link are asked for again, as
        QGC does: each try requests only the range still missing, and keeps what arrived before."""
        entries: dict[int, LogEntry] = {}
        total = None
        for _ in range(self.retries + 1):
            missing = [k for k in range(total) if k not in entries] if total is not None else []
            start, end = (missing[0], missing[-1]) if missing else (0, 0xFFFF)
            with self.expect(["LOG_ENTRY"]) as w:
                self.send("log_request_list", self.target_system, self.target_component, start, end)
                t_end = time.monotonic() + timeout
                while time.monotonic() < t_end:
                    m = w.get(0.3 if total is None else GAP_S * 2)
                    if m is None:
                        if total is not None:
                            break  # the entries stopped: ask again for the ones still missing
                        continue
                    total = int(m.num_logs)
                    if total == 0:
                        return []
                    entries[int(m.id)] = LogEntry(int(m.id), int(m.time_utc), int(m.size))
                    if all(k in entries for k in range(total)):
                        return [entries[k] for k in range(total)]
        raise GcsTimeoutError(f"no complete log list within {self.retries + 1} tries")

    def log_download(self, log_id: int, path: str | os.PathLike, size: int | None = None,
                     progress: bool | None = None) -> float:
        """Log ``log_id`` (``size`` bytes: by default its LOG_ENTRY's) into ``path``; wall seconds taken."""
        if size is None:
            byid = {e.id: e for e in self.log_list()}
            if log_id not in byid:
                raise GcsTimeoutError(f"the vehicle lists no log {log_id} (ids {sorted(byid)})")
            size = byid[log_id].size
        progress = self.progress if progress is None else progress
        t0 = time.monotonic()
        nbins = math.ceil(size / BIN)
        buf = bytearray(size)
        got = bytearray(nbins)
        bar = progress_bar(size, f"log {log_id}", progress)
        if bar is not None:
            bar.unit, bar.unit_scale = "B", True
        ts, tc = self.target_system, self.target_component
        try:
            with self.expect(["LOG_DATA"], lambda m: int(m.id) == log_id) as w:
                for b0 in range(0, nbins, CHUNK_BINS):
                    b1 = min(b0 + CHUNK_BINS, nbins)
                    stalls = 0
                    while True:
                        missing = [b for b in range(b0, b1) if not got[b]]
                        if not missing:
                            break
                        ofs = missing[0] * BIN
                        count = min((missing[-1] + 1) * BIN, size) - ofs
                        self.send("log_request_data", ts, tc, log_id, ofs, count)
                        new = self._receive(w, buf, got, size, ofs + count, bar)
                        stalls = 0 if new else stalls + 1
                        if stalls > _STALLS:
                            raise GcsTimeoutError(f"log {log_id}: no data for bytes {ofs}..{ofs + count} "
                                                  f"after {_STALLS} requests")
            self.send("log_request_end", ts, tc)
        finally:
            if bar is not None:
                bar.close()
        with open(path, "wb") as f:
            f.write(buf)
        return time.monotonic() - t0

    @staticmethod
    def _receive(w, buf: bytearray, got: bytearray, size: int, until: int, bar) -> int:
        """The LOG_DATA of one request, until its last byte or a gap; how many new bins arrived."""
        new = 0
        last = time.monotonic()
        while True:
            m = w.get(0.05)
            now = time.monotonic()
            if m is None:
                if now - last > GAP_S:
                    return new
                continue
            last = now
            ofs, n = int(m.ofs), int(m.count)
            if n == 0:
                return new  # past the end of the log
            b = ofs // BIN
            if ofs % BIN == 0 and b < len(got) and not got[b]:
                n = min(n, size - ofs)
                buf[ofs:ofs + n] = bytes(bytearray(m.data[:n]))
                got[b] = 1
                new += 1
                if bar is not None:
                    bar.update(n)
            if ofs + int(m.count) >= until:
                return new

    def log_erase(self, timeout: float = 3.0) -> list[LogEntry]:
        """Erase the vehicle's logs (it keeps the one it is writing); the logs left."""
        since = time.monotonic()
        self.send("log_erase", self.target_system, self.target_component)
        end = since + timeout
        while time.monotonic() < end:
            if any(t >= since and txt.endswith("logs erased") for t, _s, txt in list(self.texts)):
                break
            time.sleep(0.05)
        return self.log_list()
