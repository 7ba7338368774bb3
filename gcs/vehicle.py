"""gcs.Vehicle: a MAVLink 2 ground-station client for PX4-dialect vehicles (the tricopter's SITL).

Speaks only MAVLink (pymavlink, common dialect: :mod:`gcs.dialect`). Frames at this boundary are
PX4's: local NED [m] (x north, y east, z down) and body FRD; angles in degrees where the API says so
(yaw, pitch, roll are ZYX Euler angles of FRD in NED, as Appendix A.6's h). ``goto`` takes NED by
default (``frame="ENU"`` converts from x east, y north, z up).

Every operation has a timeout, retries and a clear error (:mod:`gcs.errors`): :class:`GcsTimeoutError`
when the vehicle does not answer, :class:`CommandDeniedError` (with the vehicle's STATUSTEXT reason)
when it refuses, :class:`MissionRejectedError` / :class:`ParamRefusedError` likewise. Progress bars
(tqdm, on stderr) when ``progress``.

``Vehicle`` is one class per concern, composed; each reads on its own:

- :mod:`gcs.link`: the connection, the reader and heartbeat threads, waiting for answers, the mode;
- :mod:`gcs.telemetry`: ``status`` and ``watch``;
- :mod:`gcs.commands`: COMMAND_LONG and its ACK, arming, modes, takeoff, land, return, home;
- :mod:`gcs.offboard`: the full-pose setpoint stream and ``goto``;
- :mod:`gcs.missions`: the mission protocol and flying a mission;
- :mod:`gcs.parameters`: the parameter protocol;
- :mod:`gcs.signing`: MAVLink 2 signing (``key``, SETUP_SIGNING);
- :mod:`gcs.logs`: PX4's log transfer (list, download, erase).
"""

from __future__ import annotations

from gcs.attitude import euler_deg_from_quat, quat_from_euler_deg
from gcs.commands import PX4_MODES
from gcs.dialect import mavlink, mavutil
from gcs.errors import (
    MISSION_RESULT_NAMES,
    RESULT_NAMES,
    CommandDeniedError,
    GcsError,
    GcsTimeoutError,
    MissionRejectedError,
    ParamRefusedError,
    SigningRefusedError,
)
from gcs.logs import LogEntry, Logs
from gcs.missions import MissionItem, Missions
from gcs.offboard import Offboard
from gcs.parameters import Parameters
from gcs.signing import Signing
from gcs.telemetry import Telemetry

__all__ = [
    "Vehicle",
    "MissionItem",
    "LogEntry",
    "GcsError",
    "GcsTimeoutError",
    "CommandDeniedError",
    "MissionRejectedError",
    "ParamRefusedError",
    "SigningRefusedError",
    "PX4_MODES",
    "quat_from_euler_deg",
    "euler_deg_from_quat",
    "RESULT_NAMES",
    "MISSION_RESULT_NAMES",
    "mavlink",
    "mavutil",
]


class Vehicle(Offboard, Missions, Parameters, Signing, Logs, Telemetry):
    """A connection to one vehicle with every operation of the ground station (see module doc)."""

    def __init__(
        self,
        connect: str = "udpin:0.0.0.0:14550",
        system_id: int = 255,
        component_id: int = 190,
        heartbeat: bool = True,
        progress: bool = False,
        retries: int = 3,
        key: bytes | None = None,
        sysid: int | None = None,
    ) -> None:
        """connect: a pymavlink URL: "udpin:0.0.0.0:14550" (listen where PX4 SITL sends; default) or
        "udpout:127.0.0.1:18570" (send to the vehicle's port). system_id / component_id: ours.
        heartbeat: send ours at 1 Hz. progress: progress bars for transfers. retries: how often a
        failed request or transfer is repeated. key: a 32-byte MAVLink 2 signing key (gcs.signing).
        sysid: the vehicle to address when several send to one port (None: the first heard)."""
        super().__init__(connect, system_id, component_id, heartbeat, progress, retries, key, sysid)
