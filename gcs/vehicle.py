"""gcs.Vehicle: a MAVLink 2 ground-station client for PX4-dialect vehicles (the tricopter's SITL).

Speaks only MAVLink (pymavlink, common dialect). Frames at this boundary are PX4's: local NED [m]
(x north, y east, z down) and body FRD; angles in degrees where the API says so (yaw, pitch, roll are
ZYX Euler angles of FRD in NED, as Appendix A.6's h). ``goto`` takes NED by default (``frame="ENU"``
converts from x east, y north, z up).

Every operation has a timeout, retries and a clear error: :class:`GcsTimeoutError` when the vehicle does
not answer, :class:`CommandDeniedError` (with the vehicle's STATUSTEXT reason) when it refuses,
:class:`MissionRejectedError` / :class:`ParamRefusedError` likewise. A failed mission or parameter transfer is
retried up to ``retries`` (3) times, as ground stations do; inside a transfer each request is repeated
after a short timeout (MAVLink mission protocol). Progress bars (tqdm, on stderr) when ``progress``.

Importing this module sets MAVLINK20=1 (unless set) and selects pymavlink's "common" dialect for
mavutil, process-wide: MAVLink 2 is what PX4 (and the tricopter) speak.

A reader thread receives and dispatches messages; a heartbeat thread sends HEARTBEAT (MAV_TYPE_GCS)
at 1 Hz so the vehicle sees a ground station (COM_DL_LOSS_T).
"""

from __future__ import annotations

import math
import os
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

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
    "RESULT_NAMES",
    "MISSION_RESULT_NAMES",
]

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
_THEN = {
    (3, 0): ((4, 3),),
    (4, 3): ((3, 0),),
    (4, 2): ((4, 3),),
    (4, 4): ((4, 3), (4, 6)),
    (4, 6): ((3, 0),),
    (4, 5): ((4, 6), (3, 0)),
}
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
MISSION_RESULT_NAMES = {
    v: k[len("MAV_MISSION_") :]
    for k, v in vars(mavlink).items()
    if k.startswith("MAV_MISSION_") and isinstance(v, int) and not k.startswith("MAV_MISSION_TYPE")
}
_GLOBAL = {0, 3, 5, 6}
_LOCAL = {1, 4}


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


@dataclass(frozen=True)
class MissionItem:
    """A mission item with physical x, y (deg in global frames, m in local ones) and z [m]."""

    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1
    current: int = 0

    def xy_int(self) -> tuple[int, int]:
        s = 1e7 if self.frame in _GLOBAL else (1e4 if self.frame in _LOCAL else 1.0)
        x = 0 if not math.isfinite(self.x) else int(round(self.x * s))
        y = 0 if not math.isfinite(self.y) else int(round(self.y * s))
        return x, y

    @staticmethod
    def from_msg(m: object) -> MissionItem:
        if m.get_type() == "MISSION_ITEM_INT":
            s = 1e7 if m.frame in _GLOBAL else (1e4 if m.frame in _LOCAL else 1.0)
            x, y = m.x / s, m.y / s
        else:
            x, y = float(m.x), float(m.y)
        return MissionItem(
            int(m.frame),
            int(m.command),
            float(m.param1),
            float(m.param2),
            float(m.param3),
            float(m.param4),
            x,
            y,
            float(m.z),
            int(m.autocontinue),
            int(m.current),
        )


def quat_from_euler_deg(yaw: float, pitch: float, roll: float) -> list[float]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (FRD -> NED), angles in degrees."""
    y, p, r = (math.radians(a) / 2.0 for a in (yaw, pitch, roll))
    cy, sy, cp, sp, cr, sr = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
    return q if q[0] >= 0 else [-c for c in q]


def euler_deg_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """(yaw, pitch, roll) [deg] of a quaternion (w, x, y, z) FRD -> NED."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)


class _Waiter:
    def __init__(self, types: set[str], pred: Callable[[object], bool] | None) -> None:
        self.types, self.pred, self.q = types, pred, queue.Queue()

    def get(self, timeout: float) -> object | None:
        try:
            return self.q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None


