"""flightstack.scheduler: release order and rates, triggered and decimated groups, catch-up (skips),
overrun and deadline accounting, jitter statistics, bounded memory, real-time configuration, clocks.

Everything is driven by ManualClock / LockstepClock (and injected execution-time clocks), so counts and
orders are exact. The few wall-clock tests print what they measure and assert only logic or a
generous bound (the machines are shared and loaded)."""

from __future__ import annotations

import gc
import math
import threading
import time
import tracemalloc

import numpy as np
import pytest

from flightstack.scheduler import (
    SAME_INSTANT_S,
    LockstepClock,
    LogHistogram,
    ManualClock,
    MonotonicClock,
    Scheduler,
    Task,
    TaskStats,
    configure_realtime,
    current_scheduling,
    freeze_gc,
    spread_phases,
)

BIN = 10.0 ** (1.0 / 64)  # one bin of the default LogHistogram: its quantile error bound


def _recorder(seq: list, name: str):
    def fn(t: float) -> None:
        seq.append((name, t))

    return fn


def _within_bin(est: float, exact: float) -> bool:
    return abs(math.log(est / exact)) <= math.log(BIN) + 1e-12


# --- periodic release: order and rates ------------------------------------------------------------
def test_periodic_rates_over_one_second_and_order_at_shared_instants():
    clock = ManualClock()
    seq: list = []
    sched = Scheduler(clock, [Task("slow", _recorder(seq, "slow"), 50.0),
                              Task("fast", _recorder(seq, "fast"), 2000.0),
                              Task("mid", _recorder(seq, "mid"), 500.0)])
    n = sched.run(until=1.0)
    s = sched.stats_by_name()
    assert (s["fast"].runs, s["mid"].runs, s["slow"].runs) == (2000, 500, 50)
    assert n == 2550
    assert all(x.skipped == 0 and x.deadline_misses == 0 and x.overruns == 0 for x in s.values())
    # release times are exactly k / rate (integer counter, no accumulation)
    for name, rate in (("fast", 2000.0), ("mid", 500.0), ("slow", 50.0)):
        ts = [t for nm, t in seq if nm == name]
        assert ts == [k / rate for k in range(len(ts))]
    # time never runs back, and at a shared instant the higher rate runs first (equal priorities)
    times = [t for _, t in seq]
    assert times == sorted(times)
    rank = {"fast": 0, "mid": 1, "slow": 2}
    for i in range(1, len(seq)):
        if abs(seq[i][1] - seq[i - 1][1]) < SAME_INSTANT_S:
            assert rank[seq[i - 1][0]] < rank[seq[i][0]]
    assert seq[:3] == [("fast", 0.0), ("mid", 0.0), ("slow", 0.0)]
    assert sched.stats_by_name()["mid"].period_mean_s == pytest.approx(0.002)


def test_priority_orders_a_shared_instant_before_rate():
    clock = ManualClock()
    seq: list = []
    sched = Scheduler(clock, [Task("fast", _recorder(seq, "fast"), 2000.0),
                              Task("mid", _recorder(seq, "mid"), 500.0, priority=5),
                              Task("also_fast", _recorder(seq, "also_fast"), 2000.0)])
    sched.run(until=0.0021)
    assert [nm for nm, t in seq if t == 0.0] == ["mid", "fast", "also_fast"]  # priority, rate, order added
    assert [nm for nm, t in seq if t == 0.002] == ["mid", "fast", "also_fast"]
    assert [nm for nm, t in seq if t == 0.0005] == ["fast", "also_fast"]


def test_no_drift_with_rates_that_do_not_divide_and_an_offset():
    clock = ManualClock()
    seq: list = []
    sched = Scheduler(clock, [Task("r3k", _recorder(seq, "r3k"), 3000.0),
                              Task("r7", _recorder(seq, "r7"), 7.0, offset_s=0.01)], epoch=0.5)
    sched.run(until=10.5)
    r3k = [t for nm, t in seq if nm == "r3k"]
    r7 = [t for nm, t in seq if nm == "r7"]
    assert len(r3k) == 30000 and len(r7) == 70
    assert r3k[-1] == 0.5 + 29999 / 3000.0
    assert r7 == [(0.5 + 0.01) + k / 7.0 for k in range(70)]


