"""The ground station's errors: every operation either succeeds or raises one of these, with the
vehicle's own reason (its STATUSTEXT) where it gave one."""

from __future__ import annotations

from gcs.dialect import mavlink

__all__ = [
    "GcsError",
    "GcsTimeoutError",
    "SigningRefusedError",
    "CommandDeniedError",
    "MissionRejectedError",
    "ParamRefusedError",
    "RESULT_NAMES",
    "MISSION_RESULT_NAMES",
]

#: MAV_RESULT by value
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
#: MAV_MISSION_RESULT by value, without the MAV_MISSION_ prefix
MISSION_RESULT_NAMES = {
    v: k[len("MAV_MISSION_") :]
    for k, v in vars(mavlink).items()
    if k.startswith("MAV_MISSION_") and isinstance(v, int) and not k.startswith("MAV_MISSION_TYPE")
}


class GcsError(RuntimeError):
    """A ground-station operation failed; the message says what and why."""


class GcsTimeoutError(GcsError):
    """The vehicle did not answer in time (after the retries)."""


class CommandDeniedError(GcsError):
    """COMMAND_ACK with a result other than ACCEPTED; ``result`` and the vehicle's ``reason``."""

    def __init__(self, command: int, result: int, reason: str = "") -> None:
        self.command, self.result, self.reason = command, result, reason
        name = RESULT_NAMES.get(result, str(result))
        super().__init__(f"command {command} {name}" + (f": {reason}" if reason else ""))


class MissionRejectedError(GcsError):
    """MISSION_ACK with an error; ``result`` (MAV_MISSION_RESULT) and the vehicle's ``reason``."""

    def __init__(self, result: int, reason: str = "") -> None:
        self.result, self.reason = result, reason
        name = MISSION_RESULT_NAMES.get(result, str(result))
        super().__init__(f"mission rejected ({name})" + (f": {reason}" if reason else ""))


class ParamRefusedError(GcsError):
    """PARAM_SET answered with the old value; the vehicle's ``reason``."""


class SigningRefusedError(GcsError):
    """SETUP_SIGNING refused by the vehicle (its STATUSTEXT ``reason``), or never confirmed."""
