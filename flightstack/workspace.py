"""Packed state: a module's arrays as views of one flat float64 workspace.

A compiled step kernel then takes the workspace as one argument (numba unboxes each argument of a
call, so a kernel over dozens of arrays pays for each of them at every sample) and finds each part
at an offset fixed when the module is imported: the offsets are module constants, which numba
compiles in. The module's Python methods keep working on the same data through the views.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Layout", "ScalarField"]


class Layout:
    """The parts of a workspace laid end to end: ``Layout(("R", (3, 3)), ("b", 3), ...)``."""

    def __init__(self, *parts: tuple[str, int | tuple[int, ...]]) -> None:
        self.spans: dict[str, tuple[int, int, tuple[int, ...]]] = {}
        lo = 0
        for name, shape in parts:
            shape = (shape,) if isinstance(shape, int) else tuple(shape)
            if name in self.spans:
                raise ValueError(f"part {name!r} declared twice")
            hi = lo + math.prod(shape)
            self.spans[name] = (lo, hi, shape)
            lo = hi
        self.size = lo

    def offset(self, name: str) -> int:
        """Where part ``name`` starts."""
        return self.spans[name][0]

    def view(self, ws: np.ndarray, name: str) -> np.ndarray:
        """Part ``name`` of workspace ``ws`` as a view of its shape."""
        lo, hi, shape = self.spans[name]
        return ws[lo:hi].reshape(shape)

    def views(self, ws: np.ndarray) -> dict[str, np.ndarray]:
        """Every part of ``ws`` by name."""
        if ws.shape[0] < self.size:
            raise ValueError(f"workspace of {ws.shape[0]} values, the layout needs {self.size}")
        return {name: self.view(ws, name) for name in self.spans}


class ScalarField:
    """An attribute kept in a workspace's scalars: element ``index`` of the owner's float64 array
    attribute ``array`` (``kind`` converts on reading), so that Python and the compiled step share it."""

    def __init__(self, index: int, kind: type = float, array: str = "_sc") -> None:
        self.index = int(index)
        self.kind = kind
        self.array = array

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return self.kind(getattr(obj, self.array)[self.index])

    def __set__(self, obj, value) -> None:
        getattr(obj, self.array)[self.index] = value
