"""ACTUATOR_OUTPUT_STATUS: actuator[0:9] the nine TA torques ^i u_ij [N m] (TA-major: u_11, u_12, u_13,
u_21, ...), actuator[9:15] the gimbal angles [rad] (TA-major, 2 per TA), actuator[15:18] the rotor
spins [rad/s]."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2


def build(ctx: StreamContext, mav: MAV.MAVLink, tel: Telemetry, now: float) -> object:
    act = [0.0] * 32
    act[0:9] = np.asarray(tel.ta_u, dtype=float).reshape(9).tolist()
    act[9:15] = np.asarray(tel.ta_angles, dtype=float).reshape(6).tolist()
    act[15:18] = np.asarray(tel.ta_spin, dtype=float).reshape(3).tolist()
    return mav.actuator_output_status_encode(int(now * 1e6), (1 << 18) - 1, act)


STREAM = Stream("ACTUATOR_OUTPUT_STATUS", build, rate_gcs=5.0)
