"""MISSION_CURRENT: the current item, the item count, the mission state and whether a mission flies.

(After it the bridge repeats the last MISSION_ITEM_REACHED a few times: see flightstack.mavlink.missions.)
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry
from flightstack.msg.messages import NavState

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    n = ctx.vehicle.mission_store.count
    state = tel.mission_state or (
        MAV.MISSION_STATE_NO_MISSION
        if n == 0
        else MAV.MISSION_STATE_ACTIVE
        if tel.nav_state == NavState.MISSION
        else MAV.MISSION_STATE_NOT_STARTED
    )
    mode = 1 if tel.nav_state == NavState.MISSION else 0
    return mav.mission_current_encode(int(tel.mission_current), n, int(state), mode)


STREAM = Stream("MISSION_CURRENT", build, rate_gcs=1.0)