def test_task_added_late_starts_at_its_next_release_without_skips():
    clock = ManualClock()
    seq: list = []
    sched = Scheduler(clock, [Task("a", _recorder(seq, "a"), 100.0)])
    sched.run(until=0.0255)
    sched.add(Task("b", _recorder(seq, "b"), 100.0))
    sched.run(until=0.05)
    b = [t for nm, t in seq if nm == "b"]
    assert b[0] == pytest.approx(0.03) and len(b) == 2
    assert sched.stats_by_name()["b"].skipped == 0


# --- lockstep: triggered and decimated groups ----------------------------------------------------
def _lockstep_run(n_samples: int = 2000) -> tuple[list, Scheduler]:
    """The stack's layout: estimator, pose (every 4th sample), vectoring on the IMU sample; a 50 Hz
    periodic commander on simulated time."""
    clock = LockstepClock()
    seq: list = []
    sched = Scheduler(clock, [
        Task("vectoring", _recorder(seq, "vectoring"), 2000.0, trigger="imu", priority=10),
        Task("pose", _recorder(seq, "pose"), 500.0, trigger="imu", divider=4, priority=20),
        Task("estimator", _recorder(seq, "estimator"), 2000.0, trigger="imu", priority=30),
        Task("commander", _recorder(seq, "commander"), 50.0),
    ], epoch=0.0)
    for n in range(n_samples):
        t = n / 2000.0
        sched.step(t, events=("imu",))
        assert clock.now() == t
    return seq, sched


def test_lockstep_triggered_groups_decimation_and_rates():
    seq, sched = _lockstep_run()
    s = sched.stats_by_name()
    runs = tuple(s[n].runs for n in ("estimator", "pose", "vectoring", "commander"))
    assert runs == (2000, 500, 2000, 50)
    assert all(x.skipped == 0 and x.deadline_misses == 0 for x in s.values())
    by_t: dict[float, list[str]] = {}
    for nm, t in seq:
        by_t.setdefault(t, []).append(nm)
    for n in range(2000):
        t = n / 2000.0
        want = ["estimator"] + (["pose"] if n % 4 == 0 else []) + ["vectoring"]
        if n % 40 == 0:
            want.append("commander")  # periodic at k / 50, same instant, lower priority
        assert by_t[t] == want, (n, by_t[t])
    # in lockstep simulated time stands still while tasks run: no jitter, no deadline misses
    assert s["vectoring"].jitter_max_s == 0.0
    assert s["pose"].trigger == "imu" and s["pose"].divider == 4 and s["commander"].trigger is None


def test_lockstep_is_deterministic():
    a, _ = _lockstep_run(800)
    b, _ = _lockstep_run(800)
    assert a == b


def test_summed_float_stamps_meet_integer_releases():
    """A plant that sums its 0.5 ms steps for 20 s drifts from k / rate by ~1e-12 s; periodic releases
    still fall due on the right samples."""
    clock = LockstepClock()
    seen: list = []
    sched = Scheduler(clock, [Task("p500", lambda t: seen.append(clock.now()), 500.0)], epoch=0.0)
    t = 0.0
    for _ in range(40000):
        sched.step(t)
        t += 0.0005
    s = sched.stats()[0]
    assert s.runs == 10000 and s.skipped == 0
    assert all(abs(x - k / 500.0) < 1e-9 for k, x in enumerate(seen))


