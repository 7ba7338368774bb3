"""How long the process' other threads hold the GIL while the loop's sample waits for it, and its bound.

A sample that wakes the loop's thread (the semaphore of the shared-memory mailbox, or zenoh's callback)
runs only once that thread holds the GIL: whatever another thread of the process runs then (zenoh's
callbacks, the logger's writer, the start-up heartbeat, a mission check, the MAVLink requests) delays
it. CPython hands the GIL over when its holder blocks, or, for a holder that computes, when the waiter
has asked for ``sys.getswitchinterval()`` seconds (5 ms by default, ten 2 kHz periods).

``GilProbe`` measures it from a thread of its own, every ``interval_s`` (jittered, so it does not lock
onto the loop's period): it gives the GIL up in a C call and asks for it again at once, as a waking
sample does; the C call (``clock_gettime`` through ctypes, which runs without the GIL) stamps the
instant it returns, and the stamp taken once the GIL is back gives the wait, the hold of whichever
thread took the GIL meanwhile. A wait during which the scheduler ran a step (or was in one) waited on
the loop itself and is counted apart (``loop_waits``): the ``others`` figures are what a sample waiting
for an idle loop thread meets. ``wake`` is the probe's own wake-up from its sleep to the GIL (the
kernel's wake-up latency plus a GIL wait at an arbitrary instant), for comparison.

``GilProbe.start(scheduler)`` starts it, ``report()`` stops it and returns its figures. With
``switch_interval_s`` it also sets the interpreter's switch interval (restored by ``close``), which
bounds how long a computing thread keeps the GIL from a waiting one. The default leaves it (5 ms) alone:
a short interval did bound the other threads' longest hold, but the 2 kHz deadlines were missed more
often (docs/measured.md, "The plant in real time"). The other threads' holds are short anyway, since
they only enqueue. The likely cause: the loop's own thread, asked to give the GIL up after a short
interval, waits until the asking thread, an ordinary one on a loaded machine, is scheduled again, since
CPython hands the GIL over and waits for it to be taken.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import random
import sys
import threading
import time

import numpy as np

__all__ = ["GilProbe"]

_CLOCK_MONOTONIC = 1  # time.perf_counter_ns and time.monotonic_ns read it on Linux


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _clock():
    """A function stamping CLOCK_MONOTONIC [ns] in a C call made without the GIL (ctypes' CDLL
    releases it around the call), with the stamp taken after the GIL is back; None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.clock_gettime
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    ts = _Timespec()
    ref = ctypes.byref(ts)
    after = time.perf_counter_ns

    def stamp() -> tuple[int, int]:
        fn(_CLOCK_MONOTONIC, ref)
        back = after()
        return ts.tv_sec * 1_000_000_000 + ts.tv_nsec, back

    return stamp


def _stats(ns: list[int]) -> dict:
    if not ns:
        return {"n": 0, "p50_s": None, "p99_s": None, "max_s": None}
    a = np.array(ns, dtype=float) * 1e-9
    return {"n": int(a.size), "p50_s": float(np.percentile(a, 50)), "p99_s": float(np.percentile(a, 99)),
            "max_s": float(a.max())}


class GilProbe:
    """See the module doc. ``scheduler``: the loop's Scheduler (its ``activity()`` tells the waits on
    the loop apart), or None (every wait counts as the others')."""

    def __init__(self, scheduler=None, interval_s: float = 2e-3, switch_interval_s: float | None = None
                 ) -> None:
        self.scheduler = scheduler
        self.interval_s = float(interval_s)
        self.switch_interval_s = switch_interval_s
        self._previous_switch: float | None = None
        self._stamp = _clock()
        self._others: list[int] = []
        self._loop: list[int] = []
        self._wake: list[int] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: dict | None = None

    @classmethod
    def start(cls, scheduler=None, **kwargs) -> GilProbe:
        """A running probe (and the switch interval set, if given): the one call that starts it."""
        p = cls(scheduler, **kwargs)
        p._start()
        return p

    def _start(self) -> None:
        if self.switch_interval_s is not None:
            self._previous_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval_s)
        if self._stamp is None:
            return
        self._thread = threading.Thread(target=self._run, name="gil-probe", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        stamp, sched = self._stamp, self.scheduler
        activity = sched.activity if sched is not None else (lambda: (False, 0))
        rnd = random.Random(0x611)
        pc = time.perf_counter_ns
        sleep = time.sleep
        others, loop, wake = self._others, self._loop, self._wake
        while not self._stop.is_set():
            d = self.interval_s * (0.5 + rnd.random())
            due = pc() + int(d * 1e9)
            sleep(d)
            wake.append(pc() - due)
            busy0, n0 = activity()
            c, back = stamp()
            busy1, n1 = activity()
            (loop if busy0 or busy1 or n1 != n0 else others).append(back - c)

    def close(self) -> None:
        """Stop the probe thread and restore the switch interval (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)
        if self._previous_switch is not None:
            sys.setswitchinterval(self._previous_switch)
            self._previous_switch = None

    def report(self) -> dict:
        """Stop the probe; {'others': {n, p50_s, p99_s, max_s}, 'loop_waits': {...}, 'wake': {...},
        'interval_s', 'switch_interval_s', 'available'}: the one call a process makes to report it."""
        if self._result is None:
            switch = sys.getswitchinterval()
            self.close()
            self._result = {"others": _stats(self._others), "loop_waits": _stats(self._loop),
                            "wake": _stats(self._wake), "interval_s": self.interval_s,
                            "switch_interval_s": switch, "available": self._stamp is not None}
        return self._result
