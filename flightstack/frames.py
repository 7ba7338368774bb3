"""Frame conversions: the one module that converts between the paper's frames and MAVLink's.

Inside the stack (docs/frames.md) the paper's frames are used:

- inertial frame I: East-North-Up (E1 east, E2 north, E3 up, gravity -g E3);
- body-0 frame: Right-Forward-Up (^0e1 right, ^0e2 forward along leg 3, ^0e3 up);
  ``R0`` is ^I R_0 (body-0 RFU -> inertial ENU), ``w0`` is ^0 omega_0 (in RFU).

At the MAVLink boundary (PX4) the frames are local NED and body FRD. One permutation

    P = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]

maps both ENU -> NED and RFU -> FRD. P is a proper rotation (det P = +1, a half turn about
(E1 + E2)/sqrt(2)) and P = P^T = P^-1, so

    x_ned = P x_enu,    R_ned_frd = P R0 P,    omega_frd = P w0.

Euler angles (only at the edges; the stack itself uses rotation matrices) are aerospace ZYX angles
of FRD in NED: R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll), radians, positive pitch = nose up, positive
yaw = nose from North towards East. Appendix A.6's h = [yaw, pitch, roll] are these angles in degrees.

Sign found by computation (tests/test_frames.py): Section 5.3's 30 deg pitch "about ^0e1",
R0_d = [[1, 0, 0], [0, 0.866, 0.5], [0, -0.5, 0.866]] = rot_x(-30 deg), puts the forward axis ^0e2 at
[0, 0.866, -0.5] in ENU (nose down) and is ZYX pitch = -30 deg, yaw = roll = 0. A.6's pitch of -64 deg
is likewise nose down (towards the target on the ground).

Quaternions are (w, x, y, z), scalar first, unit norm, returned with w >= 0. A quaternion q represents
the rotation matrix R(q) that maps vectors from the rotated (body) frame to the reference frame, as
MAVLink's ATTITUDE_QUATERNION / SET_ATTITUDE_TARGET do for FRD -> NED.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypeAlias

import numpy as np
from numba import njit

from flightstack.pymath import hypot, pmax, pmin

__all__ = [
    "P",
    "enu_to_ned",
    "ned_to_enu",
    "R0_to_ned_frd",
    "ned_frd_to_R0",
    "body_rfu_to_frd",
    "frd_to_body_rfu",
    "quat_from_R",
    "R_from_quat",
    "quat_ned_frd_from_R0",
    "R0_from_quat_ned_frd",
    "R_from_euler_zyx",
    "euler_zyx_from_R",
    "h_deg_into",
    "R0_from_h_deg",
    "h_deg_from_R0",
    "euler_zyx_rate_matrix",
    "euler_zyx_rate_matrix_dot",
    "body_rate_frd_from_euler_rates",
    "euler_rates_from_body_rate_frd",
    "body_accel_frd_from_euler",
    "R0_w0_dw0_from_h_deg",
    "to_ned",
    "R_ned_frd",
    "quat_ned_frd",
    "yaw_ned",
]

#: a scalar angle / rate, or an array of them (broadcast together)
Scalar: TypeAlias = float | np.ndarray

#: ENU <-> NED and RFU <-> FRD permutation (proper rotation, symmetric, involutory).
P: np.ndarray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
P.setflags(write=False)

# P x == x[_PERM] * _SIGN  (x_ned = [x_n, x_e, -x_u] from x_enu = [x_e, x_n, x_u])
_PERM = np.array([1, 0, 2])
_SIGN = np.array([1.0, 1.0, -1.0])
# (P R P)[i, j] = _SIGN2[i, j] * R[_PERM[i], _PERM[j]]
_SIGN2 = np.outer(_SIGN, _SIGN)
_DEG = math.pi / 180.0


def _as_vec3(v: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    return a


def _as_mat3(R: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(R, dtype=float)
    if a.ndim < 2 or a.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {a.shape}")
    return a


# --------------------------------------------------------------------------------------- vectors
def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """Inertial ENU (..., 3) -> local NED (..., 3): x_ned = P x_enu. Any unit (m, m/s, ...)."""
    a = _as_vec3(v, "v")
    return a[..., _PERM] * _SIGN


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """Local NED (..., 3) -> inertial ENU (..., 3): x_enu = P x_ned (P is its own inverse)."""
    a = _as_vec3(v, "v")
    return a[..., _PERM] * _SIGN


def body_rfu_to_frd(w: np.ndarray) -> np.ndarray:
    """Body-0 RFU (..., 3) -> body FRD (..., 3), e.g. omega_frd = P w0 [rad/s]."""
    a = _as_vec3(w, "w")
    return a[..., _PERM] * _SIGN


def frd_to_body_rfu(w: np.ndarray) -> np.ndarray:
    """Body FRD (..., 3) -> body-0 RFU (..., 3), e.g. w0 = P omega_frd [rad/s]."""
    a = _as_vec3(w, "w")
    return a[..., _PERM] * _SIGN


# ------------------------------------------------------------------------------------- rotations
def R0_to_ned_frd(R0: np.ndarray) -> np.ndarray:
    """The paper's ^I R_0 (RFU -> ENU), (..., 3, 3) -> R_ned_frd (FRD -> NED) = P R0 P, (..., 3, 3)."""
    a = _as_mat3(R0, "R0")
    return a[..., _PERM[:, None], _PERM[None, :]] * _SIGN2


