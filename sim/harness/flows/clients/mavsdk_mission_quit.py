"""MAVSDK: plain waypoints uploaded, armed and started on the ground; once the mission's current item
reaches QUIT_AT the client exits at once: the ground station goes quiet mid-mission (no heartbeat).
Arguments: PORT WAYPOINTS_JSON QUIT_AT."""

from __future__ import annotations

import json
import os
import sys

from sim.harness.flows.clients._mavsdk import Client, result


def main() -> None:
    port, wps, quit_at = int(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3])
    c = Client(port)
    c.upload_plain(wps)
    c.arm()
    c.mis.start_mission()  # on the ground: PX4's takeoff first
    ok = c.wait(lambda: c.mis.mission_progress().current >= quit_at, 240)
    result({"progress": ok, "current": c.mis.mission_progress().current})
    os._exit(0)  # no clean goodbye: the link just goes quiet


if __name__ == "__main__":
    main()
