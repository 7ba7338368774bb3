"""SYS_STATUS: the sensors present and healthy (AHRS healthy while the estimator is), the battery
voltage and the count of malformed frames received (errors_comm)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    sensors = (
        MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | MAV.MAV_SYS_STATUS_AHRS
    )
    health = sensors if tel.estimator_ok else sensors & ~MAV.MAV_SYS_STATUS_AHRS
    mv = 0xFFFF if not math.isfinite(tel.battery_v) else int(round(tel.battery_v * 1000))
    with ctx.lock:
        errs = min(ctx.counters["parse_errors"], 0xFFFF)
    return mav.sys_status_encode(sensors, sensors, health, 0, mv, -1, -1, 0, errs, 0, 0, 0, 0)


STREAM = Stream("SYS_STATUS", build, rate_gcs=1.0)
