"""Tests of flightstack.frames: ENU/NED, RFU/FRD, quaternions, ZYX Euler angles and rate maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack import frames as fr
from flightstack.geometry import S, S_inv, exp_so3, rot_x, rot_y, rot_z

RNG = np.random.default_rng(20240611)


def random_rotations(n: int) -> np.ndarray:
    return np.array([exp_so3(RNG.normal(size=3) * 1.5) for _ in range(n)])


def test_P_is_a_proper_involutory_rotation():
    P = fr.P
    assert np.array_equal(P, P.T)
    np.testing.assert_allclose(P @ P, np.eye(3), atol=0)
    assert math.isclose(np.linalg.det(P), 1.0)
    # P is the half turn about (E1 + E2)/sqrt(2)
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    np.testing.assert_allclose(exp_so3(math.pi * axis), P, atol=1e-12)
    with pytest.raises(ValueError):
        P[0, 0] = 1.0  # read only


def test_vector_maps_match_P_and_round_trip():
    v = RNG.normal(size=(5, 4, 3))
    np.testing.assert_allclose(fr.enu_to_ned(v), v @ fr.P.T, atol=0)
    np.testing.assert_allclose(fr.body_rfu_to_frd(v), v @ fr.P.T, atol=0)
    np.testing.assert_allclose(fr.ned_to_enu(fr.enu_to_ned(v)), v, atol=0)
    np.testing.assert_allclose(fr.frd_to_body_rfu(fr.body_rfu_to_frd(v)), v, atol=0)
    # ENU east [1, 0, 0] is NED [0, 1, 0]; up is NED -down
    np.testing.assert_array_equal(fr.enu_to_ned(np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(fr.enu_to_ned(np.array([0.0, 0.0, 2.0])), [0.0, 0.0, -2.0])
    # body: forward (RFU e2) is FRD e1, up (RFU e3) is FRD -e3
    np.testing.assert_array_equal(fr.body_rfu_to_frd(np.array([0.0, 1.0, 0.0])), [1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        fr.enu_to_ned(np.zeros(4))


def test_rotation_maps_match_P_R_P_and_are_consistent_with_vectors():
    Rs = random_rotations(6)
    out = fr.R0_to_ned_frd(Rs)
    for R0, Rn in zip(Rs, out, strict=True):
        np.testing.assert_allclose(Rn, fr.P @ R0 @ fr.P, atol=1e-15)
        # a body vector mapped both ways gives the same inertial vector
        b = RNG.normal(size=3)
        np.testing.assert_allclose(Rn @ fr.body_rfu_to_frd(b), fr.enu_to_ned(R0 @ b), atol=1e-12)
        # body rates: S(w_frd) = Rn^T dRn/dt with dR0 = R0 S(w0)
        w0 = RNG.normal(size=3)
        dRn = fr.P @ (R0 @ S(w0)) @ fr.P
        np.testing.assert_allclose(S_inv(Rn.T @ dRn), fr.body_rfu_to_frd(w0), atol=1e-12)
    np.testing.assert_allclose(fr.ned_frd_to_R0(out), Rs, atol=1e-15)


def test_quaternion_known_values():
    np.testing.assert_allclose(fr.quat_from_R(np.eye(3)), [1, 0, 0, 0], atol=1e-15)
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    # +90 deg about z
    np.testing.assert_allclose(fr.quat_from_R(rot_z(math.pi / 2)), [c, 0, 0, s], atol=1e-15)
    np.testing.assert_allclose(fr.R_from_quat(np.array([c, 0, 0, s])), rot_z(math.pi / 2), atol=1e-15)
    # +60 deg about x: (cos 30, sin 30, 0, 0)
    np.testing.assert_allclose(fr.quat_from_R(rot_x(math.pi / 3)), [math.sqrt(3) / 2, 0.5, 0, 0], atol=1e-15)
    # 180 deg about y: w = 0, x = z = 0, y = +-1 (sign convention w >= 0 leaves y's sign, check |y|)
    q = fr.quat_from_R(rot_y(math.pi))
    np.testing.assert_allclose(np.abs(q), [0, 0, 1, 0], atol=1e-15)
    # 180 deg about (x + y)/sqrt 2 is P
    np.testing.assert_allclose(np.abs(fr.quat_from_R(fr.P)), [0, c, c, 0], atol=1e-15)
    # un-normalised input is normalised
    np.testing.assert_allclose(fr.R_from_quat(np.array([2.0, 0, 0, 0])), np.eye(3), atol=0)
    with pytest.raises(ValueError):
        fr.R_from_quat(np.zeros(4))
    with pytest.raises(ValueError):
        fr.R_from_quat(np.array([1.0, np.nan, 0, 0]))


def test_quaternion_round_trips_and_sign_convention():
    Rs = random_rotations(200)
    # include angles near pi, where the w pivot is not taken
    near_pi = [exp_so3((math.pi - 1e-7) * v / np.linalg.norm(v)) for v in RNG.normal(size=(20, 3))]
    Rs = np.concatenate([Rs, near_pi])
    q = fr.quat_from_R(Rs)
    assert q.shape == (220, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(fr.R_from_quat(q), Rs, atol=1e-12)
    # quaternion -> R -> quaternion with q_w >= 0 canonicalisation
    q2 = RNG.normal(size=(50, 4))
    q2 /= np.linalg.norm(q2, axis=1, keepdims=True)
    q2[q2[:, 0] < 0] *= -1
    np.testing.assert_allclose(fr.quat_from_R(fr.R_from_quat(q2)), q2, atol=1e-12)
    # the quaternion rotates vectors as R: v' = q v q*
    qi = q[3]
    v = RNG.normal(size=3)
    w, u = qi[0], qi[1:]
    v_rot = v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))
    np.testing.assert_allclose(v_rot, Rs[3] @ v, atol=1e-12)
    # MAVLink helpers
    R0 = Rs[7]
    np.testing.assert_allclose(fr.R0_from_quat_ned_frd(fr.quat_ned_frd_from_R0(R0)), R0, atol=1e-12)


def test_euler_zyx_definition_and_round_trip():
    for _ in range(200):
        yaw, roll = RNG.uniform(-math.pi, math.pi, size=2)
        pitch = RNG.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        R = fr.R_from_euler_zyx(yaw, pitch, roll)
        np.testing.assert_allclose(R, rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), atol=1e-14)
        np.testing.assert_allclose(fr.euler_zyx_from_R(R), (yaw, pitch, roll), atol=1e-9)
    # gimbal lock: R is still reproduced
    for pitch in (math.pi / 2, -math.pi / 2):
        R = fr.R_from_euler_zyx(0.3, pitch, -0.5)
        y, p, r = fr.euler_zyx_from_R(R)
        assert r == 0.0 and math.isclose(p, pitch)
        np.testing.assert_allclose(fr.R_from_euler_zyx(y, p, r), R, atol=1e-9)


def test_section_5_3_pitch_about_e1_is_minus_30_deg_zyx_pitch_nose_down():
    R0_d = np.array([[1.0, 0.0, 0.0], [0.0, 0.8660, 0.5000], [0.0, -0.5000, 0.8660]])
    # it is a rotation about ^0e1 (body right axis) by -30 deg
    np.testing.assert_allclose(R0_d, rot_x(math.radians(-30.0)), atol=3e-5)
    yaw, pitch, roll = fr.euler_zyx_from_R(fr.R0_to_ned_frd(R0_d))
    assert math.isclose(math.degrees(pitch), -30.0, abs_tol=3e-3)
    assert abs(yaw) < 1e-12 and abs(roll) < 1e-12
    # negative pitch is nose down: the forward axis ^0e2 has a negative Up component
    assert (R0_d @ np.array([0.0, 1.0, 0.0]))[2] < 0
    R0_h = fr.R0_from_h_deg(np.array([0.0, -30.0, 0.0]))
    np.testing.assert_allclose(R0_h, rot_x(math.radians(-30)), atol=1e-15)
    np.testing.assert_allclose(fr.h_deg_from_R0(R0_d), [0.0, -30.0, 0.0], atol=3e-3)


def test_yaw_plus_90_ned_points_nose_east():
    R0 = fr.R0_from_h_deg(np.array([90.0, 0.0, 0.0]))
    forward_enu = R0 @ np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(forward_enu, [1.0, 0.0, 0.0], atol=1e-15)  # East
    np.testing.assert_allclose(R0 @ np.array([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0], atol=1e-15)  # up stays up
    # yaw +90 in NED (clockwise seen from above) is -90 deg about E3 (Up)
    np.testing.assert_allclose(R0, rot_z(-math.pi / 2), atol=1e-15)
    # A.6's unwrapped yaw: -540 is the same attitude as 180 (nose South)
    R_unwrapped = fr.R0_from_h_deg(np.array([-540.0, -64.0, 0.0]))
    np.testing.assert_allclose(R_unwrapped, fr.R0_from_h_deg(np.array([180.0, -64.0, 0.0])), atol=1e-12)
    np.testing.assert_allclose(fr.R0_from_h_deg(np.zeros(3)), np.eye(3), atol=0)
    with pytest.raises(ValueError):
        fr.R0_from_h_deg(np.zeros(2))


def test_h_deg_round_trip():
    for _ in range(50):
        h = np.array([RNG.uniform(-179, 179), RNG.uniform(-89, 89), RNG.uniform(-179, 179)])
        np.testing.assert_allclose(fr.h_deg_from_R0(fr.R0_from_h_deg(h)), h, atol=1e-8)


def _R_of_ypr(ypr):
    return fr.R_from_euler_zyx(*ypr)


def test_euler_rate_map_against_finite_differences():
    dt = 1e-6
    for _ in range(30):
        ypr = RNG.uniform(-1.2, 1.2, size=3)
        ypr_dot = RNG.normal(size=3)
        ypr_ddot = RNG.normal(size=3)

        def angles(t, ypr=ypr, ypr_dot=ypr_dot, ypr_ddot=ypr_ddot):
            return ypr + ypr_dot * t + 0.5 * ypr_ddot * t * t

        R = _R_of_ypr(ypr)
        dR = (_R_of_ypr(angles(dt)) - _R_of_ypr(angles(-dt))) / (2 * dt)
        w = fr.body_rate_frd_from_euler_rates(ypr, ypr_dot)
        np.testing.assert_allclose(R.T @ dR, S(w), atol=1e-8)
        # inverse map
        np.testing.assert_allclose(fr.euler_rates_from_body_rate_frd(ypr, w), ypr_dot, atol=1e-12)
        # derivative of the body rate
        w_p = fr.body_rate_frd_from_euler_rates(angles(dt), ypr_dot + ypr_ddot * dt)
        w_m = fr.body_rate_frd_from_euler_rates(angles(-dt), ypr_dot - ypr_ddot * dt)
        np.testing.assert_allclose(
            fr.body_accel_frd_from_euler(ypr, ypr_dot, ypr_ddot), (w_p - w_m) / (2 * dt), atol=1e-7
        )
        # dE/dt against finite differences of E
        Ed = fr.euler_zyx_rate_matrix_dot(ypr[1], ypr[2], ypr_dot[1], ypr_dot[2])
        Ep = fr.euler_zyx_rate_matrix(*(ypr[1:] + ypr_dot[1:] * dt))
        Em = fr.euler_zyx_rate_matrix(*(ypr[1:] - ypr_dot[1:] * dt))
        np.testing.assert_allclose(Ed, (Ep - Em) / (2 * dt), atol=1e-8)
    with pytest.raises(ValueError):
        fr.euler_rates_from_body_rate_frd(np.array([0.0, math.pi / 2, 0.0]), np.ones(3))


def test_pure_yaw_rate_is_about_body_down_axis():
    # yaw_dot alone at zero pitch and roll is a rate about FRD e3 (down), i.e. about -RFU e3
    w_frd = fr.body_rate_frd_from_euler_rates(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(w_frd, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(fr.frd_to_body_rfu(w_frd), [0.0, 0.0, -1.0])


def test_batch_euler_functions_match_the_scalar_ones():
    ypr = RNG.uniform(-1.4, 1.4, size=(7, 3))
    ypr_dot = RNG.normal(size=(7, 3))
    ypr_ddot = RNG.normal(size=(7, 3))
    Rb = fr.R_from_euler_zyx(ypr[:, 0], ypr[:, 1], ypr[:, 2])
    R0b = fr.R0_from_h_deg(np.degrees(ypr))
    Eb = fr.euler_zyx_rate_matrix(ypr[:, 1], ypr[:, 2])
    Edb = fr.euler_zyx_rate_matrix_dot(ypr[:, 1], ypr[:, 2], ypr_dot[:, 1], ypr_dot[:, 2])
    wb = fr.body_rate_frd_from_euler_rates(ypr, ypr_dot)
    dwb = fr.body_accel_frd_from_euler(ypr, ypr_dot, ypr_ddot)
    assert Rb.shape == R0b.shape == Eb.shape == Edb.shape == (7, 3, 3) and wb.shape == dwb.shape == (7, 3)
    for i in range(7):
        y, p, r = (float(a) for a in ypr[i])
        np.testing.assert_allclose(Rb[i], fr.R_from_euler_zyx(y, p, r), atol=1e-15)
        np.testing.assert_allclose(R0b[i], fr.P @ fr.R_from_euler_zyx(y, p, r) @ fr.P, atol=1e-15)
        np.testing.assert_allclose(R0b[i], fr.R0_from_h_deg(np.degrees(ypr[i])), atol=1e-15)
        np.testing.assert_allclose(Eb[i], fr.euler_zyx_rate_matrix(p, r), atol=1e-15)
        np.testing.assert_allclose(wb[i], fr.euler_zyx_rate_matrix(p, r) @ ypr_dot[i], atol=1e-14)
        Ed = fr.euler_zyx_rate_matrix_dot(p, r, float(ypr_dot[i, 1]), float(ypr_dot[i, 2]))
        np.testing.assert_allclose(Edb[i], Ed, atol=1e-15)
        dw = fr.euler_zyx_rate_matrix(p, r) @ ypr_ddot[i] + Ed @ ypr_dot[i]
        np.testing.assert_allclose(dwb[i], dw, atol=1e-14)


def test_scalar_setpoint_path_matches_the_general_maps():
    for _ in range(50):
        h = RNG.uniform(-600, 200, size=3)
        h[1] = RNG.uniform(-85, 85)
        hd, hdd = RNG.normal(scale=30, size=3), RNG.normal(scale=30, size=3)
        R0, w0, dw0 = fr.R0_w0_dw0_from_h_deg(h, hd, hdd)
        np.testing.assert_allclose(R0, fr.R0_from_h_deg(h), atol=1e-14)
        ypr, ypr_d, ypr_dd = np.radians(h), np.radians(hd), np.radians(hdd)
        w_ref = fr.frd_to_body_rfu(fr.body_rate_frd_from_euler_rates(ypr, ypr_d))
        np.testing.assert_allclose(w0, w_ref, atol=1e-13)
        dw_ref = fr.frd_to_body_rfu(fr.body_accel_frd_from_euler(ypr, ypr_d, ypr_dd))
        np.testing.assert_allclose(dw0, dw_ref, atol=1e-13)
        # S(w0) = R0^T dR0/dt in the paper's frames, by finite differences along the angle path
        dt = 1e-6
        Rp = fr.R0_from_h_deg(h + hd * dt + 0.5 * hdd * dt * dt)
        Rm = fr.R0_from_h_deg(h - hd * dt + 0.5 * hdd * dt * dt)
        np.testing.assert_allclose(R0.T @ (Rp - Rm) / (2 * dt), S(w0), atol=1e-7)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_compiled_h_is_the_python_composition_bit_for_bit(seed: int) -> None:
    """h_deg_from_R0 (compiled: h_deg_into, which the setpoint shaper calls at the pose rate) against
    euler_zyx_from_R(R0_to_ned_frd(R0)) in degrees, over random rotations and at the gimbal lock."""
    rng = np.random.default_rng(seed)
    locked = 0
    for k in range(20000):
        if k % 3:
            R0 = fr.R0_from_h_deg(rng.uniform(-400.0, 400.0, 3))
        else:  # right angles: pitch +-90 (gimbal lock), level, upside down
            R0 = fr.R0_from_h_deg(rng.choice([-180.0, -90.0, 0.0, 90.0, 180.0], 3))
        ref = np.degrees(np.array(fr.euler_zyx_from_R(fr.R0_to_ned_frd(R0))))
        assert np.array_equal(fr.h_deg_from_R0(R0), ref), R0
        locked += abs(abs(ref[1]) - 90.0) < 1e-6
    assert locked > 1000


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_compiled_pose_from_h_is_the_scalar_path_bit_for_bit(seed: int) -> None:
    """frames.pose_from_h_deg_into (the trajectories' compiled evaluation) against
    the Python arithmetic it replaced (tests/frames_reference.py) over random angles (unwrapped,
    gimbal lock included) and rates."""
    from flightstack.frames import pose_from_h_deg_into
    from tests.frames_reference import R0_w0_dw0_from_h_deg

    rng = np.random.default_rng(seed)
    out = np.empty(15)
    for k in range(500):
        D = rng.normal(scale=200.0, size=(4, 6))
        if k % 50 == 0:
            D[0, 4] = 90.0 * rng.choice([-1.0, 1.0])  # pitch at gimbal lock
        pose_from_h_deg_into(D, out)
        R0, w0, dw0 = R0_w0_dw0_from_h_deg(D[0, 3:].tolist(), D[1, 3:].tolist(), D[2, 3:].tolist())
        assert np.array_equal(out[0:9].reshape(3, 3), R0) and np.array_equal(out[9:12], w0)
        assert np.array_equal(out[12:15], dw0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_compiled_quaternion_is_the_scalar_path_bit_for_bit(seed: int) -> None:
    """The logger's quat_ned_frd (compiled) against its Python arithmetic (tests/frames_reference.py),
    over random rotations and the pivots' edge cases (half turns about each axis, the identity)."""
    from scipy.spatial.transform import Rotation

    from flightstack.frames import quat_ned_frd
    from tests.frames_reference import quat_ned_frd as quat_ned_frd_scalar

    Rs = list(Rotation.random(400, random_state=seed).as_matrix())
    Rs += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for R in Rs:
        R = np.ascontiguousarray(R)
        assert quat_ned_frd(R) == quat_ned_frd_scalar(R.tolist())
