"""Physics of the four-body plant: Eqs. (1)-(8) against an independent Newton-Euler solve,
hover, conservation laws, the intermediate-axis instability, orthonormality."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.geometry import S, exp_so3, orthonormality_error
from flightstack.model import VehicleParams
from sim.dynamics import (
    PlantState,
    accel_kernel,
    accelerations,
    angular_momentum,
    kinetic_energy,
    linear_momentum,
    pack_params,
)
from sim.plant import Plant, initial_state


def random_state(rng: np.random.Generator, spin: float = 744.0, tumble: float = 0.5) -> PlantState:
    s = initial_state(spin)
    s.x0[:] = rng.normal(size=3)
    s.v0[:] = rng.normal(size=3) * 0.3
    s.R0[:] = exp_so3(rng.normal(size=3))
    s.w0[:] = rng.normal(size=3) * tumble
    for i in range(3):
        s.R[i] = s.R0 @ exp_so3(rng.normal(size=3) * 0.3)
        s.w[i] += rng.normal(size=3) * 2.0
    return s


def newton_euler_reference(p: VehicleParams, s: PlantState, u, f_w, n_w):
    """Independent solve of (1b), (1c), (6b), (6c) with the joint kinematics (A2b), in the
    inertial frame, for the 24 unknowns [a0, dw0, dw_1..3, F_c,1..3] (constraint forces kept)."""
    n = 24
    A = np.zeros((n, n))
    rhs = np.zeros(n)
    gvec = np.array([0.0, 0.0, -p.g])
    pvec = p.p
    Om0 = s.R0 @ s.w0
    # body 0 translation (6b): m0 a0 + sum F_c = m0 g + f_w0
    A[0:3, 0:3] = p.m0 * np.eye(3)
    rhs[0:3] = p.m0 * gvec + f_w[0]
    # body 0 rotation (6c): J0 dw0 + sum S(r_i) R0^T F_c = -sum ^0R_i u_i + n_w0 - w0 x J0 w0
    A[3:6, 3:6] = p.J0
    rhs[3:6] = n_w[0] - np.cross(s.w0, p.J0 @ s.w0)
    for i in range(3):
        Ri, wi, ri = s.R[i], s.w[i], p.r[i]
        cF = slice(15 + 3 * i, 18 + 3 * i)
        cW = slice(6 + 3 * i, 9 + 3 * i)
        A[0:3, cF] = np.eye(3)
        A[3:6, cF] = S(ri) @ s.R0.T
        rhs[3:6] -= s.R0.T @ Ri @ u[i]
        # TA translation (1b): m a_i = m g + F_c + F_p + F_w, a_i from (A2b)
        rho, pii, Omi = s.R0 @ ri, Ri @ pvec, Ri @ wi
        c = np.cross(Om0, np.cross(Om0, rho)) - np.cross(Omi, np.cross(Omi, pii))
        fp = p.b_T * wi[2] ** 2
        Fp = Ri @ np.array([0.0, 0.0, fp])
        rows = slice(6 + 3 * i, 9 + 3 * i)
        A[rows, 0:3] = p.m * np.eye(3)
        A[rows, 3:6] = -p.m * s.R0 @ S(ri)
        A[rows, cW] = p.m * Ri @ S(pvec)
        A[rows, cF] = -np.eye(3)
        rhs[rows] = p.m * gvec + Fp + f_w[i + 1] - p.m * c
        # TA rotation (1c): J dw_i = u_i + S(p) ^iR_I F_c + n_p + n_w - w_i x J w_i
        rows = slice(15 + 3 * i, 18 + 3 * i)
        A[rows, cW] = p.J
        A[rows, cF] = -S(pvec) @ Ri.T
        n_p = -p.b_m * np.sign(wi[2]) * np.array([0.0, 0.0, fp])  # Eq. (2)
        rhs[rows] = u[i] + n_p + n_w[i + 1] - np.cross(wi, p.J @ wi)
    x = np.linalg.solve(A, rhs)
    return x[0:3], x[3:6], x[6:15].reshape(3, 3)


@pytest.mark.parametrize("b", [0.0, 0.03])
def test_accelerations_match_independent_newton_euler(b: float) -> None:
    rng = np.random.default_rng(7)
    p = VehicleParams(b=b)
    for _ in range(5):
        s = random_state(rng)
        u = rng.normal(size=(3, 3)) * 0.3
        f_w = rng.normal(size=(4, 3))
        n_w = rng.normal(size=(4, 3)) * 0.1
        dv0, dw0, dw = accelerations(p, s, u, f_w, n_w)
        rv0, rw0, rw = newton_euler_reference(p, s, u, f_w, n_w)
        np.testing.assert_allclose(dv0, rv0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(dw0, rw0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(dw, rw, rtol=1e-9, atol=1e-6)


def test_compiled_and_plain_python_kernels_agree() -> None:
    rng = np.random.default_rng(3)
    p = VehicleParams(b=0.02)
    s = random_state(rng)
    u, f, n = rng.normal(size=(3, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    outs = []
    for fn in (accel_kernel, accel_kernel.py_func):
        out = np.empty(15)
        fn(pack_params(p), s.to_vector(), u, f, n, out, np.empty((6, 6)), np.empty(6), np.empty((3, 12)))
        outs.append(out)
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-12, atol=1e-9)


def test_hover_spin_gives_zero_vertical_acceleration() -> None:
    p = VehicleParams()
    assert p.hover_spin() == pytest.approx(743.94, abs=0.01)
    s = initial_state(p.hover_spin())
    dv0, dw0, dw = accelerations(p, s, np.zeros((3, 3)))
    assert abs(dv0[2]) < 1e-12
    np.testing.assert_allclose(dw0, 0.0, atol=1e-12)
    # the propeller torque alone decelerates each spin at b_m b_T w^2 / J33, Eq. (2)
    np.testing.assert_allclose(dw[:, 2], -p.b_m * p.b_T * p.hover_spin() ** 2 / p.J[2, 2], rtol=1e-12)
    # a little more or less spin climbs or sinks
    s.w[:, 2] *= 1.01
    assert accelerations(p, s, np.zeros((3, 3)))[0][2] > 0.0


def _free_plant(b: float, seed: int = 1, **kw) -> tuple[VehicleParams, Plant]:
    p = VehicleParams(g=0.0, b_T=0.0, b_m=0.0, b=b)
    s = random_state(np.random.default_rng(seed))
    return p, Plant(p, s, ground=False, wind=None, **kw)


@pytest.mark.parametrize("b", [0.0, 0.03])
def test_energy_and_momentum_conserved_without_external_forces(b: float) -> None:
    p, plant = _free_plant(b)
    s0 = plant.state
    E0, L0, P0 = kinetic_energy(p, s0), angular_momentum(p, s0), linear_momentum(p, s0)
    plant.step(np.zeros((3, 3)), steps=10_000)  # 1 s at dt = 1e-4, TAs at 744 rad/s, tumbling
    s1 = plant.state
    assert abs(kinetic_energy(p, s1) - E0) / E0 < 1e-5
    assert np.linalg.norm(angular_momentum(p, s1) - L0) / np.linalg.norm(L0) < 1e-5
    assert np.linalg.norm(linear_momentum(p, s1) - P0) / np.linalg.norm(P0) < 1e-9


@pytest.mark.parametrize("b", [0.0, 0.03])
def test_internal_torques_conserve_angular_momentum(b: float) -> None:
    p, plant = _free_plant(b, seed=2)
    L0 = angular_momentum(p, plant.state)
    u = np.array([[0.02, -0.01, 0.002], [-0.005, 0.01, -0.002], [0.01, 0.01, 0.0]])
    plant.step(u, steps=10_000)
    s1 = plant.state
    assert np.linalg.norm(angular_momentum(p, s1) - L0) / np.linalg.norm(L0) < 1e-5
    # the torques did work: energy is not conserved, so the test above is not vacuous
    assert abs(kinetic_energy(p, s1) - kinetic_energy(p, _free_plant(b, seed=2)[1].state)) > 1e-3


def test_integration_error_is_fourth_order() -> None:
    errs = []
    for dt in (2e-4, 1e-4):
        p, plant = _free_plant(0.0, seed=4, dt=dt)
        L0 = angular_momentum(p, plant.state)
        plant.step(np.zeros((3, 3)), steps=round(0.2 / dt))
        errs.append(np.linalg.norm(angular_momentum(p, plant.state) - L0))
    assert errs[0] / errs[1] > 12.0  # 16 for 4th order, 4 for 2nd


def test_intermediate_axis_spin_grows_at_rigid_body_rate() -> None:
    p = VehicleParams(g=0.0, b_T=0.0, b_m=0.0)
    s = initial_state(744.0)
    s.w[0, 0] = 1e-4  # a small tilt rate of TA 1
    plant = Plant(p, s, ground=False)
    w = 744.0
    # e1-e2 principal moments of J and the spin moment J33: lambda = w sqrt((J2-Ia)(Ib-J2)/(Ia Ib))
    Ia, Ib = np.linalg.eigvalsh(p.J[:2, :2])
    J2 = p.J[2, 2]
    lam = w * np.sqrt((J2 - Ia) * (Ib - J2) / (Ia * Ib))
    assert lam == pytest.approx(425.0, rel=0.01)

    def tilt() -> float:
        return float(np.linalg.norm(plant.y[45:47]))  # |(w_11, w_12)|, TA 1 frame

    plant.step(np.zeros((3, 3)), steps=50)  # let the initial transient of the mode mix settle
    t0, a0 = plant.t, tilt()
    plant.step(np.zeros((3, 3)), steps=200)
    growth = np.log(tilt() / a0) / (plant.t - t0)
    assert growth == pytest.approx(lam, rel=0.03)


@pytest.mark.slow
def test_rotations_stay_orthonormal_for_60_s() -> None:
    _, plant = _free_plant(0.02, seed=5)
    plant.step(np.zeros((3, 3)), steps=600_000)
    s = plant.state
    for R in (s.R0, *s.R):
        assert orthonormality_error(R) < 1e-9
