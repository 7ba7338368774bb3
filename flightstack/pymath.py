"""The interpreter's float semantics in compiled code, for kernels ported from Python.

A law first written in plain Python (lists of floats, ``math``) and then compiled must fly bit for
bit the same, or every recorded flight and flow changes with the port. IEEE arithmetic in the same
order gives the same bits in numba (it contracts nothing into fused multiply-adds without
``fastmath``), but two of Python's builtins do not map one to one:

- ``math.hypot``: CPython computes the norm with a scaled, error-compensated sum and a final
  correction step (nearly always correctly rounded); numba calls the C library's ``hypot``, which
  differs in the last bit for about 0.2 % of arguments. :func:`hypot` is the same algorithm as
  CPython's, with the exact products by Veltkamp-Dekker splitting;
- ``min``/``max`` of two floats: Python returns the first argument unless the second is strictly
  smaller (larger), which decides what a NaN does. :func:`pmin`/:func:`pmax` do the same.

``tests/test_pymath.py`` checks both against the interpreter on random and special arguments.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["hypot", "pmin", "pmax"]

_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's splitting constant for binary64
_DBL_MIN = 2.2250738585072014e-308


@njit(cache=True, inline="always")
def _two_prod(x: float, y: float) -> tuple[float, float]:
    """(hi, lo) with hi + lo == x * y exactly (no overflow: |x|, |y| < 1 here)."""
    p = x * y
    c = _SPLIT * x
    xh = c - (c - x)
    xl = x - xh
    c = _SPLIT * y
    yh = c - (c - y)
    yl = y - yh
    return p, ((xh * yh - p) + xh * yl + xl * yh) + xl * yl


@njit(cache=True, inline="always")
def _fast_two_sum(a: float, b: float) -> tuple[float, float]:
    """(hi, lo) with hi + lo == a + b exactly, for |a| >= |b|."""
    s = a + b
    return s, b - (s - a)


@njit(cache=True)
def _norm2(x: float, y: float, m: float) -> float:
    """sqrt(x^2 + y^2) for finite 0 <= x, y <= m, m > 0 (CPython's vector_norm for two values)."""
    _, e = math.frexp(m)
    if e < -1023:  # subnormal: scaling by 2^-e would overflow
        return _DBL_MIN * _norm2(x / _DBL_MIN, y / _DBL_MIN, m / _DBL_MIN)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x, y):
        v *= scale
        p_hi, p_lo = _two_prod(v, v)
        csum, s_lo = _fast_two_sum(csum, p_hi)
        frac1 += p_lo
        frac2 += s_lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    p_hi, p_lo = _two_prod(-h, h)
    csum, s_lo = _fast_two_sum(csum, p_hi)
    frac1 += p_lo
    frac2 += s_lo
    r = csum - 1.0 + (frac1 + frac2)
    h += r / (2.0 * h)
    return h / scale


@njit(cache=True)
def hypot(x: float, y: float) -> float:
    """``math.hypot(x, y)`` as the interpreter computes it: an infinity wins over a NaN."""
    x, y = abs(x), abs(y)
    m = 0.0
    if x > m:
        m = x
    if y > m:
        m = y
    if math.isinf(m):
        return m
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if m == 0.0:
        return m
    return _norm2(x, y, m)


@njit(cache=True, inline="always")
def pmin(a: float, b: float) -> float:
    """Python's ``min(a, b)``: a unless b < a."""
    return b if b < a else a


@njit(cache=True, inline="always")
def pmax(a: float, b: float) -> float:
    """Python's ``max(a, b)``: a unless b > a."""
    return b if b > a else a
