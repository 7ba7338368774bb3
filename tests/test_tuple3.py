"""Tests of flightstack.tuple3, the tuple algebra of the plant's kernels and the control laws."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from flightstack import tuple3 as t3
from flightstack.geometry import S, exp_so3

RNG = np.random.default_rng(7)


def _v() -> tuple[float, float, float]:
    return tuple(RNG.normal(size=3))


def _m() -> tuple:
    return tuple(RNG.normal(size=9))


@pytest.mark.parametrize("fast", [False, True])
def test_vector_helpers_match_numpy(fast: bool) -> None:
    add, sub, scl, dot, cross = ((t3.v_add, t3.v_sub, t3.v_scale, t3.v_dot, t3.v_cross) if fast
                                 else (t3.add, t3.sub, t3.scl, t3.dot, t3.cross))
    for _ in range(50):
        a, b, s = _v(), _v(), float(RNG.normal())
        A, B = np.array(a), np.array(b)
        np.testing.assert_allclose(add(a, b), A + B, rtol=1e-15)
        np.testing.assert_allclose(sub(a, b), A - B, rtol=1e-15)
        np.testing.assert_allclose(scl(s, a), s * A, rtol=1e-15)
        assert dot(a, b) == pytest.approx(A @ B, rel=1e-13, abs=1e-15)
        np.testing.assert_allclose(cross(a, b), np.cross(A, B), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(cross(a, b), S(A) @ B, rtol=1e-12, atol=1e-15)
    a, b = _v(), _v()
    np.testing.assert_allclose(t3.v_axpy(2.0, a, b), 2.0 * np.array(a) + np.array(b), rtol=1e-15)
    assert t3.v_norm(a) == pytest.approx(np.linalg.norm(a), rel=1e-15)


def test_array_matrix_helpers_match_numpy() -> None:
    M = RNG.normal(size=(3, 3))
    Ms = RNG.normal(size=(3, 3, 3))
    v = _v()
    np.testing.assert_allclose(t3.mv(M, v), M @ v, rtol=1e-13)
    np.testing.assert_allclose(t3.mtv(M, v), M.T @ v, rtol=1e-13)
    for i in range(3):
        np.testing.assert_allclose(t3.mv3(Ms, i, v), Ms[i] @ v, rtol=1e-13)
        np.testing.assert_allclose(t3.mtv3(Ms, i, v), Ms[i].T @ v, rtol=1e-13)
    assert t3.vec(M[1]) == tuple(M[1])
    assert t3.row(M, 2) == tuple(M[2])
    assert t3.finite3(v)
    assert not t3.finite3((0.0, np.nan, 0.0))
    assert not t3.finite3((np.inf, 0.0, 0.0))


def test_row_major_matrix_helpers_match_numpy() -> None:
    A, B, v = _m(), _m(), _v()
    An, Bn = np.array(A).reshape(3, 3), np.array(B).reshape(3, 3)
    np.testing.assert_allclose(t3.m_vec(A, v), An @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(t3.mt_vec(A, v), An.T @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.reshape(t3.m_mul(A, B), (3, 3)), An @ Bn, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.reshape(t3.mt_mul(A, B), (3, 3)), An.T @ Bn, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(t3.m_add(A, B), (An + Bn).ravel(), rtol=1e-15)
    np.testing.assert_allclose(t3.m_sub(A, B), (An - Bn).ravel(), rtol=1e-15)
    np.testing.assert_allclose(t3.m_scale(3.0, A), 3.0 * An.ravel(), rtol=1e-15)
    np.testing.assert_array_equal(np.reshape(t3.m_skew(v), (3, 3)), S(np.array(v)))
    for scale in (1e-4, 0.05, 0.2, 2.0):  # both sides of the series' switch at |phi| = 0.1
        phi = np.array(_v()) * scale
        np.testing.assert_allclose(np.reshape(t3.m_exp(tuple(phi)), (3, 3)), exp_so3(phi), atol=2e-15)


def test_inlined_helpers_take_the_caller_s_ieee_arithmetic() -> None:
    """The control laws' IEEE kernels must not get fused multiply-adds from an inlined helper."""

    @njit
    def ieee(a, b, M, v):
        return t3.dot(a, b), t3.mv(M, v)

    for _ in range(200):
        a, b, v = _v(), _v(), _v()
        M = RNG.normal(size=(3, 3))
        d, Mv = ieee(a, b, M, v)
        assert d == (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]  # plain Python: IEEE, left to right
        assert Mv[1] == (M[1, 0] * v[0] + M[1, 1] * v[1]) + M[1, 2] * v[2]


def test_solve6_solves() -> None:
    A = RNG.normal(size=(6, 6)) + 6.0 * np.eye(6)
    b = RNG.normal(size=6)
    x = t3.solve6(A.copy(), b.copy())
    np.testing.assert_allclose(A @ x, b, atol=1e-12)
