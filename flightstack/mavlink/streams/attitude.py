"""ATTITUDE: roll, pitch, yaw of body FRD in local NED (ZYX Euler angles) and the body rates (FRD)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    Rn = frames.R0_to_ned_frd(np.asarray(tel.R0))
    w = frames.body_rfu_to_frd(np.asarray(tel.w0))
    y, p, r = frames.euler_zyx_from_R(Rn)
    return mav.attitude_encode(time_boot_ms(now), r, p, y, *w)


STREAM = Stream("ATTITUDE", build, rate_gcs=20.0, rate_api=50.0)
