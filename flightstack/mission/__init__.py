"""Missions: the item model, geodetic conversion, planning into minimum-snap pose trajectories, the
feasibility check and the store the MAVLink mission protocol fills."""

from flightstack.mission.feasibility import FeasibilityReport, VehicleModel, check_plan
from flightstack.mission.geo import PX4_SITL_ORIGIN, GeoFrame
from flightstack.mission.items import (
    GLOBAL_FRAMES,
    LOCAL_FRAMES,
    MavCmd,
    MavFrame,
    MissionItem,
    MissionResult,
    MissionType,
    int_xy_scale,
    xy_from_int,
    xy_to_int,
)
from flightstack.mission.plan import (
    MissionError,
    MissionLimits,
    MissionPlan,
    MissionProgress,
    StartPose,
    check_item,
    plan_mission,
)
from flightstack.mission.store import MissionCheck, MissionStore, plan_id, validate

__all__ = [
    "FeasibilityReport",
    "VehicleModel",
    "check_plan",
    "PX4_SITL_ORIGIN",
    "GeoFrame",
    "GLOBAL_FRAMES",
    "LOCAL_FRAMES",
    "MavCmd",
    "MavFrame",
    "MissionItem",
    "MissionResult",
    "MissionType",
    "int_xy_scale",
    "xy_from_int",
    "xy_to_int",
    "MissionError",
    "MissionLimits",
    "MissionPlan",
    "MissionProgress",
    "StartPose",
    "check_item",
    "plan_mission",
    "MissionCheck",
    "MissionStore",
    "plan_id",
    "validate",
]