def test_step_without_periodic_runs_only_triggered_groups_and_status():
    clock = ManualClock()
    seq: list = []
    sched = Scheduler(clock, [Task("vec", _recorder(seq, "vec"), 2000.0, trigger="imu"),
                              Task("cmd", _recorder(seq, "cmd"), 50.0)], epoch=0.0)
    sched.step(0.0, events=("imu",), periodic=False)
    assert seq == [("vec", 0.0)]
    sched.step(0.0005, events=("imu",))
    assert seq[1:] == [("cmd", 0.0), ("vec", 0.0005)]  # the earlier release first
    st = sched.status()
    assert st["clock"] == 0 and st["sched_fifo"] is False and st["t"] == 0.0005
    assert [x["name"] for x in st["tasks"]] == ["vec", "cmd"]
    assert set(st["tasks"][0]) == {"name", "period_s", "runs", "exec_p50_s", "exec_p99_s", "exec_max_s",
                                   "jitter_p50_s", "jitter_p99_s", "jitter_max_s", "deadline_misses"}
    assert Scheduler(MonotonicClock()).status()["clock"] == 1


def test_divider_phase():
    clock = LockstepClock()
    seen: list = []
    sched = Scheduler(clock, [Task("tel", lambda t: seen.append(round(t * 2000)), 500.0, trigger="imu",
                                   divider=4, phase=2)])
    for n in range(20):
        sched.step(n / 2000.0, events=("imu",))
    assert seen == [2, 6, 10, 14, 18]


def test_trigger_from_a_task_runs_in_the_same_step_and_self_trigger_does_not_loop():
    clock = LockstepClock()
    seq: list = []
    sched = Scheduler(clock)

    def estimator(t: float) -> None:
        seq.append(("estimator", t))
        sched.trigger("estimate", t)  # publish: the consumer runs after it, at the same instant

    def looper(t: float) -> None:
        seq.append(("looper", t))
        sched.trigger("loop", t)  # triggers itself: runs once per step, the release stays pending

    sched.add(Task("estimator", estimator, 2000.0, trigger="imu"))
    sched.add(Task("control", _recorder(seq, "control"), 2000.0, trigger="estimate"))
    sched.add(Task("looper", looper, 2000.0, trigger="loop"))
    sched.trigger("loop", 0.0)
    assert sched.step(0.0, events=("imu",)) == 3
    assert sched.step(0.0005) == 1  # only the looper's pending release
    # same instant, same priority and rate: in the order added (estimator, control, looper)
    assert seq == [("estimator", 0.0), ("control", 0.0), ("looper", 0.0), ("looper", 0.0)]
    assert sched.trigger("nobody_listens", 0.1) == 0


def test_triggered_task_keeps_the_newest_event_and_counts_the_older_skipped():
    clock = LockstepClock()
    seen: list = []
    sched = Scheduler(clock, [Task("vec", seen.append, 2000.0, trigger="imu")])
    sched.trigger("imu", 0.0)
    sched.trigger("imu", 0.0005)
    sched.trigger("imu", 0.0010)
    sched.step(0.0010)
    s = sched.stats()[0]
    assert seen == [0.0010] and s.skipped == 2 and s.releases == 3 and s.runs == 1
    assert s.missed == 2


# --- overruns, skips, deadline misses with injected execution time ---------------------------------
def test_overrun_skips_missed_releases_without_bursting():
    """A 100 Hz task whose third run takes 25 ms (2.5 periods), time injected on a ManualClock."""
    clock = ManualClock()
    starts: list = []

    def fn(t: float) -> None:
        starts.append((t, clock.now()))
        if len(starts) == 3:
            clock.advance(0.025)

    sched = Scheduler(clock, [Task("t100", fn, 100.0)])
    sched.run(until=0.1)
    s = sched.stats()[0]
    # releases 0, 10, 20 (runs 20 -> 45 ms), 30 skipped, 40 runs late at 45 ms, then 50 ... 90
    assert [round(r * 1e3, 6) for r, _ in starts] == [0, 10, 20, 40, 50, 60, 70, 80, 90]
    assert starts[3][1] == pytest.approx(0.045)
    assert s.releases == 10 and s.runs == 9 and s.skipped == 1
    assert s.overruns == 1  # execution 25 ms > period 10 ms
    assert s.deadline_misses == 1  # the 20 ms release ended at 45 ms > 30 ms; the 40 ms one at 45 < 50
    assert s.jitter_max_s == pytest.approx(0.005)
    assert s.exec_max_s == pytest.approx(0.025)


