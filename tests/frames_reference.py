"""The Python arithmetic that flightstack.frames' compiled kernels replaced, kept as their oracles:
the attitude, body rate and acceleration of A.6's angles (``R0_w0_dw0_from_h_deg``, the
trajectories' 500 Hz evaluation) and the logger's quaternion (``quat_ned_frd``)."""

from __future__ import annotations

import math

import numpy as np

from flightstack.frames import R_ned_frd

_DEG = math.pi / 180.0


def R0_w0_dw0_from_h_deg(h, h_dot, h_ddot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """flightstack.frames.R0_w0_dw0_from_h_deg in Python floats (the scalar path it replaced)."""
    yaw, pitch, roll = (float(a) * _DEG for a in h)
    yd, pd, rd = (float(a) * _DEG for a in h_dot)
    ydd, pdd, rdd = (float(a) * _DEG for a in h_ddot)
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    # R_ned_frd = Rz Ry Rx entries
    r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r20, r21, r22 = -sp, cp * sr, cp * cr
    R0 = np.array([[r11, r10, -r12], [r01, r00, -r02], [-r21, -r20, r22]])
    # omega_frd = E @ [yd, pd, rd]
    p = -sp * yd + rd
    q = cp * sr * yd + cr * pd
    r = cp * cr * yd - sr * pd
    # d/dt omega_frd = E @ h_ddot + dE/dt @ h_dot
    dp = -sp * ydd + rdd - cp * pd * yd
    dq = cp * sr * ydd + cr * pdd + (-sp * sr * pd + cp * cr * rd) * yd - sr * rd * pd
    dr = cp * cr * ydd - sr * pdd + (-sp * cr * pd - cp * sr * rd) * yd - cr * rd * pd
    # RFU = P FRD: [q, p, -r]
    return R0, np.array([q, p, -r]), np.array([dq, dp, -dr])


def quat_ned_frd(R0) -> tuple[float, float, float, float]:
    """flightstack.frames.quat_ned_frd in Python floats, for any nested sequence."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R_ned_frd(R0)
    tr = m00 + m11 + m22
    c = (tr, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11)
    k = max(range(4), key=c.__getitem__)
    r = math.sqrt(max(1.0 + c[k], 1e-300))
    h = 0.5 / r
    if k == 0:
        q = (0.5 * r, (m21 - m12) * h, (m02 - m20) * h, (m10 - m01) * h)
    elif k == 1:
        q = ((m21 - m12) * h, 0.5 * r, (m01 + m10) * h, (m02 + m20) * h)
    elif k == 2:
        q = ((m02 - m20) * h, (m01 + m10) * h, 0.5 * r, (m12 + m21) * h)
    else:
        q = ((m10 - m01) * h, (m02 + m20) * h, (m12 + m21) * h, 0.5 * r)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