def ned_frd_to_R0(R: np.ndarray) -> np.ndarray:
    """R_ned_frd (FRD -> NED), (..., 3, 3) -> the paper's ^I R_0 (RFU -> ENU) = P R P, (..., 3, 3)."""
    a = _as_mat3(R, "R")
    return a[..., _PERM[:, None], _PERM[None, :]] * _SIGN2


# ----------------------------------------------------------------------------------- quaternions
def quat_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) = (w, x, y, z) with w >= 0 of a rotation matrix R (..., 3, 3).

    Shepperd's method (branch on the largest of w^2, x^2, y^2, z^2), robust at all angles.
    The input should be a rotation; the result is normalised.
    """
    R = _as_mat3(R, "R")
    batch = R.shape[:-2]
    Rf = R.reshape(-1, 3, 3)
    m00, m11, m22 = Rf[:, 0, 0], Rf[:, 1, 1], Rf[:, 2, 2]
    tr = m00 + m11 + m22
    # 4 q_k^2 - 1 style discriminants for each candidate pivot
    cand = np.stack([tr, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((Rf.shape[0], 4))
    d21 = Rf[:, 2, 1] - Rf[:, 1, 2]
    d02 = Rf[:, 0, 2] - Rf[:, 2, 0]
    d10 = Rf[:, 1, 0] - Rf[:, 0, 1]
    s01 = Rf[:, 0, 1] + Rf[:, 1, 0]
    s02 = Rf[:, 0, 2] + Rf[:, 2, 0]
    s12 = Rf[:, 1, 2] + Rf[:, 2, 1]
    r = np.sqrt(np.maximum(1.0 + cand[np.arange(Rf.shape[0]), k], 1e-300))  # = 2 |q_k|
    # pivot w
    i = k == 0
    q[i] = np.stack([0.5 * r[i], d21[i] / (2 * r[i]), d02[i] / (2 * r[i]), d10[i] / (2 * r[i])], -1)
    i = k == 1
    q[i] = np.stack([d21[i] / (2 * r[i]), 0.5 * r[i], s01[i] / (2 * r[i]), s02[i] / (2 * r[i])], -1)
    i = k == 2
    q[i] = np.stack([d02[i] / (2 * r[i]), s01[i] / (2 * r[i]), 0.5 * r[i], s12[i] / (2 * r[i])], -1)
    i = k == 3
    q[i] = np.stack([d10[i] / (2 * r[i]), s02[i] / (2 * r[i]), s12[i] / (2 * r[i]), 0.5 * r[i]], -1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[:, 0] < 0.0] *= -1.0
    return q.reshape(*batch, 4)


def R_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of a quaternion (..., 4) = (w, x, y, z); q is normalised first.

    Raises ValueError for a zero or non-finite quaternion.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"q must have shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-12):
        raise ValueError("quaternion must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_ned_frd_from_R0(R0: np.ndarray) -> np.ndarray:
    """MAVLink attitude quaternion (..., 4) (w, x, y, z; FRD -> NED; w >= 0) of the paper's R0 (..., 3, 3)."""
    return quat_from_R(R0_to_ned_frd(R0))


def R0_from_quat_ned_frd(q: np.ndarray) -> np.ndarray:
    """The paper's R0 = ^I R_0 (..., 3, 3) from a MAVLink attitude quaternion (..., 4) (FRD -> NED)."""
    return ned_frd_to_R0(R_from_quat(q))


# ---------------------------------------------------------------------------------- Euler angles
def _is_scalar(a: object) -> bool:
    return isinstance(a, float | int) or np.ndim(a) == 0


