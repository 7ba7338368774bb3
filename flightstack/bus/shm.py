"""The per-sample exchange of two processes on one host over shared memory.

Plant and stack agree over zenoh on a mailbox (``flightstack.bus.startup``: the negotiation); from
then on the ``SensorBundle`` and the ``ActuatorCommand`` of each exchange go through one
``multiprocessing.shared_memory`` segment the plant creates, and every other topic stays on zenoh.

The segment (little endian, every field 8-byte aligned, viewed through numpy)::

    header (128 bytes): magic "TCXSHM01" | layout version u32 | creator pid u32
                        | fingerprint of SensorBundle u32 | of ActuatorCommand u32
                        | depth u32 | slot size u32 | nonce 16 bytes
    ring 0 (plant -> stack, sensors), ring 1 (stack -> plant, actuator_command), each:
        head u64 (records written) | sleeping u64 (the reader blocks), padded to 64 bytes
        depth slots of: seq u64 | length u64 | payload (slot size bytes, the codec's encoding)

A record is the codec's encoding of the message (its header carries the schema fingerprint too), so
both paths decode the same bytes and fly bit for bit the same. Each slot is a seqlock: the writer
of record ``i`` stores ``seq = 2i+1``, the payload, ``seq = 2i+2``, then ``head = i+1``; a reader
takes record ``i`` only when ``seq`` reads ``2i+2`` before and after its copy, so it never returns a
torn record (one overwritten while it copied is skipped, counted in ``overruns``). The ordering
rests on x86-64's total store order (stores are seen in program order, loads are not reordered
with loads); the negotiation refuses shared memory on other architectures.

Wake-ups: a reader spins on ``head`` for ``spin_s``, then says it sleeps (a flag beside ``head``)
and blocks on a POSIX named semaphore, which the writer posts after a record only when that flag
is up: an idle peer costs no CPU, a spinning one no system call, and no wake-up is lost (see Ring).

Segments and semaphores are named ``tcx-<creator pid>-<nonce>``; ``clean_stale`` removes those
whose creator is gone (a crash), and each process starting an exchange calls it first.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import logging
import os
import platform
import secrets
import select
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing import resource_tracker, shared_memory
from typing import Any

import numpy as np

from flightstack.bus.core import BusClosedError, Mailbox, Poller, Subscription
from flightstack.msg import encode
from flightstack.msg.messages import ActuatorCommand, SensorBundle
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS

__all__ = ["MAGIC", "LAYOUT_VERSION", "SchemaMismatchError", "MailboxError", "NamedSemaphore", "FifoWaker",
           "Ring", "ShmMailbox", "ExchangeBus", "clean_stale", "boot_id", "schema_fingerprints",
           "shm_supported", "SHM_DIR", "PREFIX"]

log = logging.getLogger("flightstack.bus")

MAGIC = b"TCXSHM01"
LAYOUT_VERSION = 1
PREFIX = "tcx-"
SHM_DIR = "/dev/shm"
HEADER_BYTES = 128
RING_HEAD_BYTES = 64  # head u64, sleeping u64, padding: the writer's and the reader's words on one line
SLOT_HEADER_BYTES = 16
DEFAULT_DEPTH = 16
DEFAULT_SLOT = 4096
#: a reader's busy-wait before it blocks [s]: longer than a lockstep answer (the peer's work between
#: two exchanges), shorter than a real-time period, so an idle or slow peer costs no CPU
SPIN_S = 0.0005
_BLOCK_CHUNK_S = 0.25  # a blocked reader re-checks that it is still open this often
_BOOT_ID = "/proc/sys/kernel/random/boot_id"


class MailboxError(RuntimeError):
    """A mailbox cannot be created or attached (the message says why)."""


class SchemaMismatchError(MailboxError):
    """The mailbox was written with another message schema than this process'."""


def boot_id() -> str | None:
    """This host's boot id (the kernel's, one per boot), or None where there is none."""
    try:
        with open(_BOOT_ID) as f:
            return f.read().strip()
    except OSError:
        return None


