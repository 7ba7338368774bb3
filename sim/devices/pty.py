"""Pseudo-terminal endpoints and the serving thread the simulated devices run on.

A device owns the master side of a pty; a driver opens the slave's path (``/dev/pts/N``) with
pyserial as it would a USB adapter. The slave is put in raw mode at once and kept open by the
device, so the line discipline never rewrites bytes and the master never sees a hang-up between
driver sessions. Writes to the master are non-blocking: with nobody reading, bytes are dropped as
on a wire with no listener. A pty carries bytes at memory speed: there is no baud-rate limit.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from collections.abc import Callable

__all__ = ["PtyEndpoint", "DeviceThread"]


class PtyEndpoint:
    """One pseudo-terminal: ``path`` for the driver, ``read``/``write`` for the device."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.dropped = 0  # bytes the device wrote that nobody took

    def fileno(self) -> int:
        return self.master

    def read(self, n: int = 4096) -> bytes:
        """Whatever the driver sent (b'' if nothing)."""
        try:
            return os.read(self.master, n)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open (cannot happen while we hold it)
                return b""
            raise

    def write(self, data: bytes) -> None:
        """Send ``data`` to the driver; what does not fit the pty buffer is dropped."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                self.dropped += len(view)
                return
            view = view[n:]

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class DeviceThread:
    """Serve one pty: call ``on_bytes(data, now)`` for what arrives and ``on_tick(now)`` at least
    every ``tick_s`` [s] (the device's physics), in a daemon thread, until ``stop()``."""

    def __init__(self, endpoint: PtyEndpoint, on_bytes: Callable[[bytes, float], None],
                 on_tick: Callable[[float], None], tick_s: float = 0.002, name: str = "device") -> None:
        self.endpoint = endpoint
        self.on_bytes = on_bytes
        self.on_tick = on_tick
        self.tick_s = float(tick_s)
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> DeviceThread:
        self._thread.start()
        return self

    def _run(self) -> None:
        fd = self.endpoint.fileno()
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([fd, self._wake_r], [], [], self.tick_s)
                now = time.monotonic()
                self.on_tick(now)
                if fd in ready:
                    data = self.endpoint.read()
                    if data:
                        self.on_bytes(data, now)
        except BaseException as exc:  # keep the cause for the owner; the thread ends
            self.error = exc

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(timeout)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


class ServedDevice:
    """The life cycle the simulated devices share: a pty (``endpoint``) served by a DeviceThread that
    calls the device's ``_on_bytes(data, now)`` and ``_on_tick(now)``; ``clock`` is the device's own
    simulated time. Subclasses set ``endpoint``, ``_thread = None`` and ``_clock`` in __init__."""

    tick_s = 0.002
    thread_name = "device"
    endpoint: PtyEndpoint
    _thread: DeviceThread | None
    _clock: float

    def start(self):
        self._thread = DeviceThread(self.endpoint, self._on_bytes, self._on_tick, self.tick_s,
                                    self.thread_name).start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._thread.stop()
            self._thread = None
        self.endpoint.close()

    @property
    def error(self) -> BaseException | None:
        """An exception that ended the serving thread (None while healthy)."""
        return None if self._thread is None else self._thread.error

    @property
    def clock(self) -> float:
        return self._clock

    def _advance_wall(self, now: float) -> None:
        """Real time: advance the device's physics by the wall time since the last tick (steps of at
        most 20 ms, so a stalled thread does not make one huge step)."""
        if not self.realtime:
            return
        if self._last_wall is None:
            self._last_wall = now
            return
        dt = min(now - self._last_wall, 0.02)
        self._last_wall = now
        if dt > 0.0:
            self.advance(dt)