def _bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="item", leave=False)


class Vehicle:
    """A connection to one vehicle (see module doc).

    connect: a pymavlink URL: "udpin:0.0.0.0:14550" (listen where PX4 SITL sends; default) or
    "udpout:127.0.0.1:18570" (send to the vehicle's port). system_id / component_id: ours (255, 190).
    """

    def __init__(
        self,
        connect: str = "udpin:0.0.0.0:14550",
        system_id: int = 255,
        component_id: int = 190,
        heartbeat: bool = True,
        progress: bool = False,
        retries: int = 3,
    ) -> None:
        self.url = connect
        self.conn = mavutil.mavlink_connection(
            connect,
            source_system=system_id,
            source_component=component_id,
            dialect="common",
            autoreconnect=True,
        )
        self.progress = progress
        self.retries = int(retries)
        self.target_system = 0
        self.target_component = 0
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._waiters: list[_Waiter] = []
        self.latest: dict[str, object] = {}
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=200)
        self._chunks: dict[int, list[str]] = {}
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="gcs-rx", daemon=True)
        self._reader.start()
        self._hb = None
        if heartbeat:
            self._hb = threading.Thread(target=self._heartbeats, name="gcs-hb", daemon=True)
            self._hb.start()
        self._offboard: threading.Thread | None = None
        self._offboard_stop = threading.Event()
        self._offboard_target: tuple | None = None
        self._param_types: dict[str, int] = {}

    # ------------------------------------------------------------------------------ plumbing
    def close(self) -> None:
        self.stop_offboard()
        self._stop.set()
        self._reader.join(timeout=1.0)
        if self._hb is not None:
            self._hb.join(timeout=1.5)
        self.conn.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, name: str, *args: object, **kw: object) -> None:
        """Send a message by its pymavlink name, e.g. ``send("command_long", ...)`` (thread-safe)."""
        with self._send_lock:
            getattr(self.conn.mav, f"{name}_send")(*args, **kw)

    def _heartbeats(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self.send(
                    "heartbeat",
                    mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            except OSError:
                pass

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception:
                time.sleep(0.01)
                continue
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            if t == "STATUSTEXT":
                text = self._statustext(m)
                if text is None:
                    continue
            with self._lock:
                self.latest[t] = m
                waiters = [w for w in self._waiters if t in w.types]
            for w in waiters:
                if w.pred is None or w.pred(m):
                    w.q.put(m)

    def _statustext(self, m: object) -> str | None:
        txt = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        txt = txt.split("\x00", 1)[0]
        mid = getattr(m, "id", 0)
        if mid:
            parts = self._chunks.setdefault(mid, [])
            parts.append(txt)
            if len(txt) == 50:
                return None
            txt = "".join(self._chunks.pop(mid))
        m._full_text = txt
        self.texts.append((time.monotonic(), int(m.severity), txt))
        return txt

    @contextmanager
    def expect(self, types: Iterable[str], pred: Callable[[object], bool] | None = None):
        """Register interest in messages before sending a request: ``with v.expect(["X"]) as w: ...``."""
        w = _Waiter(set(types), pred)
        with self._lock:
            self._waiters.append(w)
        try:
            yield w
        finally:
            with self._lock:
                self._waiters.remove(w)

    def wait_message(
        self, types: str | Iterable[str], timeout: float = 3.0, pred: Callable[[object], bool] | None = None
    ) -> object:
        """The next message of one of ``types`` (matching ``pred``); GcsTimeoutError otherwise."""
        types = [types] if isinstance(types, str) else list(types)
        with self.expect(types, pred) as w:
            m = w.get(timeout)
        if m is None:
            raise GcsTimeoutError(f"no {'/'.join(types)} within {timeout:g} s")
        return m

    def _recent_reason(self, since: float, wait: float = 0.3) -> str:
        deadline = time.monotonic() + wait
        while True:
            texts = [txt for (t, sev, txt) in list(self.texts) if t >= since and sev <= 4]
            if texts or time.monotonic() >= deadline:
                return "; ".join(texts)
            time.sleep(0.02)

    # ------------------------------------------------------------------------------ connection
    def wait_heartbeat(self, timeout: float = 10.0) -> object:
        """Wait for an autopilot's HEARTBEAT and target it; GcsTimeoutError with a hint otherwise."""

        def is_vehicle(m: object) -> bool:
            return m.autopilot != mavlink.MAV_AUTOPILOT_INVALID and m.type != mavlink.MAV_TYPE_GCS

        with self._lock:
            hb = self.latest.get("HEARTBEAT")
        if hb is None or not is_vehicle(hb):
            try:
                hb = self.wait_message("HEARTBEAT", timeout, is_vehicle)
            except GcsTimeoutError:
                raise GcsTimeoutError(
                    f"no vehicle heartbeat on {self.url} within {timeout:g} s (is the vehicle "
                    f"running and sending to this port?)"
                ) from None
        self.target_system = hb.get_srcSystem()
        self.target_component = hb.get_srcComponent()
        return hb

    @property
    def mode(self) -> str:
        hb = self.latest.get("HEARTBEAT")
        return mavutil.mode_string_v10(hb) if hb is not None else "UNKNOWN"

    @property
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def status(self) -> dict[str, object]:
        """A summary of the latest telemetry (NED [m], degrees, PX4 mode name)."""
        L = dict(self.latest)
        out: dict[str, object] = {"system": self.target_system, "mode": self.mode, "armed": self.armed}
        hb = L.get("HEARTBEAT")
        if hb is not None:
            out["system_status"] = mavlink.enums["MAV_STATE"][hb.system_status].name
        if "LOCAL_POSITION_NED" in L:
            p = L["LOCAL_POSITION_NED"]
            out["position_ned"] = (p.x, p.y, p.z)
            out["velocity_ned"] = (p.vx, p.vy, p.vz)
        if "ATTITUDE" in L:
            a = L["ATTITUDE"]
            out["yaw_pitch_roll_deg"] = tuple(math.degrees(v) for v in (a.yaw, a.pitch, a.roll))
        if "GLOBAL_POSITION_INT" in L:
            g = L["GLOBAL_POSITION_INT"]
            out["global"] = (g.lat / 1e7, g.lon / 1e7, g.alt / 1000.0, g.relative_alt / 1000.0)
        if "EXTENDED_SYS_STATE" in L:
            out["landed_state"] = mavlink.enums["MAV_LANDED_STATE"][L["EXTENDED_SYS_STATE"].landed_state].name
        if "SYS_STATUS" in L and L["SYS_STATUS"].voltage_battery != 0xFFFF:
            out["battery_v"] = L["SYS_STATUS"].voltage_battery / 1000.0
        if "MISSION_CURRENT" in L:
            mc = L["MISSION_CURRENT"]
            out["mission"] = (mc.seq, getattr(mc, "total", 0))
        out["messages"] = [txt for (_, _, txt) in list(self.texts)[-5:]]
        return out

    # -------------------------------------------------------------------------------- commands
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
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, 21196 if force else 0])
        if wait > 0:
            self._wait_armed(True, wait)

    def disarm(self, force: bool = False, wait: float = 3.0) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0, 21196 if force else 0])
        if wait > 0:
            self._wait_armed(False, wait)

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

    def home(self, timeout: float = 2.0) -> object:
        """HOME_POSITION (requested if not seen yet)."""
        hp = self.latest.get("HOME_POSITION")
        if hp is None:
            with self.expect(["HOME_POSITION"]) as w:
                self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_HOME_POSITION])
                hp = w.get(timeout)
            if hp is None:
                raise GcsTimeoutError("no HOME_POSITION")
        return hp

    def global_origin(self, timeout: float = 2.0) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of the vehicle's GPS_GLOBAL_ORIGIN (requested if not seen)."""
        o = self.latest.get("GPS_GLOBAL_ORIGIN")
        if o is None:
            with self.expect(["GPS_GLOBAL_ORIGIN"]) as w:
                self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN])
                o = w.get(timeout)
            if o is None:
                raise GcsTimeoutError("no GPS_GLOBAL_ORIGIN")
        return o.latitude / 1e7, o.longitude / 1e7, o.altitude / 1000.0

    def takeoff(self, alt: float | None = None) -> None:
        """Take off to ``alt`` m above home (None: the vehicle's MIS_TAKEOFF_ALT). PX4's param7 is AMSL."""
        p7 = math.nan if alt is None else self.home().altitude / 1000.0 + float(alt)
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, p7])

    def land(self) -> None:
        self.command(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])

    def rtl(self) -> None:
        self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_mode(self, name: str, wait: float = 3.0) -> None:
        """PX4 mode by name (POSCTL, HOLD/LOITER, OFFBOARD, MISSION, LAND, RTL, TAKEOFF, ...)."""
        key = name.upper()
        if key not in PX4_MODES:
            raise GcsError(f"unknown mode {name!r}; known: {', '.join(sorted(PX4_MODES))}")
        base, main, sub = PX4_MODES[key]
        self.command(mavlink.MAV_CMD_DO_SET_MODE, [base, main, sub])
        if wait > 0:
            # modes a vehicle may report right after the switch (position control in the air is
            # PX4's hold; a takeoff or mission may already have ended in hold; a landing in POSCTL)
            want = {main << 16 | sub << 24} | {(m2 << 16 | s2 << 24) for m2, s2 in _THEN.get((main, sub), ())}
            try:
                self.wait_message(
                    "HEARTBEAT",
                    wait,
                    lambda m: m.custom_mode in want and m.get_srcSystem() == self.target_system,
                )
            except GcsTimeoutError:
                raise GcsTimeoutError(f"mode {key} accepted but not reported within {wait:g} s") from None

    # -------------------------------------------------------------------------------- offboard
    def _offboard_loop(self, rate: float) -> None:
        while not self._offboard_stop.wait(1.0 / rate):
            tgt = self._offboard_target
            if tgt is None:
                continue
            x, y, z, yaw, pitch, roll = tgt
            tm = 0b0000_1101_1111_1000  # ignore velocity, acceleration, yaw rate; use position and yaw
            tb = int(time.monotonic() * 1000) & 0xFFFFFFFF
            self.send(
                "set_position_target_local_ned",
                tb,
                self.target_system,
                self.target_component,
                mavlink.MAV_FRAME_LOCAL_NED,
                tm,
                x,
                y,
                z,
                0,
                0,
                0,
                0,
                0,
                0,
                math.radians(yaw),
                0,
            )
            self.send(
                "set_attitude_target",
                tb,
                self.target_system,
                self.target_component,
                1 | 2 | 4 | 64,
                quat_from_euler_deg(yaw, pitch, roll),
                0,
                0,
                0,
                0,
            )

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
        time.sleep(0.3)  # PX4 needs the setpoint stream before the switch
        if self.mode != "OFFBOARD":
            self.set_mode("OFFBOARD")
        deadline = time.monotonic() + timeout
        want_q = quat_from_euler_deg(yaw, pitch, roll)
        while True:
            p = self.latest.get("LOCAL_POSITION_NED")
            q = self.latest.get("ATTITUDE_QUATERNION")
            if p is not None:
                d = math.dist((p.x, p.y, p.z), (x, y, z))
                att_ok = True
                if q is not None:
                    dot = abs(sum(a * b for a, b in zip((q.q1, q.q2, q.q3, q.q4), want_q, strict=True)))
                    att_ok = math.degrees(2 * math.acos(min(1.0, dot))) <= att_tolerance
                if d <= tolerance and att_ok:
                    break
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

    # --------------------------------------------------------------------------------- missions
    def upload_mission(
        self,
        items: Sequence[MissionItem],
        retries: int | None = None,
        item_timeout: float = 0.5,
        progress: bool | None = None,
    ) -> float:
        """Upload ``items`` (MISSION_ITEM_INT; MISSION_ITEM when asked with MISSION_REQUEST).

        Each request is awaited ``item_timeout`` s, then the last message is repeated (5 times); a failed
        transfer is retried up to ``retries`` times. Raises MissionRejectedError when the vehicle refuses the
        mission (not retried: the stored mission stays as it was). Returns the transfer time [s].
        """
        retries = self.retries if retries is None else retries
        progress = self.progress if progress is None else progress
        last_err: Exception | None = None
        t0 = time.monotonic()
        for _attempt in range(retries + 1):
            try:
                self._upload_once(list(items), item_timeout, progress)
                return time.monotonic() - t0
            except MissionRejectedError as exc:
                if exc.result != mavlink.MAV_MISSION_OPERATION_CANCELLED:
                    raise
                last_err = exc
            except GcsTimeoutError as exc:
                last_err = exc
        raise GcsTimeoutError(f"mission upload failed after {retries + 1} attempts: {last_err}")

    def _upload_once(self, items: list[MissionItem], item_timeout: float, progress: bool) -> None:
        n = len(items)
        ts, tc = self.target_system, self.target_component
        since = time.monotonic()
        bar = _bar(n, "upload", progress)
        sent: set[int] = set()
        try:
            with self.expect(
                ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                lambda m: (
                    getattr(m, "mission_type", 0) == 0 and m.target_system in (0, self.conn.mav.srcSystem)
                ),
            ) as w:

                def send_count() -> None:
                    self.send("mission_count", ts, tc, n, 0)

                last: Callable[[], None] = send_count
                last()
                tries = 0
                while True:
                    m = w.get(item_timeout)
                    if m is None:
                        tries += 1
                        if tries > 5:
                            raise GcsTimeoutError(
                                f"mission upload: no request after item {max(sent, default=-1)}"
                            )
                        last()
                        continue
                    tries = 0
                    if m.get_type() == "MISSION_ACK":
                        if m.type == mavlink.MAV_MISSION_ACCEPTED:
                            if n == 0 or len(sent) == n:
                                return
                            continue  # a stale ACK of an earlier attempt
                        raise MissionRejectedError(m.type, self._recent_reason(since))
                    seq = m.seq
                    if not 0 <= seq < n:
                        continue
                    it = items[seq]

                    def send_item(
                        seq: int = seq,
                        it: MissionItem = it,
                        as_int: bool = m.get_type() == "MISSION_REQUEST_INT",
                    ) -> None:
                        if as_int:
                            xi, yi = it.xy_int()
                            self.send(
                                "mission_item_int",
                                ts,
                                tc,
                                seq,
                                it.frame,
                                it.command,
                                it.current,
                                it.autocontinue,
                                it.param1,
                                it.param2,
                                it.param3,
                                it.param4,
                                xi,
                                yi,
                                it.z,
                                0,
                            )
                        else:
                            self.send(
                                "mission_item",
                                ts,
                                tc,
                                seq,
                                it.frame,
                                it.command,
                                it.current,
                                it.autocontinue,
                                it.param1,
                                it.param2,
                                it.param3,
                                it.param4,
                                it.x,
                                it.y,
                                it.z,
                                0,
                            )

                    last = send_item
                    last()
                    if seq not in sent:
                        sent.add(seq)
                        if bar is not None:
                            bar.update(1)
        finally:
            if bar is not None:
                bar.close()

    def download_mission(
        self, retries: int | None = None, item_timeout: float = 0.3, progress: bool | None = None
    ) -> list[MissionItem]:
        """The vehicle's mission (MISSION_REQUEST_LIST, then each item by MISSION_REQUEST_INT)."""
        retries = self.retries if retries is None else retries
        progress = self.progress if progress is None else progress
        last_err: Exception | None = None
        for _attempt in range(retries + 1):
            try:
                return self._download_once(item_timeout, progress)
            except GcsTimeoutError as exc:
                last_err = exc
        raise GcsTimeoutError(f"mission download failed after {retries + 1} attempts: {last_err}")

    def _download_once(self, item_timeout: float, progress: bool) -> list[MissionItem]:
        ts, tc = self.target_system, self.target_component
        with self.expect(["MISSION_COUNT"]) as w:
            for _ in range(6):
                self.send("mission_request_list", ts, tc, 0)
                cnt = w.get(max(item_timeout, 0.5))
                if cnt is not None:
                    break
            else:
                raise GcsTimeoutError("mission download: no MISSION_COUNT")
        n = cnt.count
        items: list[MissionItem] = []
        bar = _bar(n, "download", progress)
        try:
            for seq in range(n):
                with self.expect(["MISSION_ITEM_INT"], lambda m, s=seq: m.seq == s) as w:
                    for _ in range(6):
                        self.send("mission_request_int", ts, tc, seq, 0)
                        m = w.get(item_timeout)
                        if m is not None:
                            break
                    else:
                        raise GcsTimeoutError(f"mission download: no item {seq}")
                items.append(MissionItem.from_msg(m))
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        self.send("mission_ack", ts, tc, mavlink.MAV_MISSION_ACCEPTED, 0)
        return items

    def clear_mission(self, timeout: float = 1.0) -> None:
        with self.expect(["MISSION_ACK"]) as w:
            for _ in range(self.retries + 1):
                self.send("mission_clear_all", self.target_system, self.target_component, 0)
                ack = w.get(timeout)
                if ack is not None:
                    break
            else:
                raise GcsTimeoutError("mission clear: no MISSION_ACK")
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise MissionRejectedError(ack.type, "clear refused")

    def start_mission(self, first: int = 0) -> None:
        """MAV_CMD_MISSION_START from item ``first``."""
        self.command(mavlink.MAV_CMD_MISSION_START, [first, 0])

    def fly_mission(
        self,
        count: int,
        timeout: float,
        first: int = 0,
        progress: bool | None = None,
        on_reached: Callable[[int], None] | None = None,
    ) -> list[int]:
        """Start the mission and wait until item ``count - 1`` is reached (MISSION_ITEM_REACHED), with a
        progress bar; returns the items reached in order. GcsTimeoutError after ``timeout`` s, with the
        vehicle's last messages."""
        progress = self.progress if progress is None else progress
        reached: list[int] = []
        bar = _bar(count - first, "mission", progress)
        try:
            with self.expect(["MISSION_ITEM_REACHED"]) as w:
                self.start_mission(first)
                end = time.monotonic() + timeout
                while not reached or reached[-1] < count - 1:
                    left = end - time.monotonic()
                    if left <= 0:
                        last = "; ".join(txt for _, _, txt in list(self.texts)[-3:])
                        raise GcsTimeoutError(
                            f"mission: reached {reached} of {count} items in {timeout:g} s"
                            + (f" ({last})" if last else "")
                        )
                    m = w.get(min(left, 0.5))
                    if m is None or m.seq in reached:
                        continue
                    reached.append(int(m.seq))
                    if bar is not None:
                        bar.update(1)
                    if on_reached is not None:
                        on_reached(int(m.seq))
        finally:
            if bar is not None:
                bar.close()
        return reached

    # ------------------------------------------------------------------------------- parameters
    @staticmethod
    def _pid(m: object) -> str:
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("utf-8", "replace")
        return pid.split("\x00", 1)[0]

    @staticmethod
    def _decode(m: object) -> float:
        if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        return float(m.param_value)

    def param_get(self, name: str, timeout: float = 1.0) -> float:
        """A parameter's value (INT32 values decoded bytewise, as PX4 sends them)."""
        with self.expect(["PARAM_VALUE"], lambda m: self._pid(m) == name) as w:
            for _ in range(self.retries + 1):
                self.send("param_request_read", self.target_system, self.target_component, name.encode(), -1)
                m = w.get(timeout)
                if m is not None:
                    self._param_types[name] = m.param_type
                    return self._decode(m)
        reason = self._recent_reason(time.monotonic() - (self.retries + 1) * timeout, 0.0)
        raise GcsTimeoutError(f"parameter {name}: no PARAM_VALUE" + (f" ({reason})" if reason else ""))

    def param_set(self, name: str, value: float, timeout: float = 1.0) -> float:
        """Set a parameter; returns the value in force. ParamRefusedError (with the reason) if the vehicle
        keeps the old value."""
        ptype = self._param_types.get(name)
        if ptype is None:
            self.param_get(name, timeout)
            ptype = self._param_types[name]
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            if float(value) != int(float(value)):
                raise ParamRefusedError(f"{name} is an integer parameter, got {value}")
            wire = struct.unpack("<f", struct.pack("<i", int(float(value))))[0]
        else:
            wire = float(value)
        since = time.monotonic()
        with self.expect(["PARAM_VALUE"], lambda m: self._pid(m) == name) as w:
            for _ in range(self.retries + 1):
                self.send("param_set", self.target_system, self.target_component, name.encode(), wire, ptype)
                m = w.get(timeout)
                if m is not None:
                    break
            else:
                raise GcsTimeoutError(f"parameter {name}: no PARAM_VALUE after set")
        got = self._decode(m)
        want = float(int(float(value))) if ptype == mavlink.MAV_PARAM_TYPE_INT32 else float(value)
        if not math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-9):
            raise ParamRefusedError(f"{name} = {value} refused, still {got:g}: {self._recent_reason(since)}")
        return got

    def param_list(self, timeout: float = 3.0, progress: bool | None = None) -> dict[str, float]:
        """All parameters (PARAM_REQUEST_LIST, then the missing ones by index)."""
        progress = self.progress if progress is None else progress
        got: dict[int, tuple[str, float]] = {}
        count = None
        bar = None
        with self.expect(["PARAM_VALUE"]) as w:
            self.send("param_request_list", self.target_system, self.target_component)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and (count is None or len(got) < count):
                m = w.get(0.3)
                if m is None:
                    if count is not None:
                        for i in range(count):
                            if i not in got:
                                self.send(
                                    "param_request_read", self.target_system, self.target_component, b"", i
                                )
                    else:
                        self.send("param_request_list", self.target_system, self.target_component)
                    continue
                count = m.param_count
                if bar is None:
                    bar = _bar(count, "params", progress)
                if m.param_index not in got and 0 <= m.param_index < count:
                    got[m.param_index] = (self._pid(m), self._decode(m))
                    self._param_types[self._pid(m)] = m.param_type
                    if bar is not None:
                        bar.update(1)
        if bar is not None:
            bar.close()
        if count is None or len(got) < count:
            raise GcsTimeoutError(f"parameter list incomplete: {len(got)} of {count}")
        return {name: v for _, (name, v) in sorted(got.items())}

    # ----------------------------------------------------------------------------------- watch
    def watch(self, duration: float = 0.0, rate: float = 2.0, out: Callable[[str], None] = print) -> None:
        """Print a live telemetry line at ``rate`` Hz and new STATUSTEXTs for ``duration`` s (0: forever)."""
        t0 = time.monotonic()
        seen = len(self.texts)
        while duration <= 0 or time.monotonic() - t0 < duration:
            s = self.status()
            texts = list(self.texts)
            for _, _, txt in texts[seen:] if len(texts) >= seen else texts:
                out(f"  [vehicle] {txt}")
            seen = len(texts)
            pos = s.get("position_ned")
            ypr = s.get("yaw_pitch_roll_deg")
            line = f"{time.monotonic() - t0:6.1f}s {s['mode']:<9} {'ARMED' if s['armed'] else 'disarmed':<8}"
            if pos:
                line += f" NED [{pos[0]:7.2f} {pos[1]:7.2f} {pos[2]:7.2f}] m"
            if ypr:
                line += f" ypr [{ypr[0]:7.1f} {ypr[1]:6.1f} {ypr[2]:6.1f}] deg"
            if "mission" in s:
                line += f" item {s['mission'][0]}/{s['mission'][1]}"
            out(line)
            time.sleep(1.0 / rate)
