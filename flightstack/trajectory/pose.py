"""Minimum-snap pose trajectories: waypoints -> 6 scalar axes -> pose setpoints (Section 5.2, Appendix A.6).

Position lives in the paper's inertial frame I (ENU) [m]. Attitude waypoints are Appendix A.6's
h = [yaw, pitch, roll] [deg]: aerospace ZYX Euler angles of body FRD in local NED, *unwrapped*: the six
scalar axes (x1, x2, x3, yaw, pitch, roll) are interpolated as numbers, so a yaw of 0 -> -180 -> -270
turns the way the numbers go and never wraps. The setpoint's attitude is the paper's ^I R_0^{0_d}
(RFU -> ENU), built by :func:`flightstack.frames.R0_from_h_deg`; its body rate ^0 omega_{0_d} and
acceleration come from h, h_dot, h_ddot through the ZYX Euler-rate map:

    omega_frd = E(pitch, roll) h_dot,         d/dt omega_frd = E h_ddot + dE/dt h_dot,
    ^0 omega_{0_d} = P omega_frd,             ^0 omega_dot_{0_d} = P d/dt omega_frd,

which satisfy S(^0 omega_{0_d}) = R_d^T dR_d/dt (Eq. (36b)'s feed-forward, A.4's ^0 omega_dot_{0_d}).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flightstack import frames
from flightstack.msg.messages import PoseSetpoint
from flightstack.trajectory.minsnap import MinSnapSpline, solve_min_snap, validate_knots

__all__ = ["PoseWaypoint", "PoseSetpoint", "PoseTrajectory", "figure_r_waypoints", "AXIS_NAMES"]

#: the six scalar axes, in the order of PoseTrajectory.axes
AXIS_NAMES = ("x1", "x2", "x3", "yaw", "pitch", "roll")



def _vec3_or_none(value: object, name: str) -> np.ndarray | None:
    if value is None:
        return None
    a = np.array(value, dtype=float)  # copy
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PoseWaypoint:
    """One full-pose waypoint.

    t: arrival time [s]. x (3,): position of body 0's CM in the inertial ENU frame [m].
    h (3,): [yaw, pitch, roll] [deg], ZYX Euler angles of FRD in NED as Appendix A.6, unwrapped.
    v, a, j (3,) or None: position velocity [m/s], acceleration [m/s^2], jerk [m/s^3] (ENU).
    h_dot, h_ddot, h_dddot (3,) or None: rates of h [deg/s, deg/s^2, deg/s^3].
    None means free at an interior waypoint and zero at the first and last waypoints.
    Arrays are copied and made read-only; non-finite values or wrong shapes raise ValueError.
    """

    t: float
    x: np.ndarray
    h: np.ndarray
    v: np.ndarray | None = None
    a: np.ndarray | None = None
    j: np.ndarray | None = None
    h_dot: np.ndarray | None = None
    h_ddot: np.ndarray | None = None
    h_dddot: np.ndarray | None = None

    def __post_init__(self) -> None:
        try:
            t = float(self.t)
        except (TypeError, ValueError):
            raise ValueError(f"waypoint time must be a real number, got {self.t!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"waypoint time must be finite, got {t}")
        object.__setattr__(self, "t", t)
        for name in ("x", "h"):
            val = getattr(self, name)
            if val is None:
                raise ValueError(f"{name} is required")
            object.__setattr__(self, name, _vec3_or_none(val, name))
        for name in ("v", "a", "j", "h_dot", "h_ddot", "h_dddot"):
            object.__setattr__(self, name, _vec3_or_none(getattr(self, name), name))


_POS_DERIVS = ("v", "a", "j")
_H_DERIVS = ("h_dot", "h_ddot", "h_dddot")


class PoseTrajectory:
    """Minimum-snap pose trajectory through full-pose waypoints: 6 independent scalar axes.

    Build with :meth:`from_waypoints`; :meth:`evaluate` gives one :class:`PoseSetpoint` (fast path for
    a 500 Hz loop: precomputed per-segment coefficient table and a cached segment index).
    Outside [t_0, t_N] the setpoint holds the first / last pose with zero rates.
    """

    def __init__(self, axes: Sequence[MinSnapSpline]) -> None:
        if len(axes) != 6:
            raise ValueError(f"need 6 axes {AXIS_NAMES}, got {len(axes)}")
        t = axes[0].t
        for ax in axes[1:]:
            if ax.t.shape != t.shape or not np.array_equal(ax.t, t):
                raise ValueError("all axes must share the same knots")
        self.axes: tuple[MinSnapSpline, ...] = tuple(axes)
        self.t_knots: np.ndarray = t
        self._tlist: list[float] = t.tolist()
        self._n_seg = t.size - 1
        self._T = np.diff(t)
        # table (N, 4, 6, 8): segment, derivative order 0..3, axis, tau power; physical-time units
        dc = np.stack([ax.derivative_coefficients[:4] for ax in axes], axis=2)  # (4, N, 6, 8)
        self._table = np.ascontiguousarray(dc.transpose(1, 0, 2, 3)).reshape(self._n_seg, 24, 8)
        self._pow = np.arange(8, dtype=float)
        self._k = 0  # cached segment index
        # end values (held outside the time span)
        self._start = np.array([ax.evaluate(t[0], 0)[0] for ax in axes])
        self._end = np.array([ax.evaluate(t[-1], 0)[0] for ax in axes])

    # ------------------------------------------------------------------------------- building
    @classmethod
    def from_waypoints(cls, waypoints: Sequence[PoseWaypoint]) -> PoseTrajectory:
        """Solve the 6 minimum-snap axes through ``waypoints`` (at least 2, strictly increasing t).

        Each waypoint fixes the value of all 6 axes; a given v / a / j (h_dot / h_ddot / h_dddot) fixes
        that derivative, None leaves it free (interior) or zero (first and last waypoint).
        Raises ValueError on degenerate input.
        """
        wps = list(waypoints)
        if len(wps) < 2:
            raise ValueError(f"need at least 2 waypoints, got {len(wps)}")
        for i, wp in enumerate(wps):
            if not isinstance(wp, PoseWaypoint):
                raise ValueError(f"waypoint {i} is not a PoseWaypoint: {type(wp).__name__}")
        t = validate_knots(np.array([wp.t for wp in wps]))
        n = len(wps)
        # values[knot, derivative order, axis], fixed[knot, derivative order, group (0 = x, 1 = h)]
        values = np.zeros((n, 4, 6))
        fixed = np.zeros((n, 4, 2), dtype=bool)
        for i, wp in enumerate(wps):
            end = i in (0, n - 1)
            values[i, 0, :3] = wp.x
            values[i, 0, 3:] = wp.h
            fixed[i, 0, :] = True
            for order in range(1, 4):
                for g, names in enumerate((_POS_DERIVS, _H_DERIVS)):
                    val = getattr(wp, names[order - 1])
                    if val is not None:
                        values[i, order, 3 * g : 3 * g + 3] = val
                        fixed[i, order, g] = True
                    elif end:
                        fixed[i, order, g] = True  # zero at the ends
        axes = [solve_min_snap(t, values[:, :, a], fixed[:, :, a // 3]) for a in range(6)]
        return cls(axes)

    @property
    def t_start(self) -> float:
        return float(self.t_knots[0])

    @property
    def t_end(self) -> float:
        return float(self.t_knots[-1])

    # ----------------------------------------------------------------------------- evaluation
    def _axes_at(self, t: float) -> np.ndarray:
        """(4, 6): derivatives 0..3 of the 6 axes at scalar t (clamped outside the span)."""
        tl = self._tlist
        if t < tl[0] or t > tl[-1]:
            out = np.zeros((4, 6))
            out[0] = self._start if t < tl[0] else self._end
            return out
        k = self._k
        if not tl[k] <= t < tl[k + 1]:
            k = min(bisect.bisect_right(tl, t) - 1, self._n_seg - 1)  # t = t_N: last segment, tau = 1
            self._k = k
        tau = (t - tl[k]) / self._T[k]
        return (self._table[k] @ (tau**self._pow)).reshape(4, 6)

    def evaluate(self, t: float) -> PoseSetpoint:
        """Pose setpoint at scalar time t [s] (fields (3,) and R_d (3, 3); see :class:`PoseSetpoint`)."""
        t = float(t)
        D = self._axes_at(t)
        h, hd, hdd = D[0, 3:], D[1, 3:], D[2, 3:]
        att = np.empty(15)
        frames.pose_from_h_deg_into(D, att)
        R_d, w_d, dw_d = att[0:9].reshape(3, 3), att[9:12], att[12:15]
        return PoseSetpoint(
            t=t,
            x=D[0, :3],
            v=D[1, :3],
            a=D[2, :3],
            j=D[3, :3],
            R_d=R_d,
            w_d=w_d,
            dw_d=dw_d,
            h=h,
            h_dot=hd,
            h_ddot=hdd,
        )

    def axes_many(self, t: np.ndarray, nderiv: int = 4) -> np.ndarray:
        """(nderiv+1, M, 6): derivatives 0..nderiv of x1, x2, x3 [m], yaw, pitch, roll [deg] at t (M,) [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.stack([ax.evaluate(t, nderiv) for ax in self.axes], axis=-1)

    def evaluate_many(self, t: np.ndarray) -> PoseSetpoint:
        """Vectorised :meth:`evaluate` for t (M,) [s]: fields (M, 3), R_d (M, 3, 3), t (M,)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t must be 1-D, got shape {t.shape}")
        D = self.axes_many(t, 3)
        h, hd, hdd = D[0, :, 3:], D[1, :, 3:], D[2, :, 3:]
        ypr, ypr_d, ypr_dd = np.radians(h), np.radians(hd), np.radians(hdd)
        R_d = frames.R0_from_h_deg(h)
        w_d = frames.frd_to_body_rfu(frames.body_rate_frd_from_euler_rates(ypr, ypr_d))
        dw_d = frames.frd_to_body_rfu(frames.body_accel_frd_from_euler(ypr, ypr_d, ypr_dd))
        return PoseSetpoint(
            t=t,
            x=D[0, :, :3],
            v=D[1, :, :3],
            a=D[2, :, :3],
            j=D[3, :, :3],
            R_d=R_d,
            w_d=w_d,
            dw_d=dw_d,
            h=h,
            h_dot=hd,
            h_ddot=hdd,
        )


def figure_r_waypoints() -> list[PoseWaypoint]:
    """Appendix A.6's figure "R" waypoints (Section 5.2): t = 0, 10, ..., 60 s, x in ENU [m], h [deg].

    Every waypoint fixes zero velocity, acceleration and jerk for position and for h.
    """
    table = [
        (0.0, [0.0, 0.0, 0.0965], [0.0, 0.0, 0.0]),
        (10.0, [1.0, 1.0, 2.0], [-180.0, -64.0, 0.0]),
        (20.0, [2.0, 2.0, 2.0], [-270.0, -64.0, 0.0]),
        (30.0, [3.0, 1.0, 2.0], [-360.0, -64.0, 0.0]),
        (40.0, [2.0, 0.0, 2.0], [-450.0, -64.0, 0.0]),
        (50.0, [1.0, 1.0, 2.0], [-540.0, -64.0, 0.0]),
        (60.0, [0.0, 1.0, 2.0], [-540.0, -45.0, 0.0]),
    ]
    z = np.zeros(3)
    return [
        PoseWaypoint(t=t, x=np.array(x), h=np.array(h), v=z, a=z, j=z, h_dot=z, h_ddot=z, h_dddot=z)
        for t, x, h in table
    ]
