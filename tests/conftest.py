"""Test-session set-up: compile (or load from numba's cache) the hot kernels once, in the
controlling process, before any worker starts, so no test pays or races for the compilation."""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):  # an xdist worker: the controller warmed the cache
        return
    os.environ.setdefault("PYTHONHASHSEED", "0")
    from sim.harness.warm import warm

    warm()
