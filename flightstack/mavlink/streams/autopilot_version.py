"""AUTOPILOT_VERSION: the protocol capabilities and PX4 1.14.0 release semantics (sent on request only:
REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2

CAPABILITIES = 0
for _c in (
    "MISSION_FLOAT",
    "PARAM_FLOAT",
    "MISSION_INT",
    "COMMAND_INT",
    "PARAM_ENCODE_BYTEWISE",
    "SET_ATTITUDE_TARGET",
    "SET_POSITION_TARGET_LOCAL_NED",
    "MAVLINK2",
):
    CAPABILITIES |= getattr(MAV, f"MAV_PROTOCOL_CAPABILITY_{_c}")


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry | None, now: float) -> object:
    ver = (1 << 24) | (14 << 16) | (0 << 8) | 255  # reports PX4 1.14.0 release semantics
    return mav.autopilot_version_encode(
        CAPABILITIES, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x7472690000000000 | ctx.system_id
    )


STREAM = Stream("AUTOPILOT_VERSION", build, needs_telemetry=False)
