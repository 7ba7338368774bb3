"""Tests of flightstack.geometry's SO(3) exponential and logarithm, the stack's only pair."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.estimator import _kernels as kn
from flightstack.geometry import S, exp_axis_angle, exp_so3, exp_so3_into, log_so3, rotation_angle

RNG = np.random.default_rng(20261222)


def _rotation_vectors(n: int) -> list[np.ndarray]:
    """Random rotation vectors over every branch: the series near 0, the bulk, and near pi."""
    out = []
    for angle in (1e-9, 1e-7, 1e-5, 1e-3, 0.3, 1.5, 3.0, math.pi - 1e-3, math.pi - 1e-6):
        for _ in range(n):
            axis = RNG.normal(size=3)
            out.append(axis / np.linalg.norm(axis) * angle)
    return out


def test_exp_is_rodrigues_and_a_rotation():
    for phi in _rotation_vectors(20):
        E = exp_so3(phi)
        th = np.linalg.norm(phi)
        np.testing.assert_allclose(E, exp_axis_angle(th, phi / th), atol=1e-15)
        np.testing.assert_allclose(E.T @ E, np.eye(3), atol=1e-15)
        assert np.linalg.det(E) == pytest.approx(1.0, abs=1e-15)


def test_exp_into_writes_what_exp_returns():
    for phi in _rotation_vectors(5):
        E = np.full((3, 3), np.nan)
        exp_so3_into(phi[0], phi[1], phi[2], E)
        assert np.array_equal(E, exp_so3(phi))


def test_exp_of_zero_is_the_identity_exactly():
    assert np.array_equal(exp_so3(np.zeros(3)), np.eye(3))
    assert np.array_equal(log_so3(np.eye(3)), np.zeros(3))


def test_log_inverts_exp_on_every_branch():
    for phi in _rotation_vectors(20):
        th = np.linalg.norm(phi)
        r = log_so3(exp_so3(phi))
        # within a few ulps of the angle, or of pi near the half turn where the axis comes from
        # the symmetric part
        tol = 1e-15 + 4e-16 * th if th < 3.0 else 1e-6
        np.testing.assert_allclose(r, phi, atol=tol)
        assert np.linalg.norm(r) == pytest.approx(rotation_angle(exp_so3(phi)), abs=1e-12)


def test_log_keeps_its_digits_at_small_angles():
    # arccos of the trace would give 1e-8 rad here only to about 1e-16 / 1e-8 relative
    phi = np.array([1e-8, -2e-8, 0.5e-8])
    np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, rtol=1e-12)


def test_log_of_a_half_turn_has_the_angle_pi():
    for axis in np.eye(3):
        r = log_so3(exp_so3(math.pi * axis))
        assert np.linalg.norm(r) == pytest.approx(math.pi, abs=1e-12)
        np.testing.assert_allclose(np.abs(r), math.pi * axis, atol=1e-12)


def test_log_is_the_vee_of_the_skew_part_for_small_rotations():
    w = np.array([1e-4, 2e-4, -3e-4])
    R = np.eye(3) + S(w)
    np.testing.assert_allclose(log_so3(R), w, rtol=1e-7)


def test_estimator_kernels_compiled_with_geometry_s_exp_and_log_match_their_python():
    """The estimator's cached kernels inline geometry's exp and log: a stale cache would differ."""
    R = exp_so3(RNG.normal(size=3))
    R_meas = R @ exp_so3(RNG.normal(size=3) * 1e-4)  # small: where formulas for the angle differ most
    outs = []
    for fn in (kn.attitude_update, kn.attitude_update.py_func):
        Rk, b, nav = R.copy(), np.zeros(3), np.zeros((3, 3))
        P = np.eye(15) * 1e-3
        res = np.zeros(4)
        applied = fn(Rk, b, nav, P, R_meas, R.copy(), 1e-4, 100.0, False, res)
        assert applied
        outs.append((Rk, P, res))
    for a, b in zip(outs[0], outs[1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-18)
