"""Pose law, Eqs. (35)-(38) with (A11)-(A17); integral action; the gains."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from flightstack.control.allocation import allocation_matrix
from flightstack.control.gains import GainsError, gains_from_dict, load_gains, vectoring_conditions
from flightstack.control.integral import IntegralGains, IntegralState, integral_accel, integral_update
from flightstack.control.pose import (
    POSE_FAULT_ANTIPODAL,
    POSE_FAULT_NONE,
    POSE_FAULT_NONFINITE,
    PS,
    PoseController,
    attitude_error,
    body_terms,
    pack_params,
    pose_law,
    spin_averaged_inertia,
)
from flightstack.geometry import S, exp_so3, psi0, rot_x, rot_z
from flightstack.model import VehicleParams

E3 = np.array([0.0, 0.0, 1.0])
Z3 = np.zeros(3)
G = load_gains()
PG = G.pose


def rand_rot(rng, scale=math.pi):
    return exp_so3(rng.normal(size=3) * scale / math.sqrt(3.0))


# --- the body-0 terms C, h_g and A_i against the four-body equations ---------------------------


@pytest.mark.parametrize("b", [0.0, 0.05])
def test_C1_identity_against_the_four_body_equations(b):
    """C [dv0; dw0] + h_g + d - sum [F_i; A_i F_i] equals the residual of (6b), (6c) with (1c), (3).

    For arbitrary accelerations the body-0 equations are not satisfied; their residual must be
    what (C1) leaves, which checks C (A17), h_g (A15c-e), A_i (A16c) and d (C2) together.
    """
    rng = np.random.default_rng(1 if b == 0 else 2)
    P = VehicleParams(b=b)
    p, m = P.p, P.m
    for _ in range(10):
        R0 = rand_rot(rng)
        w0 = rng.normal(size=3) * 2.0
        dv0, dw0 = rng.normal(size=3) * 3.0, rng.normal(size=3) * 10.0
        R0i = np.stack([rand_rot(rng, 0.6) for _ in range(3)])
        w_rel = rng.normal(size=(3, 3)) * 2.0
        w_rel[:, 2] += 740.0
        dw_rel = rng.normal(size=(3, 3)) * 30.0
        sgn = np.sign(w_rel[:, 2] + (R0i[:, :, 2] @ w0))
        F, f_c, u = [], [], []
        for i in range(3):
            Q, Ri = R0i[i], R0 @ R0i[i]
            om = w_rel[i] + Q.T @ w0
            dom = Q.T @ dw0 - S(w_rel[i]) @ Q.T @ w0 + dw_rel[i]  # (5)
            acc = dv0 + R0 @ (S(dw0) + S(w0) @ S(w0)) @ P.r[i] - Ri @ (S(dom) + S(om) @ S(om)) @ p  # (A2b)
            fp = np.array([0.0, 0.0, P.b_T * om[2] ** 2])  # (2a)
            fc = Ri.T @ (m * acc + m * P.g * E3) - fp  # (3)
            ui = P.J @ dom - S(p) @ fc + P.b_m * np.sign(om[2]) * fp + S(om) @ P.J @ om  # (1c) solved for u
            F.append(Ri @ fp)
            f_c.append(fc)
            u.append(ui)
        # residuals of (6b), (6c)
        r1 = P.m0 * dv0 + P.m0 * P.g * E3 + sum(R0 @ R0i[i] @ f_c[i] for i in range(3))
        r2 = P.J0 @ dw0 + S(w0) @ P.J0 @ w0
        r2 = r2 + sum(S(P.r[i]) @ R0i[i] @ f_c[i] + R0i[i] @ u[i] for i in range(3))
        C, h_g, _ = body_terms(R0, w0, R0i, w_rel, pack_params(P))
        A = allocation_matrix(R0, R0i, sgn, P.r, p, P.b_m)
        # d of (C2a,b) without wind
        d1 = np.zeros(3)
        d2 = np.zeros(3)
        for i in range(3):
            Ri = R0 @ R0i[i]
            Theta = R0.T @ Ri @ S(p) - S(P.r[i]) @ R0.T @ Ri  # (A16a)
            t = m * Ri @ S(p) @ dw_rel[i] - m * Ri @ S(w_rel[i]) @ S(w_rel[i]) @ p
            d1 += t
            d2 += R0i[i] @ (P.J @ dw_rel[i] + S(w_rel[i]) @ P.J @ w_rel[i]) - Theta @ Ri.T @ t
        lhs = C @ np.concatenate([dv0, dw0]) + h_g + np.concatenate([d1, d2]) - A @ np.concatenate(F)
        np.testing.assert_allclose(lhs, np.concatenate([r1, r2]), rtol=1e-9, atol=1e-9)


# --- attitude error ----------------------------------------------------------------------------


def test_attitude_error_properties():
    rng = np.random.default_rng(3)
    for _ in range(200):
        R0, R_d = rand_rot(rng), rand_rot(rng)
        ps, eR, *_ = attitude_error(R0, R_d, Z3, Z3)
        np.testing.assert_allclose(ps, psi0(R0, R_d), atol=1e-12)
        n2 = eR @ eR
        assert n2 <= ps + 1e-12 and ps <= 2.0 * n2 + 1e-12  # (A12)
        ps0, eR0, *_ = attitude_error(R_d, R_d, Z3, Z3)
        assert abs(ps0) < 1e-12 and np.all(np.abs(eR0) < 1e-12)


def test_attitude_error_rates_match_finite_differences():
    """Psi0_dot = e_R . e_w (A13a) and e_R_dot = E e_w (A13b,c) along R0 = R0 exp(w0 t), R_d exp(w_d t)."""
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(20):
        R0, R_d = rand_rot(rng, 2.0), rand_rot(rng, 2.0)
        w0, w_d = rng.normal(size=3), rng.normal(size=3)
        ps, eR, ew, ps_dot, eR_dot, _ = attitude_error(R0, R_d, w0, w_d)
        plus = attitude_error(R0 @ exp_so3(w0 * h), R_d @ exp_so3(w_d * h), w0, w_d)
        minus = attitude_error(R0 @ exp_so3(-w0 * h), R_d @ exp_so3(-w_d * h), w0, w_d)
        np.testing.assert_allclose((plus[0] - minus[0]) / (2 * h), ps_dot, atol=1e-7)
        np.testing.assert_allclose((plus[1] - minus[1]) / (2 * h), eR_dot, atol=1e-7)
        np.testing.assert_allclose(ew, w0 - R0.T @ R_d @ w_d, atol=1e-14)


# --- pose law ------------------------------------------------------------------------------------


def hover_ta():
    R0i = np.tile(np.eye(3), (3, 1, 1))
    w_rel = np.zeros((3, 3))
    w_rel[:, 2] = VehicleParams().hover_spin()
    return R0i, w_rel, np.tile(E3, (3, 1)), w_rel.copy()


def law(x0, v0, R0, w0, x_d, R_d, R0i, w_rel, q_d, W_d, P, a_I=None, w_d=Z3, v_d=Z3):
    return pose_law(x0, v0, R0, w0, x_d, v_d, Z3, R_d, w_d, Z3, R0i, w_rel, q_d, W_d, pack_params(P),
                    PG.K_x, PG.K_v, PG.K_R, PG.K_Omega, PG.zeta, np.zeros(6) if a_I is None else a_I)


def test_hover_wrench():
    P = VehicleParams()
    R0 = rot_x(0.3)
    x = np.array([1.0, 2.0, 3.0])
    f, n, ps, e_x, e_v, e_R, e_w, fault = law(x, Z3, R0, Z3, x, R0, *hover_ta(), P)
    assert fault == POSE_FAULT_NONE
    np.testing.assert_allclose(f, P.mass_total * P.g * E3, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(n, 0.0, atol=1e-12)
    assert ps == 0.0 and np.all(e_R == 0.0)


def test_pose_errors_push_the_right_way():
    """Below the target the thrust rises; yawed left of the target the torque yaws right."""
    P = VehicleParams()
    f, *_ = law(Z3, Z3, np.eye(3), Z3, np.array([0.0, 0.0, 0.5]), np.eye(3), *hover_ta(), P)
    assert f[2] > P.mass_total * P.g
    _, n, *_ = law(Z3, Z3, exp_so3(np.array([0.0, 0.0, 0.2])), Z3, Z3, np.eye(3), *hover_ta(), P)
    assert n[2] < 0.0


def test_antipodal_command_is_refused_and_held():
    P = VehicleParams()
    R_bad = rot_x(math.pi)
    f, n, ps, *_, fault = law(Z3, Z3, np.eye(3), Z3, Z3, R_bad, *hover_ta(), P)
    assert fault == POSE_FAULT_ANTIPODAL and np.all(np.isfinite(f)) and np.all(np.isfinite(n))
    nan_R = np.full((3, 3), np.nan)
    *_, fault = law(Z3, Z3, np.eye(3), Z3, Z3, nan_R, *hover_ta(), P)
    assert fault == POSE_FAULT_NONFINITE
    ctl = PoseController(P, G)
    R0i, w_rel, q_d, W_d = hover_ta()
    args = (Z3, Z3, np.eye(3), Z3)
    x_d = np.array([0.0, 0.0, 0.2])
    good = ctl.update(*args, x_d, Z3, Z3, rot_x(0.1), Z3, Z3, R0i, w_rel, q_d, W_d, 0.002)
    assert not good.held
    bad = ctl.update(*args, x_d, Z3, Z3, R_bad, Z3, Z3, R0i, w_rel, q_d, W_d, 0.002)
    assert bad.held and bad.fault == POSE_FAULT_ANTIPODAL
    np.testing.assert_array_equal(bad.f0_d, good.f0_d)
    np.testing.assert_array_equal(bad.n0_d, good.n0_d)


# --- closed loop on the idealised single-body model ----------------------------------------------


def simulate(P_true, P_hat, gains, x0, R0, x_d, R_d, T, d_f=Z3, d_n=Z3, dt_law=0.002, sub=2):
    """Body 0 + TAs as one rigid body (b = 0, TAs locked at R0i = 1, not spinning), wrench exact.

    Returns (times, position errors [m], attitude errors [rad]) sampled at the law rate.
    """
    R0i = np.tile(np.eye(3), (3, 1, 1))
    w_rel = np.zeros((3, 3))
    q_d, W_d = np.tile(E3, (3, 1)), np.zeros((3, 3))
    M = P_true.mass_total
    J = P_true.J0 + 3.0 * P_true.J - P_true.m * sum(S(r) @ S(r) for r in P_true.r)
    ctl = PoseController(P_hat, gains)
    x, v, R, w = x0.copy(), np.zeros(3), R0.copy(), np.zeros(3)
    h = dt_law / sub
    ts, ex, eR = [], [], []
    for k in range(int(round(T / dt_law))):
        cmd = ctl.update(x, v, R, w, x_d, Z3, Z3, R_d, Z3, Z3, R0i, w_rel, q_d, W_d, dt_law)
        ts.append(k * dt_law)
        ex.append(np.linalg.norm(x - x_d))
        eR.append(math.acos(min(1.0, max(-1.0, 0.5 * (np.trace(R_d.T @ R) - 1.0)))))
        for _ in range(sub):
            dv = (cmd.f0_d + d_f) / M - P_true.g * E3
            dw = np.linalg.solve(J, cmd.n0_d + d_n - np.cross(w, J @ w))
            v = v + h * dv
            x = x + h * v
            w = w + h * dw
            R = R @ exp_so3(w * h)
    return np.array(ts), np.array(ex), np.array(eR)


def test_closed_loop_converges_from_half_a_metre_and_30_degrees():
    P = VehicleParams()
    x0 = np.array([0.0, 0.0, 0.0965])
    x_d = x0 + np.array([0.3, 0.0, 0.4])
    R_d = rot_x(math.radians(30.0))
    paper = replace(G, integral=IntegralGains(enabled=False))
    for gains in (paper, G):
        t, ex, eR = simulate(P, P, gains, x0, np.eye(3), x_d, R_d, 5.0)
        np.testing.assert_allclose([ex[0], math.degrees(eR[0])], [0.5, 30.0], rtol=1e-9)
        assert ex[-1] < 0.01 and math.degrees(eR[-1]) < 0.2
        assert ex[t >= 2.5].max() < 0.1 and math.degrees(eR[t >= 2.5].max()) < 2.0


def test_integral_action_removes_a_constant_disturbance():
    P = VehicleParams()
    x0 = np.array([0.0, 0.0, 1.0])
    d_f, d_n = np.array([0.5, -0.3, 0.8]), np.array([0.02, -0.03, 0.05])
    off = replace(G, integral=IntegralGains(enabled=False))
    _, ex_off, eR_off = simulate(P, P, off, x0, np.eye(3), x0, np.eye(3), 12.0, d_f, d_n)
    _, ex_on, eR_on = simulate(P, P, G, x0, np.eye(3), x0, np.eye(3), 12.0, d_f, d_n)
    # without integral action: the static offsets of (37),
    # K_v d / (zeta M K_x) and ~2 K_Omega d_n / (zeta K_R J)
    assert ex_off[-1] > 0.02 and math.degrees(eR_off[-1]) > 1.0
    assert ex_on[-1] < 1e-3 and math.degrees(eR_on[-1]) < 0.02


def test_integral_action_removes_the_paper_parameter_errors_offset():
    P = VehicleParams()
    P_hat = P.replace(m0=0.9 * P.m0, m=1.034 * P.m)
    x0 = np.array([0.0, 0.0, 1.0])
    off = replace(G, integral=IntegralGains(enabled=False))
    _, ex_off, _ = simulate(P, P_hat, off, x0, np.eye(3), x0, np.eye(3), 10.0)
    _, ex_on, _ = simulate(P, P_hat, G, x0, np.eye(3), x0, np.eye(3), 10.0)
    assert ex_off[-1] > 0.05 and ex_on[-1] < 1e-3


# --- integral action pieces ------------------------------------------------------------------------


def test_integral_clamp_conditional_reset_and_switch():
    g = IntegralGains(enabled=True, lambda_x=3.0, lambda_R=3.0, a_max=2.0, alpha_max=4.0)
    s = IntegralState.zero()
    e_x, e_R = np.array([1.0, -1.0, 0.001]), np.array([0.5, 0.0, 0.0])
    s = integral_update(s, e_x, Z3, e_R, Z3, 0.0, 0.01, PG, g)
    assert s.primed and np.all(s.d_hat == 0.0)  # the first update only primes z_hat = z
    np.testing.assert_allclose(s.z_hat[:3], PG.K_x * e_x)
    for _ in range(2000):  # a steady error the closed-loop model does not explain: the estimate grows
        s = integral_update(s, e_x, Z3, e_R, Z3, 0.0, 0.01, PG, g)
    a = integral_accel(s, g)
    np.testing.assert_allclose(a[:2], [2.0, -2.0], rtol=1e-12)  # clamped at a_max
    assert 0.0 < a[2] < 2.0 and a[3] == 4.0 and a[4] == 0.0
    frozen = integral_update(s, 2 * e_x, Z3, e_R, Z3, 0.0, 0.01, PG, g, saturated=True)
    assert np.all(np.abs(frozen.d_hat) <= np.abs(s.d_hat))  # saturated: no growth
    back = integral_update(s, -e_x, Z3, -e_R, Z3, 0.0, 0.01, PG, g, saturated=True)
    assert np.abs(back.d_hat[2]) < np.abs(s.d_hat[2])  # but it may unwind
    off = IntegralGains(enabled=False)
    assert np.all(integral_accel(s, off) == 0.0)
    reset = integral_update(s, e_x, Z3, e_R, Z3, 0.0, 0.01, PG, off)
    assert not reset.primed and np.all(reset.d_hat == 0.0)


def test_integral_does_not_wind_up_on_a_predicted_transient():
    """Errors that decay as the closed-loop model says (z = z0 e^(-zeta t)) leave the estimate ~0."""
    g = G.integral
    s = IntegralState.zero()
    dt = 0.002
    z0 = np.array([0.3, 0.0, 0.4])
    for k in range(2000):
        e_x = z0 * math.exp(-PG.zeta * k * dt) / PG.K_x  # e_v = 0 keeps z1 = K_x e_x
        s = integral_update(s, e_x, Z3, Z3, Z3, 0.0, dt, PG, g)
    assert np.abs(s.d_hat).max() < 1e-2 * PG.zeta * np.abs(z0).max() / PG.K_v


def test_spin_averaged_inertia_makes_the_body_terms_independent_of_the_spin_angle():
    # Table 1's J (J_11 = 2.9 J_22, J_12 != 0): ^0R_i J ^0R_i^T turns at twice the spin, and the pose
    # law (500 Hz) would sample a 2 spin / 2 pi = 237 Hz torque; the average is invariant
    P = VehicleParams()
    rng = np.random.default_rng(4)
    R0, w0 = rand_rot(rng, 0.5), rng.normal(size=3)
    R0i = np.stack([rand_rot(rng, 0.3) for _ in range(3)])
    w_rel = 0.1 * rng.normal(size=(3, 3))
    w_rel[:, 2] += P.hover_spin()
    Jb = spin_averaged_inertia(P.J)
    np.testing.assert_allclose(Jb, np.diag([0.5 * (P.J[0, 0] + P.J[1, 1])] * 2 + [P.J[2, 2]]))
    spun = np.stack([R @ rot_z(1.234) for R in R0i])  # the same pointing, another spin angle
    w_spun = np.stack([rot_z(1.234).T @ w for w in w_rel])  # the same relative rate, in the spun frames
    for spin_average, same in ((True, True), (False, False)):
        a = body_terms(R0, w0, R0i, w_rel, pack_params(P, spin_average))
        b = body_terms(R0, w0, spun, w_spun, pack_params(P, spin_average))
        assert all(np.allclose(x, y, rtol=0, atol=1e-12) for x, y in zip(a[:2], b[:2], strict=True)) is same


def test_integral_off_is_the_paper_law():
    P = VehicleParams()
    rng = np.random.default_rng(9)
    R0, R_d = rand_rot(rng, 0.5), rand_rot(rng, 0.5)
    x0, x_d = rng.normal(size=3), rng.normal(size=3)
    w0 = rng.normal(size=3)
    # the controller's TA inertia is the spin average (spin_averaged_inertia)
    ref = law(x0, Z3, R0, w0, x_d, R_d, *hover_ta(), replace(P, J=spin_averaged_inertia(P.J)))
    ctl = PoseController(P, replace(G, integral=IntegralGains(enabled=False)))
    for _ in range(3):
        cmd = ctl.update(x0, Z3, R0, w0, x_d, Z3, Z3, R_d, Z3, Z3, *hover_ta(), 0.002)
    np.testing.assert_array_equal(cmd.f0_d, ref[0])
    np.testing.assert_array_equal(cmd.n0_d, ref[1])
    on = PoseController(P, G)
    for _ in range(50):
        cmd_on = on.update(x0, Z3, R0, w0, x_d, Z3, Z3, R_d, Z3, Z3, *hover_ta(), 0.002)
    assert np.linalg.norm(cmd_on.f0_d - ref[0]) > 1e-6


# --- gains ----------------------------------------------------------------------------------------


def test_gains_file_loads_with_the_documented_values():
    g = load_gains()
    assert (g.rates.vectoring_hz, g.rates.pose_hz) == (2000.0, 500.0)
    pg = g.pose
    assert (pg.K_x, pg.K_v, pg.zeta, pg.K_R, pg.K_Omega) == (106.97, 20.68, 2.0, 40.0, 4.0)
    assert (g.vectoring.k_q, g.vectoring.k_omega, g.vectoring.gamma) == (4e4, 100.0, 1000.0)
    assert g.vectoring.gamma * g.vectoring.k_q / g.vectoring.k_omega >= 6e4  # docs/measured.md
    c = vectoring_conditions(g.vectoring.k_q, g.vectoring.k_omega, g.vectoring.gamma)
    assert c["gamma4_over_gamma5_28f"] < 1e-8  # (28f) trivial at k_q = 4e4
    assert c["gamma_min"] < g.vectoring.gamma


def test_gains_validation_names_the_offender(tmp_path):
    with pytest.raises(GainsError, match=r"pose\.K_y: unknown key"):
        gains_from_dict({"pose": {"K_y": 1.0}})
    with pytest.raises(GainsError, match=r"\[posture\]: unknown section"):
        gains_from_dict({"posture": {}})
    with pytest.raises(GainsError, match=r"vectoring\.gamma: must be positive"):
        gains_from_dict({"vectoring": {"gamma": -1.0}})
    with pytest.raises(GainsError, match=r"pose\.zeta: must be positive and finite"):
        gains_from_dict({"pose": {"zeta": float("nan")}})
    with pytest.raises(GainsError, match=r"integral\.enabled: expected true or false"):
        gains_from_dict({"integral": {"enabled": 1}})
    with pytest.raises(GainsError, match=r"rates\.vectoring_hz"):
        gains_from_dict({"rates": {"vectoring_hz": 1700.0}})
    bad = tmp_path / "g.toml"
    bad.write_text("[pose]\nK_x = 'x'\n")
    with pytest.raises(GainsError, match=r"pose\.K_x: expected a number"):
        load_gains(bad)


def test_py_func_agrees_with_compiled():
    P = VehicleParams(b=0.03)
    rng = np.random.default_rng(11)
    R0, R_d = rand_rot(rng, 0.5), rand_rot(rng, 0.5)
    R0i = np.stack([rand_rot(rng, 0.3) for _ in range(3)])
    w_rel = rng.normal(size=(3, 3))
    w_rel[:, 2] += 744.0
    q_d = R0i[:, :, 2].copy()
    args = (rng.normal(size=3), rng.normal(size=3), R0, rng.normal(size=3), rng.normal(size=3), Z3, Z3, R_d,
            rng.normal(size=3), Z3, R0i, w_rel, q_d, w_rel.copy(), pack_params(P),
            PG.K_x, PG.K_v, PG.K_R, PG.K_Omega, PG.zeta, rng.normal(size=6))
    for a, b in zip(pose_law(*args), pose_law.py_func(*args), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


# --- the compiled pose group ---------------------------------------------------------------------------


def _flown_chain(seed: int):
    """A control chain in flight: the in-process stack after 3 s of its hover (armed, aligned, the
    integral primed), and the measurement it flew on."""
    from flightstack.bus import InProcessBus
    from flightstack.runtime import FlightStack, StackConfig
    from sim.node import PlantNode, PlantNodeConfig

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=seed))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=None))
    for _ in range(6000):
        node.period(stack.on_bundle(node.bundle()))
    assert stack.chain.pose_started and not stack.chain.aligning
    return stack.chain, stack.meas


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_compiled_pose_group_is_the_python_composition_bit_for_bit(seed: int) -> None:
    """pose_step (one compiled call: the [x0, v0] filter, Eq. (37) with the integral action, the
    allocation, its saturation flag, the shaper's target) against the pose group as first written in
    Python (tests/pose_group_reference.py), from a chain in flight, over measurements and setpoints
    that jump, rotate, saturate the allocation, go non-finite or antipodal (Eq. (41): the wrench held),
    on the ground and in the air: every output and every state equal, bit for bit."""
    from flightstack.control.chain import ControlChain, Measurement
    from flightstack.control.step import CHAIN_LAYOUT
    from flightstack.geometry import exp_so3
    from flightstack.navigator.modes import hold_setpoint
    from tests.pose_group_reference import ReferencePoseGroup

    flown, meas = _flown_chain(seed)
    new, old = (ControlChain(flown.P, flown.gains) for _ in range(2))
    for ch in (new, old):
        ch._cw[:] = flown._cw
        ch._pose_k = flown._pose_k
    ref = ReferencePoseGroup(old)
    rng = np.random.default_rng(seed)
    x_t, R_t = meas.x0.copy(), meas.R0.copy()
    # the parts of the chain's workspace the reference keeps elsewhere (the pose controller's own state)
    # or never writes (the compiled call's scratch: its filter input, the allocation's latest output)
    pose_part = np.concatenate([np.arange(*CHAIN_LAYOUT.spans[n][:2])
                                for n in ("pose", "xv", "q_a", "spin_a")])
    held = saturated = 0
    for k in range(600):
        m = Measurement(meas.x0 + rng.normal(scale=0.005, size=3), meas.v0 + rng.normal(scale=0.01, size=3),
                        meas.R0 @ exp_so3(rng.normal(scale=0.001, size=3)),
                        meas.gyro + rng.normal(scale=0.002, size=3),
                        meas.accel + rng.normal(scale=0.02, size=3), meas.R0i.copy(), meas.w_rel.copy())
        if k % 50 == 0:  # a jump of position and attitude
            x_t = meas.x0 + rng.normal(scale=0.05, size=3) * (100.0 if k % 200 == 0 else 1.0)
            R_t = meas.R0 @ exp_so3(rng.normal(scale=0.05, size=3))
        sp = hold_setpoint(k * 0.002, x_t, R_t)
        sp.v[:], sp.a[:] = rng.normal(scale=0.3, size=3), rng.normal(scale=0.5, size=3)
        sp.w_d[:], sp.dw_d[:] = rng.normal(scale=0.2, size=3), rng.normal(scale=0.5, size=3)
        if k % 97 == 13:
            sp.x[0] = np.nan  # refused: the last valid wrench held
        if k % 131 == 7:
            sp = hold_setpoint(k * 0.002, x_t, meas.R0 @ np.diag([1.0, -1.0, -1.0]))  # antipodal
        for ch in (new, old):
            ch.hold_integral = 100 <= k < 180
            # the TAs of this measurement never move, so the vectoring group saturates: every third
            # period the integral action may integrate again
            ch.alloc_saturated = ch.alloc_saturated and k % 3 != 0
        new.pose_group(m, sp)
        ref.run(old, m, sp)
        held += bool(new.pose._sc[PS.HELD])
        saturated += new.alloc_saturated
        f_new, f_old = new.wrench, ref.wrench
        assert np.array_equal(f_new[0], f_old[0]) and np.array_equal(f_new[1], f_old[1]), k
        ig = new.pose.integral
        assert np.array_equal(ig.z_hat, ref.z_hat) and np.array_equal(ig.d_hat, ref.d_hat), k
        assert ig.primed == ref.primed
        assert new.alloc_saturated == old.alloc_saturated, k
        for name in ("q_prev",):
            assert np.array_equal(getattr(new, name), getattr(old, name)), (k, name)
        for name in ("q_e", "spin_e", "left", "w_t"):
            assert np.array_equal(getattr(new.shaper, name), getattr(old.shaper, name)), (k, name)
        for _ in range(new.pose_every):  # the vectoring periods between: the same kernel on both
            new.vectoring_group(m)
            old.vectoring_group(m)
        assert np.array_equal(np.delete(new._cw, pose_part), np.delete(old._cw, pose_part)), k
    # the refusals and the saturations were met
    assert held >= 7 and 20 <= saturated <= 500, (held, saturated)
