"""Navigator: pose trajectories for the pose controller (PX4 calls its trajectory module navigator).

Pure computation (docs/architecture.md, "Packages and layers"): minimum-snap polynomials
(:mod:`.minsnap`) and full-pose trajectories through waypoints (:mod:`.trajectory`), in the paper's
frames (ENU, body-0 RFU).
"""

from flightstack.navigator.minsnap import MinSnapSpline, solve_min_snap
from flightstack.navigator.trajectory import (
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
