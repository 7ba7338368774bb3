"""Trajectories: minimum-snap polynomials (:mod:`.minsnap`) and full-pose trajectories through
waypoints with the setpoints sampled from them (:mod:`.pose`), in the paper's frames (ENU, body-0
RFU).

Pure computation below the two packages that use it: the mission planner (``flightstack.mission``)
turns mission items into a trajectory, and the navigator (``flightstack.navigator``) flies it.
"""

from flightstack.trajectory.minsnap import MinSnapSpline, solve_min_snap
from flightstack.trajectory.pose import (
    AXIS_NAMES,
    PoseSetpoint,
    PoseTrajectory,
    PoseWaypoint,
    figure_r_waypoints,
)

__all__ = [
    "AXIS_NAMES",
    "MinSnapSpline",
    "PoseSetpoint",
    "PoseTrajectory",
    "PoseWaypoint",
    "figure_r_waypoints",
    "solve_min_snap",
]
