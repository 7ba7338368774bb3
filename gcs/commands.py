"""Commands: COMMAND_LONG with its ACK, and what is built on it: arming, PX4 modes by name, takeoff,
land, return, and the messages a vehicle sends on request (HOME_POSITION, GPS_GLOBAL_ORIGIN).

A command is repeated up to ``retries`` times (its confirmation field counted up) until a
COMMAND_ACK arrives; a refusal raises :class:`CommandDeniedError` with the vehicle's STATUSTEXT
reason. Arming and mode changes then wait for a HEARTBEAT that reports them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from gcs.dialect import mavlink, mavutil
from gcs.errors import CommandDeniedError, GcsError, GcsTimeoutError
from gcs.link import Link

__all__ = ["Commands", "PX4_MODES"]

#: PX4 modes by name -> (base_mode, main, sub); aliases as MAVSDK / QGroundControl name them
PX4_MODES: dict[str, tuple[int, int, int]] = {
    "POSCTL": (81, 3, 0),
    "POSITION": (81, 3, 0),
    "ALTCTL": (81, 2, 0),
    "MANUAL": (81, 1, 0),
    "STABILIZED": (81, 7, 0),
    "ACRO": (65, 5, 0),
    "OFFBOARD": (29, 6, 0),
    "TAKEOFF": (29, 4, 2),
    "LOITER": (29, 4, 3),
    "HOLD": (29, 4, 3),
    "MISSION": (29, 4, 4),
    "AUTO": (29, 4, 4),
    "RTL": (29, 4, 5),
    "RETURN": (29, 4, 5),
    "LAND": (29, 4, 6),
}
#: (main, sub) -> the modes a vehicle may already report right after switching to it: position
#: control in the air is PX4's hold; a takeoff or mission may have ended in hold; a landing in POSCTL
_THEN = {
    (3, 0): ((4, 3),),
    (4, 3): ((3, 0),),
    (4, 2): ((4, 3),),
    (4, 4): ((4, 3), (4, 6)),
    (4, 6): ((3, 0),),
    (4, 5): ((4, 6), (3, 0)),
}
#: MAV_CMD_COMPONENT_ARM_DISARM's param2 that skips the checks
_FORCE = 21196


class Commands(Link):
    """A link that sends commands (see module doc)."""

    def command(
        self,
        command: int,
        params: Sequence[float] = (),
        timeout: float = 1.0,
        retries: int | None = None,
        check: bool = True,
    ) -> int:
        """COMMAND_LONG with up to ``retries`` repeats (confirmation counted up); the ACK result.

        Raises CommandDeniedError (with the vehicle's STATUSTEXT reason) unless ``check`` is False, and
        GcsTimeoutError when no ACK arrives.
        """
        p = list(params) + [0.0] * (7 - len(params))
        retries = self.retries if retries is None else retries
        since = time.monotonic()
        with self.expect(["COMMAND_ACK"], lambda m: m.command == command) as w:
            for attempt in range(retries + 1):
                self.send("command_long", self.target_system, self.target_component, command, attempt, *p)
                ack = w.get(timeout)
                if ack is not None:
                    break
            else:
                raise GcsTimeoutError(f"command {command}: no COMMAND_ACK after {retries + 1} tries")
        if check and ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandDeniedError(command, ack.result, self._recent_reason(since))
        return int(ack.result)

    # --- arming ------------------------------------------------------------------------------------
    def _wait_armed(self, armed: bool, timeout: float) -> None:
        def ok(m: object) -> bool:
            return (
                m.get_srcSystem() == self.target_system
                and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed
            )

        try:
            self.wait_message("HEARTBEAT", timeout, ok)
        except GcsTimeoutError:
            raise GcsTimeoutError(
                f"{'arming' if armed else 'disarming'} accepted but not reported within {timeout:g} s"
            ) from None

    def arm(self, force: bool = False, wait: float = 3.0) -> None:
        """Arm (``force``: MAVLink's 21196) and wait for a heartbeat that says so (``wait`` s, 0: no)."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, _FORCE if force else 0])
        if wait > 0:
            self._wait_armed(True, wait)

    def disarm(self, force: bool = False, wait: float = 3.0) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0, _FORCE if force else 0])
        if wait > 0:
            self._wait_armed(False, wait)

    # --- modes -------------------------------------------------------------------------------------
    def set_mode(self, name: str, wait: float = 3.0) -> None:
        """PX4 mode by name (POSCTL, HOLD/LOITER, OFFBOARD, MISSION, LAND, RTL, TAKEOFF, ...)."""
        key = name.upper()
        if key not in PX4_MODES:
            raise GcsError(f"unknown mode {name!r}; known: {', '.join(sorted(PX4_MODES))}")
        base, main, sub = PX4_MODES[key]
        self.command(mavlink.MAV_CMD_DO_SET_MODE, [base, main, sub])
        if wait <= 0:
            return
        want = {main << 16 | sub << 24} | {(m2 << 16 | s2 << 24) for m2, s2 in _THEN.get((main, sub), ())}
        try:
            self.wait_message(
                "HEARTBEAT",
                wait,
                lambda m: m.custom_mode in want and m.get_srcSystem() == self.target_system,
            )
        except GcsTimeoutError:
            raise GcsTimeoutError(f"mode {key} accepted but not reported within {wait:g} s") from None

    def wait_mode(self, name: str, timeout: float = 10.0) -> None:
        """Wait until the vehicle reports the PX4 mode ``name`` (e.g. "LOITER" after a takeoff)."""
        key = name.upper()
        try:
            self.wait_message(
                "HEARTBEAT",
                timeout,
                lambda m: m.get_srcSystem() == self.target_system and mavutil.mode_string_v10(m) == key,
            )
        except GcsTimeoutError:
            raise GcsTimeoutError(f"mode {key} not reached within {timeout:g} s (mode {self.mode})") from None

    # --- flight ------------------------------------------------------------------------------------
    def takeoff(self, alt: float | None = None) -> None:
        """Take off to ``alt`` m above home (None: the vehicle's MIS_TAKEOFF_ALT). PX4's param7 is AMSL."""
        p7 = math.nan if alt is None else self.home().altitude / 1000.0 + float(alt)
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, p7])

    def land(self) -> None:
        self.command(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])

    def rtl(self) -> None:
        self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def wait_landed(self, timeout: float = 60.0, disarmed: bool = True) -> None:
        """Wait until EXTENDED_SYS_STATE says on the ground (and, with ``disarmed``, the auto-disarm)."""
        try:
            self.wait_message(
                "EXTENDED_SYS_STATE", timeout, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            )
            if disarmed:
                self._wait_armed(False, timeout)
        except GcsTimeoutError:
            raise GcsTimeoutError(f"not landed within {timeout:g} s") from None

    # --- messages on request -----------------------------------------------------------------------
    def _requested(self, name: str, timeout: float) -> object:
        """The latest ``name`` message, requested (MAV_CMD_REQUEST_MESSAGE) if none was seen yet."""
        m = self.latest.get(name)
        if m is None:
            with self.expect([name]) as w:
                self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [getattr(mavlink, f"MAVLINK_MSG_ID_{name}")])
                m = w.get(timeout)
            if m is None:
                raise GcsTimeoutError(f"no {name}")
        return m

    def home(self, timeout: float = 2.0) -> object:
        """HOME_POSITION (requested if not seen yet)."""
        return self._requested("HOME_POSITION", timeout)

    def global_origin(self, timeout: float = 2.0) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of the vehicle's GPS_GLOBAL_ORIGIN (requested if not seen)."""
        o = self._requested("GPS_GLOBAL_ORIGIN", timeout)
        return o.latitude / 1e7, o.longitude / 1e7, o.altitude / 1000.0
