"""Navigator: the modes that turn missions, offboard and hold points into shaped pose setpoints (PX4
calls its trajectory module navigator).

The trajectories it flies are computed below it, in ``flightstack.trajectory`` (docs/architecture.md,
"Packages and layers"); their types are re-exported here, as the navigator's outputs.
"""

from flightstack.trajectory import (
    AXIS_NAMES,
    MinSnapSpline,
    PoseSetpoint,
    PoseTrajectory,
    PoseWaypoint,
    figure_r_waypoints,
    solve_min_snap,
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