def test_long_stall_skips_many_releases_and_runs_once():
    clock = ManualClock()
    runs: list = []

    def fn(t: float) -> None:
        runs.append(t)
        if len(runs) == 1:
            clock.advance(0.0103)  # 20.6 periods of 0.5 ms

    sched = Scheduler(clock, [Task("vec", fn, 2000.0)])
    sched.run(until=0.0125)
    s = sched.stats()[0]
    assert runs[1] == pytest.approx(0.0100)  # the latest passed release, once
    assert runs[2] == pytest.approx(0.0105)
    assert s.skipped == 19  # 0.5 ... 9.5 ms
    assert s.runs + s.skipped == s.releases == 25


def test_overruns_in_lockstep_with_an_injected_execution_timer():
    """Simulated time stands still while tasks run: execution is timed on the (injected) timer, so a task
    too slow for real time shows as overruns, never as deadline misses or jitter."""
    clock = LockstepClock()
    wall = ManualClock()
    count = [0]

    def fn(t: float) -> None:
        count[0] += 1
        wall.advance(0.0007 if count[0] % 10 == 0 else 0.0001)

    sched = Scheduler(clock, [Task("vec", fn, 2000.0, trigger="imu")], timer=wall.now)
    for n in range(2000):
        sched.step(n / 2000.0, events=("imu",))
    s = sched.stats()[0]
    assert s.runs == 2000 and s.overruns == 200 and s.deadline_misses == 0 and s.skipped == 0
    assert s.exec_max_s == pytest.approx(0.0007)
    assert s.exec_mean_s == pytest.approx(0.00016)
    assert _within_bin(s.exec_p50_s, 0.0001)


def test_lockstep_clock_default_timer_is_wall_time():
    clock = LockstepClock()

    def fn(t: float) -> None:
        end = time.perf_counter() + 0.002
        while time.perf_counter() < end:
            pass

    sched = Scheduler(clock, [Task("slow", fn, 2000.0, trigger="imu")])
    sched.step(0.0, events=("imu",))
    s = sched.stats()[0]
    assert s.exec_max_s >= 0.002 and s.overruns == 1 and s.deadline_misses == 0


def test_deadline_misses_from_execution_and_from_release_jitter():
    clock = ManualClock()
    n = [0]

    def hog(t: float) -> None:  # delays 'ctl' by 0.3 ms on every other release
        n[0] += 1
        clock.advance(0.0003 if n[0] % 2 else 0.0)

    def ctl(t: float) -> None:
        clock.advance(0.0001)

    def slow(t: float) -> None:  # 0.25 ms execution against a 0.2 ms deadline every 4th run
        clock.advance(0.00025 if n[0] % 4 == 2 else 0.00005)

    sched = Scheduler(clock, [Task("hog", hog, 1000.0, priority=2),
                              Task("ctl", ctl, 1000.0, priority=1, deadline_s=0.0003),
                              Task("slow", slow, 1000.0, deadline_s=0.0002)])
    sched.run(until=0.1)
    s = sched.stats_by_name()
    # ctl starts 0.3 ms late and ends 0.4 ms after release on 50 of 100 releases
    assert s["ctl"].deadline_misses == 50 and s["ctl"].overruns == 0
    assert s["ctl"].jitter_max_s == pytest.approx(0.0003)
    # slow starts 0.4 ms late when hog ran long (50 misses from jitter) and else 0.1 ms late, running
    # 0.25 ms on every 4th release (25 misses from its own execution, though no overrun of the period)
    assert s["slow"].deadline_misses == 75 and s["slow"].overruns == 0
    assert s["hog"].deadline_misses == 0
    assert s["ctl"].deadline_s == 0.0003


