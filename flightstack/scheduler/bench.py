"""Benchmarks of the real-time scheduler on this machine (no assertions: they measure and report).

``bench_realtime``: a periodic task at ``rate_hz`` doing ``work_us`` of busy work on a MonotonicClock,
once in a plain thread and once after ``configure_realtime`` (each phase in a fresh thread, so the main
thread keeps its scheduling): deadline misses, skipped releases, release jitter p50/p99/max.

``bench_trigger``: the sample-triggered group (docs/architecture.md, "The lockstep exchange"):
a producer thread stamps and triggers an event at ``rate_hz``; the latency from the stamp to the task's
start is the task's jitter. ``mode='thread'``: the run loop of another thread serves the trigger (a
thread wake-up); ``mode='inline'``: the producer runs it with ``step`` in its own thread.

``host_stalls``: the floor under any deadline: one thread busy-reading the clock for ``duration_s``
counts the gaps in which it did not run (the host or the kernel took the CPU), and the share of
``rate_hz`` periods that hold a gap longer than a period (a deadline no code could have met).

``python -m flightstack.scheduler.bench [--duration S] [--rate HZ] [--work-us US] [--spin-us US] [--json]``
``python -m flightstack.scheduler.bench --stalls [--duration S] [--rate HZ]``
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time

from flightstack.scheduler.clock import MonotonicClock
from flightstack.scheduler.core import Scheduler, Task
from flightstack.scheduler.realtime import configure_realtime

__all__ = ["bench_realtime", "bench_trigger", "host_stalls", "main"]


def _busy(work_us: float):
    work_ns = int(work_us * 1000)
    pc = time.perf_counter_ns

    def fn(_t: float) -> None:
        end = pc() + work_ns
        while pc() < end:
            pass

    return fn


def _summary(sched: Scheduler, name: str) -> dict:
    s = sched.stats_by_name()[name]
    rel = max(s.releases, 1)
    return {
        "releases": s.releases, "runs": s.runs, "skipped": s.skipped, "deadline_misses": s.deadline_misses,
        "deadline_miss_pct": 100.0 * s.deadline_misses / rel, "skipped_pct": 100.0 * s.skipped / rel,
        "missed_pct": 100.0 * s.missed / rel,
        "overruns": s.overruns,
        "jitter_p50_us": s.jitter_p50_s * 1e6, "jitter_p99_us": s.jitter_p99_s * 1e6,
        "jitter_max_us": s.jitter_max_s * 1e6,
        "exec_p50_us": s.exec_p50_s * 1e6, "exec_p99_us": s.exec_p99_s * 1e6,
        "exec_max_us": s.exec_max_s * 1e6,
        "period_mean_us": s.period_mean_s * 1e6,
    }


def _machine() -> dict:
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {"cpus": os.cpu_count(), "loadavg_1_5_15": load}


def _in_thread(body) -> dict:
    box: dict = {}

    def wrap() -> None:
        try:
            box["result"] = body()
        except BaseException as e:  # reported, the benchmark does not assert
            box["result"] = {"error": repr(e)}

    th = threading.Thread(target=wrap, name="bench")
    th.start()
    th.join()
    return box["result"]


def _cpu_s() -> float:
    return time.thread_time()


def bench_realtime(duration_s: float, rate_hz: float = 2000.0, work_us: float = 50.0,
                   spin_s: float = 200e-6, realtime: bool | None = None, cpus: list[int] | None = None,
                   priority: int = 50) -> dict:
    """Run a ``rate_hz`` task of ``work_us`` busy work for ``duration_s`` on a MonotonicClock.

    realtime: True only with configure_realtime, False only without, None both. Returns
    {'rate_hz', 'work_us', 'spin_us', 'duration_s', 'machine', 'plain': {...}, 'realtime': {...,
    'config': configure_realtime's dict}} with releases, runs, skipped, deadline misses (count and %),
    jitter and execution p50/p99/max [us] and the loop thread's CPU use."""
    out: dict = {"rate_hz": rate_hz, "work_us": work_us, "spin_us": spin_s * 1e6, "duration_s": duration_s,
                 "machine": _machine()}
    phases = [False, True] if realtime is None else [bool(realtime)]
    for rt in phases:
        def body(rt: bool = rt) -> dict:
            cfg = configure_realtime(priority=priority, cpus=cpus) if rt else None
            clock = MonotonicClock(spin_s=spin_s)
            t0 = clock.now() + 0.01
            sched = Scheduler(clock, [Task("bench", _busy(work_us), rate_hz)], epoch=t0)
            c0 = _cpu_s()
            sched.run(until=t0 + duration_s)
            r = _summary(sched, "bench")
            r["loop_cpu_pct"] = 100.0 * (_cpu_s() - c0) / duration_s
            if cfg is not None:
                r["config"] = cfg
            return r

        out["realtime" if rt else "plain"] = _in_thread(body)
    return out


def bench_trigger(duration_s: float, rate_hz: float = 2000.0, work_us: float = 50.0, mode: str = "thread",
                  realtime: bool = False, spin_s: float = 200e-6) -> dict:
    """Latency from a sample's stamp to the start of the task it triggers (its jitter), ``rate_hz``
    samples for ``duration_s``. mode 'thread': served by ``run`` in another thread; 'inline': the
    producer calls ``step`` itself. realtime: configure_realtime in the loop thread (and the producer)."""
    if mode not in ("thread", "inline"):
        raise ValueError(f"mode: {mode!r}")

    def body() -> dict:
        cfg = configure_realtime() if realtime else None
        clock = MonotonicClock(spin_s=spin_s)
        sched = Scheduler(clock, [Task("vectoring", _busy(work_us), rate_hz, trigger="imu")])
        # the producer's own sleeper; it does not spin (a spinning producer would hold the GIL the loop
        # thread needs, which a real receiver, zenoh's callback, does not do)
        pace = MonotonicClock(spin_s=0.0, origin_ns=clock._origin)
        th = None
        if mode == "thread":
            th = sched.start_thread(realtime={} if realtime else None)
        n = int(duration_s * rate_hz)
        t0 = clock.now() + 0.01
        for k in range(n):
            pace.sleep_until(t0 + k / rate_hz)
            if mode == "inline":
                sched.step(events=("imu",))
            else:
                sched.trigger("imu", clock.now())
        if th is not None:
            time.sleep(0.01)
            sched.stop()
            th.join(5.0)
        r = _summary(sched, "vectoring")
        r["samples"] = n
        if cfg is not None:
            r["config"] = cfg
        if sched.realtime_config is not None:
            r["loop_config"] = sched.realtime_config
        return r

    out = {"mode": mode, "rate_hz": rate_hz, "work_us": work_us, "duration_s": duration_s,
           "realtime": realtime, "machine": _machine()}
    out.update(_in_thread(body))
    return out


def host_stalls(duration_s: float = 20.0, rate_hz: float = 2000.0) -> dict:
    """Busy-read perf_counter for ``duration_s`` in this thread: the gaps > 100 us between two reads
    (time the thread did not run), counted above 0.1/0.3/0.5/1 ms, the longest, and the share of
    ``rate_hz`` periods with a gap longer than one period in them."""
    pc = time.perf_counter_ns
    period_ns = int(1e9 / rate_hz)
    t_end = pc() + int(duration_s * 1e9)
    gaps: list[int] = []
    last = pc()
    while last < t_end:
        now = pc()
        if now - last > 100_000:
            gaps.append(now - last)
        last = now
    periods = int(duration_s * rate_hz)

    def over(ns: int) -> int:
        return sum(1 for g in gaps if g > ns)

    return {"duration_s": duration_s, "rate_hz": rate_hz, "machine": _machine(),
            "gaps_over_100us": len(gaps), "gaps_over_300us": over(300_000), "gaps_over_500us": over(500_000),
            "gaps_over_1ms": over(1_000_000), "gap_max_ms": max(gaps, default=0) / 1e6,
            "periods_with_a_stall_longer_than_a_period_pct": 100.0 * over(period_ns) / max(periods, 1)}


def _fmt(name: str, r: dict) -> str:
    if "error" in r:
        return f"{name:28s} error {r['error']}"
    return (f"{name:28s} runs {r['runs']:7d}  misses {r['deadline_misses']:6d}"
            f" ({r['deadline_miss_pct']:.3f} %)  missed+skipped {r['missed_pct']:.3f} %"
            f"  skipped {r['skipped']:5d}  jitter p50/p99/max {r['jitter_p50_us']:7.1f} /"
            f" {r['jitter_p99_us']:7.1f} / {r['jitter_max_us']:8.1f} us  exec p50 {r['exec_p50_us']:.1f} us")


def main(argv: list[str] | None = None) -> None:
    """Print both benchmarks (plain and with configure_realtime)."""
    ap = argparse.ArgumentParser(prog="python -m flightstack.scheduler.bench",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per phase (default 10)")
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--work-us", type=float, default=50.0)
    ap.add_argument("--spin-us", type=float, default=200.0)
    ap.add_argument("--json", action="store_true", help="print the dicts as JSON")
    ap.add_argument("--stalls", action="store_true", help="only host_stalls (one JSON line)")
    a = ap.parse_args(argv)
    if a.stalls:
        print(json.dumps(host_stalls(a.duration, a.rate)))
        return
    spin = a.spin_us * 1e-6
    res = {"periodic": bench_realtime(a.duration, a.rate, a.work_us, spin_s=spin)}
    for mode in ("thread", "inline"):
        for rt in (False, True):
            key = f"trigger_{mode}{'_rt' if rt else ''}"
            res[key] = bench_trigger(a.duration, a.rate, a.work_us, mode, rt, spin_s=spin)
    if a.json:
        print(json.dumps(res, indent=1))
        return
    p = res["periodic"]
    print(f"machine {p['machine']}  rate {a.rate} Hz  work {a.work_us} us  spin {a.spin_us} us  "
          f"{a.duration} s per phase")
    print(_fmt("periodic, plain", p["plain"]) + f"  cpu {p['plain'].get('loop_cpu_pct', 0):.0f} %")
    rt = p["realtime"]
    print(_fmt("periodic, configure_realtime", rt) + f"  cpu {rt.get('loop_cpu_pct', 0):.0f} %")
    cfg = rt.get("config", {})
    print(f"  configure_realtime: sched_fifo={cfg.get('sched_fifo')} priority={cfg.get('priority')} "
          f"timer_slack_ns={cfg.get('timer_slack_ns')} reason={cfg.get('reason')!r}")
    for k, v in res.items():
        if k.startswith("trigger_"):
            print(_fmt(k, v))


if __name__ == "__main__":
    main()