def schema_fingerprints() -> dict[str, int]:
    """The schema fingerprints of the two messages a mailbox carries."""
    return {"SensorBundle": SensorBundle.SPEC.fingerprint,
            "ActuatorCommand": ActuatorCommand.SPEC.fingerprint}


def shm_supported() -> str | None:
    """None when this host can run the mailbox, else why not."""
    if sys.platform != "linux":
        return f"shared memory exchange needs Linux (this is {sys.platform})"
    if platform.machine() not in ("x86_64", "AMD64"):
        return f"the mailbox's seqlock relies on x86-64's store order (this is {platform.machine()})"
    if not os.path.isdir(SHM_DIR):
        return f"{SHM_DIR} is missing"
    if _libc_sem() is None:
        return "no POSIX named semaphores in this C library"
    return None


# --- wake-ups ------------------------------------------------------------------------------------
class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_SEM = None


def _libc_sem():
    """(blocking, non-blocking) handles of glibc's semaphore calls; the non-blocking ones keep the GIL
    (no release and re-take around an atomic increment), sem_timedwait releases it."""
    global _SEM
    if _SEM is None:
        name = ctypes.util.find_library("c") or "libc.so.6"
        try:
            blocking = ctypes.CDLL(name, use_errno=True)
            quick = ctypes.PyDLL(name, use_errno=True)
            for lib in (blocking, quick):
                lib.sem_open.restype = ctypes.c_void_p
                lib.sem_open.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_uint, ctypes.c_uint]
                for fn in ("sem_post", "sem_trywait", "sem_close"):
                    getattr(lib, fn).argtypes = [ctypes.c_void_p]
                    getattr(lib, fn).restype = ctypes.c_int
                lib.sem_timedwait.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Timespec)]
                lib.sem_timedwait.restype = ctypes.c_int
                lib.sem_unlink.argtypes = [ctypes.c_char_p]
                lib.sem_unlink.restype = ctypes.c_int
        except (OSError, AttributeError):
            _SEM = False
            return None
        _SEM = (blocking, quick)
    return _SEM or None


class NamedSemaphore:
    """A POSIX named semaphore (``sem_open``), shared by name between unrelated processes."""

    kind = "semaphore"

    def __init__(self, name: str, create: bool) -> None:
        libs = _libc_sem()
        if libs is None:
            raise MailboxError("no POSIX named semaphores in this C library")
        self._lib, self._quick = libs
        self.name = name
        flags = (os.O_CREAT | os.O_EXCL) if create else 0
        h = self._lib.sem_open(("/" + name).encode(), flags, 0o600, 0)
        if h is None or h == ctypes.c_void_p(-1).value:
            e = ctypes.get_errno()
            raise MailboxError(f"semaphore {name!r}: {os.strerror(e)}")
        self._h = h
        self._post = self._quick.sem_post

    def post(self) -> None:
        self._post(self._h)

    def wait(self, timeout: float) -> bool:
        """True when a post was taken within ``timeout`` s."""
        t = time.time() + max(timeout, 0.0)
        ts = _Timespec(int(t), int((t % 1.0) * 1e9))
        while True:
            if self._lib.sem_timedwait(self._h, ctypes.byref(ts)) == 0:
                return True
            if ctypes.get_errno() != errno.EINTR:
                return False

    def close(self) -> None:
        if self._h is not None:
            self._lib.sem_close(self._h)
            self._h = None

    @staticmethod
    def unlink(name: str) -> None:
        libs = _libc_sem()
        if libs is not None:
            libs[0].sem_unlink(("/" + name).encode())


