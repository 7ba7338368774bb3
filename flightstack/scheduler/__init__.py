"""The flight stack's scheduler: rate groups on the stack's clock (PX4's work queues, in Python).

- ``Clock`` (``now``, ``sleep_until``, ``interrupt``): ``MonotonicClock`` (real time, hybrid sleep),
  ``LockstepClock`` (time advanced by the plant's sensor bundles), ``ManualClock`` (tests).
- ``Task`` and ``Scheduler``: periodic groups released at k / rate, groups triggered by events (with a
  divider for decimation), ``step(t)`` for lockstep, ``run()``/``stop()`` for real time, per-task
  ``stats()`` (``TaskStats``) in bounded memory (``LogHistogram``); ``check_dataflow``, the tasks'
  declared inputs and outputs.
- ``configure_realtime``: SCHED_FIFO, affinity, timer slack, gc settings where the system permits.
- ``flightstack.scheduler.bench``: ``bench_realtime``, ``bench_trigger``
  (``python -m flightstack.scheduler.bench``).
- ``flightstack.scheduler.gil``: ``GilProbe``, how long other threads hold the GIL while the loop's sample
  waits, and the switch interval that bounds it.
"""

from flightstack.scheduler.clock import Clock, LockstepClock, ManualClock, MonotonicClock
from flightstack.scheduler.core import SAME_INSTANT_S, Scheduler, Task, check_dataflow, spread_phases
from flightstack.scheduler.realtime import (
    LOOP_GC_THRESHOLD,
    configure_realtime,
    current_scheduling,
    freeze_gc,
)
from flightstack.scheduler.stats import LogHistogram, TaskStats

__all__ = [
    "Clock", "MonotonicClock", "LockstepClock", "ManualClock",
    "Task", "Scheduler", "SAME_INSTANT_S", "check_dataflow", "spread_phases",
    "TaskStats", "LogHistogram",
    "configure_realtime", "current_scheduling", "freeze_gc", "LOOP_GC_THRESHOLD",
]
