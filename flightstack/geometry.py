"""Geometry on SO(3) and S^2 in the paper's notation (Appendix A.1, A.5).

All functions are compiled with numba (``cache=True``) and keep their plain-Python body reachable
as ``fn.py_func``. Vectors are float arrays of shape (3,), rotations (3, 3).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "S",
    "S_inv",
    "exp_so3",
    "exp_so3_into",
    "exp_axis_angle",
    "log_so3",
    "rotation_angle",
    "orthonormalize",
    "orthonormality_error",
    "psi0",
    "rot_x",
    "rot_y",
    "rot_z",
]


@njit(cache=True)
def S(r: np.ndarray) -> np.ndarray:
    """Cross-product map R^3 -> so(3), Eq. (A1): S(r) @ v == cross(r, v)."""
    out = np.zeros((3, 3))
    out[0, 1] = -r[2]
    out[0, 2] = r[1]
    out[1, 0] = r[2]
    out[1, 2] = -r[0]
    out[2, 0] = -r[1]
    out[2, 1] = r[0]
    return out


@njit(cache=True)
def S_inv(M: np.ndarray) -> np.ndarray:
    """Inverse of the cross-product map, Eq. (A1), applied to the skew part of M (3, 3)."""
    out = np.empty(3)
    out[0] = 0.5 * (M[2, 1] - M[1, 2])
    out[1] = 0.5 * (M[0, 2] - M[2, 0])
    out[2] = 0.5 * (M[1, 0] - M[0, 1])
    return out


@njit(cache=True)
def exp_axis_angle(a: float, xi: np.ndarray) -> np.ndarray:
    """Rodrigues exponential map, Eq. (A19): exp(a, xi) = 1 + S(xi) sin a + S(xi)^2 (1 - cos a).

    ``xi`` (3,) is a unit axis, ``a`` the angle [rad].
    """
    K = S(xi)
    return np.eye(3) + K * np.sin(a) + (K @ K) * (1.0 - np.cos(a))


@njit(cache=True, inline="always")
def exp_so3_into(p0: float, p1: float, p2: float, E: np.ndarray) -> None:
    """E (3, 3) = exp(S(p)) of the rotation vector p = (p0, p1, p2) [rad], written in place.

    Rodrigues, Eq. (A19) with a = |p| and xi = p / |p|, expanded in scalars (no temporaries, so the
    estimator's kernels inline it); the series near 0 avoids 0/0.
    """
    th2 = p0 * p0 + p1 * p1 + p2 * p2
    if th2 < 1e-12:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    E[0, 0] = 1.0 - b * (p1 * p1 + p2 * p2)
    E[1, 1] = 1.0 - b * (p0 * p0 + p2 * p2)
    E[2, 2] = 1.0 - b * (p0 * p0 + p1 * p1)
    E[0, 1] = -a * p2 + b * p0 * p1
    E[1, 0] = a * p2 + b * p0 * p1
    E[0, 2] = a * p1 + b * p0 * p2
    E[2, 0] = -a * p1 + b * p0 * p2
    E[1, 2] = -a * p0 + b * p1 * p2
    E[2, 1] = a * p0 + b * p1 * p2


@njit(cache=True)
def exp_so3(phi: np.ndarray) -> np.ndarray:
    """exp(S(phi)) (3, 3) of a rotation vector phi (3,) [rad] (``exp_so3_into``)."""
    E = np.empty((3, 3))
    exp_so3_into(phi[0], phi[1], phi[2], E)
    return E


@njit(cache=True)
def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector phi (3,) [rad] with exp_so3(phi) == R (3, 3), angle in [0, pi].

    The angle is atan2(|S_inv(R)|, (tr R - 1) / 2), well conditioned near 0 and pi (arccos of the
    trace alone loses half the digits near 0).
    """
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    w0 = 0.5 * (R[2, 1] - R[1, 2])
    w1 = 0.5 * (R[0, 2] - R[2, 0])
    w2 = 0.5 * (R[1, 0] - R[0, 1])
    s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    th = math.atan2(s, c)
    out = np.empty(3)
    if th < 1e-6:
        f = 1.0 + th * th / 6.0
        out[0], out[1], out[2] = w0 * f, w1 * f, w2 * f
        return out
    if math.pi - th < 1e-4:
        # near pi: the axis from the symmetric part (R + 1) / 2 = a a^T (up to O(pi - th)), its sign
        # from the skew part
        k = 0
        for j in range(1, 3):
            if R[j, j] > R[k, k]:
                k = j
        a0 = 0.5 * (R[0, k] + R[k, 0]) + (1.0 if k == 0 else 0.0)
        a1 = 0.5 * (R[1, k] + R[k, 1]) + (1.0 if k == 1 else 0.0)
        a2 = 0.5 * (R[2, k] + R[k, 2]) + (1.0 if k == 2 else 0.0)
        n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if a0 * w0 + a1 * w1 + a2 * w2 < 0.0:
            n = -n
        out[0], out[1], out[2] = th * a0 / n, th * a1 / n, th * a2 / n
        return out
    f = th / s
    out[0], out[1], out[2] = w0 * f, w1 * f, w2 * f
    return out


@njit(cache=True)
def rotation_angle(R: np.ndarray) -> float:
    """Total rotation angle [rad] of R (3, 3), robust near 0 and pi."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = np.linalg.norm(S_inv(R))
    return np.arctan2(s, c)


@njit(cache=True)
def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix to R (3, 3) (polar decomposition by SVD)."""
    U, _, Vt = np.linalg.svd(R)
    Q = U @ Vt
    if np.linalg.det(Q) < 0.0:
        U[:, 2] = -U[:, 2]
        Q = U @ Vt
    return Q


@njit(cache=True)
def orthonormality_error(R: np.ndarray) -> float:
    """max |R^T R - 1| of R (3, 3)."""
    return np.max(np.abs(R.T @ R - np.eye(3)))


@njit(cache=True)
def psi0(R0: np.ndarray, R0_d: np.ndarray) -> float:
    """Attitude error function, Eq. (35): Psi_0 = 2 - sqrt(1 + tr(R0_d^T R0)), in [0, 2]."""
    tr = np.trace(R0_d.T @ R0)
    return 2.0 - np.sqrt(max(0.0, 1.0 + tr))


def rot_x(a: float) -> np.ndarray:
    """Rotation by a [rad] about e1."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by a [rad] about e2."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by a [rad] about e3."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
