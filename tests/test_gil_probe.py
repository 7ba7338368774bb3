"""flightstack.scheduler.gil: the probe sets and restores the switch interval, and tells the waits on the
loop's own step apart from the other threads' holds."""

from __future__ import annotations

import sys
import threading
import time

from flightstack.scheduler import ManualClock, Scheduler, Task
from flightstack.scheduler.gil import GilProbe


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _wait_for(cond, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)


def test_the_probe_sorts_its_waits_and_restores_the_switch_interval():
    before = sys.getswitchinterval()
    sched = Scheduler(ManualClock(), [Task("loop", lambda t: _spin(0.02), 50.0, trigger="s")])
    stop = threading.Event()

    def loop() -> None:  # the loop's thread: one step after another, each 20 ms of Python
        while not stop.is_set():
            sched.step(events=("s",))

    probe = GilProbe.start(sched, interval_s=1e-3, switch_interval_s=1e-3)
    assert sys.getswitchinterval() == 1e-3
    th = threading.Thread(target=loop)
    th.start()
    _wait_for(lambda: probe._loop)  # noqa: SLF001 - until the probe met the loop (no timing asserted)
    stop.set()
    th.join()
    _wait_for(lambda: probe._others)  # noqa: SLF001 - the loop idle now
    r = probe.report()
    assert sys.getswitchinterval() == before and r["switch_interval_s"] == 1e-3 and r["available"]
    assert r["loop_waits"]["n"] > 0 and r["others"]["n"] > 0
    assert r["loop_waits"]["n"] + r["others"]["n"] == r["wake"]["n"]
    assert probe.report() is r  # reported once, stopped
