"""Allocation-free 3-vector and 3x3-matrix algebra on tuples, for compiled kernels.

Vectors are 3-tuples; a matrix is either a 9-tuple in row-major order (the plant) or an ordinary
(3, 3) array, or an (n, 3, 3) stack indexed by TA (the control laws). numba keeps tuples in
registers, so a kernel built from these helpers allocates nothing on the heap in its hot loop.

Two flavours, each formula written once:

- the unprefixed helpers (``add``, ``dot``, ``mv`` ...) are inlined by numba into their caller and
  take its floating-point semantics: the flight stack's laws are IEEE (no reassociation, no fused
  multiply-add), and cost what hand-expanded scalar code costs;
- the ``v_`` and ``m_`` helpers are compiled with ``fastmath`` themselves, so the plant's IEEE
  kernels that call them get contracted arithmetic too (the plant's recorded flights and their
  fingerprints were made with it).

Each helper also runs as plain Python (``fn.py_func``), which the tests use.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ruff: noqa: E501

Vec = tuple[float, float, float]

# --- inlined into the caller (its floating-point semantics) ------------------------------------------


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


# --- compiled on their own with fastmath (the plant's kernels) ---------------------------------------


@njit(cache=True, fastmath=True, error_model="numpy")
def v_add(a, b):
    return add(a, b)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_sub(a, b):
    return sub(a, b)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_scale(s, a):
    return scl(s, a)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_axpy(s, a, b):
    """s * a + b."""
    return add(scl(s, a), b)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_dot(a, b):
    return dot(a, b)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_cross(a, b):
    return cross(a, b)


@njit(cache=True, fastmath=True, error_model="numpy")
def v_norm(a):
    return math.sqrt(dot(a, a))


@njit(cache=True, fastmath=True, error_model="numpy")
def m_vec(M, a):
    """M @ a."""
    return (
        M[0] * a[0] + M[1] * a[1] + M[2] * a[2],
        M[3] * a[0] + M[4] * a[1] + M[5] * a[2],
        M[6] * a[0] + M[7] * a[1] + M[8] * a[2],
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def mt_vec(M, a):
    """M^T @ a."""
    return (
        M[0] * a[0] + M[3] * a[1] + M[6] * a[2],
        M[1] * a[0] + M[4] * a[1] + M[7] * a[2],
        M[2] * a[0] + M[5] * a[1] + M[8] * a[2],
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def m_mul(A, B):
    """A @ B."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7], A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7], A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7], A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def mt_mul(A, B):
    """A^T @ B."""
    return (
        A[0] * B[0] + A[3] * B[3] + A[6] * B[6], A[0] * B[1] + A[3] * B[4] + A[6] * B[7], A[0] * B[2] + A[3] * B[5] + A[6] * B[8],
        A[1] * B[0] + A[4] * B[3] + A[7] * B[6], A[1] * B[1] + A[4] * B[4] + A[7] * B[7], A[1] * B[2] + A[4] * B[5] + A[7] * B[8],
        A[2] * B[0] + A[5] * B[3] + A[8] * B[6], A[2] * B[1] + A[5] * B[4] + A[8] * B[7], A[2] * B[2] + A[5] * B[5] + A[8] * B[8],
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def m_add(A, B):
    return (A[0] + B[0], A[1] + B[1], A[2] + B[2], A[3] + B[3], A[4] + B[4], A[5] + B[5], A[6] + B[6], A[7] + B[7], A[8] + B[8])


@njit(cache=True, fastmath=True, error_model="numpy")
def m_sub(A, B):
    return (A[0] - B[0], A[1] - B[1], A[2] - B[2], A[3] - B[3], A[4] - B[4], A[5] - B[5], A[6] - B[6], A[7] - B[7], A[8] - B[8])


@njit(cache=True, fastmath=True, error_model="numpy")
def m_scale(s, A):
    return (s * A[0], s * A[1], s * A[2], s * A[3], s * A[4], s * A[5], s * A[6], s * A[7], s * A[8])


@njit(cache=True, fastmath=True, error_model="numpy")
def m_skew(a):
    """S(a) of Eq. (A1)."""
    return (0.0, -a[2], a[1], a[2], 0.0, -a[0], -a[1], a[0], 0.0)


@njit(cache=True, fastmath=True, error_model="numpy")
def m_exp(phi):
    """exp(S(phi)) (Rodrigues, Eq. (A19)) as a row-major 9-tuple, with a series near zero.

    The plant integrator's exponential: its series reaches to |phi| = 0.1, so the integrator's small
    steps call no sin or cos. The flight stack's is ``flightstack.geometry.exp_so3``, which agrees
    to a few ulps (tests/test_tuple3.py) but not bit for bit, so the plant keeps its own.
    """
    th2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if th2 < 1e-2:
        # Taylor series, truncation error < th^8 / 9! < 3e-14 for th < 0.1 (no sin/cos calls)
        a = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0 * (1.0 - th2 / 42.0))
        b = 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0 * (1.0 - th2 / 56.0))
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    x, y, z = phi
    return (
        1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z,
        a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z,
        -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y),
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def dexp_inv(phi, w):
    """theta' for R = R_n exp(S(theta)) with body rate w: dexp^-1_{-theta}(w), exact.

    R^-1 R' = S(w) gives theta' = w + 1/2 theta x w + c(theta) theta x (theta x w) with
    c = (1 - (th/2) cot(th/2)) / th^2 (series near zero), the RKMK correction.
    """
    th2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if th2 < 1e-2:
        c = 1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0  # error < th^6 / 1.2e6
    else:
        th = math.sqrt(th2)
        half = 0.5 * th
        c = (1.0 - half * math.cos(half) / math.sin(half)) / th2
    pw = v_cross(phi, w)
    ppw = v_cross(phi, pw)
    return (w[0] + 0.5 * pw[0] + c * ppw[0], w[1] + 0.5 * pw[1] + c * ppw[1], w[2] + 0.5 * pw[2] + c * ppw[2])


@njit(cache=True, fastmath=True, error_model="numpy")
def solve6(A, b):
    """Solve A x = b for a 6x6 float array A and (6,) b by Gaussian elimination with partial pivoting.

    A and b are overwritten; the solution is returned in b.
    """
    n = 6
    for k in range(n):
        piv = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                piv = i
        if piv != k:
            for j in range(n):
                A[k, j], A[piv, j] = A[piv, j], A[k, j]
            b[k], b[piv] = b[piv], b[k]
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]
                b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, n):
            s -= A[k, j] * b[j]
        b[k] = s / A[k, k]
    return b