def _cos_sin(a: Scalar) -> tuple:
    """cos, sin of a scalar (math, fast) or of an array (numpy)."""
    if isinstance(a, float | int):  # includes numpy float64
        return math.cos(a), math.sin(a)
    if np.ndim(a) == 0:
        a = float(a)
        return math.cos(a), math.sin(a)
    a = np.asarray(a, dtype=float)
    return np.cos(a), np.sin(a)


def _matrix(rows: list[list], scalar: bool) -> np.ndarray:
    """(3, 3) from scalar entries, or (..., 3, 3) from broadcastable array entries."""
    if scalar:
        return np.array(rows, dtype=float)
    flat = np.broadcast_arrays(*[np.asarray(e, dtype=float) for r in rows for e in r])
    return np.stack(flat, axis=-1).reshape(flat[0].shape + (3, 3))


def _all_scalar(*xs: object) -> bool:
    return all(_is_scalar(x) for x in xs)


def R_from_euler_zyx(yaw: Scalar, pitch: Scalar, roll: Scalar) -> np.ndarray:
    """R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll), aerospace ZYX angles [rad] of FRD in NED.

    Scalars give (3, 3); arrays (broadcast together to shape B) give (*B, 3, 3).
    """
    cy, sy = _cos_sin(yaw)
    cp, sp = _cos_sin(pitch)
    cr, sr = _cos_sin(roll)
    return _matrix(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        _all_scalar(yaw, pitch, roll),
    )


def euler_zyx_from_R(R_ned_frd: np.ndarray) -> tuple[float, float, float]:
    """Aerospace ZYX angles (yaw, pitch, roll) [rad] of R_ned_frd (3, 3) (FRD -> NED).

    yaw, roll in (-pi, pi], pitch in [-pi/2, pi/2]. At the gimbal lock (|pitch| = pi/2) roll is set
    to 0 and the whole rotation about the vertical goes to yaw.
    """
    R = _as_mat3(R_ned_frd, "R_ned_frd")
    if R.shape != (3, 3):
        raise ValueError(f"R_ned_frd must have shape (3, 3), got {R.shape}")
    s = -R[2, 0]
    pitch = math.asin(min(1.0, max(-1.0, s)))
    if math.hypot(R[2, 1], R[2, 2]) < 1e-9:
        roll = 0.0
        # R = Rz(yaw) Ry(+-pi/2): its second column is Rz(yaw) e2 = [-sin yaw, cos yaw, 0]
        yaw = math.atan2(-R[0, 1], R[1, 1])
    else:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    return yaw, pitch, roll


@njit(cache=True)
def h_deg_into(R0: np.ndarray, out: np.ndarray) -> None:
    """Appendix A.6's h = [yaw, pitch, roll] [deg] of the paper's ^I R_0 into out (3,), compiled:
    ``euler_zyx_from_R(R0_to_ned_frd(R0))`` in degrees, bit for bit (the indices and signs of
    P R0 P written out; CPython's hypot and min/max, flightstack.pymath)."""
    s = R0[2, 1]  # -R_ned_frd[2, 0]
    pitch = math.asin(pmin(1.0, pmax(-1.0, s)))
    r21 = R0[2, 0] * -1.0  # R_ned_frd[2, 1]
    r22 = R0[2, 2]
    if hypot(r21, r22) < 1e-9:
        roll = 0.0
        yaw = math.atan2(-R0[1, 0], R0[0, 0])
    else:
        roll = math.atan2(r21, r22)
        yaw = math.atan2(R0[0, 1], R0[1, 1])
    k = 180.0 / math.pi
    out[0] = yaw * k
    out[1] = pitch * k
    out[2] = roll * k


def R0_from_h_deg(h: np.ndarray) -> np.ndarray:
    """The paper's R0 = ^I R_0 from Appendix A.6's h = [yaw, pitch, roll] [deg] (ZYX, FRD in NED).

    h (3,) gives (3, 3); h (..., 3) gives (..., 3, 3). R0 = P Rz(yaw) Ry(pitch) Rx(roll) P.
    Unwrapped angles (yaw = -540) are fine: only their sines and cosines enter.
    """
    h = _as_vec3(h, "h")
    if h.ndim == 1:
        # scalar fast path: P R P written out, (P R P)[i, j] = sign_i sign_j R[perm_i, perm_j]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_from_euler_zyx(
            math.radians(h[0]), math.radians(h[1]), math.radians(h[2])
        ).tolist()
        return np.array([[r11, r10, -r12], [r01, r00, -r02], [-r21, -r20, r22]])
    hr = np.radians(h)
    R = R_from_euler_zyx(hr[..., 0], hr[..., 1], hr[..., 2])
    return R[..., _PERM[:, None], _PERM[None, :]] * _SIGN2


