"""Tests of flightstack.navigator: minimum-snap axes (Richter et al. closed form) and pose trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.geometry import S, S_inv
from flightstack.navigator import (
    MinSnapSpline,
    PoseTrajectory,
    PoseWaypoint,
    figure_r_waypoints,
    solve_min_snap,
)

RNG = np.random.default_rng(7)

A6 = [  # (t, x, h) of Appendix A.6, typed in again from the paper
    (0, [0, 0, 0.0965], [0, 0, 0]),
    (10, [1, 1, 2], [-180, -64, 0]),
    (20, [2, 2, 2], [-270, -64, 0]),
    (30, [3, 1, 2], [-360, -64, 0]),
    (40, [2, 0, 2], [-450, -64, 0]),
    (50, [1, 1, 2], [-540, -64, 0]),
    (60, [0, 1, 2], [-540, -45, 0]),
]


def falling(i: int, n: int) -> float:
    return float(math.perm(i, n)) if n <= i else 0.0


def coef_derivative_at(spline: MinSnapSpline, k: int, n: int, tau: float) -> float:
    """d^n p/dt^n of segment k at normalised time tau, straight from the documented tau coefficients."""
    T = spline.t[k + 1] - spline.t[k]
    c = spline.coef[k]
    return sum(c[i] * falling(i, n) * tau ** (i - n) for i in range(n, 8)) / T**n


def hermite7_rest_to_rest(p0: float, p1: float, T: float, t: np.ndarray) -> np.ndarray:
    """(5, M) value and derivatives 1..4 of p0 + (p1 - p0) (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7), s = t/T."""
    s = t / T
    poly = [0, 0, 0, 0, 35, -84, 70, -20]
    out = np.zeros((5, t.size))
    for n in range(5):
        for i in range(n, 8):
            out[n] += poly[i] * falling(i, n) * s ** (i - n)
        out[n] *= (p1 - p0) / T**n
    out[0] += p0
    return out


# --------------------------------------------------------------------------------- figure R (A.6)
@pytest.fixture(scope="module")
def figure_r() -> PoseTrajectory:
    return PoseTrajectory.from_waypoints(figure_r_waypoints())


def test_figure_r_waypoints_are_appendix_a6():
    wps = figure_r_waypoints()
    assert len(wps) == 7
    for wp, (t, x, h) in zip(wps, A6, strict=True):
        assert wp.t == t
        np.testing.assert_array_equal(wp.x, x)
        np.testing.assert_array_equal(wp.h, h)
        for name in ("v", "a", "j", "h_dot", "h_ddot", "h_dddot"):
            np.testing.assert_array_equal(getattr(wp, name), np.zeros(3))


def test_figure_r_hits_every_waypoint_at_rest(figure_r):
    for t, x, h in A6:
        sp = figure_r.evaluate(float(t))
        np.testing.assert_allclose(sp.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sp.h, h, rtol=0, atol=1e-9)
        for vec in (sp.v, sp.a, sp.j, sp.h_dot, sp.h_ddot, sp.w_d, sp.dw_d):
            np.testing.assert_allclose(vec, 0.0, rtol=0, atol=1e-9)
        # jerk of h too (not in the setpoint): from the axes
        D = figure_r.axes_many(np.array([float(t)]), 3)
        np.testing.assert_allclose(D[1:, 0, :], 0.0, atol=1e-9)
    # both polynomials meeting at every knot have zero v, a, j there (not only the clamp) and hit the value
    for axis, spline in enumerate(figure_r.axes):
        for k in range(spline.n_segments):
            for knot, tau in ((k, 0.0), (k + 1, 1.0)):
                target = (A6[knot][1] + A6[knot][2])[axis]
                assert math.isclose(coef_derivative_at(spline, k, 0, tau), target, abs_tol=1e-9)
                for n in (1, 2, 3):
                    assert abs(coef_derivative_at(spline, k, n, tau)) < 1e-9


def test_figure_r_segments_are_the_degree7_rest_to_rest_hermite(figure_r):
    tt = np.linspace(0.0, 10.0, 101)[:-1]  # the snap jumps at the knots: stay inside [t_k, t_k+1)
    for k in range(6):
        t0 = A6[k][0]
        D = figure_r.axes_many(t0 + tt, 4)  # (5, M, 6)
        for axis in range(6):
            p0 = (A6[k][1] + A6[k][2])[axis]
            p1 = (A6[k + 1][1] + A6[k + 1][2])[axis]
            ref = hermite7_rest_to_rest(p0, p1, 10.0, tt)
            scale = max(1.0, abs(p1 - p0))
            np.testing.assert_allclose(D[:, :, axis], ref, rtol=0, atol=1e-10 * scale)
    # one value by hand: x3 at t = 5 s is halfway, 0.0965 + 0.5 (2 - 0.0965)
    assert math.isclose(figure_r.evaluate(5.0).x[2], 0.0965 + 0.5 * (2 - 0.0965), abs_tol=1e-12)


def test_figure_r_yaw_runs_monotonically_without_wrapping(figure_r):
    t = np.linspace(-1.0, 61.0, 62001)
    yaw = figure_r.axes_many(t, 0)[0, :, 3]
    assert np.all(np.diff(yaw) <= 1e-12)
    assert yaw[0] == 0.0 and math.isclose(yaw[-1], -540.0, abs_tol=1e-9)
    assert yaw.min() >= -540.0 - 1e-9 and yaw.max() <= 1e-12
    # it turns the way the numbers go: yaw rate never positive, and a large negative rate mid-segment
    sp = figure_r.evaluate(5.0)
    assert sp.h_dot[0] < -30.0
    assert sp.w_d[2] > 0.0  # negative NED yaw rate is a positive rate about body-0 up (counter-clockwise)
    # no jump bigger than the yaw rate allows
    assert np.max(np.abs(np.diff(yaw))) < 0.1


def test_figure_r_clamps_outside_the_time_span(figure_r):
    before, after = figure_r.evaluate(-3.0), figure_r.evaluate(1e3)
    np.testing.assert_allclose(before.x, A6[0][1], atol=1e-12)
    np.testing.assert_allclose(after.x, A6[-1][1], atol=1e-9)
    np.testing.assert_allclose(after.h, A6[-1][2], atol=1e-9)
    for sp in (before, after):
        for vec in (sp.v, sp.a, sp.j, sp.w_d, sp.dw_d, sp.h_dot, sp.h_ddot):
            assert np.all(vec == 0.0)
    np.testing.assert_array_equal(before.R_d, np.eye(3))
    assert figure_r.t_start == 0.0 and figure_r.t_end == 60.0


def test_start_pose_is_identity_and_a6_pitch_is_nose_down(figure_r):
    np.testing.assert_array_equal(figure_r.evaluate(0.0).R_d, np.eye(3))
    # wp1: yaw -180, pitch -64: the forward axis points South (-E2) and down
    fwd = figure_r.evaluate(10.0).R_d @ np.array([0.0, 1.0, 0.0])
    c64, s64 = math.cos(math.radians(64)), math.sin(math.radians(64))
    np.testing.assert_allclose(fwd, [0.0, -c64, -s64], atol=1e-9)


# ------------------------------------------------------------- minimum snap against an independent QP
def qp_min_snap(t: np.ndarray, values: np.ndarray, fixed: np.ndarray, continuity: int) -> np.ndarray:
    """Independent QP: coefficients (N, 8) in local physical time (t - t_k) minimising int snap^2.

    Equality constraints: the fixed knot derivatives, and continuity of derivatives 0..continuity at
    interior knots. Solved through the KKT system.
    """
    T = np.diff(t)
    N = T.size
    nv = 8 * N
    H = np.zeros((nv, nv))
    for k in range(N):
        for i in range(4, 8):
            for j in range(4, 8):
                H[8 * k + i, 8 * k + j] = falling(i, 4) * falling(j, 4) * T[k] ** (i + j - 7) / (i + j - 7)

    def row(k: int, n: int, tloc: float) -> np.ndarray:
        r = np.zeros(nv)
        for i in range(n, 8):
            r[8 * k + i] = falling(i, n) * tloc ** (i - n)
        return r

    A, b = [], []
    for knot in range(N + 1):
        for n in range(4):
            if fixed[knot, n]:
                if knot < N:
                    A.append(row(knot, n, 0.0))
                else:
                    A.append(row(N - 1, n, T[-1]))
                b.append(values[knot, n])
    for knot in range(1, N):
        for n in range(continuity + 1):
            A.append(row(knot - 1, n, T[knot - 1]) - row(knot, n, 0.0))
            b.append(0.0)
    A = np.array(A)
    b = np.array(b)
    m = A.shape[0]
    K = np.block([[2 * H, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([np.zeros(nv), b]))
    return sol[:nv].reshape(N, 8)


def eval_local(coef: np.ndarray, t_knots: np.ndarray, t: np.ndarray, n: int) -> np.ndarray:
    k = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, coef.shape[0] - 1)
    s = t - t_knots[k]
    return sum(coef[k, i] * falling(i, n) * s ** (i - n) for i in range(n, 8))


def gauss_snap_cost(spline: MinSnapSpline) -> float:
    x, w = np.polynomial.legendre.leggauss(8)
    total = 0.0
    for k in range(spline.n_segments):
        a, b = spline.t[k], spline.t[k + 1]
        tq = 0.5 * (b - a) * x + 0.5 * (a + b)
        total += 0.5 * (b - a) * np.sum(w * spline.evaluate(tq, 4)[4] ** 2)
    return total


def _free_interior_problem():
    t = np.array([0.0, 1.2, 2.0, 3.5, 4.1, 5.0])
    values = np.full((6, 4), np.nan)
    values[:, 0] = [0.3, 1.0, -0.5, 2.0, 1.5, -1.0]
    values[0, 1:] = [0.2, -0.1, 0.05]  # non-zero start derivatives
    values[-1, 1:] = 0.0
    fixed = np.zeros((6, 4), dtype=bool)
    fixed[:, 0] = True
    fixed[0] = fixed[-1] = True
    return t, values, fixed


def test_closed_form_matches_independent_qp_with_free_interior_derivatives():
    t, values, fixed = _free_interior_problem()
    spline = solve_min_snap(t, values, fixed)
    ts = np.linspace(t[0], t[-1], 997)
    for continuity in (3, 6):  # C^3 and C^6 QPs have the same optimum: min snap is C^6 by itself
        coef_qp = qp_min_snap(t, values, fixed, continuity)
        for n in range(5):
            ref = eval_local(coef_qp, t, ts, n)
            tol = 1e-6 * max(1, np.abs(ref).max())
            np.testing.assert_allclose(spline.evaluate(ts, 4)[n], ref, rtol=0, atol=tol)
    # coefficients too: QP local-time coefficients -> tau coefficients c_i = a_i T^i
    coef_qp = qp_min_snap(t, values, fixed, 3)
    T = np.diff(t)
    np.testing.assert_allclose(spline.coef, coef_qp * T[:, None] ** np.arange(8), atol=1e-6)


def test_closed_form_matches_qp_with_a_fixed_interior_velocity():
    t, values, fixed = _free_interior_problem()
    values[2, 1], fixed[2, 1] = 1.7, True
    values[3, 2], fixed[3, 2] = -3.0, True
    spline = solve_min_snap(t, values, fixed)
    assert math.isclose(spline.evaluate(t[2], 1)[1], 1.7, abs_tol=1e-9)
    assert math.isclose(spline.evaluate(t[3], 2)[2], -3.0, abs_tol=1e-9)
    coef_qp = qp_min_snap(t, values, fixed, 3)
    ts = np.linspace(t[0], t[-1], 500)
    for n in range(5):
        ref = eval_local(coef_qp, t, ts, n)
        np.testing.assert_allclose(spline.evaluate(ts, 4)[n], ref, atol=1e-6 * max(1, np.abs(ref).max()))


def test_free_solution_costs_no_more_than_the_zero_derivative_one_and_is_C6():
    t, values, fixed = _free_interior_problem()
    free = solve_min_snap(t, values, fixed)
    zero_vals = values.copy()
    zero_vals[1:-1, 1:] = 0.0
    stopped = solve_min_snap(t, zero_vals, np.ones_like(fixed))
    c_free, c_stop = gauss_snap_cost(free), gauss_snap_cost(stopped)
    assert c_free < c_stop  # strictly: these waypoints do not want to stop
    assert math.isclose(free.snap_cost(), c_free, rel_tol=1e-9)
    assert math.isclose(stopped.snap_cost(), c_stop, rel_tol=1e-9)
    # perturbing the free derivatives only increases the cost (it is the minimum)
    for _ in range(10):
        pert = free.evaluate(t, 3).T.copy()  # (knots, 4) optimal knot derivatives
        pert[1:-1, 1:] += RNG.normal(scale=0.05, size=(4, 3))
        pert[0], pert[-1] = values[0], values[-1]
        assert gauss_snap_cost(solve_min_snap(t, pert, np.ones_like(fixed))) > c_free
    # continuity of derivatives 0..6 at the interior knots (7th may jump)
    jumps7 = []
    for k in range(1, free.n_segments):
        for n in range(7):
            left = coef_derivative_at(free, k - 1, n, 1.0)
            right = coef_derivative_at(free, k, n, 0.0)
            assert math.isclose(left, right, rel_tol=1e-7, abs_tol=1e-7), (k, n, left, right)
        jumps7.append(abs(coef_derivative_at(free, k - 1, 7, 1.0) - coef_derivative_at(free, k, 7, 0.0)))
    assert max(jumps7) > 1e-3  # the test can tell a jump from continuity


def test_single_rest_to_rest_segment_is_the_hermite_polynomial():
    vals = np.array([[1.0, 0, 0, 0], [4.0, 0, 0, 0]])
    spl = solve_min_snap(np.array([0.0, 2.0]), vals, np.ones((2, 4), bool))
    tt = np.linspace(0, 2, 50)
    np.testing.assert_allclose(spl.evaluate(tt), hermite7_rest_to_rest(1.0, 4.0, 2.0, tt), atol=1e-12)


def test_spline_evaluation_shapes_and_clamping():
    t, values, fixed = _free_interior_problem()
    spl = solve_min_snap(t, values, fixed)
    assert spl.evaluate(1.0).shape == (5,)
    assert spl.evaluate(np.array([1.0, 2.0]), 2).shape == (3, 2)
    out = spl.evaluate(np.array([-1.0, 9.0]))
    np.testing.assert_allclose(out[0], [values[0, 0], values[-1, 0]], atol=1e-12)
    assert np.all(out[1:] == 0.0)
    # at t_0 itself the derivatives are the fixed non-zero start derivatives, not clamped
    np.testing.assert_allclose(spl.evaluate(0.0, 3), values[0], atol=1e-12)
    with pytest.raises(ValueError):
        spl.evaluate(1.0, 5)


# ----------------------------------------------------------------------------------- rejections
def _wp(t, x=(0.0, 0.0, 0.0), h=(0.0, 0.0, 0.0), **kw):
    return PoseWaypoint(t=t, x=np.array(x, dtype=float), h=np.array(h, dtype=float), **kw)


def test_rejects_degenerate_waypoint_lists():
    with pytest.raises(ValueError, match="at least 2"):
        PoseTrajectory.from_waypoints([])
    with pytest.raises(ValueError, match="at least 2"):
        PoseTrajectory.from_waypoints([_wp(0.0)])
    with pytest.raises(ValueError, match="same time"):
        PoseTrajectory.from_waypoints([_wp(0.0), _wp(1.0), _wp(1.0)])
    with pytest.raises(ValueError, match="increase"):
        PoseTrajectory.from_waypoints([_wp(0.0), _wp(2.0), _wp(1.0)])
    with pytest.raises(ValueError, match="PoseWaypoint"):
        PoseTrajectory.from_waypoints([_wp(0.0), (1.0, [0, 0, 0], [0, 0, 0])])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"t": float("nan")},
        {"t": float("inf")},
        {"t": "soon"},
        {"x": (0.0, np.nan, 0.0)},
        {"h": (np.inf, 0.0, 0.0)},
        {"x": (0.0, 0.0)},
        {"h": np.zeros((3, 1))},
        {"v": np.array([0.0, np.nan, 0.0])},
        {"a": np.zeros(4)},
        {"h_dddot": np.array([np.inf, 0, 0])},
        {"x": None},
    ],
)
def test_waypoint_rejects_bad_values(kwargs):
    args = {"t": 1.0, "x": (0.0, 0.0, 0.0), "h": (0.0, 0.0, 0.0)} | kwargs
    with pytest.raises(ValueError):
        PoseWaypoint(**args)


def test_solver_rejects_bad_input():
    ok_vals = np.zeros((3, 4))
    ok_fixed = np.ones((3, 4), dtype=bool)
    with pytest.raises(ValueError):
        solve_min_snap(np.array([0.0]), ok_vals[:1], ok_fixed[:1])
    with pytest.raises(ValueError):
        solve_min_snap(np.array([0.0, 1.0, 1.0]), ok_vals, ok_fixed)
    with pytest.raises(ValueError):
        solve_min_snap(np.array([0.0, np.nan, 2.0]), ok_vals, ok_fixed)
    with pytest.raises(ValueError):
        solve_min_snap(np.array([0.0, 1.0, 2.0]), ok_vals[:, :3], ok_fixed[:, :3])
    with pytest.raises(ValueError):
        solve_min_snap(np.array([0.0, 1.0, 2.0]), ok_vals, ok_fixed.astype(int))
    bad = ok_vals.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        solve_min_snap(np.array([0.0, 1.0, 2.0]), bad, ok_fixed)
    # NaN where the derivative is free is fine
    free = ok_fixed.copy()
    free[1, 1:] = False
    solve_min_snap(np.array([0.0, 1.0, 2.0]), np.where(free, ok_vals, np.nan), free)
    # under-determined: only the start value and velocity fixed
    under = np.zeros((3, 4), dtype=bool)
    under[0, :2] = True
    with pytest.raises(ValueError, match="undetermined"):
        solve_min_snap(np.array([0.0, 1.0, 2.0]), ok_vals, under)


def test_waypoint_arrays_are_copied_and_read_only():
    x = np.array([1.0, 2.0, 3.0])
    wp = PoseWaypoint(t=0, x=x, h=[0, 0, 0])
    x[0] = 99.0
    assert wp.x[0] == 1.0 and isinstance(wp.t, float)
    with pytest.raises(ValueError):
        wp.x[1] = 0.0


# ------------------------------------------------------------------------- attitude and body rates
def _tumbling_trajectory() -> PoseTrajectory:
    """All three angles moving, interior derivatives free, a given interior velocity and h rate."""
    return PoseTrajectory.from_waypoints(
        [
            _wp(0.0, (0, 0, 0), (0, 0, 0)),
            _wp(1.5, (1, -1, 2), (40, 25, -30), v=np.array([0.5, 0.0, 0.0])),
            _wp(3.0, (2, 0, 1), (-60, -40, 50), h_dot=np.array([-20.0, 10.0, 30.0])),
            _wp(4.0, (0, 1, 1), (-200, 10, 80)),
            _wp(6.0, (0, 0, 1), (-170, 0, 0), h_dot=np.array([5.0, 0.0, 0.0])),
        ]
    )


def test_interior_and_end_constraints_are_honoured():
    tr = _tumbling_trajectory()
    np.testing.assert_allclose(tr.evaluate(1.5).v, [0.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(tr.evaluate(3.0).h_dot, [-20.0, 10.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(tr.axes_many(np.array([6.0]), 1)[1, 0, 3:], [5.0, 0.0, 0.0], atol=1e-9)
    # free interior h rates at t = 4 are not zero (the solver used its freedom)
    assert np.linalg.norm(tr.evaluate(4.0).h_dot) > 1.0


def test_R_d_is_a_rotation_and_w_d_dw_d_match_finite_differences():
    tr = _tumbling_trajectory()
    dt = 1e-5
    for t in RNG.uniform(0.05, 5.95, size=40):
        sp, sp_p, sp_m = tr.evaluate(t), tr.evaluate(t + dt), tr.evaluate(t - dt)
        R = sp.R_d
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-12)
        Omega = R.T @ (sp_p.R_d - sp_m.R_d) / (2 * dt)  # ~ S(w_d)
        np.testing.assert_allclose(Omega, S(sp.w_d), atol=1e-6 * max(1.0, np.abs(sp.w_d).max()))
        np.testing.assert_allclose(S_inv(Omega), sp.w_d, atol=1e-6 * max(1.0, np.abs(sp.w_d).max()))
        dw_fd = (sp_p.w_d - sp_m.w_d) / (2 * dt)
        np.testing.assert_allclose(sp.dw_d, dw_fd, atol=1e-5 * max(1.0, np.abs(sp.dw_d).max()))
        # translational derivatives are consistent too
        np.testing.assert_allclose(sp.v, (sp_p.x - sp_m.x) / (2 * dt), atol=1e-7)
        np.testing.assert_allclose(sp.j, (sp_p.a - sp_m.a) / (2 * dt), atol=1e-5)


def test_evaluate_many_matches_evaluate_in_any_order():
    tr = _tumbling_trajectory()
    ts = RNG.permutation(np.concatenate([np.linspace(-1.0, 7.0, 81), tr.t_knots]))
    many = tr.evaluate_many(ts)
    assert many.R_d.shape == (ts.size, 3, 3) and many.w_d.shape == (ts.size, 3)
    for i, t in enumerate(ts):  # random order exercises the cached segment index
        one = tr.evaluate(t)
        for name in ("x", "v", "a", "j", "R_d", "w_d", "dw_d", "h", "h_dot", "h_ddot"):
            np.testing.assert_allclose(getattr(one, name), getattr(many, name)[i], atol=1e-10, err_msg=name)


def test_determinacy_is_decided_from_the_fixed_pairs_not_from_a_pivot():
    """The snap cost's null space is the global cubics: determined exactly when the fixed (knot, order)
    pairs pin a cubic (rank 4), whatever the knot spacing."""
    from flightstack.trajectory.minsnap import fixes_global_cubics

    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    vals = np.zeros((5, 4))
    cases = {  # fixed pairs -> determined?
        ((0, 0), (1, 0), (2, 0), (3, 0)): True,  # values at four knots: cubic interpolation
        ((0, 0), (1, 0), (2, 0)): False,  # three values leave a cubic through three points free
        ((0, 0), (0, 1), (0, 2), (0, 3)): True,  # all four derivatives at one knot
        ((0, 1), (1, 1), (2, 1), (3, 1), (4, 1)): False,  # velocities only: the constant is free
        ((0, 0), (4, 0), (0, 1), (4, 1)): True,  # both ends' value and velocity
        ((0, 0), (0, 1)): False,
        ((0, 3), (1, 3), (2, 3), (3, 3), (4, 3)): False,  # jerks leave the quadratics free
    }
    for pairs, determined in cases.items():
        fixed = np.zeros((5, 4), dtype=bool)
        for j, n in pairs:
            fixed[j, n] = True
        assert fixes_global_cubics(t, fixed) is determined, pairs
        if determined:
            solve_min_snap(t, vals, fixed)
        else:
            with pytest.raises(ValueError, match="undetermined"):
                solve_min_snap(t, vals, fixed)


def test_well_posed_problems_with_durations_1_to_1000_solve():
    """Rest-to-rest through pinned values, segment durations in a ratio of 1:1000 (the structural
    determinacy test admits them; a pivot-ratio test would not have to): the spline meets its values
    and is C^3 at the knots; a cubic pinned at four values over knots 1:10 apart is reproduced."""
    for t in (np.array([0.0, 1e-3, 1.001, 1.002]), np.array([0.0, 1.0, 1001.0, 1002.0])):
        vals = np.zeros((4, 4))
        vals[:, 0] = [0.0, 0.5, -1.0, 2.0]
        fixed = np.zeros((4, 4), dtype=bool)
        fixed[:, 0] = True
        fixed[[0, -1], :] = True
        sp = solve_min_snap(t, vals, fixed)
        np.testing.assert_allclose(sp.evaluate(t, 0)[0], vals[:, 0], atol=1e-9)
        for tk in t[1:-1]:
            eps = 1e-9 * tk
            left, right = sp.evaluate(tk - eps, 3), sp.evaluate(tk + eps, 3)
            assert np.all(np.isfinite(left)) and np.all(np.isfinite(right))
            np.testing.assert_allclose(left, right, rtol=1e-4, atol=1e-6 * np.abs(left).max())
    t = np.array([0.0, 0.1, 1.0, 1.1, 2.0])
    cubic = np.polynomial.Polynomial([0.3, -1.2, 0.7, 0.25])
    vals = np.stack([cubic.deriv(n)(t) if n else cubic(t) for n in range(4)], axis=1)
    fixed = np.zeros((5, 4), dtype=bool)
    fixed[[0, 1, 3, 4], 0] = True
    tt = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(solve_min_snap(t, vals, fixed).evaluate(tt, 0)[0], cubic(tt), atol=1e-8)