class FifoWaker:
    """The alternative wake-up, a named FIFO (``os.mkfifo``): one byte written per record, a
    ``select`` to block. Kept to measure it against the semaphore (``flightstack.bus.bench shm``)."""

    kind = "fifo"

    def __init__(self, name: str, create: bool) -> None:
        self.name = name
        self.path = os.path.join(SHM_DIR, name)
        if create:
            os.mkfifo(self.path, 0o600)
        # read-write: opening never blocks, and writes never fail for want of a reader
        self._fd = os.open(self.path, os.O_RDWR | os.O_NONBLOCK)

    def post(self) -> None:
        try:
            os.write(self._fd, b"\0")
        except BlockingIOError:  # 64 kB of wake-ups pending: the reader is awake anyway
            pass

    def wait(self, timeout: float) -> bool:
        r, _, _ = select.select([self._fd], [], [], max(timeout, 0.0))
        if r:
            try:
                os.read(self._fd, 4096)
            except BlockingIOError:
                pass
        return bool(r)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    @staticmethod
    def unlink(name: str) -> None:
        try:
            os.unlink(os.path.join(SHM_DIR, name))
        except FileNotFoundError:
            pass


WAKERS: dict[str, type] = {"semaphore": NamedSemaphore, "fifo": FifoWaker}


# --- one direction -----------------------------------------------------------------------------------
class Ring:
    """One direction of the mailbox: ``depth`` seqlocked slots, the writer's ``head`` and the reader's
    ``sleeping`` flag.

    One writer and one reader. ``write(payload)`` never waits (the oldest record is overwritten);
    ``pop()`` returns the oldest record not yet read that is still intact, or None; ``wait(timeout)``
    spins ``spin_s`` then blocks on the waker until a record is readable. The writer posts the waker
    only when the reader said it sleeps; a full fence on each side between the store of one word and
    the load of the other (Dekker's pattern) means that either the reader sees the new head or the
    writer sees the flag, so no wake-up is lost."""

    def __init__(self, buf: memoryview, offset: int, depth: int, slot: int, waker,
                 spin_s: float = SPIN_S) -> None:
        self.depth, self.slot = depth, slot
        self._buf = buf
        # plain memoryview casts: an aligned 8-byte item is one load or store, and reading one costs a
        # tenth of a numpy scalar's read (the spin loop reads ``head``)
        self._ctl = buf[offset:offset + 16].cast("Q")  # [head, sleeping]
        base = offset + RING_HEAD_BYTES
        self._hdr = buf[base:base + 16 * depth].cast("Q")  # per slot [seq, length]
        base += 16 * depth
        self._payload_at = [base + i * slot for i in range(depth)]
        self.waker = waker
        self.spin_s = spin_s
        self.written = self._ctl[0]  # the writer's count (a fresh segment: 0)
        self.next = self.written  # the reader's next record
        self.overruns = 0  # records overwritten before they were read (or while being read)
        self.wakeups = 0  # waits that blocked (the spin budget ran out)

    @staticmethod
    def size(depth: int, slot: int) -> int:
        return RING_HEAD_BYTES + depth * (SLOT_HEADER_BYTES + slot)

    def write(self, payload: bytes) -> None:
        n = len(payload)
        if n > self.slot:
            raise MailboxError(f"a {n}-byte record does not fit the mailbox's {self.slot}-byte slots")
        i = self.written
        s = 2 * (i % self.depth)
        hdr = self._hdr
        hdr[s] = 2 * i + 1  # open: a reader copying this slot now sees it changed
        hdr[s + 1] = n
        at = self._payload_at[s >> 1]
        self._buf[at:at + n] = payload
        hdr[s] = 2 * i + 2  # closed
        ctl = self._ctl
        ctl[0] = i + 1
        self.written = i + 1
        _fence()
        if ctl[1]:
            self.waker.post()

    def readable(self) -> bool:
        return self._ctl[0] > self.next

    def pop(self) -> bytes | None:
        ctl, hdr = self._ctl, self._hdr
        head = ctl[0]
        i = self.next
        while i < head:
            if head - i > self.depth:  # lapped: the oldest still held is head - depth
                self.overruns += head - self.depth - i
                i = head - self.depth
            s = 2 * (i % self.depth)
            seq = hdr[s]
            n = hdr[s + 1]
            if seq == 2 * i + 2 and n <= self.slot:
                at = self._payload_at[s >> 1]
                data = bytes(self._buf[at:at + n])
                if hdr[s] == seq:
                    self.next = i + 1
                    return data
            # overwritten by a later record before or while it was copied
            self.overruns += 1
            i += 1
            head = ctl[0]
        self.next = i
        return None

    def wait(self, timeout: float | None, closed: Callable[[], bool] = lambda: False,
             spin_s: float | None = None) -> bool:
        """True once a record is readable; False after ``timeout`` s (None: until ``closed()``).
        ``spin_s``: this wait's busy-wait (None: the ring's)."""
        ctl = self._ctl
        nxt = self.next
        if ctl[0] > nxt:
            return True
        now = time.perf_counter()
        deadline = None if timeout is None else now + timeout
        spin = self.spin_s if spin_s is None else spin_s
        spin_end = now + (spin if timeout is None else min(spin, timeout))
        while time.perf_counter() < spin_end:
            if ctl[0] > nxt:
                return True
            # gives the CPU to the peer when both share one (a loaded machine): without it a spinner
            # burns its whole time slice, milliseconds, before the peer it waits for runs
            _yield()
        waker = self.waker
        self.wakeups += 1
        while True:
            ctl[1] = 1
            _fence()
            if ctl[0] > nxt:
                ctl[1] = 0
                return True
            if closed():
                ctl[1] = 0
                return False
            left = _BLOCK_CHUNK_S if deadline is None else min(_BLOCK_CHUNK_S, deadline - time.perf_counter())
            woke = left > 0.0 and waker.wait(left)
            ctl[1] = 0
            if ctl[0] > nxt:
                return True
            if not woke and deadline is not None and time.perf_counter() >= deadline:
                return False


