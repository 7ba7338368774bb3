"""Attitude at the MAVLink boundary: quaternions (w, x, y, z) of body FRD in local NED, and their
ZYX Euler angles (yaw, pitch, roll) in degrees, as Appendix A.6's h."""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["quat_from_euler_deg", "euler_deg_from_quat"]


def quat_from_euler_deg(yaw: float, pitch: float, roll: float) -> list[float]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (FRD -> NED), angles in degrees; w >= 0."""
    y, p, r = (math.radians(a) / 2.0 for a in (yaw, pitch, roll))
    cy, sy, cp, sp, cr, sr = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
    return q if q[0] >= 0 else [-c for c in q]


def euler_deg_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """(yaw, pitch, roll) [deg] of a quaternion (w, x, y, z) FRD -> NED."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)
