"""MAVSDK, the flows of its examples in one flight: plain global waypoints started on the ground and
flown to is_mission_finished(); goto_location (AMSL altitude, NaN yaw: the heading is kept) reached;
return_to_launch() until disarmed.  Arguments: PORT WAYPOINTS_JSON GOTO_JSON (north, east [m] from
home, altitude above home [m])."""

from __future__ import annotations

import json
import math
import sys
import time

from sim.harness.flows.clients._mavsdk import Client, result


def main() -> None:
    port, wps, goto = int(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
    c = Client(port)
    tel, act, mis = c.tel, c.act, c.mis
    lat0, lon0, alt0 = c.home()
    out = {}
    c.upload_plain(wps)
    c.arm()
    t0 = time.monotonic()
    mis.start_mission()  # on the ground: PX4's takeoff first
    out["mission_finished"] = c.wait(lambda: mis.is_mission_finished(), 300)
    out["mission_wall_s"] = time.monotonic() - t0
    p = mis.mission_progress()
    out["progress"] = [p.current, p.total]
    yaw0 = tel.attitude_euler().yaw_deg
    glat, glon = c.offset(lat0, lon0, goto[0], goto[1])
    galt = alt0 + goto[2]
    act.goto_location(glat, glon, galt, math.nan)

    def err():
        p, eu = tel.position(), tel.attitude_euler()
        dn, de = c.ned(p.latitude_deg, p.longitude_deg, glat, glon)
        dp = math.sqrt(dn * dn + de * de + (p.absolute_altitude_m - galt) ** 2)
        return dp, max(abs((eu.yaw_deg - yaw0 + 180.0) % 360.0 - 180.0), abs(eu.pitch_deg), abs(eu.roll_deg))

    out["goto_s"] = c.held(err, 120.0)
    out["goto_final"] = list(err())
    act.return_to_launch()
    out["rtl_landed"] = c.wait(lambda: not tel.armed(), 240)
    p = tel.position()
    out["rtl_home_m"] = math.hypot(*c.ned(p.latitude_deg, p.longitude_deg, lat0, lon0))
    result(out)


if __name__ == "__main__":
    main()