def h_deg_from_R0(R0: np.ndarray) -> np.ndarray:
    """A.6-style h = [yaw, pitch, roll] [deg] (3,) of the paper's R0 (3, 3); principal values (wrapped):
    ``euler_zyx_from_R(R0_to_ned_frd(R0))`` in degrees, through the compiled ``h_deg_into``."""
    R = _as_mat3(R0, "R0")
    if R.shape != (3, 3):
        raise ValueError(f"R0 must have shape (3, 3), got {R.shape}")
    out = np.empty(3)
    h_deg_into(np.ascontiguousarray(R, dtype=float), out)
    return out


# ------------------------------------------------------------------------------- Euler rate maps
# Angle vectors are ordered as h: ypr = [yaw, pitch, roll] and ypr_dot = [yaw_dot, pitch_dot, roll_dot].
# Body rate of FRD in FRD components, for R = Rz(yaw) Ry(pitch) Rx(roll):
#   omega_frd = roll_dot e1 + Rx(roll)^T (pitch_dot e2 + Ry(pitch)^T yaw_dot e3) = E(pitch, roll) @ ypr_dot,
#   E = [[-sin p,          0,       1],
#        [ cos p sin r,  cos r,     0],
#        [ cos p cos r, -sin r,     0]]
# (S(omega_frd) = R^T dR/dt.) E is singular at cos p = 0 (gimbal lock).


def euler_zyx_rate_matrix(pitch: Scalar, roll: Scalar) -> np.ndarray:
    """E with omega_frd = E @ [yaw_dot, pitch_dot, roll_dot] (ZYX angles [rad], rates [rad/s]).

    omega_frd is the body rate of FRD relative to NED, in FRD components. Scalars give (3, 3),
    arrays of broadcast shape B give (*B, 3, 3).
    """
    cp, sp = _cos_sin(pitch)
    cr, sr = _cos_sin(roll)
    return _matrix([[-sp, 0.0, 1.0], [cp * sr, cr, 0.0], [cp * cr, -sr, 0.0]], _all_scalar(pitch, roll))


def euler_zyx_rate_matrix_dot(pitch: Scalar, roll: Scalar, pitch_dot: Scalar, roll_dot: Scalar) -> np.ndarray:
    """dE/dt of :func:`euler_zyx_rate_matrix` for rates pitch_dot, roll_dot [rad/s]; (3, 3) or (*B, 3, 3)."""
    cp, sp = _cos_sin(pitch)
    cr, sr = _cos_sin(roll)
    return _matrix(
        [
            [-cp * pitch_dot, 0.0, 0.0],
            [-sp * sr * pitch_dot + cp * cr * roll_dot, -sr * roll_dot, 0.0],
            [-sp * cr * pitch_dot - cp * sr * roll_dot, -cr * roll_dot, 0.0],
        ],
        _all_scalar(pitch, roll, pitch_dot, roll_dot),
    )


def body_rate_frd_from_euler_rates(ypr: np.ndarray, ypr_dot: np.ndarray) -> np.ndarray:
    """omega_frd (..., 3) [rad/s] = E(pitch, roll) @ ypr_dot; ypr = [yaw, pitch, roll] (..., 3) [rad]."""
    ypr = _as_vec3(ypr, "ypr")
    ypr_dot = _as_vec3(ypr_dot, "ypr_dot")
    E = euler_zyx_rate_matrix(ypr[..., 1], ypr[..., 2])
    return np.einsum("...ij,...j->...i", E, ypr_dot)


def euler_rates_from_body_rate_frd(ypr: np.ndarray, omega_frd: np.ndarray) -> np.ndarray:
    """[yaw_dot, pitch_dot, roll_dot] (3,) [rad/s] from omega_frd (3,) [rad/s]; singular at cos(pitch) = 0.

    Raises ValueError within 1e-9 of the gimbal lock.
    """
    pitch, roll = float(ypr[1]), float(ypr[2])
    cp = math.cos(pitch)
    if abs(cp) < 1e-9:
        raise ValueError("Euler rates undefined at the ZYX gimbal lock (|pitch| = 90 deg)")
    sp, cr, sr = math.sin(pitch), math.cos(roll), math.sin(roll)
    p, q, r = (float(c) for c in omega_frd)
    yaw_dot = (sr * q + cr * r) / cp
    pitch_dot = cr * q - sr * r
    roll_dot = p + sp * yaw_dot
    return np.array([yaw_dot, pitch_dot, roll_dot])


