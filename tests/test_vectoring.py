"""Vectoring controller, Eq. (28a), and the relative TA dynamics it inverts, Eq. (9a)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.control.vectoring import (
    FAULT_ANTIPODAL,
    FAULT_NONE,
    FAULT_QD_INVALID,
    VectoringFaultError,
    relative_dynamics,
    vectoring_law,
    vectoring_law_checked,
)
from flightstack.geometry import S, exp_so3
from flightstack.model import VehicleParams

K_Q, K_W, GAMMA = 4e4, 100.0, 1000.0
E3 = np.array([0.0, 0.0, 1.0])


def rand_rot(rng, scale=math.pi):
    return exp_so3(rng.normal(size=3) * scale / math.sqrt(3.0))


def unit(v):
    return v / np.linalg.norm(v)


def random_state(rng, b=0.0):
    """A random vehicle state with spinning TAs, random accelerations and desired TA states."""
    P = VehicleParams(b=b)
    R0 = rand_rot(rng)
    w0 = rng.normal(size=3) * 2.0
    dw0 = rng.normal(size=3) * 20.0
    dv0 = rng.normal(size=3) * 5.0
    R0i = np.stack([rand_rot(rng, 0.5) for _ in range(3)])
    w_rel = rng.normal(size=(3, 3)) * 3.0
    w_rel[:, 2] += 740.0 * rng.choice([1.0, -1.0], size=3)
    q_d = np.stack([unit(R0i[i] @ E3 + 0.3 * rng.normal(size=3)) for i in range(3)])
    W_d = rng.normal(size=(3, 3)) * 3.0 + 700.0 * q_d
    dW_d = rng.normal(size=(3, 3)) * 50.0
    return P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d


def brute_force_dw_rel(P, R0, w0, dw0, dv0, R0i, w_rel, u):
    """Solve (1c) with (2), (3), (5), (A2b) and the constraint x_i = x0 + R0 r_i - R_i p_i for dw_rel.

    The residual of (1c) is affine in dw_rel; its matrix and offset are found by evaluating it.
    """
    p = P.p
    g_i = -P.m * P.g * E3
    out = np.empty((3, 3))
    for i in range(3):
        Q = R0i[i]
        Ri = R0 @ Q
        a = Q.T @ w0
        om = w_rel[i] + a  # Eq. (4)
        f_p = np.array([0.0, 0.0, P.b_T * om[2] ** 2])  # Eq. (2a)
        n_p = -P.b_m * np.sign(om[2]) * f_p  # Eq. (2b)

        def residual(x, i=i, Q=Q, Ri=Ri, om=om, f_p=f_p, n_p=n_p):
            dom = Q.T @ dw0 - S(w_rel[i]) @ Q.T @ w0 + x  # Eq. (5)
            R0dd = R0 @ (S(dw0) + S(w0) @ S(w0))
            Ridd = Ri @ (S(dom) + S(om) @ S(om))
            acc = dv0 + R0dd @ P.r[i] - Ridd @ p  # Eq. (A2b)
            f_c = Ri.T @ (P.m * acc - g_i) - f_p  # Eq. (3)
            return P.J @ dom - (u[i] + S(p) @ f_c + n_p - S(om) @ P.J @ om)  # Eq. (1c)

        c = residual(np.zeros(3))
        M = np.column_stack([residual(np.eye(3)[k]) - c for k in range(3)])
        out[i] = np.linalg.solve(M, -c)
    return out


def law(P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d, Ph=None):
    Ph = P if Ph is None else Ph
    return vectoring_law(
        R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d,
        Ph.J, Ph.m, Ph.p, P.r, Ph.b_T, Ph.b_m, Ph.g, K_Q, K_W, GAMMA,
    )


@pytest.mark.parametrize("b", [0.0, 0.05])
def test_relative_dynamics_9a_matches_brute_force(b):
    rng = np.random.default_rng(1 if b == 0 else 2)
    for _ in range(20):
        P, R0, w0, dw0, dv0, R0i, w_rel, *_ = random_state(rng, b)
        u = rng.normal(size=(3, 3)) * 0.3
        ref = brute_force_dw_rel(P, R0, w0, dw0, dv0, R0i, w_rel, u)
        got = relative_dynamics(R0, w0, dw0, dv0, R0i, w_rel, u, P.J, P.m, P.p, P.r, P.b_T, P.b_m, P.g)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-6 * np.abs(ref).max())


def test_relative_dynamics_b0_reduces_to_rigid_ta():
    """b = 0: J dw_rel = u + n_p - S(om) J om - J ^iR_0 dw0 + J S(w_rel) ^iR_0 w0."""
    rng = np.random.default_rng(3)
    P, R0, w0, dw0, dv0, R0i, w_rel, *_ = random_state(rng, 0.0)
    u = rng.normal(size=(3, 3)) * 0.3
    got = relative_dynamics(R0, w0, dw0, dv0, R0i, w_rel, u, P.J, P.m, P.p, P.r, P.b_T, P.b_m, P.g)
    for i in range(3):
        Q = R0i[i]
        om = w_rel[i] + Q.T @ w0
        n_p = -P.b_m * np.sign(om[2]) * np.array([0.0, 0.0, P.b_T * om[2] ** 2])
        rhs = u[i] + n_p - np.cross(om, P.J @ om) - P.J @ Q.T @ dw0 + P.J @ np.cross(w_rel[i], Q.T @ w0)
        np.testing.assert_allclose(P.J @ got[i], rhs, rtol=1e-10, atol=1e-12)


def errors(R0i, w_rel, q_d, W_d, dW_d):
    """Eqs. (23), (24), (26), (27) computed from their definitions, numpy, per TA."""
    out = []
    for i in range(3):
        Q = R0i[i]
        q = Q @ E3
        psi = 1.0 - q @ q_d[i]
        e_q = Q.T @ np.cross(q_d[i], q)
        e_w = w_rel[i] - Q.T @ W_d[i]
        E = Q.T @ ((q_d[i] @ q) * np.eye(3) - np.outer(q_d[i], q)) @ Q
        a = S(w_rel[i]) @ Q.T @ W_d[i] - Q.T @ dW_d[i]  # Eq. (27b)
        out.append((psi, e_q, e_w, E, a))
    return out


@pytest.mark.parametrize("b", [0.0, 0.05])
def test_closed_loop_sliding_surface_decays_at_gamma(b):
    """Exact parameters: u of (28a) through the true (9a) gives s_dot = -gamma s, (B4)."""
    rng = np.random.default_rng(10 if b == 0 else 11)
    for _ in range(20):
        P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d = random_state(rng, b)
        u, psi, e_q, e_w, fault = law(P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d)
        assert np.all(fault == FAULT_NONE)
        dw_rel = brute_force_dw_rel(P, R0, w0, dw0, dv0, R0i, w_rel, u)
        for i, (ps, eq, ew, E, a) in enumerate(errors(R0i, w_rel, q_d, W_d, dW_d)):
            np.testing.assert_allclose([psi[i]], [ps], atol=1e-14)
            np.testing.assert_allclose(e_q[i], eq, atol=1e-14)
            np.testing.assert_allclose(e_w[i], ew, atol=1e-9)
            s = (K_Q + ps) * eq + K_W * ew  # Eq. (28b)
            ps_dot = eq @ ew  # Eq. (26a)
            s_dot = ps_dot * eq + (K_Q + ps) * (E @ ew) + K_W * dw_rel[i] + K_W * a  # Eq. (B4)
            np.testing.assert_allclose(s_dot, -GAMMA * s, rtol=1e-7, atol=1e-7 * GAMMA * np.abs(s).max())


def test_closed_loop_with_parameter_errors_is_not_exact():
    """The invariant above is not automatic: with J_hat = 1.33 J it no longer holds exactly."""
    rng = np.random.default_rng(12)
    P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d = random_state(rng, 0.0)
    Ph = P.replace(J=1.33 * P.J)
    u, *_ = law(P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d, Ph)
    dw_rel = brute_force_dw_rel(P, R0, w0, dw0, dv0, R0i, w_rel, u)
    ps, eq, ew, E, a = errors(R0i, w_rel, q_d, W_d, dW_d)[0]
    s = (K_Q + ps) * eq + K_W * ew
    s_dot = (eq @ ew) * eq + (K_Q + ps) * (E @ ew) + K_W * dw_rel[0] + K_W * a
    assert np.linalg.norm(s_dot + GAMMA * s) > 1e-3 * GAMMA * np.linalg.norm(s)


def test_error_dynamics_match_finite_differences():
    """(26a)-(26c) with (27a), (27c) against central differences of (23), (24) along (9b), (22b)."""
    rng = np.random.default_rng(20)
    P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d = random_state(rng, 0.0)
    w_rel[:, 2] = rng.normal(size=3) * 3.0  # slow spin so the difference step resolves it
    dw_rel = rng.normal(size=(3, 3)) * 10.0
    h = 1e-6

    def at(t):
        R = np.stack([R0i[i] @ exp_so3(w_rel[i] * t + 0.5 * dw_rel[i] * t * t) for i in range(3)])
        qd = np.stack([exp_so3(W_d[i] * t) @ q_d[i] for i in range(3)])
        # keep W_d consistent with q_d to first order: W_d(t) = W_d + dW_d t
        return errors(R, w_rel + dw_rel * t, qd, W_d + dW_d * t, dW_d)

    now, plus, minus = errors(R0i, w_rel, q_d, W_d, dW_d), at(h), at(-h)
    for i in range(3):
        ps, eq, ew, E, a = now[i]
        np.testing.assert_allclose((plus[i][0] - minus[i][0]) / (2 * h), eq @ ew, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose((plus[i][1] - minus[i][1]) / (2 * h), E @ ew, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose((plus[i][2] - minus[i][2]) / (2 * h), dw_rel[i] + a, rtol=1e-5, atol=1e-5)


def test_psi_range_and_bound_25():
    """Psi_i in [0, 2] and 0.5 |e_q|^2 <= Psi <= |e_q|^2 / (2 - Psi), Eq. (25), at random pairs."""
    rng = np.random.default_rng(30)
    P = VehicleParams()
    for _ in range(200):
        R0i = np.stack([rand_rot(rng) for _ in range(3)])
        q_d = np.stack([unit(rng.normal(size=3)) for _ in range(3)])
        zeros = np.zeros((3, 3))
        _, psi, e_q, _, fault = law(P, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), R0i, zeros, q_d,
                                    zeros, zeros)
        assert np.all((psi >= 0.0) & (psi <= 2.0))
        n2 = np.sum(e_q**2, axis=1)
        assert np.all(0.5 * n2 <= psi + 1e-15)
        assert np.all(psi <= n2 / (2.0 - psi) + 1e-12)


def hover_inputs():
    P = VehicleParams()
    R0i = np.tile(np.eye(3), (3, 1, 1))
    spin = P.hover_spin()
    w_rel = np.zeros((3, 3))
    w_rel[:, 2] = spin
    q_d = np.tile(E3, (3, 1))
    z3 = np.zeros(3)
    return P, np.eye(3), z3, z3, z3, R0i, w_rel, q_d, w_rel.copy(), np.zeros((3, 3))


def test_hover_torque_is_the_drag_torque():
    P, *rest = hover_inputs()
    u, psi, e_q, e_w, fault = law(P, *rest)
    spin = P.hover_spin()
    np.testing.assert_allclose(u[:, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(u[:, 2], P.b_m * P.b_T * spin**2, rtol=1e-12)
    assert np.all(fault == FAULT_NONE)


def test_antipodal_and_nonfinite_q_d_are_refused():
    P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d = hover_inputs()
    drag = P.b_m * P.b_T * P.hover_spin() ** 2
    bad = q_d.copy()
    bad[0] = -E3
    bad[1] = [np.nan, 0.0, 1.0]
    u, psi, e_q, e_w, fault = law(P, R0, w0, dw0, dv0, R0i, w_rel, bad, W_d, dW_d)
    assert fault[0] == FAULT_ANTIPODAL and fault[1] == FAULT_QD_INVALID and fault[2] == FAULT_NONE
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u[:2], [[0.0, 0.0, drag], [0.0, 0.0, drag]], rtol=1e-12)
    with pytest.raises(VectoringFaultError, match="TA 1: q_d antipodal"):
        vectoring_law_checked(R0, w0, dw0, dv0, R0i, w_rel, bad, W_d, dW_d, P.J, P.m, P.p, P.r, P.b_T, P.b_m,
                              P.g, K_Q, K_W, GAMMA)
    # a NaN in a body-0 input faults every TA without NaN torques
    u, *_, fault = law(P, R0, np.array([np.nan, 0.0, 0.0]), dw0, dv0, R0i, w_rel, q_d, W_d, dW_d)
    assert np.all(fault != FAULT_NONE) and np.all(np.isfinite(u))


def test_py_func_agrees_with_compiled():
    rng = np.random.default_rng(40)
    P, R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d = random_state(rng, 0.05)
    args = (R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d,
            P.J, P.m, P.p, P.r, P.b_T, P.b_m, P.g, K_Q, K_W, GAMMA)
    a = vectoring_law(*args)
    b = vectoring_law.py_func(*args)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