# --- statistics ------------------------------------------------------------------------------------
def test_jitter_and_execution_quantiles_from_injected_times():
    """'hog' runs i us (i = 0..99, cycling) before 'ctl' at the same instant: ctl's jitter is i us."""
    clock = ManualClock()
    i = [0]

    def hog(t: float) -> None:
        clock.advance(i[0] * 1e-6)
        i[0] = (i[0] + 1) % 100

    sched = Scheduler(clock, [Task("hog", hog, 1000.0, priority=1), Task("ctl", lambda t: None, 1000.0)])
    sched.run(until=1.0)
    s = sched.stats_by_name()
    exact = np.repeat(np.arange(100) * 1e-6, 10)
    for q, attr in ((0.5, "p50"), (0.99, "p99")):
        want = float(np.quantile(exact, q, method="inverted_cdf"))
        assert _within_bin(getattr(s["ctl"], f"jitter_{attr}_s"), want)
        assert _within_bin(getattr(s["hog"], f"exec_{attr}_s"), want)
    assert s["ctl"].jitter_max_s == pytest.approx(99e-6)
    assert s["ctl"].jitter_mean_s == pytest.approx(49.5e-6)
    assert s["hog"].jitter_max_s == 0.0 and s["hog"].runs == 1000
    print(f"\nctl jitter p50 {s['ctl'].jitter_p50_s * 1e6:.2f} us p99 {s['ctl'].jitter_p99_s * 1e6:.2f} us "
          f"(exact 49 / 98 us)")


def test_log_histogram_quantiles_against_numpy():
    rng = np.random.default_rng(4)
    x = np.exp(rng.normal(math.log(50e-6), 0.8, 20000))
    h = LogHistogram()
    for v in x:
        h.add(float(v))
    for q in (0.01, 0.5, 0.9, 0.99, 0.999):
        assert _within_bin(h.quantile(q), float(np.quantile(x, q, method="inverted_cdf"))), q
    assert h.quantile(1.0) == x.max() and h.quantile(0.0) == x.min()
    assert h.mean == pytest.approx(x.mean()) and h.n == 20000
    h0 = LogHistogram()
    assert h0.quantile(0.5) == 0.0 and h0.mean == 0.0
    h0.add(0.0)
    h0.add(-1e-6)
    h0.add(100.0)
    assert h0.quantiles((0.0, 0.5, 1.0)) == [-1e-6, -1e-6, 100.0]


def test_statistics_memory_is_bounded():
    clock = ManualClock()
    sched = Scheduler(clock, [Task("a", lambda t: clock.advance(1e-6 * (1 + (int(t * 1e4) % 37))), 10000.0)])
    sched.run(until=2.0)
    nbins = len(sched._states[0].exec_h.counts)
    tracemalloc.start()
    try:
        sched.run(until=4.0)
        before, _ = tracemalloc.get_traced_memory()
        sched.run(until=14.0)  # 100000 more runs
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    s = sched.stats()[0]
    assert s.runs == 140000
    assert len(sched._states[0].exec_h.counts) == nbins
    print(f"\nstats memory growth over 100000 runs: {after - before} B (histogram bins {nbins} x 2)")
    assert after - before < 20_000


def test_reset_stats_and_as_dict():
    clock = ManualClock()
    sched = Scheduler(clock, [Task("a", lambda t: None, 100.0)])
    sched.run(until=0.1)
    d = sched.stats()[0].as_dict()
    for k in ("name", "rate_hz", "runs", "exec_p50_s", "exec_p99_s", "jitter_p99_s", "deadline_misses",
              "period_s", "jitter_p50_s", "jitter_max_s", "exec_max_s"):
        assert k in d
    assert d["runs"] == 10
    sched.reset_stats()
    s = sched.stats()[0]
    assert isinstance(s, TaskStats) and s.runs == 0 and s.exec_p99_s == 0.0
    sched.run(until=0.2)
    assert sched.stats()[0].runs == 10


