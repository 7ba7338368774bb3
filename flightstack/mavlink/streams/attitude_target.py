"""ATTITUDE_TARGET: the attitude setpoint (quaternion of FRD in NED) and the body-rate setpoint (FRD)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    q = frames.quat_ned_frd(np.asarray(tel.R0_d, dtype=float))  # (one compiled call)
    w = frames.body_rfu_to_frd(np.nan_to_num(np.asarray(tel.w_d)))
    tm = MAV.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    return mav.attitude_target_encode(time_boot_ms(now), tm, list(q), *w, 0.0)


STREAM = Stream("ATTITUDE_TARGET", build, rate_gcs=10.0, rate_api=30.0)
