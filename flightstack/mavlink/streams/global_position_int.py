"""GLOBAL_POSITION_INT: latitude, longitude, altitude AMSL and above home, NED velocity, heading."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    geo = ctx.vehicle.mission_store.geo
    lat, lon, alt = geo.geodetic_from_enu(tel.x)
    rel = alt - geo.home_alt_amsl
    v = frames.enu_to_ned(np.asarray(tel.v))
    yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0)))[0]
    hdg = int(round(math.degrees(yaw) * 100)) % 36000
    return mav.global_position_int_encode(
        time_boot_ms(now),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000)),
        int(round(rel * 1000)),
        *(int(round(c * 100)) for c in v),
        hdg,
    )


STREAM = Stream("GLOBAL_POSITION_INT", build, rate_gcs=5.0, rate_api=10.0)
