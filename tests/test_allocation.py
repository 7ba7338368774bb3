"""Allocation, Eqs. (39)-(40) with (A16a), (A16c), (A18)."""

from __future__ import annotations

import math

import numpy as np

from flightstack.control.allocation import allocate, allocation_matrix, allocation_saturated
from flightstack.geometry import S, exp_so3
from flightstack.model import VehicleParams

E3 = np.array([0.0, 0.0, 1.0])


def rand_rot(rng, scale=math.pi):
    return exp_so3(rng.normal(size=3) * scale / math.sqrt(3.0))


def paper_A(P, R0, R0i, sgn):
    """(A18) built literally from (A16a), (A16c) with numpy."""
    blocks = []
    for i in range(3):
        Ri = R0 @ R0i[i]
        Theta = R0.T @ Ri @ S(P.p) - S(P.r[i]) @ R0.T @ Ri  # (A16a)
        blocks.append(-sgn[i] * P.b_m * R0.T - Theta @ Ri.T)  # (A16c)
    return np.vstack([np.hstack([np.eye(3)] * 3), np.hstack(blocks)])


def random_setup(rng, b=0.05):
    P = VehicleParams(b=b)
    R0 = rand_rot(rng)
    R0i = np.stack([rand_rot(rng, 0.6) for _ in range(3)])
    sgn = rng.choice([1.0, -1.0], size=3)
    return P, R0, R0i, sgn


def test_matrix_matches_A16_literally():
    rng = np.random.default_rng(1)
    for _ in range(10):
        P, R0, R0i, sgn = random_setup(rng)
        A = allocation_matrix(R0, R0i, sgn, P.r, P.p, P.b_m)
        np.testing.assert_allclose(A, paper_A(P, R0, R0i, sgn), atol=1e-14)


def test_pseudoinverse_is_a_right_inverse_and_reproduces_the_wrench():
    rng = np.random.default_rng(2)
    for _ in range(20):
        P, R0, R0i, sgn = random_setup(rng)
        A = allocation_matrix(R0, R0i, sgn, P.r, P.p, P.b_m)
        A_pinv = A.T @ np.linalg.solve(A @ A.T, np.eye(6))
        np.testing.assert_allclose(A @ A_pinv, np.eye(6), atol=1e-12)
        f, n = rng.normal(size=3) * 10.0, rng.normal(size=3)
        F_d, q_d, spin_d = allocate(f, n, A, R0, np.tile(E3, (3, 1)), P.b_T)
        np.testing.assert_allclose(A @ F_d.reshape(9), np.concatenate([f, n]), atol=1e-11)
        # Eq. (40): q_d is the body-0 direction of F_d, spin the square root law
        for i in range(3):
            np.testing.assert_allclose(R0 @ q_d[i] * np.linalg.norm(F_d[i]), F_d[i], atol=1e-12)
            np.testing.assert_allclose(spin_d[i], math.sqrt(np.linalg.norm(F_d[i]) / P.b_T), rtol=1e-14)


def test_minimum_norm():
    rng = np.random.default_rng(3)
    P, R0, R0i, sgn = random_setup(rng)
    A = allocation_matrix(R0, R0i, sgn, P.r, P.p, P.b_m)
    f, n = rng.normal(size=3) * 10.0, rng.normal(size=3)
    F_d, *_ = allocate(f, n, A, R0, np.tile(E3, (3, 1)), P.b_T)
    F = F_d.reshape(9)
    null = np.linalg.svd(A)[2][6:]  # (3, 9) basis of the null space of A
    np.testing.assert_allclose(A @ null.T, 0.0, atol=1e-12)
    for _ in range(50):
        dF = null.T @ rng.normal(size=3) * rng.uniform(1e-3, 1.0)
        np.testing.assert_allclose(A @ (F + dF), A @ F, atol=1e-11)
        assert np.linalg.norm(F + dF) > np.linalg.norm(F)


def test_hover_tilts_the_thrusts_to_cancel_the_co_rotating_drag():
    P = VehicleParams()
    weight = P.mass_total * P.g
    R0i = np.tile(np.eye(3), (3, 1, 1))
    A = allocation_matrix(np.eye(3), R0i, np.ones(3), P.r, P.p, P.b_m)
    F_d, q_d, spin_d = allocate(weight * E3, np.zeros(3), A, np.eye(3), np.tile(E3, (3, 1)), P.b_T)
    # each vertical component carries a third of the weight
    np.testing.assert_allclose(F_d[:, 2], weight / 3.0, rtol=1e-12)
    # the yaw torque of the drag, -3 b_m f, is cancelled by tangential components
    drag_yaw = P.b_m * weight
    assert 0.255 < drag_yaw < 0.262  # docs/measured.md: about 0.26 N m
    for i in range(3):
        tangential = np.cross(E3, P.r[i]) / np.linalg.norm(P.r[i])
        f_t = F_d[i] @ tangential
        # Table 1's legs differ in length by 0.01 %, so the three shares are equal to 1e-3
        np.testing.assert_allclose(f_t, drag_yaw / (3.0 * np.linalg.norm(P.r[i])), rtol=1e-3)
        assert abs(F_d[i] @ P.r[i]) < 1e-3 * abs(f_t)  # (almost) no radial component
    yaw = sum(np.cross(P.r[i], F_d[i])[2] for i in range(3)) - P.b_m * F_d[:, 2].sum()
    np.testing.assert_allclose(yaw, 0.0, atol=1e-12)
    tilt = np.degrees(np.arccos(q_d[:, 2]))
    np.testing.assert_allclose(tilt, tilt[0], rtol=1e-3)
    assert 2.2 < tilt[0] < 2.4  # docs/measured.md: about 2.3 deg
    hover = math.sqrt(weight / (3.0 * P.b_T))
    np.testing.assert_allclose(hover, 743.94, atol=0.01)
    np.testing.assert_allclose(spin_d, hover / np.sqrt(np.cos(np.radians(tilt))), rtol=1e-10)


def test_zero_thrust_keeps_previous_pointing():
    rng = np.random.default_rng(4)
    P, R0, R0i, sgn = random_setup(rng)
    A = allocation_matrix(R0, R0i, sgn, P.r, P.p, P.b_m)
    q_prev = np.stack([v / np.linalg.norm(v) for v in rng.normal(size=(3, 3))])
    F_d, q_d, spin_d = allocate(np.zeros(3), np.zeros(3), A, R0, q_prev, P.b_T)
    np.testing.assert_array_equal(q_d, q_prev)
    np.testing.assert_array_equal(spin_d, 0.0)


def test_saturation_flag():
    F = np.tile([0.0, 0.0, 5.0], (3, 1))
    assert not allocation_saturated(F, 6.0)
    F[1, 0] = 4.0
    assert allocation_saturated(F, 6.0)
