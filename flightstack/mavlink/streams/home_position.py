"""HOME_POSITION: home as latitude, longitude, altitude AMSL and in local NED."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    geo = ctx.vehicle.mission_store.geo
    lat, lon, alt = geo.home_geodetic
    h = frames.enu_to_ned(geo.home_enu)
    return mav.home_position_encode(
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000)),
        *h,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(now * 1e6),
    )


STREAM = Stream("HOME_POSITION", build, rate_gcs=0.5)
