"""Mission items as MAVLink carries them, in one dataclass, with the numbers of MAVLink's common dialect.

A :class:`MissionItem` holds the values with their physical meaning, independent of the wire form:
``x``, ``y`` are latitude / longitude [deg] in global frames and metres in local frames; ``z`` is
metres (altitude AMSL in MAV_FRAME_GLOBAL(_INT), above home in the RELATIVE_ALT frames, down in
MAV_FRAME_LOCAL_NED). MISSION_ITEM_INT carries x, y as integers: degrees * 1e7 in global frames and
metres * 1e4 in local frames (:func:`int_xy_scale`); MISSION_ITEM carries them as float32.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "MavFrame",
    "MavCmd",
    "MissionResult",
    "MissionType",
    "MissionItem",
    "GLOBAL_FRAMES",
    "LOCAL_FRAMES",
    "int_xy_scale",
    "xy_to_int",
    "xy_from_int",
]


class MavFrame(enum.IntEnum):
    """MAV_FRAME values used by missions."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    LOCAL_ENU = 4
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


class MavCmd(enum.IntEnum):
    """MAV_CMD values a mission may hold (the supported subset)."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    WAYPOINT_USER_1 = 31000


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


GLOBAL_FRAMES = frozenset(
    {MavFrame.GLOBAL, MavFrame.GLOBAL_INT, MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT}
)
LOCAL_FRAMES = frozenset({MavFrame.LOCAL_NED, MavFrame.LOCAL_ENU})


def int_xy_scale(frame: int) -> float:
    """Scale of MISSION_ITEM_INT's x, y: 1e7 (deg) in global frames, 1e4 (m) in local frames, 1 otherwise."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame in LOCAL_FRAMES:
        return 1e4
    return 1.0


def xy_to_int(frame: int, v: float) -> int:
    """A physical x or y (deg or m) as MISSION_ITEM_INT's int32 (NaN -> 0, as MAVLink has no int NaN)."""
    if not math.isfinite(v):
        return 0
    return int(round(v * int_xy_scale(frame)))


def xy_from_int(frame: int, v: int) -> float:
    """MISSION_ITEM_INT's int32 x or y -> deg or m."""
    return float(v) / int_xy_scale(frame)


@dataclass(frozen=True)
class MissionItem:
    """One mission item (MAVLink mission protocol), physical units (see module doc).

    seq: index in the mission; frame: MAV_FRAME; command: MAV_CMD; current: 1 marks the current item
    on upload (informational); autocontinue: stored and returned (the trajectory always continues);
    param1..param4: command parameters (NaN allowed where MAVLink allows it); x, y, z: position.
    """

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1
    current: int = 0
    mission_type: int = MissionType.MISSION

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    def same_as(self, other: MissionItem, tol: float = 1e-6) -> bool:
        """Equal within ``tol`` (relative, NaN equals NaN), ignoring ``current``."""
        if (self.seq, self.frame, self.command, self.autocontinue) != (
            other.seq,
            other.frame,
            other.command,
            other.autocontinue,
        ):
            return False
        for a, b in zip(
            (*self.params, self.x, self.y, self.z), (*other.params, other.x, other.y, other.z), strict=True
        ):
            if math.isnan(a) and math.isnan(b):
                continue
            if not math.isclose(a, b, rel_tol=tol, abs_tol=tol):
                return False
        return True
