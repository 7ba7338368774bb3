"""Compiling the numba kernels before a process calls itself ready.

Every kernel is compiled with ``cache=True``, so only the first run on a machine (a cold cache)
compiles (how long: docs/measured.md and the README's set-up). A process that compiled in the
middle of a flight would stall its lockstep exchange or its command timeout for seconds, so each
process runs its *warm-up stages* (named calls that exercise every kernel it will run, with the
argument types it will run them with) before it reports ready, and ``CompileCounter`` watches
numba's own ``numba:compile`` event to prove that nothing compiles afterwards.

``compile_stages`` runs the stages under a lock file beside the cache, so two processes on one
machine (the plant and the stack of a SITL) never compile the same kernels at once and race for
the cache: the second waits, then loads what the first wrote. While a stage compiles it prints
``compiling flight kernels (first run only) k/N: stage``; on a warm cache it prints nothing.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Stage", "CompileCounter", "CacheLock", "compile_stages", "cache_lock", "compile_counter"]


@dataclass(frozen=True)
class Stage:
    """One warm-up step: ``run()`` calls the kernels of one module with a flight's argument types."""

    name: str
    run: Callable[[], object]


class CompileCounter:
    """Counts numba compilations in this process (cache loads are not compilations).

    ``mark_ready()`` splits the count: ``after_ready`` must stay 0 for the rest of the process' life
    (``kernels_after_ready`` names the offenders)."""

    def __init__(self) -> None:
        from numba.core import event

        self._lock = threading.Lock()
        self.compiled = 0
        self.after_ready = 0
        self.kernels_after_ready: list[str] = []
        self.ready_at: float | None = None
        self.ready_unix_s: float | None = None
        self._on_start: list[Callable[[str], None]] = []
        counter = self

        class _Listener(event.Listener):
            def on_start(self, ev) -> None:
                name = _kernel_name(ev.data)
                with counter._lock:
                    counter.compiled += 1
                    if counter.ready_at is not None:
                        counter.after_ready += 1
                        counter.kernels_after_ready.append(name)
                    hooks = list(counter._on_start)
                for hook in hooks:
                    hook(name)

            def on_end(self, ev) -> None:
                pass

        self._listener = _Listener()
        event.register("numba:compile", self._listener)

    def mark_ready(self) -> None:
        self.ready_at = time.monotonic()
        self.ready_unix_s = time.time()

    @contextlib.contextmanager
    def watching(self, hook: Callable[[str], None]) -> Iterator[None]:
        """Call ``hook(kernel name)`` at the start of every compilation inside the block."""
        with self._lock:
            self._on_start.append(hook)
        try:
            yield
        finally:
            with self._lock:
                self._on_start.remove(hook)

    def report(self) -> dict:
        return {"compiled": self.compiled, "compiled_after_ready": self.after_ready,
                "ready_unix_s": self.ready_unix_s,
                "kernels_compiled_after_ready": sorted(set(self.kernels_after_ready))}


def _kernel_name(data) -> str:
    d = (data or {}).get("dispatcher")
    f = getattr(d, "py_func", None)
    return f"{f.__module__}.{f.__qualname__}" if f is not None else repr(d)


_COUNTER: CompileCounter | None = None


def compile_counter() -> CompileCounter:
    """This process' counter (installed on first use, before any stage runs)."""
    global _COUNTER
    if _COUNTER is None:
        _COUNTER = CompileCounter()
    return _COUNTER


def _cache_location() -> str:
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return os.path.abspath(env)
    return str(Path(__file__).resolve().parent.parent)  # numba's default: __pycache__ beside the sources


class CacheLock:
    """The lock's holder: ``compiling(who)`` tells the processes waiting on it that it is compiling (a
    holder that only loads from a warm cache lets go within a second or two, and they say nothing)."""

    def __init__(self, fh) -> None:
        self._fh = fh

    def compiling(self, who: str) -> None:
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(f"{who or 'a process'} (pid {os.getpid()})")
        self._fh.flush()


