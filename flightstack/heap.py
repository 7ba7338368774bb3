"""The process heap and Python's garbage collector before a hot loop (process-wide).

Both SITL processes call :func:`freeze_gc` before their loop: the plant (``sim.node``) and the flight
stack (``flightstack.runtime``); ``flightstack.scheduler.configure_realtime`` applies it too. It sits
below the scheduler so that the plant uses it without importing the flight stack's scheduler.
"""

from __future__ import annotations

import gc

__all__ = ["freeze_gc", "LOOP_GC_THRESHOLD"]

# gc thresholds for a process' hot loop: young collections every 20000 net allocations of tracked
# objects (the loop's garbage is mostly acyclic, freed by reference counting, so each stays short)
LOOP_GC_THRESHOLD = (20000, 20, 20)


def freeze_gc(threshold: tuple[int, int, int] | None = LOOP_GC_THRESHOLD, freeze: bool = True) -> dict:
    """Before a process' hot loop (process-wide): ``gc.set_threshold(*threshold)`` (None leaves it),
    then with ``freeze`` ``gc.collect()`` and ``gc.freeze()``, so every object alive now moves to a
    permanent generation no later collection traverses (what that saves: docs/measured.md, "Garbage
    collection").
    Returns {'frozen', 'threshold', 'enabled'}."""
    if threshold is not None:
        gc.set_threshold(*(int(x) for x in threshold))
    if freeze:
        gc.collect()
        gc.freeze()
    return {"frozen": gc.get_freeze_count(), "threshold": list(gc.get_threshold()), "enabled": gc.isenabled()}
