"""The command protocol: COMMAND_LONG / COMMAND_INT dispatched to the VehicleApi, COMMAND_ACK, SET_MODE.

Served on the receive thread (:meth:`Commands.now`): REQUEST_MESSAGE, SET_MESSAGE_INTERVAL,
GET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES, and the UNSUPPORTED answer to any command not
listed. Queued by the bridge and run on the stack's thread (:meth:`Commands.execute`): arm / disarm
(21196 in param2 forces), takeoff (param7 AMSL, NaN: MIS_TAKEOFF_ALT; GF_MAX_VER_DIST caps it), land,
RTL, loiter (hold), DO_REPOSITION, MISSION_START, DO_SET_MISSION_CURRENT, DO_SET_MODE, DO_SET_HOME, and
the SET_MODE message. COMMAND_INT's x, y are scaled by the frame (1e7 in global frames, else 1e4). A
refusal is COMMAND_ACK DENIED with the reason in a STATUSTEXT to the peer that asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink import px4, streams
from flightstack.mavlink.link import Link, Links
from flightstack.mavlink.offboard import Offboard
from flightstack.mavlink.streams import autopilot_version
from flightstack.mavlink.vehicle import Severity, Telemetry, VehicleApi
from flightstack.mission.items import GLOBAL_FRAMES

MAV = mavlink2

__all__ = ["Commands", "FORCE_MAGIC"]

FORCE_MAGIC = 21196.0

_NOW_COMMANDS = {
    MAV.MAV_CMD_REQUEST_MESSAGE,
    MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV.MAV_CMD_GET_MESSAGE_INTERVAL,
    MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
}
_VEHICLE_COMMANDS = {
    MAV.MAV_CMD_COMPONENT_ARM_DISARM,
    MAV.MAV_CMD_NAV_TAKEOFF,
    MAV.MAV_CMD_NAV_LAND,
    MAV.MAV_CMD_DO_SET_MODE,
    MAV.MAV_CMD_MISSION_START,
    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV.MAV_CMD_DO_SET_HOME,
    MAV.MAV_CMD_DO_SET_MISSION_CURRENT,
    MAV.MAV_CMD_NAV_LOITER_UNLIM,
    MAV.MAV_CMD_DO_REPOSITION,
}


def _f(v: float) -> bool:
    return isinstance(v, float | int) and math.isfinite(v)


def params7(m: object) -> tuple[list[float], int]:
    """[p1..p7] with p5, p6 as physical numbers (COMMAND_INT: x, y scaled by the frame), and frame."""
    p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
    if m.get_type() == "COMMAND_INT":
        fr = int(m.frame)
        if fr in GLOBAL_FRAMES:
            p += [m.x / 1e7, m.y / 1e7, float(m.z)]
        else:
            p += [m.x / 1e4, m.y / 1e4, float(m.z)]
        return p, fr
    return p + [float(m.param5), float(m.param6), float(m.param7)], MAV.MAV_FRAME_GLOBAL


class Commands:
    """Commands to the VehicleApi (see module doc).

    ``telemetry()``: the bridge's latest snapshot; ``stream_context``: what REQUEST_MESSAGE builds with;
    ``offboard``: the setpoint halves that entering offboard needs.
    """

    def __init__(
        self,
        vehicle: VehicleApi,
        links: Links,
        telemetry: Callable[[], Telemetry | None],
        stream_context: streams.StreamContext,
        offboard: Offboard,
    ) -> None:
        self.vehicle = vehicle
        self.links = links
        self._lock = links.lock
        self._telemetry = telemetry
        self._ctx = stream_context
        self._offboard = offboard

    def _ack(self, link: Link, addr: tuple[str, int], m: object, result: int, text: str = "") -> None:
        self.links.send(
            link,
            link.mav.command_ack_encode(
                m.command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent()
            ),
            addr,
        )
        if text:
            self.links.statustext(text, None, link, addr)

    def failed(self, link: Link, addr: tuple[str, int], m: object, why: str) -> None:
        """A queued COMMAND_LONG / COMMAND_INT or SET_MODE the vehicle could not be asked (it does not
        answer): MAV_RESULT_FAILED and a STATUSTEXT naming why."""
        command = MAV.MAV_CMD_DO_SET_MODE if m.get_type() == "SET_MODE" else m.command
        ack = link.mav.command_ack_encode(command, MAV.MAV_RESULT_FAILED, 0, 0, m.get_srcSystem(),
                                          m.get_srcComponent())
        self.links.send(link, ack, addr)
        self.links.statustext(f"Command failed: {why}", Severity.ERROR, link, addr)

    # ------------------------------------------------------------------------------ receive thread
    def now(self, link: Link, addr: tuple[str, int], m: object) -> bool:
        """Commands answered on the receive thread; False for those queued for poll()."""
        cmd = int(m.command)
        if cmd in _VEHICLE_COMMANDS:
            return False
        if cmd not in _NOW_COMMANDS:
            self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
            return True
        p, _ = params7(m)
        if cmd == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            self.links.send(link, autopilot_version.build(self._ctx, link.mav, None, 0.0), addr)
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            if not _f(p[0]):
                self._ack(
                    link, addr, m, MAV.MAV_RESULT_DENIED, "Request message denied: message id not a number"
                )
                return True
            msg = streams.build(self._ctx, link.mav, int(p[0]), self._telemetry(), self.vehicle.now())
            if msg is None:
                self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
                return True
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            self.links.send(link, msg, addr)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (_f(p[0]) and _f(p[1])):
                self._ack(link, addr, m, MAV.MAV_RESULT_DENIED, "Message interval denied: NaN parameter")
                return True
            mid, us = int(p[0]), p[1]
            if mid not in link.default_rates:
                self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
                return True
            if us < -1:
                self._ack(link, addr, m, MAV.MAV_RESULT_DENIED, f"Message interval denied: {us:g} us")
                return True
            with self._lock:
                if us == -1:
                    link.interval[mid] = 0.0
                elif us == 0:
                    r = link.default_rates[mid]
                    link.interval[mid] = 1.0 / r if r > 0 else 0.0
                else:
                    link.interval[mid] = us / 1e6
                link.next_due.pop(mid, None)
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if _f(p[0]) else -1
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            iv = link.interval.get(mid)
            us = 0 if iv is None else (-1 if iv == 0.0 else int(iv * 1e6))
            self.links.send(link, link.mav.message_interval_encode(mid, us), addr)
        return True

    # ------------------------------------------------------------------------------ stack thread
    def execute(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """A queued COMMAND_LONG / COMMAND_INT, on the stack's thread."""
        cmd = int(m.command)
        p, frame = params7(m)
        V = self.vehicle
        tel = self._telemetry()
        R = MAV
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return self._ack(
                    link,
                    addr,
                    m,
                    R.MAV_RESULT_DENIED,
                    f"Arming denied: param1 must be 1 (arm) or 0 (disarm), got {p[0]:g}",
                )
            force = p[1] == FORCE_MAGIC
            ok, why = V.arm(force) if p[0] == 1.0 else V.disarm(force)
        elif cmd == R.MAV_CMD_NAV_TAKEOFF:
            if math.isnan(p[6]):
                alt = float(V.params["MIS_TAKEOFF_ALT"])
            elif not math.isfinite(p[6]):
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Takeoff denied: altitude not finite")
            else:
                home_amsl = V.mission_store.geo.home_alt_amsl
                alt = p[6] - home_amsl
                if alt < 0.2:
                    return self._ack(
                        link,
                        addr,
                        m,
                        R.MAV_RESULT_DENIED,
                        f"Takeoff denied: param7 {p[6]:g} m AMSL is not above home "
                        f"({home_amsl:.1f} m AMSL); NaN uses MIS_TAKEOFF_ALT",
                    )
            ok, why = V.takeoff(alt)  # the commander checks it against the geofence
        elif cmd == R.MAV_CMD_NAV_LAND:
            if (_f(p[4]) and p[4] != 0.0) or (_f(p[5]) and p[5] != 0.0):
                return self._ack(
                    link,
                    addr,
                    m,
                    R.MAV_RESULT_DENIED,
                    "Land denied: landing at a given position is not supported (use a mission)",
                )
            ok, why = V.land()
        elif cmd == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok, why = V.rtl()
        elif cmd == R.MAV_CMD_NAV_LOITER_UNLIM:
            ok, why = V.hold()
        elif cmd == R.MAV_CMD_DO_REPOSITION:
            ok, why = self._reposition(p, frame)
        elif cmd == R.MAV_CMD_MISSION_START:
            first = 0 if not _f(p[0]) else int(p[0])
            if first < 0:
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, f"Mission start denied: item {first}")
            ok, why = V.mission_start(first)
        elif cmd == R.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not _f(p[0]) or p[0] < 0:
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Set current denied: bad item number")
            ok, why = V.set_mission_current(int(p[0]))
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            if not (_f(p[0]) and _f(p[1]) and _f(p[2])):
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Mode change denied: NaN parameter")
            ok, why = self._set_mode(int(p[0]), int(p[1]), int(p[2]))
        elif cmd == R.MAV_CMD_DO_SET_HOME:
            ok, why = self._set_home(p, frame, tel)
        else:  # pragma: no cover - guarded by _VEHICLE_COMMANDS
            return self._ack(link, addr, m, R.MAV_RESULT_UNSUPPORTED)
        self._ack(link, addr, m, R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED, "" if ok else why)

    def set_mode_msg(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """A queued SET_MODE message, answered with COMMAND_ACK of MAV_CMD_DO_SET_MODE (as PX4)."""
        main, sub = px4.decode_custom_mode(m.custom_mode)
        ok, why = self._set_mode(int(m.base_mode), main, sub)
        self.links.send(
            link,
            link.mav.command_ack_encode(
                MAV.MAV_CMD_DO_SET_MODE,
                MAV.MAV_RESULT_ACCEPTED if ok else MAV.MAV_RESULT_DENIED,
                0,
                0,
                m.get_srcSystem(),
                m.get_srcComponent(),
            ),
            addr,
        )
        if not ok:
            self.links.statustext(why, None, link, addr)

    def _reposition(self, p: list[float], frame: int) -> tuple[bool, str]:
        """MAV_CMD_DO_REPOSITION as PX4: param1 ground speed (-1 the default), param4 yaw [deg] (NaN
        keeps the heading), lat, lon (NaN keeps the horizontal position), altitude in the frame (AMSL
        for MAV_FRAME_GLOBAL, as MAVSDK's goto_location sends it; NaN keeps the altitude). The vehicle
        switches to HOLD and flies there (PX4 changes mode whatever param2's flag says)."""
        geo = self.vehicle.mission_store.geo
        lat, lon, alt = p[4], p[5], p[6]
        if not all(math.isnan(v) or math.isfinite(v) for v in (p[0], p[3], lat, lon, alt)):
            return False, "Reposition denied: parameters must be finite or NaN"
        if int(frame) not in GLOBAL_FRAMES:
            return False, f"Reposition denied: frame {frame} is not a global frame"
        have_xy = _f(lat) and _f(lon) and not (lat == 0.0 and lon == 0.0)
        if have_xy and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return False, "Reposition denied: latitude or longitude out of range"
        home = geo.home_geodetic
        lat_q, lon_q = (lat, lon) if have_xy else (home[0], home[1])
        x = geo.item_to_enu(frame, lat_q, lon_q, alt if _f(alt) else 0.0)
        if not have_xy:
            x[0] = x[1] = math.nan
        if not _f(alt):
            x[2] = math.nan
        return self.vehicle.reposition(x, p[0] if _f(p[0]) else -1.0, p[3])

    def _set_home(self, p: list[float], frame: int, tel: Telemetry | None) -> tuple[bool, str]:
        """MAV_CMD_DO_SET_HOME: param1 1 the present position (on the ground: its ground point), else
        latitude, longitude, altitude AMSL."""
        geo = self.vehicle.mission_store.geo
        if p[0] == 1.0:
            if tel is None:
                return False, "Set home denied: no position yet"
            x = np.array(tel.x, dtype=float)
            x[2] = (
                geo.home_enu[2] if tel.landed is False else x[2] - self.vehicle.mission_store.model.ground_z
            )
            geo.set_home_enu(x)
            return True, ""
        lat, lon, alt = p[4], p[5], p[6]
        if not (_f(lat) and _f(lon) and _f(alt)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return False, "Set home denied: latitude, longitude and altitude must be finite and in range"
        geo.set_home_geodetic(lat, lon, alt)
        return True, ""

    def _set_mode(self, base: int, main: int, sub: int) -> tuple[bool, str]:
        V = self.vehicle
        if not base & px4.FLAG_CUSTOM:
            return False, f"Mode change denied: base mode {base} without the custom-mode flag"
        name = px4.mode_name(main, sub)
        if main == px4.MAIN["POSCTL"] or (main == px4.MAIN["AUTO"] and sub == px4.SUB["LOITER"]):
            return V.hold()
        if main == px4.MAIN["OFFBOARD"]:
            return self._enter_offboard()
        if main == px4.MAIN["AUTO"]:
            if sub == px4.SUB["MISSION"]:
                return V.mission_start(int(V.mission_store.current))
            if sub == px4.SUB["LAND"]:
                return V.land()
            if sub == px4.SUB["RTL"]:
                return V.rtl()
            if sub == px4.SUB["TAKEOFF"]:
                return V.takeoff(float(V.params["MIS_TAKEOFF_ALT"]))
        return False, f"Mode change denied: {name} not available on this vehicle"

    def _enter_offboard(self) -> tuple[bool, str]:
        """Forward the latest paired setpoint, then the request: the commander decides whether the stream
        is live (``Commander.offboard_available``)."""
        now = self.vehicle.now()
        with self._lock:
            sp = self._offboard.paired(now) if self._offboard.last is not None else None
        if sp is not None:
            self.vehicle.offboard_setpoint(sp)
        return self.vehicle.set_offboard(True)