@contextlib.contextmanager
def cache_lock(on_wait: Callable[[str], None] | None = None) -> Iterator[CacheLock]:
    """An exclusive lock per numba cache location (a file in the temporary folder): while one process
    compiles, another that wants the same cache waits and then loads what it wrote. ``on_wait(holder)``
    is called once if the holder says it is compiling."""
    key = hashlib.sha1(_cache_location().encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"tricopter-kernels-{key}.lock"
    with open(path, "a+") as fh:
        told = False
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if not told and on_wait is not None:
                    fh.seek(0)
                    holder = fh.read().strip()
                    if holder:
                        told = True
                        on_wait(holder)
                time.sleep(0.05)
        try:
            yield CacheLock(fh)
        finally:
            fh.seek(0)
            fh.truncate()
            fh.flush()
            fcntl.flock(fh, fcntl.LOCK_UN)


@dataclass
class StageTiming:
    name: str
    seconds: float
    compiled: int


@dataclass
class WarmReport:
    seconds: float = 0.0
    compiled: int = 0
    waited_for_lock_s: float = 0.0
    stages: list[StageTiming] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"seconds": self.seconds, "compiled": self.compiled,
                "waited_for_lock_s": self.waited_for_lock_s,
                "stages": [{"name": s.name, "seconds": s.seconds, "compiled": s.compiled}
                           for s in self.stages]}


def _unloadable_cache_entries(exc: BaseException) -> list[Path]:
    """The numba cache index files an exception came from, when numba failed to LOAD a cached kernel
    (a damaged file, or one written by an older version of the code that pickled a module which has
    since moved: numba then raises instead of compiling again). Empty for any other exception."""
    found: list[Path] = []
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_filename.replace(os.sep, "/").endswith("numba/core/caching.py"):
            owner = frame.f_locals.get("self")
            cache_file = getattr(owner, "_cache_file", None) or owner
            index = getattr(cache_file, "_index_path", None)
            if index is not None and Path(index) not in found:
                found.append(Path(index))
        tb = tb.tb_next
    return found


def _run_stage(st: Stage, prefix: str, out) -> None:
    """Run a stage; a cached kernel numba cannot load is dropped from the cache (its index and data
    files) and the stage runs again, compiling it."""
    for _ in range(8):  # one entry per retry; a stage touches a few dozen kernels at most
        try:
            st.run()
            return
        except Exception as exc:
            stale = _unloadable_cache_entries(exc)
            if not stale:
                raise
            for index in stale:
                for f in index.parent.glob(index.stem.rsplit(".", 1)[0] + ".*.nbc"):
                    f.unlink(missing_ok=True)
                index.unlink(missing_ok=True)
            names = ", ".join(p.name for p in stale)
            print(f"{prefix}a cached kernel could not be loaded ({type(exc).__name__}: {exc}); dropped "
                  f"{names} from the cache, compiling it again", file=out, flush=True)
    st.run()


def compile_stages(stages: Sequence[Stage], *, who: str = "",
                   progress: Callable[[int, int, str], None] | None = None, out=None) -> WarmReport:
    """Run ``stages`` in order under the cache lock; print the compile progress to ``out`` (stderr)
    and call ``progress(k, n, stage name)`` before each stage (k counts from 1) and ``(n, n, "done")``
    at the end. An exception in a stage propagates: a process that cannot run its kernels is not ready."""
    out = sys.stderr if out is None else out
    counter = compile_counter()
    n = len(stages)
    prefix = f"{who}: " if who else ""
    rep = WarmReport()
    t0 = time.perf_counter()

    def waiting(holder: str) -> None:
        print(f"{prefix}waiting for {holder}, which is compiling the flight kernels (first run only) ...",
              file=out, flush=True)
        if progress is not None:
            progress(0, n, f"waiting for {holder} compiling the kernels")

    with cache_lock(waiting) as lock:
        rep.waited_for_lock_s = time.perf_counter() - t0
        for k, st in enumerate(stages, 1):
            if progress is not None:
                progress(k, n, st.name)
            shown = {"done": False}

            def hook(kernel: str, k=k, st=st, shown=shown) -> None:
                if not shown["done"]:
                    shown["done"] = True
                    lock.compiling(who)
                    print(f"{prefix}compiling flight kernels (first run only) {k}/{n}: {st.name} ...",
                          file=out, flush=True)

            c0, ts = counter.compiled, time.perf_counter()
            with counter.watching(hook):
                _run_stage(st, prefix, out)
            rep.stages.append(StageTiming(st.name, time.perf_counter() - ts, counter.compiled - c0))
    rep.seconds = time.perf_counter() - t0
    rep.compiled = sum(s.compiled for s in rep.stages)
    if rep.compiled:
        print(f"{prefix}flight kernels compiled ({rep.compiled} in {rep.seconds:.0f} s; "
              "cached for later runs)", file=out, flush=True)
    if progress is not None:
        progress(n, n, "done")
    return rep
