"""GPS_GLOBAL_ORIGIN: the geodetic origin of the local frame."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    geo = ctx.vehicle.mission_store.geo
    return mav.gps_global_origin_encode(
        int(round(geo.lat0 * 1e7)),
        int(round(geo.lon0 * 1e7)),
        int(round(geo.alt0 * 1000)),
        int(now * 1e6),
    )


STREAM = Stream("GPS_GLOBAL_ORIGIN", build, rate_gcs=0.2)