# --- errors and validation -------------------------------------------------------------------------
def test_task_errors_raise_by_default_or_go_to_on_error():
    clock = ManualClock()

    def bad(t: float) -> None:
        if t >= 0.02:
            raise RuntimeError("boom")

    sched = Scheduler(clock, [Task("bad", bad, 100.0)])
    with pytest.raises(RuntimeError):
        sched.run(until=0.1)
    assert sched.stats()[0].errors == 1 and sched.stats()[0].runs == 3
    seen: list = []
    sched2 = Scheduler(ManualClock(), [Task("bad", bad, 100.0)], on_error=lambda n, e: seen.append(n))
    sched2.run(until=0.1)
    assert sched2.stats()[0].errors == 8 and len(seen) == 8 and sched2.stats()[0].runs == 10


def test_task_validation():
    with pytest.raises(ValueError):
        Task("a", print, 0.0)
    with pytest.raises(ValueError):
        Task("a", print, 100.0, divider=4)  # a divider needs a trigger
    with pytest.raises(ValueError):
        Task("a", print, 100.0, trigger="imu", divider=4, phase=4)
    with pytest.raises(ValueError):
        Task("a", print, 100.0, deadline_s=0.0)
    sched = Scheduler(ManualClock(), [Task("a", print, 100.0)])
    with pytest.raises(ValueError):
        sched.add(Task("a", print, 50.0))
    assert Task("p", print, 100.0, trigger="periodic").periodic


# --- clocks ---------------------------------------------------------------------------------------
def test_lockstep_clock_blocks_until_the_plant_advances_it():
    clock = LockstepClock(timeout_s=5.0)
    got: list = []
    th = threading.Thread(target=lambda: got.append((clock.sleep_until(0.01), clock.now())))
    th.start()
    for k in range(1, 21):
        clock.advance_to(k * 0.0005)
    th.join(5.0)
    assert got and got[0][0] is True and got[0][1] >= 0.01
    with pytest.raises(ValueError):
        clock.advance_to(0.001)
    assert LockstepClock(timeout_s=0.02).sleep_until(1.0) is False  # no plant: the safety timeout
    c2 = LockstepClock()
    res: list = []
    th = threading.Thread(target=lambda: res.append(c2.sleep_until(1.0)))
    th.start()
    c2.stop()
    th.join(5.0)
    assert res == [False] and c2.stopped
    assert c2.stalled_s() >= 0.0


def test_run_on_a_lockstep_clock_served_by_the_plant():
    """run() in its own thread on a LockstepClock; the 'plant' advances 1 ms at a time, waiting each
    time for the step's run, so the count is exact."""
    clock = LockstepClock(timeout_s=5.0)
    done = threading.Semaphore(0)
    seen: list = []

    def fn(t: float) -> None:
        seen.append(t)
        done.release()

    sched = Scheduler(clock, [Task("t1k", fn, 1000.0)], epoch=0.0)
    th = sched.start_thread(until=0.1)
    for k in range(100):
        clock.advance_to(k / 1000.0)
        assert done.acquire(timeout=5.0)
    clock.advance_to(0.1)
    th.join(5.0)
    assert not th.is_alive() and sched.thread_error is None
    assert seen == [k / 1000.0 for k in range(100)]
    assert sched.stats()[0].skipped == 0


def test_monotonic_sleep_until_accuracy():
    """Printed, not asserted beyond never early and a generous 20 ms (a shared, loaded machine)."""
    for spin in (0.0, 200e-6):
        clock = MonotonicClock(spin_s=spin)
        over = []
        t = clock.now()
        for k in range(200):
            t += 0.0005 + 0.0005 * (k % 3)
            if clock.sleep_until(t):
                over.append(clock.now() - t)
                assert over[-1] >= 0.0
            else:
                pytest.fail("sleep_until woken without interrupt")
        o = np.array(over) * 1e6
        print(f"\nMonotonicClock(spin_s={spin * 1e6:.0f} us) sleep_until overshoot: "
              f"p50 {np.median(o):.1f} us p99 {np.percentile(o, 99):.1f} us max {o.max():.1f} us")
        assert o.max() < 20_000.0


