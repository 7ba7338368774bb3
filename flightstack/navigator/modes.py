"""Setpoints of the navigation modes: hold, takeoff, land and trajectories (the navigator's
runtime half; the minimum-snap mathematics lives in ``minsnap`` and ``trajectory``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightstack.frames import h_deg_from_R0
from flightstack.trajectory.pose import PoseSetpoint, PoseTrajectory, PoseWaypoint

__all__ = ["hold_setpoint", "transition", "SetpointSource", "TrajectorySource", "HoldSource"]


def hold_setpoint(t: float, x: np.ndarray, R_d: np.ndarray) -> PoseSetpoint:
    """A still pose at x (3,) ENU [m] and R_d = ^I R_0^{0_d}."""
    z3 = np.zeros(3)
    return PoseSetpoint(t=t, x=np.array(x, dtype=float), v=z3, a=z3.copy(), j=z3.copy(), R_d=np.array(R_d),
                        w_d=z3.copy(), dw_d=z3.copy(), h=np.zeros(3), h_dot=np.zeros(3), h_ddot=np.zeros(3))


def transition(t0: float, x0: np.ndarray, R0: np.ndarray, x1: np.ndarray, speed: float,
               min_time: float = 1.0, R1: np.ndarray | None = None,
               rate_deg_s: float = 30.0) -> PoseTrajectory:
    """A rest-to-rest minimum-snap transition from the pose (x0, R0) at t0 to (x1, R1 or R0),
    lasting distance / speed and angle / rate_deg_s, at least ``min_time`` [s] (the rest-to-rest
    minimum-snap peak rate is 1.875 times the mean)."""
    dist = float(np.linalg.norm(np.asarray(x1) - np.asarray(x0)))
    h0 = h_deg_from_R0(R0)
    h1 = h0 if R1 is None else h_deg_from_R0(R1)
    # keep the yaw continuous: take the shortest turn (the numbers decide the direction)
    h1 = h1.copy()
    h1[0] = h0[0] + ((h1[0] - h0[0] + 180.0) % 360.0 - 180.0)
    turn = float(np.max(np.abs(h1 - h0)))
    T = max(min_time, 1.875 * dist / max(speed, 1e-3), 1.875 * turn / max(rate_deg_s, 1e-3))
    return PoseTrajectory.from_waypoints([PoseWaypoint(t0, np.asarray(x0, float), h0),
                                          PoseWaypoint(t0 + T, np.asarray(x1, float), h1)])


class SetpointSource:
    """Where the pose setpoint comes from in a mode."""

    def setpoint(self, t: float) -> PoseSetpoint:  # pragma: no cover - interface
        raise NotImplementedError

    def done(self, t: float) -> bool:
        return False


@dataclass
class HoldSource(SetpointSource):
    x: np.ndarray
    R_d: np.ndarray

    def setpoint(self, t: float) -> PoseSetpoint:
        return hold_setpoint(t, self.x, self.R_d)


@dataclass
class TrajectorySource(SetpointSource):
    traj: PoseTrajectory

    def setpoint(self, t: float) -> PoseSetpoint:
        return self.traj.evaluate(t)

    def done(self, t: float) -> bool:
        return t >= self.traj.t_end
