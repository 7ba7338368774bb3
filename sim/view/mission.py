"""A stored mission as the view draws it: the waypoints and the planned trajectory, ENU [m].

The trajectory is the mission planner's own (flightstack.mission.plan_mission) from the nominal start on
the ground at home: the path the stack flies when the mission is started there."""

from __future__ import annotations

import logging

import numpy as np

from flightstack.mission.geo import GeoFrame
from flightstack.mission.items import MissionItem
from flightstack.mission.plan import MissionError, MissionLimits, StartPose, plan_mission

__all__ = ["mission_path"]

log = logging.getLogger("sim.view")


def mission_path(records, geo_origin=None, home_enu=None, ground_z: float = 0.0965,
                 n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """(waypoints (K, 3), trajectory (n, 3)) of mission item records (MissionItemRecord-like); empty
    arrays for a mission the planner refuses (logged)."""
    items = [MissionItem(seq=int(r.seq), frame=int(r.frame), command=int(r.command), param1=r.param1,
                         param2=r.param2, param3=r.param3, param4=r.param4, x=r.x, y=r.y, z=r.z,
                         autocontinue=int(r.autocontinue), current=int(r.current),
                         mission_type=int(r.mission_type)) for r in records]
    geo = GeoFrame() if geo_origin is None or not np.all(np.isfinite(geo_origin)) else GeoFrame(*geo_origin)
    if home_enu is not None and np.all(np.isfinite(home_enu)):
        geo.set_home_enu(np.asarray(home_enu, float))
    try:
        plan = plan_mission(items, geo, MissionLimits(), StartPose.ground(geo, ground_z))
    except (MissionError, ValueError) as e:
        log.warning("the view cannot plan the stored mission: %s", e)
        return np.zeros((0, 3)), np.zeros((0, 3))
    wps = np.array([w.x for w in plan.waypoints], float)
    traj = plan.trajectory
    t = np.linspace(traj.t_start, traj.t_end, n)
    path = np.array(traj.axes_many(t, 0)[0, :, :3], float)
    return wps, path