def test_monotonic_interrupt_wakes_a_sleep():
    clock = MonotonicClock()
    res: list = []
    th = threading.Thread(target=lambda: res.append(clock.sleep_until(clock.now() + 30.0)))
    th.start()
    time.sleep(0.01)
    clock.interrupt()
    th.join(5.0)
    assert res == [False]
    assert clock.sleep_until(clock.now() - 1.0) is True


def test_manual_clock():
    c = ManualClock(1.0)
    c.advance(0.5)
    c.advance_to(2.0)
    assert c.now() == 2.0 and c.sleep_until(3.0) and c.now() == 3.0
    c.interrupt()
    assert c.sleep_until(4.0) is False and c.now() == 3.0
    with pytest.raises(ValueError):
        c.set(1.0)
    with pytest.raises(RuntimeError):
        c.sleep_until(math.inf)


def test_stop_right_after_start_thread_is_not_lost():
    sched = Scheduler(MonotonicClock(spin_s=0.0), [Task("tick", lambda t: None, 1000.0)])
    th = sched.start_thread()
    sched.stop()
    th.join(5.0)
    assert not th.is_alive() and sched.thread_error is None


def test_realtime_run_loop_serves_triggers_from_another_thread_and_stops():
    """run() on the MonotonicClock in its own thread; the main thread triggers 200 samples. Every
    release either runs or is counted skipped; latency is printed only."""
    clock = MonotonicClock()
    sched = Scheduler(clock, [Task("vec", lambda t: None, 2000.0, trigger="imu"),
                              Task("tick", lambda t: None, 100.0)])
    th = sched.start_thread()
    for _ in range(200):
        sched.trigger("imu")
        time.sleep(0.0005)
    time.sleep(0.02)
    sched.stop()
    th.join(5.0)
    assert not th.is_alive() and sched.thread_error is None and not sched.running
    s = sched.stats_by_name()
    assert s["vec"].runs + s["vec"].skipped == s["vec"].releases == 200
    assert s["tick"].runs >= 1
    print(f"\ncross-thread trigger latency p50 {s['vec'].jitter_p50_s * 1e6:.0f} us p99 "
          f"{s['vec'].jitter_p99_s * 1e6:.0f} us max {s['vec'].jitter_max_s * 1e6:.0f} us, "
          f"skipped {s['vec'].skipped}")


# --- real-time configuration -----------------------------------------------------------------------
def _in_thread(fn):
    box: list = []
    th = threading.Thread(target=lambda: box.append(fn()))
    th.start()
    th.join(10.0)
    return box[0]


@pytest.mark.parametrize("kwargs", [
    {},
    {"priority": 1000, "cpus": [0]},
    {"priority": -5, "cpus": [9999]},
    {"priority": None, "cpus": [], "timer_slack_ns": None},
    {"cpus": ["x"], "timer_slack_ns": -1},
    {"gc_freeze": True, "gc_threshold": (20000, 20, 20)},
    {"gc_threshold": (-1, "a", None)},
])
def test_configure_realtime_never_raises(kwargs):
    """In a throw-away thread (the policy and affinity are per thread); gc settings restored after."""
    th0 = gc.get_threshold()
    try:
        r = _in_thread(lambda: (configure_realtime(**kwargs), current_scheduling()))
    finally:
        gc.unfreeze()
        gc.set_threshold(*th0)
    res, after = r
    assert set(res) >= {"sched_fifo", "priority", "affinity", "reason", "gc", "timer_slack_ns"}
    assert isinstance(res["sched_fifo"], bool) and isinstance(res["reason"], str)
    assert res["priority"] is None or isinstance(res["priority"], int)
    assert res["affinity"] is None or isinstance(res["affinity"], list)
    if res["sched_fifo"]:
        assert after["policy"] == "SCHED_FIFO" and after["priority"] == res["priority"]
    print(f"\nconfigure_realtime({kwargs}) -> fifo={res['sched_fifo']} prio={res['priority']} "
          f"affinity={res['affinity']} slack={res['timer_slack_ns']} reason={res['reason']!r}")
    assert current_scheduling()["policy"] in (None, "SCHED_OTHER")  # the test's own thread is untouched