_yield = os.sched_yield


def _fifo() -> bool:
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):
        return False

_FENCE = threading.Lock()


def _fence() -> None:
    """A full memory fence on x86-64: CPython's lock is a POSIX semaphore whose uncontended acquire
    and release are locked read-modify-writes (``lock cmpxchg``, ``lock xadd``), which order every
    earlier store before every later load."""
    _FENCE.acquire()
    _FENCE.release()


# --- the segment -------------------------------------------------------------------------------------
def _open_shm(name: str, create: bool, size: int = 0) -> shared_memory.SharedMemory:
    """A segment the resource tracker leaves alone: on Python < 3.13 it registers every segment a
    process opens, attached ones too, and unlinks them when that process exits, which would pull
    the plant's mailbox from under it when the stack stops. Segments are cleaned here instead
    (``ShmMailbox.close`` by the creator, ``clean_stale`` after a crash)."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name, create=create, size=size, track=False)
    shm = shared_memory.SharedMemory(name, create=create, size=size)
    resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001 - the tracker's key
    return shm


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(shm_dir: str = SHM_DIR) -> list[str]:
    """Remove the mailboxes, semaphores and FIFOs whose creating process is gone; their names."""
    removed = []
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed
    for fname in names:
        base = fname[4:] if fname.startswith("sem.") else fname
        if not base.startswith(PREFIX):
            continue
        try:
            pid = int(base[len(PREFIX):].split("-", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid() or _pid_alive(pid):
            continue
        try:
            os.unlink(os.path.join(shm_dir, fname))
            removed.append(fname)
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("stale mailbox %s not removed: %s", fname, exc)
    if removed:
        log.info("removed %d stale mailbox file(s) of exited processes: %s", len(removed), ", ".join(removed))
    return removed


class ShmMailbox:
    """The segment of one plant-stack pair: the plant ``create``s it, the stack ``attach``es it.

    ``out_ring`` is the ring this side writes (the plant: sensors), ``in_ring`` the one it reads."""

    def __init__(self, shm: shared_memory.SharedMemory, role: str, created: bool, depth: int, slot: int,
                 nonce: str, wakers: list, spin_s: float) -> None:
        self.shm = shm
        self.name = shm.name.lstrip("/")
        self.role = role
        self.created = created
        self.depth, self.slot = depth, slot
        self.nonce = nonce
        self.wake = wakers[0].kind
        self._wakers = wakers
        buf = shm.buf
        r0 = HEADER_BYTES
        r1 = r0 + Ring.size(depth, slot)
        rings = [Ring(buf, r0, depth, slot, wakers[0], spin_s), Ring(buf, r1, depth, slot, wakers[1], spin_s)]
        out, inn = (0, 1) if role == "plant" else (1, 0)
        self.out_ring, self.in_ring = rings[out], rings[inn]
        self.out_topic = (SENSORS, ACTUATOR_COMMAND)[out]
        self.in_topic = (SENSORS, ACTUATOR_COMMAND)[inn]
        self._closed = False

    @classmethod
    def create(cls, depth: int = DEFAULT_DEPTH, slot: int = DEFAULT_SLOT, wake: str = "semaphore",
               spin_s: float = SPIN_S, fingerprints: dict[str, int] | None = None) -> ShmMailbox:
        """A new mailbox (the plant's side), after removing those of exited processes."""
        why = shm_supported()
        if why is not None:
            raise MailboxError(why)
        if depth < 1 or slot < 64 or slot % 8:
            raise ValueError("depth >= 1 and a slot of at least 64 bytes, a multiple of 8")
        clean_stale()
        nonce = secrets.token_hex(8)
        name = f"{PREFIX}{os.getpid()}-{nonce}"
        size = HEADER_BYTES + 2 * Ring.size(depth, slot)
        shm = _open_shm(name, True, size)
        wakers = []
        try:
            for suffix in ("s", "c"):
                wakers.append(WAKERS[wake](f"{name}-{suffix}", True))
            fp = fingerprints or schema_fingerprints()
            h = np.frombuffer(shm.buf, np.uint32, HEADER_BYTES // 4)
            h[:] = 0
            shm.buf[16:32] = bytes.fromhex(nonce) + bytes(8)
            h[8:12] = (fp["SensorBundle"], fp["ActuatorCommand"], depth, slot)
            h[2:4] = (LAYOUT_VERSION, os.getpid())
            shm.buf[0:8] = MAGIC  # last: a half-made segment is no mailbox
        except BaseException:
            for w in wakers:
                w.close()
                type(w).unlink(w.name)
            del h
            shm.close()
            os.unlink(os.path.join(SHM_DIR, name))
            raise
        del h
        return cls(shm, "plant", True, depth, slot, nonce, wakers, spin_s)

    @classmethod
    def attach(cls, name: str, nonce: str, wake: str = "semaphore", spin_s: float = SPIN_S,
               fingerprints: dict[str, int] | None = None) -> ShmMailbox:
        """The stack's side of the plant's mailbox ``name``: its header checked (magic, layout,
        the nonce the offer carried: the same host's memory, and the schema fingerprints)."""
        try:
            shm = _open_shm(name, False)
        except FileNotFoundError:
            raise MailboxError(f"mailbox {name!r} not found in this host's shared memory") from None
        try:
            if bytes(shm.buf[0:8]) != MAGIC:
                raise MailboxError(f"{name!r} is not a mailbox (magic {bytes(shm.buf[0:8])!r})")
            h = np.frombuffer(shm.buf, np.uint32, HEADER_BYTES // 4).copy()
            if int(h[2]) != LAYOUT_VERSION:
                raise MailboxError(f"mailbox {name!r} has layout version {int(h[2])}, this process "
                                   f"reads {LAYOUT_VERSION}")
            seg_nonce = bytes(shm.buf[16:24]).hex()
            if seg_nonce != nonce:
                raise MailboxError(f"mailbox {name!r} holds nonce {seg_nonce}, the offer said {nonce}: "
                                   "another host's segment of the same name")
            fp = fingerprints or schema_fingerprints()
            theirs = {"SensorBundle": int(h[8]), "ActuatorCommand": int(h[9])}
            check_schema(theirs, fp, f"mailbox {name!r}")
            depth, slot = int(h[10]), int(h[11])
            if shm.size < HEADER_BYTES + 2 * Ring.size(depth, slot):
                raise MailboxError(f"mailbox {name!r} is shorter than its layout")
            wakers = [WAKERS[wake](f"{name}-{s}", False) for s in ("s", "c")]
        except BaseException:
            shm.close()
            raise
        return cls(shm, "stack", False, depth, slot, nonce, wakers, spin_s)

    def close(self) -> None:
        """Detach; the creator also removes the segment and its semaphores."""
        if self._closed:
            return
        self._closed = True
        for r in (self.out_ring, self.in_ring):
            for v in (r._ctl, r._hdr):  # the casts hold the mapping: release them before closing it
                v.release()
            r._buf = None
        for w in self._wakers:
            w.close()
        try:
            self.shm.close()
        except BufferError:  # a view still exported (a reader thread being torn down)
            log.debug("mailbox %s: a view outlived the close", self.name)
        if self.created:
            for w in self._wakers:
                type(w).unlink(w.name)
            try:  # not shm.unlink(): it would also unregister from the tracker, which never had it
                os.unlink(os.path.join(SHM_DIR, self.name))
            except FileNotFoundError:
                pass

    @property
    def closed(self) -> bool:
        return self._closed


def check_schema(theirs: dict[str, int], ours: dict[str, int], what: str) -> None:
    """SchemaMismatchError naming each message whose fingerprint differs."""
    bad = [f"{k} {int(theirs.get(k, 0)):08x} (this process: {v:08x})" for k, v in ours.items()
           if int(theirs.get(k, 0)) != v]
    if bad:
        raise SchemaMismatchError(f"{what} was written with another message schema: " + ", ".join(bad)
                                  + "; plant and stack must run the same flightstack.msg")


# --- the bus facade ------------------------------------------------------------------------------------
class ShmPoller(Poller):
    """A Poller of the mailbox's incoming ring: ``spin_for`` spins, then blocks on the waker."""

    def __init__(self, bus, mb: ShmMailbox, close: Callable[[], None]) -> None:
        super().__init__(bus, mb.in_topic, mb.in_ring.pop, close)
        self._ring = mb.in_ring

    def wait(self, timeout: float, spin_s: float | None = None) -> bool:
        """Block until a record is readable (True) or ``timeout`` s passed (False), busy-waiting
        ``spin_s`` first (None: the ring's budget); ``poll()`` then takes it."""
        return self._ring.wait(timeout, lambda: self._closed or self._bus.closed, spin_s)

    def spin_for(self, predicate: Callable[[Any], bool] | None = None,
                 timeout: float | None = None) -> Any | None:
        deadline = None if timeout is None else time.perf_counter() + timeout
        ring = self._ring
        while True:
            msg = self.poll()
            if msg is not None:
                if predicate is None or predicate(msg):
                    return msg
                self.skipped += 1
                continue
            left = None if deadline is None else deadline - time.perf_counter()
            if left is not None and left <= 0.0:
                return None
            ring.wait(left, lambda: self._closed or self._bus.closed)
            if self._closed or self._bus.closed:
                raise BusClosedError(f"poller {self.topic!r} closed")


class ExchangeBus:
    """The bus a plant or a stack runs on: ``sensors`` and ``actuator_command`` over the mailbox once
    ``use(mailbox)`` was called (after the negotiation), everything else, and both before it, over
    ``bus``. Counters go to ``bus.stats``. Only one reader of the incoming topic at a time (a
    subscription, a mailbox or a poller), as the plant and the stack use it.

    While a reader takes the incoming topic from the mailbox, the same topic on ``bus`` is still
    listened to: what arrives there comes from another publisher (a second plant on the vehicle's
    keys, a malformed message); it is counted (``bus.stats``: received or decode_errors, and
    ``stray``) and dropped."""

    def __init__(self, bus) -> None:
        self._bus = bus
        self.shm: ShmMailbox | None = None
        self._reader_lock = threading.Lock()
        self._reader_close: Callable[[], None] | None = None  # the delivery thread's stop, if one runs
        self.stray = 0  # messages of the mailbox's incoming topic that came over ``bus`` instead

    @property
    def exchange(self) -> str:
        return "shm" if self.shm is not None else "zenoh"

    def use(self, mb: ShmMailbox) -> None:
        self.shm = mb

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)

    def __enter__(self) -> ExchangeBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        stop = self._reader_close
        if stop is not None:  # never close the semaphore under a thread blocked on it
            stop()
        if self.shm is not None:
            self.shm.close()
        self._bus.close()

    def publish(self, topic: str, msg) -> None:
        mb = self.shm
        if mb is not None and topic == mb.out_topic:
            expected = SensorBundle if topic == SENSORS else ActuatorCommand
            if type(msg) is not expected:
                raise TypeError(f"topic {topic!r} carries {expected.__name__}, got {type(msg).__name__}")
            if self._bus.closed or mb.closed:
                raise BusClosedError("bus is closed")
            mb.out_ring.write(encode(msg))
            self._bus.stats[topic].count_published()
            return
        self._bus.publish(topic, msg)

    def wait_subscribed(self, topic: str, timeout: float = 5.0) -> bool:
        mb = self.shm
        if mb is not None and topic == mb.out_topic:
            return True  # the peer attached the mailbox during the negotiation
        return self._bus.wait_subscribed(topic, timeout)

    def _is_in(self, topic: str) -> bool:
        return self.shm is not None and topic == self.shm.in_topic

    def poller(self, topic: str, depth: int = 64) -> Poller:
        if not self._is_in(topic):
            return self._bus.poller(topic, depth)
        self._take_reader()
        stray = self._listen_stray(topic)

        def close() -> None:
            stray.close()
            self._reader_lock.release()

        return ShmPoller(self._bus, self.shm, close)

    def _listen_stray(self, topic: str) -> Subscription:
        def on_stray(msg: Any) -> None:
            self.stray += 1
            if self.stray <= 3:
                log.warning("a %s on %r came over the bus while the exchange runs over the mailbox: "
                            "dropped (another publisher on this vehicle's keys?)", type(msg).__name__, topic)

        return self._bus.subscribe(topic, on_stray)

    def subscribe(self, topic: str, callback: Callable[[Any], None]) -> Subscription:
        if not self._is_in(topic):
            return self._bus.subscribe(topic, callback)
        self._take_reader()
        mb, bus = self.shm, self._bus
        ring = mb.in_ring
        stop = threading.Event()

        def serve() -> None:  # the mailbox's delivery thread, as zenoh's receive thread on its path
            closed = stop.is_set
            spin = None
            n = 0
            try:
                while not closed() and not bus.closed:
                    if not ring.wait(None, lambda: closed() or bus.closed, spin) or closed():
                        continue
                    n += 1
                    if n in (1, 2, 100) or n % 10000 == 0:
                        # a callback may make this thread SCHED_FIFO (the stack in real time): then it
                        # blocks at once, as sched_yield would give its CPU only to threads of its own
                        # priority and its spin would starve the process' other threads and the peer
                        spin = 0.0 if _fifo() else None
                    while (payload := ring.pop()) is not None:
                        msg = bus._decode_for(topic, payload)  # noqa: SLF001 - the bus' shared delivery
                        if msg is not None:
                            bus._dispatch(topic, [callback], msg)  # noqa: SLF001
                        if closed():
                            break
            except Exception:  # noqa: BLE001 - a failed delivery thread must be seen, not silent
                log.exception("mailbox delivery on %r failed", topic)

        th = threading.Thread(target=serve, name=f"shm-{topic}", daemon=True)
        stray = self._listen_stray(topic)

        def close() -> None:
            if stop.is_set():
                return
            stop.set()
            stray.close()
            ring.waker.post()  # wakes the thread at once; a spurious wake-up for a later reader
            if th is not threading.current_thread():
                th.join(2.0 * _BLOCK_CHUNK_S + 1.0)
            self._reader_close = None
            self._reader_lock.release()

        self._reader_close = close
        th.start()
        return Subscription(topic, close)

    def mailbox(self, topic: str, depth: int = 64) -> Mailbox:
        if not self._is_in(topic):
            return self._bus.mailbox(topic, depth)
        box = Mailbox(topic, depth)
        box._sub = self.subscribe(topic, box.put)  # noqa: SLF001 - as Bus.mailbox does
        return box

    def _take_reader(self) -> None:
        if not self._reader_lock.acquire(blocking=False):
            raise RuntimeError(f"the mailbox's {self.shm.in_topic!r} already has a reader")
