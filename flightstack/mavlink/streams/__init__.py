"""The bridge's telemetry streams, one per file (as PX4's src/modules/mavlink/streams/), and their registry.

Each module holds one :class:`~flightstack.mavlink.streams.base.Stream`: its message, its default rate
per link and its builder. :data:`STREAMS` lists them in the order the bridge sends those due at once;
:data:`DEFAULT_RATES_GCS` / :data:`DEFAULT_RATES_API` are their default rates [Hz] by message name
(PX4's "normal" flavour on the ground-station link, its "onboard" flavour, faster state, on the
offboard-API link). :func:`build` is what REQUEST_MESSAGE and the stream scheduler call.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.streams import (
    actuator_output_status,
    attitude,
    attitude_quaternion,
    attitude_target,
    autopilot_version,
    extended_sys_state,
    global_position_int,
    gps_global_origin,
    heartbeat,
    home_position,
    local_position_ned,
    mission_current,
    odometry,
    position_target_local_ned,
    sys_status,
    vfr_hud,
)
from flightstack.mavlink.streams.base import Stream, StreamContext
from flightstack.mavlink.vehicle import Telemetry

MAV = mavlink2

__all__ = [
    "STREAMS",
    "BY_ID",
    "ID",
    "DEFAULT_RATES_GCS",
    "DEFAULT_RATES_API",
    "Stream",
    "StreamContext",
    "build",
]

#: every message the bridge builds from telemetry, in sending order
STREAMS: tuple[Stream, ...] = (
    heartbeat.STREAM,
    sys_status.STREAM,
    extended_sys_state.STREAM,
    attitude.STREAM,
    attitude_quaternion.STREAM,
    local_position_ned.STREAM,
    global_position_int.STREAM,
    odometry.STREAM,
    home_position.STREAM,
    gps_global_origin.STREAM,
    attitude_target.STREAM,
    position_target_local_ned.STREAM,
    mission_current.STREAM,
    actuator_output_status.STREAM,
    vfr_hud.STREAM,
    autopilot_version.STREAM,
)
BY_ID: dict[int, Stream] = {s.msg_id: s for s in STREAMS}
#: message id by name
ID: dict[str, int] = {s.name: s.msg_id for s in STREAMS}

#: default stream rates [Hz] of the ground-station link (PX4 "normal" mode flavour)
DEFAULT_RATES_GCS: dict[str, float] = {s.name: s.rate_gcs for s in STREAMS if s.rate_gcs is not None}
#: default stream rates [Hz] of the offboard-API link (PX4 "onboard" flavour: faster state)
DEFAULT_RATES_API: dict[str, float] = {
    s.name: (s.rate_gcs if s.rate_api is None else s.rate_api) for s in STREAMS if s.rate_gcs is not None
}


def build(ctx: StreamContext, mav: MAV.MAVLink, mid: int, tel: Telemetry | None, now: float) -> object | None:
    """The message ``mid`` from a telemetry snapshot (None: not a message this bridge sends, or no
    snapshot yet for one that needs it)."""
    s = BY_ID.get(mid)
    if s is None or (tel is None and s.needs_telemetry):
        return None
    return s.build(ctx, mav, tel, now)