def test_bench_runs_and_reports():
    from flightstack.scheduler.bench import bench_realtime, bench_trigger

    r = bench_realtime(0.2, realtime=None)
    for phase in ("plain", "realtime"):
        assert "error" not in r[phase]
        print(f"\nbench {phase}: {r[phase]}")
    t = bench_trigger(0.1, mode="inline")
    assert t["samples"] == 200 and t["runs"] + t["skipped"] == 200


def test_host_stalls_sees_a_thread_that_did_not_run():
    """host_stalls counts the time its thread did not run: a second thread holding the GIL for 3 ms
    at a time (a numpy-free busy loop) shows as gaps above 1 ms."""
    from flightstack.scheduler.bench import host_stalls

    stop = threading.Event()

    def hog() -> None:  # the GIL switch interval (5 ms) lets it hold the interpreter for a while
        while not stop.is_set():
            t_end = time.perf_counter() + 0.003
            while time.perf_counter() < t_end:
                pass
            time.sleep(0.01)

    th = threading.Thread(target=hog, daemon=True)
    th.start()
    try:
        r = host_stalls(0.3)
    finally:
        stop.set()
        th.join()
    assert r["gaps_over_1ms"] >= 5 and r["gap_max_ms"] >= 1.0
    assert r["periods_with_a_stall_longer_than_a_period_pct"] > 0.0


def test_spread_phases_keeps_decimated_groups_on_distinct_events() -> None:
    """The stack's slow groups (pose every 4th sample, status every 2000th, telemetry 200th, commander
    40th, logger 8th) get phases so that no 2 kHz sample releases two of them; where no phase avoids
    a group (divider 1) the phase is 0."""
    dividers = [4, 2000, 200, 40, 8]
    phases = spread_phases(dividers)
    assert phases[0] == 0
    hits = np.zeros(40000, dtype=int)
    for d, p in zip(dividers, phases, strict=True):
        assert 0 <= p < d
        hits[p::d] += 1
    assert hits.max() == 1
    assert spread_phases([1, 4]) == [0, 0] and spread_phases([2, 2, 2]) == [0, 1, 0]


def test_freeze_gc_moves_the_heap_out_of_the_collectors_walks() -> None:
    """freeze_gc: the thresholds set, every live object frozen (no later collection walks it), young
    garbage still collected."""
    old = gc.get_threshold()
    try:
        walked = len(gc.get_objects())
        g = freeze_gc((12345, 7, 9))
        assert g["threshold"] == [12345, 7, 9] and g["enabled"] == gc.isenabled()
        # what it froze, less what other threads of this process freed since (a frozen object that
        # is freed leaves the count: the suite's worker has threads of earlier tests)
        now = gc.get_freeze_count()
        assert now > 1000 and 0 <= g["frozen"] - now < 1000, (g["frozen"], now)
        assert len(gc.get_objects()) < walked // 10
        cycle: list = []
        cycle.append(cycle)
        del cycle
        assert gc.collect() >= 1
    finally:
        gc.unfreeze()
        gc.set_threshold(*old)


def test_check_dataflow_refuses_an_unwritten_input_and_a_second_writer() -> None:
    from flightstack.scheduler import check_dataflow

    def noop(t):
        return None

    a = Task("a", noop, 10.0, inputs=("imu",), outputs=("estimate",))
    b = Task("b", noop, 5.0, inputs=("estimate", "setpoint"), outputs=("command",))
    with pytest.raises(ValueError, match="b reads setpoint"):
        check_dataflow([a, b], external=("imu",))
    assert check_dataflow([a, b], external=("imu", "setpoint")) == {"estimate": ["a"], "command": ["b"]}
    c = Task("c", noop, 1.0, outputs=("estimate",))
    with pytest.raises(ValueError, match="estimate by a, c"):
        check_dataflow([a, b, c], external=("imu", "setpoint"))
