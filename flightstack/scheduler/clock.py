"""The stack's clocks, behind one interface (docs/architecture.md: every timer of the stack runs on the
stack's clock: simulated time in lockstep, wall time in real time).

``Clock`` is what every module reads: ``now() -> float`` [s] and ``sleep_until(t) -> bool``.

- ``MonotonicClock``: wall time from ``time.monotonic_ns`` (seconds since the clock was made);
  ``sleep_until`` is a hybrid sleep: an interruptible coarse wait until ``spin_s`` before the target,
  then a spin on the clock for the rest (timer wake-ups on these machines overshoot: docs/measured.md).
- ``LockstepClock``: simulated time owned by the plant. ``advance_to(t)`` is called by the process that
  receives a sensor bundle stamped ``t``; ``sleep_until`` blocks until the plant has advanced the clock to
  the target. Time never comes from the wall; the only wall-clock quantities are the optional safety
  timeout of a sleep and ``stalled_s()`` (how long the plant has been silent), for a watchdog.
- ``ManualClock``: time set by the caller, for tests; ``sleep_until(t)`` jumps to ``t`` at once, so a
  scheduler's ``run()`` on it is a discrete-event simulation, and a task that calls ``advance`` injects
  its own execution time.

``interrupt()`` wakes a sleeper early (``sleep_until`` then returns False); the scheduler calls it when a
triggering event arrives from another thread. The flag is consumed by the sleep that sees it, so one
waiter per clock (the scheduler) is assumed.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod

__all__ = ["Clock", "MonotonicClock", "LockstepClock", "ManualClock"]

_monotonic = time.monotonic


class Clock(ABC):
    """Interface of the stack's clocks: ``now()`` [s] and ``sleep_until(t)``.

    ``measures_execution``: True when the clock advances while code runs (wall time, or a test clock a
    task advances itself), so the scheduler can time execution on it; False for simulated time, which
    stands still while the stack computes (execution is then timed on ``time.perf_counter``).
    """

    measures_execution: bool = True

    @abstractmethod
    def now(self) -> float:
        """Present time [s]."""

    @abstractmethod
    def sleep_until(self, t: float) -> bool:
        """Block until ``now() >= t``: True when reached, False when woken early (``interrupt``,
        ``stop``, or a timeout of the clock)."""

    @abstractmethod
    def interrupt(self) -> None:
        """Wake the present (or the next) ``sleep_until`` early; it returns False."""

    @property
    def stopped(self) -> bool:
        """True once the clock was stopped: it will never reach a later time."""
        return False


class MonotonicClock(Clock):
    """Wall time from ``time.monotonic_ns``, in seconds since ``origin_ns`` (default: construction).

    spin_s [s]: the last part of every ``sleep_until`` is spent spinning on the clock instead of waiting
    on a timer; larger values cost CPU and buy accuracy. The coarse part waits on a ``threading.Event``
    (like ``time.sleep``, but ``interrupt`` ends it).
    """

    measures_execution = True

    def __init__(self, spin_s: float = 200e-6, origin_ns: int | None = None) -> None:
        if not (spin_s >= 0.0 and math.isfinite(spin_s)):
            raise ValueError(f"spin_s: {spin_s} must be finite and >= 0")
        self.spin_s = float(spin_s)
        self._origin = time.monotonic_ns() if origin_ns is None else int(origin_ns)
        self._wake = threading.Event()

    def now(self) -> float:
        """Seconds since the origin."""
        return (time.monotonic_ns() - self._origin) * 1e-9

    def now_ns(self) -> int:
        """Nanoseconds since the origin."""
        return time.monotonic_ns() - self._origin

    def sleep_until(self, t: float) -> bool:
        """Hybrid sleep: ``Event.wait`` until ``spin_s`` before ``t``, then spin. True when ``now() >= t``
        (never returns True early); False when interrupted."""
        mono = time.monotonic_ns
        origin = self._origin
        ev = self._wake
        spin = self.spin_s
        while True:
            rem = t - (mono() - origin) * 1e-9
            if rem <= 0.0:
                return True
            if ev.is_set():
                ev.clear()
                return False
            if rem > spin:
                if math.isinf(rem):
                    ev.wait()
                else:
                    ev.wait(rem - spin)
                continue
            while (mono() - origin) * 1e-9 < t:
                if ev.is_set():
                    ev.clear()
                    return False
            return True

    def interrupt(self) -> None:
        """Wake ``sleep_until`` (thread-safe)."""
        self._wake.set()


class LockstepClock(Clock):
    """Simulated time, advanced by the plant's sensor bundles (PX4 lockstep).

    t0 [s]: the start time. timeout_s [s wall]: a ``sleep_until`` that sees no advance for this long
    returns False (None: wait for ever); a safety against a dead plant, it never changes the time.
    """

    measures_execution = False

    def __init__(self, t0: float = 0.0, timeout_s: float | None = None) -> None:
        self._t = float(t0)
        self._lock = threading.Lock()
        self._cv = threading.Condition(self._lock)
        self._waiting = 0
        self._interrupted = False
        self._stopped = False
        self.timeout_s = timeout_s
        self.timeouts = 0
        self._last_advance_wall = time.monotonic()

    def now(self) -> float:
        """The time of the last sensor bundle [s]."""
        return self._t

    def advance_to(self, t: float) -> None:
        """Set the time to ``t`` (the stamp of the arriving bundle) and wake sleepers.

        Raises ValueError if ``t`` is earlier than ``now()``: simulated time never runs back."""
        with self._lock:
            if t < self._t:
                raise ValueError(f"LockstepClock: time may not run back ({t} < {self._t})")
            self._t = float(t)
            self._last_advance_wall = _monotonic()
            if self._waiting:
                self._cv.notify_all()

    def sleep_until(self, t: float) -> bool:
        """Block until the plant advanced the clock to ``t`` (True), or until ``interrupt``, ``stop`` or
        the wall-clock safety timeout (False)."""
        with self._lock:
            deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
            while self._t < t:
                if self._interrupted:
                    self._interrupted = False
                    return False
                if self._stopped:
                    return False
                self._waiting += 1
                try:
                    if deadline is None:
                        self._cv.wait()
                    else:
                        rem = deadline - time.monotonic()
                        if rem <= 0.0:
                            self.timeouts += 1
                            return False
                        self._cv.wait(rem)
                finally:
                    self._waiting -= 1
            return True

    def interrupt(self) -> None:
        """Wake ``sleep_until`` (thread-safe)."""
        with self._cv:
            self._interrupted = True
            self._cv.notify_all()

    def stop(self) -> None:
        """End lockstep: every present and later ``sleep_until`` that would wait returns False."""
        with self._cv:
            self._stopped = True
            self._cv.notify_all()

    @property
    def stopped(self) -> bool:
        """True after ``stop``."""
        return self._stopped

    def stalled_s(self) -> float:
        """Wall seconds since the last ``advance_to`` (or construction): for a plant watchdog."""
        return time.monotonic() - self._last_advance_wall


class ManualClock(Clock):
    """A clock the caller sets: ``set``/``advance_to``/``advance``. ``sleep_until(t)`` jumps to ``t``.

    It advances only when told, so code that advances it inside a task injects that task's execution time
    (``measures_execution`` is True)."""

    measures_execution = True

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)
        self._interrupted = False

    def now(self) -> float:
        """The time last set [s]."""
        return self._t

    def set(self, t: float) -> None:
        """Set the time (it may not run back)."""
        if t < self._t:
            raise ValueError(f"ManualClock: time may not run back ({t} < {self._t})")
        self._t = float(t)

    advance_to = set

    def advance(self, dt: float) -> None:
        """Advance by ``dt`` >= 0 [s]."""
        if dt < 0.0:
            raise ValueError(f"ManualClock: dt {dt} < 0")
        self._t += dt

    def sleep_until(self, t: float) -> bool:
        """Jump to ``t`` (if later) and return True; False if interrupted before."""
        if self._interrupted:
            self._interrupted = False
            return False
        if math.isinf(t):
            raise RuntimeError("ManualClock.sleep_until(inf): nothing is scheduled, it would never end")
        if t > self._t:
            self._t = float(t)
        return True

    def interrupt(self) -> None:
        """Make the next ``sleep_until`` return False without advancing."""
        self._interrupted = True
