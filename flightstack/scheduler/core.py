"""Rate groups on the stack's clock, like PX4's work queues.

A ``Task`` is one rate group: a callable ``fn(t)`` (``t`` = its release time) with a rate, released either

- periodically (``trigger=None`` or ``'periodic'``): release k at ``epoch + offset_s + k / rate_hz``,
  computed from the integer k, so no drift accumulates and groups whose rates divide each other release
  at bit-identical instants; or
- by an event (``trigger='<event>'``): ``Scheduler.trigger(event, t)`` releases it with release time
  ``t`` (the stamp of the sensor sample), every ``divider``-th event (counted from ``phase``). A 500 Hz
  group on every 4th 2 kHz sample is ``Task('pose', fn, 500, trigger='imu', divider=4)``; counting events,
  not time, keeps lockstep deterministic.

Order. Among the tasks ready at one moment the earliest release runs first; releases within
``SAME_INSTANT_S`` of each other count as the same instant, and then the higher ``priority`` runs
first, then the higher rate (rate-monotonic), then the task added first. Execution is not preemptive:
a running task finishes before the next starts. To run a consumer after its producer at the same
instant (pose before vectoring on a shared sample, as ``ControlChain.step`` does), give the producer
the higher priority.

Catch-up policy: skip, never burst. A periodic task found late runs once, for its latest passed
release; the releases before it are counted as skipped. A triggered task that gets a new event before
its pending one ran keeps the newest (the freshest sample) and counts the older one skipped.

Accounting per task (``stats()``): execution time (on the timer), release jitter = start - release
(on the clock), a deadline miss when the run ends later than ``deadline_s`` (default the period, i.e.
the next release) after its release, an overrun when the execution time exceeds the period, skipped
releases. In lockstep the clock stands still while tasks run, so jitter and deadline misses are zero
there by construction, while overruns (execution on the wall) still show a task too slow for real time.

Two modes:

- lockstep / synchronous: the process receiving sensor bundles calls ``step(t, events=('imu',))``
  (advance the clock to t, trigger the events, run everything due at t, return). Same calls, same
  task sequence.
- real time: ``run()`` loops in one thread over all rate groups in release order on a ``MonotonicClock``
  until ``stop()`` (or ``until``); ``trigger`` may be called from any thread and wakes it.
  ``start_thread(realtime=...)`` runs it in a new thread after ``configure_realtime`` in that thread.
``step`` and ``run`` serialise on one lock, so a receiver may also run its sample-triggered groups
inline (``step(events=('imu',), periodic=False)``) while ``run`` serves the periodic groups in another
thread. On these machines that is the way to keep the trigger-to-start latency low: waking the loop
thread costs a thread switch and the GIL (``python -m flightstack.scheduler.bench`` measures both). A
``run`` thread beside a Python receiver should then use ``MonotonicClock(spin_s=0)``: a spinning thread
holds the GIL the receiver needs.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from flightstack.scheduler.clock import Clock, MonotonicClock
from flightstack.scheduler.stats import LogHistogram, TaskStats

__all__ = ["Task", "Scheduler", "SAME_INSTANT_S", "check_dataflow", "spread_phases"]

SAME_INSTANT_S = 1e-6
"""Releases closer than this [s] are one instant, and a release this close after ``t`` counts as due at
``t``: float stamps from the plant (which may sum their steps) meet the k / rate releases. A task may
so start up to 1 us before its nominal release (jitter down to -1 us)."""

_DEADLINE_TOL_S = 1e-12
_NO_MARK = -2  # the step mark of ``run`` (no task is ever marked with it)


@dataclass(frozen=True)
class Task:
    """One rate group.

    name: unique. fn: called as ``fn(t)`` with the release time t [s]. rate_hz: the task's rate (for a
    triggered task its nominal rate, event rate / divider; it sets the period, the default deadline and
    the overrun budget). trigger: None or 'periodic' for a periodic task, else the event name that
    releases it. priority: higher runs first among tasks due at the same instant. deadline_s: relative
    deadline [s], default 1 / rate_hz. divider, phase: a triggered task is released on events n with
    n % divider == phase (n counted from 0). offset_s: a periodic task's release offset from the epoch.
    inputs, outputs: the names of the data the task reads and writes (a module's declared data flow,
    checked by ``check_dataflow``; the scheduler itself only reports them).
    """

    name: str
    fn: Callable[[float], object]
    rate_hz: float
    trigger: str | None = None
    priority: int = 0
    deadline_s: float | None = None
    divider: int = 1
    phase: int = 0
    offset_s: float = 0.0
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("Task: empty name")
        if not (self.rate_hz > 0.0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"Task {self.name}: rate_hz {self.rate_hz} must be finite and > 0")
        if self.deadline_s is not None and not self.deadline_s > 0.0:
            raise ValueError(f"Task {self.name}: deadline_s {self.deadline_s} must be > 0")
        if self.divider < 1 or not (0 <= self.phase < self.divider):
            raise ValueError(f"Task {self.name}: need divider >= 1 and 0 <= phase < divider")
        if self.periodic and self.divider != 1:
            raise ValueError(f"Task {self.name}: a divider needs a trigger (a periodic task sets its rate)")
        if not callable(self.fn):
            raise TypeError(f"Task {self.name}: fn is not callable")

    @property
    def periodic(self) -> bool:
        """True for a time-released task."""
        return self.trigger is None or self.trigger == "periodic"

    @property
    def period_s(self) -> float:
        """1 / rate_hz [s]."""
        return 1.0 / self.rate_hz


def check_dataflow(tasks: Iterable[Task], external: Iterable[str] = ()) -> dict[str, list[str]]:
    """The declared data flow of ``tasks``: each output's producers by name. Raises ValueError naming
    an input that no task writes and that is not ``external`` (what arrives from outside the rate
    groups: the bus, the HAL, the parameters), and an output written by two tasks (one writer each, as
    a uORB topic has one advertiser per instance)."""
    tasks = list(tasks)
    writers: dict[str, list[str]] = {}
    for task in tasks:
        for name in task.outputs:
            writers.setdefault(name, []).append(task.name)
    twice = {n: w for n, w in writers.items() if len(w) > 1}
    if twice:
        raise ValueError("data written by more than one task: " + "; ".join(
            f"{n} by {', '.join(w)}" for n, w in sorted(twice.items())))
    known = set(writers) | set(external)
    missing = [(task.name, n) for task in tasks for n in task.inputs if n not in known]
    if missing:
        raise ValueError("inputs no task writes: " + "; ".join(f"{t} reads {n}" for t, n in missing))
    return writers


def spread_phases(dividers: Iterable[int]) -> list[int]:
    """Phases for decimated groups on one event stream, so that no two share an event where that can
    be avoided (PX4 staggers its slow work the same way): groups n % d1 == p1 and n % d2 == p2 meet iff
    p1 == p2 (mod gcd(d1, d2)). Each group in turn gets the smallest phase that meets none of the
    groups before it (0 when every phase does, e.g. divider 1). Returns one phase per divider."""
    out: list[tuple[int, int]] = []
    for d in dividers:
        d = int(d)
        phase = next((p for p in range(d) if all((p - q) % math.gcd(d, e) for e, q in out)), 0)
        out.append((d, phase))
    return [q for _, q in out]


class _State:
    """Run-time state and counters of one task (internal)."""

    __slots__ = ("task", "fn", "name", "rate", "period", "deadline", "periodic", "event", "divider", "phase",
                 "base", "k", "next_release", "events_seen", "pending", "pending_t", "releases", "runs",
                 "skipped", "overruns", "misses", "errors", "exec_h", "jit_h", "first_start", "last_start",
                 "last_exec_s", "last_jitter_s", "step_mark")

    def __init__(self, task: Task) -> None:
        self.task = task
        self.fn = task.fn
        self.name = task.name
        self.rate = float(task.rate_hz)
        self.period = task.period_s
        self.deadline = task.deadline_s if task.deadline_s is not None else self.period
        self.periodic = task.periodic
        self.event = None if task.periodic else task.trigger
        self.divider = task.divider
        self.phase = task.phase
        self.base = math.nan
        self.k = 0
        self.next_release = math.inf
        self.events_seen = 0
        self.pending = False
        self.pending_t = 0.0
        self.step_mark = -1
        self.reset_stats()

    def reset_stats(self) -> None:
        self.releases = 0
        self.runs = 0
        self.skipped = 0
        self.overruns = 0
        self.misses = 0
        self.errors = 0
        self.exec_h = LogHistogram()
        self.jit_h = LogHistogram()
        self.first_start = math.nan
        self.last_start = math.nan
        self.last_exec_s = 0.0
        self.last_jitter_s = 0.0

    def release_time(self, k: int) -> float:
        return self.base + k / self.rate

    def start_at(self, base: float, now: float) -> None:
        """Periodic: first release at base (or the first one at or after now, for a task added late)."""
        self.base = base
        k = 0
        if now > base:
            k = max(0, math.ceil((now - base) * self.rate - 1e-6))
            while k > 0 and self.release_time(k - 1) >= now - SAME_INSTANT_S:
                k -= 1
            while self.release_time(k) < now - SAME_INSTANT_S:
                k += 1
        self.k = k
        self.next_release = self.release_time(k)

    def snapshot(self) -> TaskStats:
        ex = self.exec_h.quantiles((0.5, 0.99))
        ji = self.jit_h.quantiles((0.5, 0.99))
        per = (self.last_start - self.first_start) / (self.runs - 1) if self.runs > 1 else 0.0
        t = self.task
        return TaskStats(
            name=self.name, rate_hz=self.rate, period_s=self.period, deadline_s=self.deadline,
            trigger=self.event, divider=self.divider, priority=t.priority, releases=self.releases,
            runs=self.runs, skipped=self.skipped, overruns=self.overruns, deadline_misses=self.misses,
            errors=self.errors, period_mean_s=per,
            exec_mean_s=self.exec_h.mean, exec_p50_s=ex[0], exec_p99_s=ex[1],
            exec_max_s=self.exec_h.max if self.runs else 0.0,
            jitter_mean_s=self.jit_h.mean, jitter_p50_s=ji[0], jitter_p99_s=ji[1],
            jitter_max_s=self.jit_h.max if self.runs else 0.0,
        )


class Scheduler:
    """Runs rate groups on one clock; see the module docstring for order, catch-up and accounting.

    clock: the stack's clock. timer: execution-time source [s]; default the clock itself when it
    advances while code runs (``clock.measures_execution``), else ``time.perf_counter``. epoch: time of
    the periodic tasks' release 0 (default ``clock.now()`` at the first ``step``/``run``).
    on_error: called as ``on_error(task_name, exc)`` when a task raises, and the loop goes on; None
    (default) re-raises after counting the error.
    """

    def __init__(self, clock: Clock, tasks: Iterable[Task] = (), timer: Callable[[], float] | None = None,
                 epoch: float | None = None,
                 on_error: Callable[[str, BaseException], None] | None = None) -> None:
        self.clock = clock
        if timer is None and not clock.measures_execution:
            timer = time.perf_counter
        self._timer = timer
        self._now = clock.now
        self._advance = getattr(clock, "advance_to", None)
        self._step_no = 0
        self._epoch = epoch
        self._started = False
        self.on_error = on_error
        self._states: list[_State] = []  # in dispatch order at equal release
        self._by_name: dict[str, _State] = {}
        self._by_event: dict[str, list[_State]] = {}
        self._added = 0
        self._order: dict[str, tuple] = {}
        self._pending_lock = threading.Lock()
        self._exec_lock = threading.RLock()
        self._stop = False
        self._running = False
        self.realtime_config: dict | None = None
        self._thread: threading.Thread | None = None
        self._thread_error: BaseException | None = None
        for t in tasks:
            self.add(t)

    # --- configuration ------------------------------------------------------------------------
    def add(self, task: Task) -> Task:
        """Add a task (also while running); names are unique. Returns the task."""
        with self._exec_lock:
            if task.name in self._by_name:
                raise ValueError(f"Scheduler: a task named {task.name!r} exists")
            st = _State(task)
            self._order[task.name] = (-task.priority, -task.rate_hz, self._added)
            self._added += 1
            self._by_name[task.name] = st
            self._states.append(st)
            self._states.sort(key=lambda s: self._order[s.name])
            if st.event is not None:
                self._by_event.setdefault(st.event, []).append(st)
            elif self._started:
                st.start_at(self._epoch + task.offset_s, self.clock.now())
            return task

    def remove(self, name: str) -> None:
        """Remove a task by name."""
        with self._exec_lock:
            st = self._by_name.pop(name)
            self._states.remove(st)
            if st.event is not None:
                self._by_event[st.event].remove(st)

    @property
    def tasks(self) -> list[Task]:
        """The tasks, in dispatch order for one instant."""
        return [s.task for s in self._states]

    @property
    def epoch(self) -> float | None:
        """Release time 0 of the periodic tasks (None before the start)."""
        return self._epoch

    def start(self, epoch: float | None = None) -> None:
        """Fix the epoch (default: the one given at construction, else ``clock.now()``); ``step`` and
        ``run`` call it on first use."""
        with self._exec_lock:
            if self._started:
                return
            if epoch is not None:
                self._epoch = epoch
            if self._epoch is None:
                self._epoch = self.clock.now()
            now = self.clock.now()
            for st in self._states:
                if st.periodic:
                    st.start_at(self._epoch + st.task.offset_s, now)
            self._started = True

    # --- events -------------------------------------------------------------------------------
    def trigger(self, event: str, t: float | None = None) -> int:
        """An event arrived with stamp t (default ``clock.now()``, the receipt time): release the tasks it
        triggers (each every ``divider``-th event). Thread-safe; wakes ``run``. Returns the number of
        tasks released. An unknown event releases nothing."""
        return self._trigger(event, t, True)

    def _trigger(self, event: str, t: float | None, wake: bool) -> int:
        sts = self._by_event.get(event)
        if not sts:
            return 0
        if t is None:
            t = self.clock.now()
        n = 0
        with self._pending_lock:
            for st in sts:
                e = st.events_seen
                st.events_seen = e + 1
                if e % st.divider != st.phase:
                    continue
                st.releases += 1
                if st.pending:
                    st.skipped += 1
                st.pending = True
                st.pending_t = t
                n += 1
        if n and wake and self._running:
            self.clock.interrupt()
        return n

    # --- lockstep / synchronous ---------------------------------------------------------------
    def step(self, t: float | None = None, events: Iterable[str] = (), periodic: bool = True) -> int:
        """Run, in order, everything due at t: first advance the clock to t (if it has ``advance_to`` and
        is behind), trigger ``events`` stamped t, then run the pending triggered tasks and (``periodic``)
        the periodic tasks whose release is at or before t. Tasks released by tasks of this step run in it
        too; each task runs at most once per step. Returns the number of runs.

        In real time a receiver may run its sample-triggered groups inline with
        ``step(events=('imu',), periodic=False)`` while ``run`` serves the periodic ones in another
        thread (measured: far lower latency than waking the loop thread; see ``bench``)."""
        clock = self.clock
        with self._exec_lock:
            if t is None:
                t = clock.now()
            elif self._advance is not None and t > clock.now():
                self._advance(t)
            if not self._started:
                self.start()
            for e in events:
                self._trigger(e, t, False)
            self._step_no += 1
            mark = self._step_no
            if not periodic:
                for st in self._states:
                    if st.periodic:
                        st.step_mark = mark
            runs = 0
            horizon = t + SAME_INSTANT_S
            select = self._select
            dispatch = self._dispatch
            while True:
                st, rel = select(horizon, mark)
                if st is None:
                    return runs
                st.step_mark = mark
                dispatch(st, rel, t)
                runs += 1

    # --- real time ----------------------------------------------------------------------------
    def run(self, until: float | None = None, max_runs: int | None = None) -> int:
        """Loop in this thread: run each task at its release in release order, sleeping on the clock in
        between, until ``stop()``, the clock's stop, ``max_runs`` runs, or the clock reaching ``until``
        (releases at or after ``until`` do not run). Returns the number of runs."""
        self._stop = False
        return self._run(until, max_runs)

    def _run(self, until: float | None, max_runs: int | None) -> int:
        clock = self.clock
        self._running = True
        if not self._started:
            self.start()
        runs = 0
        end = math.inf if until is None else until - SAME_INSTANT_S
        try:
            while not self._stop:
                now = clock.now()
                with self._exec_lock:
                    st, rel = self._select(min(now + SAME_INSTANT_S, end), _NO_MARK)
                    if st is not None:
                        self._dispatch(st, rel, now)
                        runs += 1
                        if max_runs is not None and runs >= max_runs:
                            break
                        continue
                    target = self._next_periodic()
                if clock.stopped:
                    break
                if target > end:
                    if until is not None and now >= until - SAME_INSTANT_S:
                        break
                    target = until if until is not None else math.inf
                clock.sleep_until(target)
        finally:
            self._running = False
        return runs

    def stop(self) -> None:
        """Make ``run`` return after the present task (thread-safe)."""
        self._stop = True
        self.clock.interrupt()

    def start_thread(self, realtime: dict | None = None, until: float | None = None,
                     name: str = "scheduler") -> threading.Thread:
        """Start ``run(until)`` in a new thread; with ``realtime`` (kwargs of ``configure_realtime``, e.g.
        ``{}``) that thread first configures itself (result in ``self.realtime_config``). ``join()`` it
        after ``stop()``; an exception of the loop is kept in ``thread_error``."""
        from flightstack.scheduler.realtime import configure_realtime

        ready = threading.Event()

        def body() -> None:
            try:
                if realtime is not None:
                    self.realtime_config = configure_realtime(**realtime)
                self._running = True
                ready.set()
                self._run(until, None)
            except BaseException as e:  # kept for the owner, not lost in the thread
                self._thread_error = e
            finally:
                ready.set()

        self._stop = False  # a stop() right after this call is not lost
        self._thread_error = None
        self._thread = threading.Thread(target=body, name=name, daemon=True)
        self._thread.start()
        ready.wait()
        return self._thread

    @property
    def thread_error(self) -> BaseException | None:
        """The exception that ended the ``start_thread`` loop, if any."""
        return self._thread_error

    @property
    def running(self) -> bool:
        """True while ``run`` loops."""
        return self._running

    def activity(self) -> tuple[bool, int]:
        """(whether another thread is in ``step`` or in a task of ``run`` now, the number of ``step`` calls
        so far): how a probe tells the loop's own work apart (flightstack.scheduler.gil)."""
        lock = self._exec_lock
        if lock.acquire(blocking=False):
            lock.release()
            return False, self._step_no
        return True, self._step_no

    # --- statistics ---------------------------------------------------------------------------
    def stats(self) -> list[TaskStats]:
        """Per-task statistics, in dispatch order."""
        return [s.snapshot() for s in self._states]

    def stats_by_name(self) -> dict[str, TaskStats]:
        """``stats()`` keyed by task name."""
        return {s.name: s.snapshot() for s in self._states}

    def status(self) -> dict:
        """The fields of ``flightstack.msg`` ``SchedulerStatus``: t, clock (0 lockstep/simulated, 1 real
        time), sched_fifo (from ``start_thread``'s configure_realtime), tasks (``TaskStats.as_status``)."""
        return {"t": self.clock.now(), "clock": int(isinstance(self.clock, MonotonicClock)),
                "sched_fifo": bool(self.realtime_config and self.realtime_config.get("sched_fifo")),
                "tasks": [s.snapshot().as_status() for s in self._states]}

    def reset_stats(self) -> None:
        """Zero every counter and histogram (e.g. to report only the hold after a climb)."""
        with self._exec_lock:
            for s in self._states:
                s.reset_stats()

    # --- internals ----------------------------------------------------------------------------
    def _next_periodic(self) -> float:
        nxt = math.inf
        for st in self._states:
            if st.periodic and st.next_release < nxt:
                nxt = st.next_release
        return nxt

    def _select(self, horizon: float, mark: int) -> tuple[_State | None, float]:
        """The ready task to run next (earliest release; same instant: dispatch order) and its release;
        tasks whose step_mark is ``mark`` already ran in this step."""
        best = None
        best_rel = math.inf
        for st in self._states:
            if st.step_mark == mark:
                continue
            if st.periodic:
                rel = st.next_release
                if rel > horizon:
                    continue
            elif st.pending:
                rel = st.pending_t
            else:
                continue
            if rel < best_rel - SAME_INSTANT_S:
                best = st
                best_rel = rel
        return best, best_rel

    def _dispatch(self, st: _State, rel: float, now: float) -> None:
        """Take the release (catch-up: latest passed release for a periodic task), run, account."""
        if st.periodic:
            k = st.k
            # latest release at or before now (skip, don't burst)
            j = max(k, math.floor((now - st.base) * st.rate))
            while st.release_time(j + 1) <= now + SAME_INSTANT_S:
                j += 1
            while j > k and st.release_time(j) > now + SAME_INSTANT_S:
                j -= 1
            if j > k:
                st.skipped += j - k
            st.releases += j - k + 1
            rel = st.release_time(j)
            st.k = j + 1
            st.next_release = st.release_time(j + 1)
        else:
            with self._pending_lock:
                rel = st.pending_t
                st.pending = False
        clock_now = self._now
        timer = self._timer
        start = clock_now()
        t0 = timer() if timer is not None else start
        try:
            st.fn(rel)
        except BaseException as e:
            end = clock_now()
            st.errors += 1
            self._account(st, rel, start, end, (timer() - t0) if timer is not None else end - start)
            if self.on_error is None or not isinstance(e, Exception):
                raise
            self.on_error(st.name, e)
            return
        end = clock_now()
        # accounting (inline: this is the hot path)
        exec_s = (timer() - t0) if timer is not None else end - start
        jit = start - rel
        runs = st.runs + 1
        st.runs = runs
        st.exec_h.add(exec_s)
        st.jit_h.add(jit)
        st.last_exec_s = exec_s
        st.last_jitter_s = jit
        if runs == 1:
            st.first_start = start
        st.last_start = start
        if exec_s > st.period:
            st.overruns += 1
        if end - rel > st.deadline + _DEADLINE_TOL_S:
            st.misses += 1

    @staticmethod
    def _account(st: _State, rel: float, start: float, end: float, exec_s: float) -> None:
        jit = start - rel
        st.runs += 1
        st.exec_h.add(exec_s)
        st.jit_h.add(jit)
        st.last_exec_s = exec_s
        st.last_jitter_s = jit
        if st.runs == 1:
            st.first_start = start
        st.last_start = start
        if exec_s > st.period:
            st.overruns += 1
        if end - rel > st.deadline + _DEADLINE_TOL_S:
            st.misses += 1
