"""ODOMETRY: pose in local NED, velocity in the child frame (body FRD) as PX4, body rates (FRD)."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    Rn = frames.R0_to_ned_frd(np.asarray(tel.R0))
    w = frames.body_rfu_to_frd(np.asarray(tel.w0))
    q = frames.quat_ned_frd(np.asarray(tel.R0, dtype=float))  # (one compiled call)
    x = frames.enu_to_ned(np.asarray(tel.x))
    v = frames.enu_to_ned(np.asarray(tel.v))
    vb = Rn.T @ v  # ODOMETRY velocity in the child frame (body FRD), as PX4
    nan21 = [math.nan] + [0.0] * 20
    return mav.odometry_encode(
        int(now * 1e6),
        MAV.MAV_FRAME_LOCAL_NED,
        MAV.MAV_FRAME_BODY_FRD,
        *x,
        list(q),
        *vb,
        *w,
        nan21,
        nan21,
        0,
        MAV.MAV_ESTIMATOR_TYPE_MOCAP,
        100,
    )


STREAM = Stream("ODOMETRY", build, rate_gcs=0.0, rate_api=30.0)
