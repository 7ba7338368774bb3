"""MAVSDK: takeoff, then offboard position steps (PositionNedYaw at 20 Hz, as MAVSDK's example), each
reached; then land.  Arguments: PORT STEPS_JSON [(north, east, down from the start [m], yaw [deg])]."""

from __future__ import annotations

import json
import math
import sys

from mavsdk.plugins.offboard import Offboard, PositionNedYaw

from sim.harness.flows.clients._mavsdk import Client, result


def main() -> None:
    port, steps = int(sys.argv[1]), json.loads(sys.argv[2])
    c = Client(port)
    tel, act = c.tel, c.act
    off = Offboard(c.system)
    out = {"steps": []}
    act.set_takeoff_altitude(1.5)
    c.arm()
    act.takeoff()
    out["took_off"] = c.wait(lambda: abs(tel.position().relative_altitude_m - 1.5) < 0.1 and tel.in_air(), 60)
    c.sleep_vehicle(2.0)

    def pose():
        pv = tel.position_velocity_ned().position
        return (pv.north_m, pv.east_m, pv.down_m), tel.attitude_euler()

    (n0, e0, d0), eu0 = pose()
    off.set_position_ned(PositionNedYaw(n0, e0, d0, eu0.yaw_deg))
    off.start()
    for dn, de, dd, yaw in steps:
        target = (n0 + dn, e0 + de, d0 + dd, yaw)

        def err(target=target):
            p, eu = pose()
            dyaw = abs((eu.yaw_deg - target[3] + 180.0) % 360.0 - 180.0)
            return math.dist(p, target[:3]), max(dyaw, abs(eu.pitch_deg), abs(eu.roll_deg))

        reached = c.held(err, 40.0, step=lambda target=target: off.set_position_ned(PositionNedYaw(*target)))
        out["steps"].append({"step": [dn, de, dd, yaw], "reached_s": reached, "final": err()})
    off.stop()
    act.land()
    out["landed"] = c.wait(lambda: not tel.armed(), 90)
    result(out)


if __name__ == "__main__":
    main()
