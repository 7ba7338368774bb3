"""Stopping a process a test started, by its own id: SIGTERM, a grace period, then SIGKILL (to its
process group when it leads one, as the SITL launcher does, so its children go with it)."""

from __future__ import annotations

import os
import signal
import subprocess


def stop(proc: subprocess.Popen, grace_s: float, group: bool = False) -> None:
    """SIGTERM to ``proc`` if it still runs; after ``grace_s`` SIGKILL (its group when ``group``)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
        proc.wait(10)
