"""ATTITUDE_QUATERNION: body FRD in local NED as a quaternion (w, x, y, z) and the body rates (FRD)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    q = frames.quat_ned_frd(np.asarray(tel.R0, dtype=float))  # (one compiled call)
    w = frames.body_rfu_to_frd(np.asarray(tel.w0))
    return mav.attitude_quaternion_encode(time_boot_ms(now), *q, *w)


STREAM = Stream("ATTITUDE_QUATERNION", build, rate_gcs=10.0, rate_api=50.0)
