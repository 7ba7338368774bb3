"""HEARTBEAT: MAV_TYPE_TRICOPTER, MAV_AUTOPILOT_PX4, PX4's base and custom mode, the system status."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink import px4
from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry
from flightstack.msg.messages import NavState

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    base, cm = px4.heartbeat_mode(tel.nav_state, tel.landed, tel.armed)
    if tel.nav_state == NavState.EMERGENCY:
        status = MAV.MAV_STATE_EMERGENCY
    elif tel.failsafe:
        status = MAV.MAV_STATE_CRITICAL
    elif tel.armed:
        status = MAV.MAV_STATE_ACTIVE
    else:
        status = MAV.MAV_STATE_STANDBY
    return mav.heartbeat_encode(MAV.MAV_TYPE_TRICOPTER, MAV.MAV_AUTOPILOT_PX4, base, cm, status)


STREAM = Stream("HEARTBEAT", build, rate_gcs=1.0)
