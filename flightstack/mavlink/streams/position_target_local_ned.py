"""POSITION_TARGET_LOCAL_NED: the position and velocity setpoint in local NED and the setpoint's yaw."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.streams.base import Stream, StreamContext, time_boot_ms
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2

_TYPE_MASK = (
    MAV.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    x = frames.enu_to_ned(np.asarray(tel.x_d))
    v = frames.enu_to_ned(np.asarray(tel.v_d))
    yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0_d)))[0]
    return mav.position_target_local_ned_encode(
        time_boot_ms(now), MAV.MAV_FRAME_LOCAL_NED, _TYPE_MASK, *x, *v, 0.0, 0.0, 0.0, yaw, 0.0
    )


STREAM = Stream("POSITION_TARGET_LOCAL_NED", build, rate_gcs=5.0, rate_api=30.0)
