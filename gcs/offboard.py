"""Offboard: a full-pose setpoint streamed to the vehicle, and ``goto``, which flies to a pose
through it.

PX4 leaves (or refuses) OFFBOARD when the setpoint stream stops (COM_OF_LOSS_T), so a thread
repeats the latest target at ``rate`` Hz until ``stop_offboard``: SET_POSITION_TARGET_LOCAL_NED for
the position and yaw, SET_ATTITUDE_TARGET for the full attitude (pitch and roll too: the tricopter
holds any attitude at any position).
"""

from __future__ import annotations

import math
import threading
import time

from gcs.attitude import quat_from_euler_deg
from gcs.commands import Commands
from gcs.dialect import mavlink
from gcs.errors import GcsError, GcsTimeoutError

__all__ = ["Offboard"]

#: SET_POSITION_TARGET_LOCAL_NED.type_mask: ignore velocity, acceleration and yaw rate; use position, yaw
_POSITION_AND_YAW = 0b0000_1101_1111_1000
#: SET_ATTITUDE_TARGET.type_mask: ignore the body rates (1, 2, 4) and the thrust (64); use the attitude
_ATTITUDE_ONLY = 1 | 2 | 4 | 64
#: how long the stream runs before the switch to OFFBOARD [s]: PX4 needs setpoints first
_STREAM_BEFORE_SWITCH_S = 0.3


class Offboard(Commands):
    """A link that streams full-pose offboard setpoints (see module doc)."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)
        self._offboard: threading.Thread | None = None
        self._offboard_stop = threading.Event()
        self._offboard_target: tuple | None = None

    def close(self) -> None:
        self.stop_offboard()
        super().close()

    def stream_pose(
        self,
        x: float,
        y: float,
        z: float,
        yaw: float = 0.0,
        pitch: float = 0.0,
        roll: float = 0.0,
        rate: float = 20.0,
    ) -> None:
        """Stream a full-pose offboard setpoint (NED [m], ZYX degrees) at ``rate`` Hz until stopped."""
        self._offboard_target = (float(x), float(y), float(z), float(yaw), float(pitch), float(roll))
        if self._offboard is None or not self._offboard.is_alive():
            self._offboard_stop.clear()
            self._offboard = threading.Thread(target=self._offboard_loop, args=(rate,), daemon=True)
            self._offboard.start()

    def stop_offboard(self) -> None:
        self._offboard_stop.set()
        if self._offboard is not None:
            self._offboard.join(timeout=1.0)
        self._offboard = None
        self._offboard_target = None

    def _offboard_loop(self, rate: float) -> None:
        while not self._offboard_stop.wait(1.0 / rate):
            if self._offboard_target is not None:
                self._send_pose(*self._offboard_target)

    def _send_pose(self, x: float, y: float, z: float, yaw: float, pitch: float, roll: float) -> None:
        tb = int(time.monotonic() * 1000) & 0xFFFFFFFF
        ts, tc = self.target_system, self.target_component
        self.send(
            "set_position_target_local_ned", tb, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, _POSITION_AND_YAW,
            x, y, z, 0, 0, 0, 0, 0, 0, math.radians(yaw), 0,
        )  # fmt: skip
        q = quat_from_euler_deg(yaw, pitch, roll)
        self.send("set_attitude_target", tb, ts, tc, _ATTITUDE_ONLY, q, 0, 0, 0, 0)

    def goto(
        self,
        x: float,
        y: float,
        z: float,
        yaw: float = 0.0,
        pitch: float = 0.0,
        roll: float = 0.0,
        frame: str = "NED",
        tolerance: float = 0.1,
        att_tolerance: float = 3.0,
        timeout: float = 30.0,
        hold: bool = True,
    ) -> tuple[float, float, float]:
        """Fly to a full pose through offboard: position NED [m] (or ENU with ``frame="ENU"``), yaw,
        pitch, roll [deg] (ZYX of FRD in NED). Waits until within ``tolerance`` m and ``att_tolerance``
        deg; then (``hold``) switches to POSCTL and stops streaming. Returns the final NED position."""
        if frame.upper() == "ENU":
            x, y, z = y, x, -z
        elif frame.upper() != "NED":
            raise GcsError(f"frame must be NED or ENU, got {frame!r}")
        self.stream_pose(x, y, z, yaw, pitch, roll)
        time.sleep(_STREAM_BEFORE_SWITCH_S)
        if self.mode != "OFFBOARD":
            self.set_mode("OFFBOARD")
        deadline = time.monotonic() + timeout
        want_q = quat_from_euler_deg(yaw, pitch, roll)
        while (p := self._arrived((x, y, z), want_q, tolerance, att_tolerance)) is None:
            if time.monotonic() > deadline:
                self.stop_offboard()
                raise GcsTimeoutError(
                    f"goto: not within {tolerance:g} m / {att_tolerance:g} deg after {timeout:g} s"
                )
            time.sleep(0.05)
        if hold:
            self.set_mode("POSCTL")
            self.stop_offboard()
        return (p.x, p.y, p.z)

    def _arrived(self, xyz: tuple[float, float, float], want_q: list[float], tolerance: float,
                 att_tolerance: float) -> object | None:
        """The latest LOCAL_POSITION_NED if it is within ``tolerance`` m of ``xyz`` and the latest
        attitude (when known) within ``att_tolerance`` deg of ``want_q``; None otherwise."""
        p = self.latest.get("LOCAL_POSITION_NED")
        q = self.latest.get("ATTITUDE_QUATERNION")
        if p is None or math.dist((p.x, p.y, p.z), xyz) > tolerance:
            return None
        if q is not None:
            dot = abs(sum(a * b for a, b in zip((q.q1, q.q2, q.q3, q.q4), want_q, strict=True)))
            if math.degrees(2 * math.acos(min(1.0, dot))) > att_tolerance:
                return None
        return p
