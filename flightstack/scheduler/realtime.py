"""Real-time configuration of the thread that runs the rate groups SCHED_FIFO and CPU
affinity where the system permits (saying what they changed), a quiet fallback where it does not.

``configure_realtime`` never raises: every step that the system refuses is skipped and explained in the
returned dict. Linux applies the scheduling policy, the affinity and the timer slack to the *calling
thread* (pid 0), so call it in the thread that will loop (``Scheduler.start_thread(realtime={...})``
does); the garbage-collector settings are process-wide.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterable

from flightstack.heap import LOOP_GC_THRESHOLD, freeze_gc

__all__ = ["configure_realtime", "current_scheduling", "freeze_gc", "LOOP_GC_THRESHOLD"]


_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


def _prctl(option: int, arg: int) -> int | None:
    """prctl(2) through libc, or None where unavailable."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        r = libc.prctl(ctypes.c_int(option), ctypes.c_ulong(arg), ctypes.c_ulong(0), ctypes.c_ulong(0),
                       ctypes.c_ulong(0))
    except (OSError, AttributeError):
        return None
    return int(r)


def current_scheduling() -> dict:
    """The calling thread's policy name, priority, affinity and timer slack [ns] (None where unknown)."""
    out: dict = {"policy": None, "priority": None, "affinity": None, "timer_slack_ns": None}
    try:
        pol = os.sched_getscheduler(0)
        names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH",
                                              "SCHED_IDLE") if hasattr(os, n)}
        out["policy"] = names.get(pol, str(pol))
        out["priority"] = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        pass
    try:
        out["affinity"] = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        pass
    slack = _prctl(_PR_GET_TIMERSLACK, 0)
    if slack is not None and slack >= 0:
        out["timer_slack_ns"] = slack
    return out


def configure_realtime(priority: int | None = 50, cpus: Iterable[int] | None = None,
                       timer_slack_ns: int | None = 1, gc_freeze: bool = False,
                       gc_threshold: tuple[int, int, int] | None = None) -> dict:
    """Make the calling thread as real-time as the system permits; never raises.

    priority: SCHED_FIFO priority (clamped into the system's range, 1..99 on Linux); None leaves the
    policy alone. cpus: CPUs to pin the thread to (None leaves the affinity alone). timer_slack_ns: the
    thread's timer slack (Linux delays a normal thread's timer wake-ups by up to 50 us to batch them; 1 ns
    removes that; SCHED_FIFO threads have none anyway); None leaves it. gc_freeze: ``gc.collect()`` then
    ``gc.freeze()``: every object alive now (modules, numpy/numba, the chain and its arrays) moves to a
    permanent generation that later collections do not traverse, so a full collection during flight
    walks only what was made since. gc_threshold: ``gc.set_threshold(*gc_threshold)``; a larger first
    threshold (e.g. (20000, 20, 20)) makes young collections rarer, each still short, since the loop's
    garbage is mostly acyclic and freed by reference counting.

    Returns {'sched_fifo': bool, 'priority': int | None, 'affinity': list | None (the CPUs set, None if
    unchanged), 'timer_slack_ns': int | None (set), 'gc': {...}, 'before': current_scheduling() before,
    'reason': str ('' when everything asked for was granted, else what was refused and why)}.
    """
    reasons: list[str] = []
    result: dict = {"sched_fifo": False, "priority": None, "affinity": None, "timer_slack_ns": None,
                    "gc": {}, "before": {}, "reason": ""}
    try:
        result["before"] = current_scheduling()
    except Exception as e:  # never raise
        reasons.append(f"query: {e!r}")

    if priority is not None:
        try:
            policy = os.SCHED_FIFO
            lo, hi = os.sched_get_priority_min(policy), os.sched_get_priority_max(policy)
            p = min(max(int(priority), lo), hi)
            if p != priority:
                reasons.append(f"priority {priority} clamped to {p} (range {lo}..{hi})")
            os.sched_setscheduler(0, policy, os.sched_param(p))
            result["sched_fifo"] = os.sched_getscheduler(0) == policy
            result["priority"] = os.sched_getparam(0).sched_priority if result["sched_fifo"] else None
        except AttributeError:
            reasons.append("SCHED_FIFO: not available on this platform")
        except PermissionError as e:
            rl = ""
            try:
                import resource

                rl = f", RLIMIT_RTPRIO = {resource.getrlimit(resource.RLIMIT_RTPRIO)}"
            except (ImportError, AttributeError, OSError, ValueError):
                pass
            reasons.append(f"SCHED_FIFO refused ({e.strerror}; needs CAP_SYS_NICE or an rtprio limit{rl})")
        except (OSError, ValueError, TypeError, OverflowError) as e:
            reasons.append(f"SCHED_FIFO failed: {e!r}")

    if cpus is not None:
        want: object = cpus
        try:
            want = sorted({int(c) for c in cpus})
            os.sched_setaffinity(0, want)
            result["affinity"] = sorted(os.sched_getaffinity(0))
        except AttributeError:
            reasons.append("affinity: not available on this platform")
        except (OSError, ValueError, TypeError, OverflowError) as e:
            reasons.append(f"affinity {want!r} refused: {e!r}")

    if timer_slack_ns is not None:
        try:
            ns = max(1, int(timer_slack_ns))
            if _prctl(_PR_SET_TIMERSLACK, ns) == 0:
                got = _prctl(_PR_GET_TIMERSLACK, 0)
                result["timer_slack_ns"] = got if got is not None and got >= 0 else ns
            else:
                reasons.append("timer slack: prctl unavailable or refused")
        except (ValueError, TypeError, OverflowError) as e:
            reasons.append(f"timer slack: {e!r}")

    try:
        result["gc"] = freeze_gc(gc_threshold, freeze=gc_freeze)
    except (ValueError, TypeError, OverflowError) as e:
        reasons.append(f"gc: {e!r}")
    result["reason"] = "; ".join(reasons)
    return result
