"""VFR_HUD: ground speed (also as airspeed), heading, altitude AMSL and climb rate."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    geo = ctx.vehicle.mission_store.geo
    Rn = frames.R0_to_ned_frd(np.asarray(tel.R0))
    v = frames.enu_to_ned(np.asarray(tel.v))
    yaw = frames.euler_zyx_from_R(Rn)[0]
    hdg = int(round(math.degrees(yaw))) % 360
    return mav.vfr_hud_encode(
        float(math.hypot(v[0], v[1])),
        float(math.hypot(v[0], v[1])),
        hdg,
        0,
        float(geo.geodetic_from_enu(tel.x)[2]),
        float(-v[2]),
    )


STREAM = Stream("VFR_HUD", build, rate_gcs=4.0)
