"""Allocation-free 3-vector helpers for the compiled control laws.

Vectors are tuples of three floats (kept in registers by numba, no heap allocation); matrices are
ordinary (3, 3) arrays, or (3, 3, 3) stacks indexed by TA. Every function is ``@njit(cache=True)``
and inlined by numba, so a law written with them costs what hand-expanded scalar code costs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

Vec = tuple[float, float, float]


@njit(cache=True, inline="always")
def vec(a: np.ndarray) -> Vec:
    """(3,) array -> tuple."""
    return (a[0], a[1], a[2])


@njit(cache=True, inline="always")
def row(a: np.ndarray, i: int) -> Vec:
    """Row i of a (n, 3) array as a tuple."""
    return (a[i, 0], a[i, 1], a[i, 2])


@njit(cache=True, inline="always")
def add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always")
def sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline="always")
def scl(s: float, a: Vec) -> Vec:
    return (s * a[0], s * a[1], s * a[2])


@njit(cache=True, inline="always")
def dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, inline="always")
def cross(a: Vec, b: Vec) -> Vec:
    """a x b = S(a) b, Eq. (A1)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always")
def mv(M: np.ndarray, v: Vec) -> Vec:
    """M v for M (3, 3)."""
    return (
        M[0, 0] * v[0] + M[0, 1] * v[1] + M[0, 2] * v[2],
        M[1, 0] * v[0] + M[1, 1] * v[1] + M[1, 2] * v[2],
        M[2, 0] * v[0] + M[2, 1] * v[1] + M[2, 2] * v[2],
    )


@njit(cache=True, inline="always")
def mtv(M: np.ndarray, v: Vec) -> Vec:
    """M^T v for M (3, 3)."""
    return (
        M[0, 0] * v[0] + M[1, 0] * v[1] + M[2, 0] * v[2],
        M[0, 1] * v[0] + M[1, 1] * v[1] + M[2, 1] * v[2],
        M[0, 2] * v[0] + M[1, 2] * v[1] + M[2, 2] * v[2],
    )


@njit(cache=True, inline="always")
def mv3(M: np.ndarray, i: int, v: Vec) -> Vec:
    """M[i] v for a stack M (n, 3, 3)."""
    return (
        M[i, 0, 0] * v[0] + M[i, 0, 1] * v[1] + M[i, 0, 2] * v[2],
        M[i, 1, 0] * v[0] + M[i, 1, 1] * v[1] + M[i, 1, 2] * v[2],
        M[i, 2, 0] * v[0] + M[i, 2, 1] * v[1] + M[i, 2, 2] * v[2],
    )


@njit(cache=True, inline="always")
def mtv3(M: np.ndarray, i: int, v: Vec) -> Vec:
    """M[i]^T v for a stack M (n, 3, 3)."""
    return (
        M[i, 0, 0] * v[0] + M[i, 1, 0] * v[1] + M[i, 2, 0] * v[2],
        M[i, 0, 1] * v[0] + M[i, 1, 1] * v[1] + M[i, 2, 1] * v[2],
        M[i, 0, 2] * v[0] + M[i, 1, 2] * v[1] + M[i, 2, 2] * v[2],
    )


@njit(cache=True, inline="always")
def finite3(a: Vec) -> bool:
    return np.isfinite(a[0]) and np.isfinite(a[1]) and np.isfinite(a[2])
