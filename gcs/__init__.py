"""Ground-station library and CLI: speaks only MAVLink, imports neither ``flightstack`` nor ``sim``.

``gcs.Vehicle`` (connection, commands, modes, full-pose goto through offboard, missions, parameters,
watch), composed of one module per concern (``gcs.link``, ``telemetry``, ``commands``, ``offboard``,
``missions``, ``parameters``; see ``gcs.vehicle``); ``gcs.missionfile`` (QGC WPL 110 and pose-mission
YAML/JSON); ``tricopter-gcs`` (gcs.cli).
"""

from gcs.vehicle import (
    PX4_MODES,
    CommandDeniedError,
    GcsError,
    GcsTimeoutError,
    MissionItem,
    MissionRejectedError,
    ParamRefusedError,
    Vehicle,
    euler_deg_from_quat,
    quat_from_euler_deg,
)

__all__ = [
    "Vehicle",
    "MissionItem",
    "GcsError",
    "GcsTimeoutError",
    "CommandDeniedError",
    "MissionRejectedError",
    "ParamRefusedError",
    "PX4_MODES",
    "quat_from_euler_deg",
    "euler_deg_from_quat",
]
