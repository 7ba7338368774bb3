"""What a telemetry stream is: its message, its default rate per link and its builder.

A builder turns the stack's telemetry snapshot into one MAVLink message (frames at the boundary: local
NED and body FRD, flightstack.frames converts). It decides nothing and keeps no state.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.vehicle import Telemetry, VehicleApi

MAV = mavlink2

__all__ = ["Stream", "StreamContext", "Builder", "time_boot_ms"]


@dataclass(frozen=True)
class StreamContext:
    """What builders read besides the telemetry snapshot: the vehicle (its mission store's geodetic
    reference, its mission count), the vehicle's system id, and the bridge's counters (with their lock)."""

    vehicle: VehicleApi
    system_id: int
    lock: threading.RLock
    counters: dict[str, int]


#: builder(context, the link's MAVLink encoder, telemetry snapshot, now [s]) -> the message
Builder = Callable[[StreamContext, MAV.MAVLink, Telemetry, float], object]


@dataclass(frozen=True)
class Stream:
    """One message the bridge sends. ``rate_gcs`` [Hz]: default rate on the ground-station link (None:
    sent only on request, as AUTOPILOT_VERSION); ``rate_api`` [Hz]: on the offboard-API link (None: as the
    ground-station link). ``needs_telemetry``: False for a message built without a snapshot."""

    name: str
    build: Builder
    rate_gcs: float | None = None
    rate_api: float | None = None
    needs_telemetry: bool = True

    @property
    def msg_id(self) -> int:
        return getattr(MAV, f"MAVLINK_MSG_ID_{self.name}")


def time_boot_ms(now: float) -> int:
    """MAVLink's time_boot_ms from the vehicle clock [s] (wraps at 2^32 ms)."""
    return int(now * 1000) & 0xFFFFFFFF