def body_accel_frd_from_euler(ypr: np.ndarray, ypr_dot: np.ndarray, ypr_ddot: np.ndarray) -> np.ndarray:
    """d/dt omega_frd (..., 3) [rad/s^2] = E @ ypr_ddot + dE/dt @ ypr_dot (angles [rad], rates [rad/s^n])."""
    ypr = _as_vec3(ypr, "ypr")
    ypr_dot = _as_vec3(ypr_dot, "ypr_dot")
    ypr_ddot = _as_vec3(ypr_ddot, "ypr_ddot")
    E = euler_zyx_rate_matrix(ypr[..., 1], ypr[..., 2])
    Ed = euler_zyx_rate_matrix_dot(ypr[..., 1], ypr[..., 2], ypr_dot[..., 1], ypr_dot[..., 2])
    return np.einsum("...ij,...j->...i", E, ypr_ddot) + np.einsum("...ij,...j->...i", Ed, ypr_dot)


def R0_w0_dw0_from_h_deg(
    h: Sequence[float], h_dot: Sequence[float], h_ddot: Sequence[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Attitude, body rate and body acceleration of body 0 from A.6 angles and their rates (scalar path).

    h = [yaw, pitch, roll] [deg] (ZYX, FRD in NED, may be unwrapped), h_dot [deg/s], h_ddot [deg/s^2],
    each a length-3 sequence. Returns (R0 (3, 3), w0 (3,) [rad/s], dw0 (3,) [rad/s^2]):

        R0  = P Rz(yaw) Ry(pitch) Rx(roll) P                      (^I R_0, RFU -> ENU)
        w0  = P E(pitch, roll) h_dot                              (^0 omega_0, RFU)
        dw0 = P (E(pitch, roll) h_ddot + dE/dt h_dot)             (d/dt ^0 omega_0, RFU)

    with S(w0) = R0^T dR0/dt. The arithmetic is ``pose_from_h_deg_into``'s, the trajectories' compiled
    500 Hz evaluation.
    """
    D = np.zeros((4, 6))
    D[0, 3:], D[1, 3:], D[2, 3:] = h, h_dot, h_ddot
    out = np.empty(15)
    pose_from_h_deg_into(D, out)
    return out[0:9].reshape(3, 3), out[9:12], out[12:15]


@njit(cache=True)
def pose_from_h_deg_into(D: np.ndarray, out: np.ndarray) -> None:
    """``R0_w0_dw0_from_h_deg`` in one compiled call, for the trajectories' 500 Hz evaluation: D (4, 6)
    rows the derivatives 0..3 of (x1, x2, x3, yaw, pitch, roll) (h in columns 3:6, [deg], [deg/s],
    [deg/s^2]); out (15,) gets R0 (row-major 9), w0 (3) and dw0 (3)."""
    d = _DEG
    yaw, pitch, roll = D[0, 3] * d, D[0, 4] * d, D[0, 5] * d
    yd, pd, rd = D[1, 3] * d, D[1, 4] * d, D[1, 5] * d
    ydd, pdd, rdd = D[2, 3] * d, D[2, 4] * d, D[2, 5] * d
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r20, r21, r22 = -sp, cp * sr, cp * cr
    out[0], out[1], out[2] = r11, r10, -r12
    out[3], out[4], out[5] = r01, r00, -r02
    out[6], out[7], out[8] = -r21, -r20, r22
    p = -sp * yd + rd
    q = cp * sr * yd + cr * pd
    r = cp * cr * yd - sr * pd
    dp = -sp * ydd + rdd - cp * pd * yd
    dq = cp * sr * ydd + cr * pdd + (-sp * sr * pd + cp * cr * rd) * yd - sr * rd * pd
    dr = cp * cr * ydd - sr * pdd + (-sp * cr * pd - cp * sr * rd) * yd - cr * rd * pd
    out[9], out[10], out[11] = q, p, -r
    out[12], out[13], out[14] = dq, dp, -dr


# --- scalar fast paths: one vector or matrix in plain floats, for per-sample writers (the logger) ---------
# The permutation P as index and sign: (P x)[i] = _S[i] * x[_I[i]], derived from P (the one definition);
# tests check these against enu_to_ned, body_rfu_to_frd, R0_to_ned_frd and quat_ned_frd_from_R0.
_I = tuple(int(np.argmax(np.abs(row))) for row in P)
_S = tuple(float(P[i, _I[i]]) for i in range(3))
if sorted(_I) != [0, 1, 2] or any(abs(abs(x) - 1.0) > 0 for x in _S):
    raise ImportError("P is not a signed permutation")


def to_ned(v: Any) -> tuple[float, float, float]:
    """P v for one 3-vector: ENU -> NED (x_ned = P x_enu) or RFU -> FRD (omega_frd = P w0)."""
    a = v.tolist() if isinstance(v, np.ndarray) else list(v)
    return (_S[0] * a[_I[0]], _S[1] * a[_I[1]], _S[2] * a[_I[2]])


def R_ned_frd(R0: Any) -> list[list[float]]:
    """P R0 P (FRD -> NED) of the paper's R0 = ^I R_0 (RFU -> ENU), as nested lists."""
    m = R0.tolist() if isinstance(R0, np.ndarray) else [list(r) for r in R0]
    return [[_S[i] * _S[j] * m[_I[i]][_I[j]] for j in range(3)] for i in range(3)]


def quat_ned_frd(R0: Any) -> tuple[float, float, float, float]:
    """(w, x, y, z), w >= 0, unit, of R_ned_frd = P R0 P for the paper's R0 = ^I R_0 (3, 3).

    The same Shepperd extraction as :func:`flightstack.frames.quat_from_R` (pivot on the largest of
    w^2, x^2, y^2, z^2), for one matrix in one compiled call (``quat_ned_frd_into``), far cheaper
    than frames' batch form (docs/measured.md, Costs).
    """
    m = np.ascontiguousarray(R0, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"quat_ned_frd: R0 must be (3, 3), got {m.shape}")
    out = np.empty(4)
    quat_ned_frd_into(m, out)
    return tuple(out.tolist())


@njit(cache=True)
def quat_ned_frd_into(R0: np.ndarray, out: np.ndarray) -> None:
    """``quat_ned_frd`` of one float64 (3, 3) R0 into out (4,)."""
    m00, m01, m02 = R0[_I[0], _I[0]] * (_S[0] * _S[0]), R0[_I[0], _I[1]] * (_S[0] * _S[1]), \
        R0[_I[0], _I[2]] * (_S[0] * _S[2])
    m10, m11, m12 = R0[_I[1], _I[0]] * (_S[1] * _S[0]), R0[_I[1], _I[1]] * (_S[1] * _S[1]), \
        R0[_I[1], _I[2]] * (_S[1] * _S[2])
    m20, m21, m22 = R0[_I[2], _I[0]] * (_S[2] * _S[0]), R0[_I[2], _I[1]] * (_S[2] * _S[1]), \
        R0[_I[2], _I[2]] * (_S[2] * _S[2])
    tr = m00 + m11 + m22
    c0, c1, c2, c3 = tr, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11
    k, ck = 0, c0  # the first largest, as max() picks
    if c1 > ck:
        k, ck = 1, c1
    if c2 > ck:
        k, ck = 2, c2
    if c3 > ck:
        k, ck = 3, c3
    r = math.sqrt(pmax(1.0 + ck, 1e-300))
    h = 0.5 / r
    if k == 0:
        q0, q1, q2, q3 = 0.5 * r, (m21 - m12) * h, (m02 - m20) * h, (m10 - m01) * h
    elif k == 1:
        q0, q1, q2, q3 = (m21 - m12) * h, 0.5 * r, (m01 + m10) * h, (m02 + m20) * h
    elif k == 2:
        q0, q1, q2, q3 = (m02 - m20) * h, (m01 + m10) * h, 0.5 * r, (m12 + m21) * h
    else:
        q0, q1, q2, q3 = (m10 - m01) * h, (m02 + m20) * h, (m12 + m21) * h, 0.5 * r
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if q0 < 0.0:
        n = -n
    out[0], out[1], out[2], out[3] = q0 / n, q1 / n, q2 / n, q3 / n


def yaw_ned(R0: Any) -> float:
    """Yaw [rad] (ZYX, of FRD in NED) of the paper's R0: atan2(R_ned[1][0], R_ned[0][0])."""
    m = R0.tolist() if isinstance(R0, np.ndarray) else R0
    r00 = m[_I[0]][_I[0]]  # _S[0]^2 = 1
    r10 = _S[1] * _S[0] * m[_I[1]][_I[0]]
    return math.atan2(r10, r00)
