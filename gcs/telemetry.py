"""Telemetry: the vehicle's state as the link's latest messages report it, as one summary
(``status``) or as a live line (``watch``). Frames are PX4's: local NED [m], ZYX degrees."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from gcs.dialect import mavlink
from gcs.link import Link

__all__ = ["Telemetry"]

#: SYS_STATUS.voltage_battery when the vehicle has no battery reading
_NO_VOLTAGE = 0xFFFF


class Telemetry(Link):
    """A link that summarises the vehicle's telemetry."""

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
        if "SYS_STATUS" in L and L["SYS_STATUS"].voltage_battery != _NO_VOLTAGE:
            out["battery_v"] = L["SYS_STATUS"].voltage_battery / 1000.0
        if "MISSION_CURRENT" in L:
            mc = L["MISSION_CURRENT"]
            out["mission"] = (mc.seq, getattr(mc, "total", 0))
        out["messages"] = [txt for (_, _, txt) in list(self.texts)[-5:]]
        return out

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
            out(_status_line(time.monotonic() - t0, s))
            time.sleep(1.0 / rate)


def _status_line(t: float, s: dict[str, object]) -> str:
    """One line of ``watch``: time [s], mode, armed, NED position, ZYX angles, mission item."""
    line = f"{t:6.1f}s {s['mode']:<9} {'ARMED' if s['armed'] else 'disarmed':<8}"
    pos = s.get("position_ned")
    ypr = s.get("yaw_pitch_roll_deg")
    if pos:
        line += f" NED [{pos[0]:7.2f} {pos[1]:7.2f} {pos[2]:7.2f}] m"
    if ypr:
        line += f" ypr [{ypr[0]:7.1f} {ypr[1]:6.1f} {ypr[2]:6.1f}] deg"
    if "mission" in s:
        line += f" item {s['mission'][0]}/{s['mission'][1]}"
    return line
