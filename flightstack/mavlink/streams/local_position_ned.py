"""LOCAL_POSITION_NED: position and velocity in local NED."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    x = frames.enu_to_ned(np.asarray(tel.x))
    v = frames.enu_to_ned(np.asarray(tel.v))
    return mav.local_position_ned_encode(time_boot_ms(now), *x, *v)


STREAM = Stream("LOCAL_POSITION_NED", build, rate_gcs=10.0, rate_api=30.0)
