"""EXTENDED_SYS_STATE: the landed state (on ground, taking off, in air, landing)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry
from flightstack.msg.messages import NavState

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    if tel.landed:
        ls = MAV.MAV_LANDED_STATE_ON_GROUND
    elif tel.nav_state == NavState.TAKEOFF:
        ls = MAV.MAV_LANDED_STATE_TAKEOFF
    elif tel.nav_state in (NavState.LAND, NavState.EMERGENCY):
        ls = MAV.MAV_LANDED_STATE_LANDING
    else:
        ls = MAV.MAV_LANDED_STATE_IN_AIR
    return mav.extended_sys_state_encode(MAV.MAV_VTOL_STATE_UNDEFINED, ls)


STREAM = Stream("EXTENDED_SYS_STATE", build, rate_gcs=1.0)
