"""Bounded-memory timing statistics of the scheduler's tasks.

``LogHistogram``: a fixed histogram with logarithmic bins (default 64 per decade from 10 ns to 10 s,
576 bins plus an underflow and an overflow bin), exact count, sum, min and max, and quantiles
interpolated inside a bin (relative error under 1.8 %, the half-width of a bin), clamped to the exact
[min, max]. Its memory is fixed: hours of 2 kHz samples cost the same as one. Counts are kept per bin
and per block of ``BLOCK`` bins, so a quantile walks ~20 blocks and one block's bins, not all 578
(the 1 Hz status task reads 16 histograms inside one 2 kHz period).

``TaskStats``: the per-task snapshot ``Scheduler.stats()`` returns; its field names include those of
``flightstack.msg`` ``TaskStatus`` and of the SITL report's ``tasks`` entries.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["LogHistogram", "TaskStats"]

_log = math.log
BLOCK = 32  # bins per block of the coarse counts


class LogHistogram:
    """Histogram of values [s] in log-spaced bins between lo and hi.

    Values below lo (zero and negative values included) fall in an underflow bin, values >= hi in an
    overflow bin; both report through the exact min/max."""

    __slots__ = ("lo", "hi", "bins_per_decade", "counts", "blocks", "n", "total", "min", "max",
                 "_loglo", "_scale", "_nb", "_ratio", "_off")

    def __init__(self, lo: float = 1e-8, hi: float = 10.0, bins_per_decade: int = 64) -> None:
        if not (0.0 < lo < hi) or bins_per_decade < 1:
            raise ValueError("LogHistogram: need 0 < lo < hi and bins_per_decade >= 1")
        self.lo = lo
        self.hi = hi
        self.bins_per_decade = bins_per_decade
        self._nb = math.ceil(math.log10(hi / lo) * bins_per_decade)
        self._loglo = math.log(lo)
        self._scale = bins_per_decade / math.log(10.0)
        self._ratio = 10.0 ** (1.0 / bins_per_decade)
        self._off = self._loglo * self._scale - 1.0  # bin i = int(log(x) * scale - off)
        self.reset()

    def add(self, x: float) -> None:
        """Count one value."""
        if x < self.lo:
            i = 0
        elif x >= self.hi:
            i = self._nb + 1
        else:
            i = int(_log(x) * self._scale - self._off)
            if i > self._nb:  # rounding at the edges
                i = self._nb
            elif i < 1:
                i = 1
        self.counts[i] += 1
        self.blocks[i // BLOCK] += 1
        self.n += 1
        self.total += x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def add_many(self, xs) -> None:
        """Count each value of the sequence ``xs`` (floats), as ``add`` would one by one (its body
        inlined: a drain of the 2 kHz call's stage times adds hundreds at a time)."""
        lo, hi, nb, scale, off = self.lo, self.hi, self._nb, self._scale, self._off
        counts, blocks = self.counts, self.blocks
        total, mn, mx = self.total, self.min, self.max
        for x in xs:
            if x < lo:
                i = 0
            elif x >= hi:
                i = nb + 1
            else:
                i = int(_log(x) * scale - off)
                if i > nb:
                    i = nb
                elif i < 1:
                    i = 1
            counts[i] += 1
            blocks[i // BLOCK] += 1
            total += x
            if x < mn:
                mn = x
            if x > mx:
                mx = x
        self.n += len(xs)
        self.total, self.min, self.max = total, mn, mx

    def reset(self) -> None:
        """Forget every value."""
        self.counts = [0] * (self._nb + 2)
        self.blocks = [0] * -(-(self._nb + 2) // BLOCK)
        self.n = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    @property
    def mean(self) -> float:
        """Exact mean (0.0 when empty)."""
        return self.total / self.n if self.n else 0.0

    def quantile(self, q: float) -> float:
        """The q-quantile (0 <= q <= 1), 0.0 when empty. Interpolated geometrically inside the bin holding
        rank q * n; the underflow bin reports min, the overflow bin max."""
        return self.quantiles((q,))[0]

    def quantiles(self, qs: tuple[float, ...]) -> list[float]:
        """Several quantiles in one pass over the bins."""
        n = self.n
        if n == 0:
            return [0.0 for _ in qs]
        counts = self.counts  # (another thread adding meanwhile moves a rank by a count: harmless)
        blocks = self.blocks
        out = [0.0] * len(qs)
        nbins = len(counts)
        nblocks = len(blocks)
        for j, q in enumerate(qs):
            target = min(max(q, 0.0), 1.0) * n
            # the first non-empty block that reaches rank target, then its first such bin
            cum = 0
            b = 0
            while b < nblocks and (blocks[b] == 0 or cum + blocks[b] < target):
                cum += blocks[b]
                b += 1
            i = b * BLOCK
            while i < nbins and (counts[i] == 0 or cum + counts[i] < target):
                cum += counts[i]
                i += 1
            if i >= nbins:
                v = self.max
            elif i == 0:
                v = self.min
            elif i == nbins - 1:
                v = self.max
            else:
                c = counts[i]
                frac = (target - cum) / c
                edge = self.lo * self._ratio ** (i - 1)
                v = edge * self._ratio ** frac
            out[j] = min(max(v, self.min), self.max)
        return out


@dataclass(frozen=True)
class TaskStats:
    """Timing of one task since start (or ``Scheduler.reset_stats``). Times in seconds, on the scheduler's
    clock, except execution times, which are on its timer (wall time in lockstep).

    name, rate_hz, period_s (1 / rate_hz), trigger (event name, None = periodic), divider, priority.
    releases: releases so far (periodic: release instants passed; triggered: events kept by the divider).
    runs: runs finished. skipped: releases never run (catch-up skips them). overruns: runs whose execution
    time exceeded period_s. deadline_misses: runs not finished within deadline_s of their release (default
    the period: not finished by the next release). errors: runs that raised.
    period_mean_s: measured mean interval between run starts. exec_*: execution time. jitter_*: release
    jitter = start - release time (for a triggered task, the event's stamp).
    ``missed`` = deadline_misses + skipped (the figure to hold against a miss-rate target).
    Quantiles come from a LogHistogram (within 1.8 %); means and maxima are exact. 0.0 when runs == 0.
    """

    name: str
    rate_hz: float
    period_s: float
    deadline_s: float
    trigger: str | None
    divider: int
    priority: int
    releases: int
    runs: int
    skipped: int
    overruns: int
    deadline_misses: int
    errors: int
    period_mean_s: float
    exec_mean_s: float
    exec_p50_s: float
    exec_p99_s: float
    exec_max_s: float
    jitter_mean_s: float
    jitter_p50_s: float
    jitter_p99_s: float
    jitter_max_s: float

    @property
    def missed(self) -> int:
        """Releases whose work was not done by their deadline: late runs plus skipped releases."""
        return self.deadline_misses + self.skipped

    def as_dict(self) -> dict:
        """Plain dict of every field (for JSON reports)."""
        return asdict(self)

    def as_status(self) -> dict:
        """The fields of ``flightstack.msg`` ``TaskStatus``."""
        return {k: getattr(self, k) for k in _STATUS_FIELDS}


_STATUS_FIELDS = ("name", "period_s", "runs", "exec_p50_s", "exec_p99_s", "exec_max_s", "jitter_p50_s",
                  "jitter_p99_s", "jitter_max_s", "deadline_misses")
