"""MAVSDK with a QGroundControl plan: ``MissionRaw.import_qgroundcontrol_mission`` reads a ``.plan`` the
project wrote, MissionRaw uploads its mission, geofence and rally points and downloads them again, and
the geofence plugin downloads the fence, uploads one of its own (an inclusion polygon and an exclusion
circle 6 m north of it, both about LAT LON, the vehicle's home) and reads it back.  Arguments: PORT
PLAN_PATH LAT LON.  The RESULT line holds what each step gave."""

from __future__ import annotations

import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.geofence import Circle, FenceType, Geofence, GeofenceData, Point, Polygon
from mavsdk.plugins.mission_raw import MissionRaw

from sim.harness.flows.clients._mavsdk import result


def _retry(call, *args):
    """A transfer, tried up to 3 times (as ground stations retry): on a loaded machine the lockstep
    vehicle may miss its reply deadline or MAVSDK its heartbeat timeout; the vehicle keeps its stored
    plan meanwhile."""
    for attempt in range(3):
        try:
            return call(*args)
        except Exception:  # noqa: BLE001 - MissionRawError / GeofenceError: try again
            if attempt == 2:
                raise
            time.sleep(1.0)
    return None


def _items(items) -> list[list]:
    return [[int(i.mission_type), int(i.command), int(i.frame), float(i.param1), int(i.x), int(i.y),
             float(i.z)] for i in items]


def main() -> None:
    port, path, lat, lon = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    s = m.first_autopilot(180.0)
    if s is None:
        raise SystemExit("no autopilot")
    raw, fence = MissionRaw(s), Geofence(s)
    out: dict = {}
    data = raw.import_qgroundcontrol_mission(path)
    out["imported"] = {"mission": _items(data.mission_items), "fence": _items(data.geofence_items),
                       "rally": _items(data.rally_items)}
    _retry(raw.upload_mission, data.mission_items)
    _retry(raw.upload_geofence, data.geofence_items)
    _retry(raw.upload_rally_points, data.rally_items)
    out["downloaded"] = {"mission": _items(_retry(raw.download_mission)),
                         "fence": _items(_retry(raw.download_geofence)),
                         "rally": _items(_retry(raw.download_rallypoints))}
    got = _retry(fence.download_geofence)
    out["plugin_download"] = {
        "polygons": [[int(p.fence_type.value), [[q.latitude_deg, q.longitude_deg] for q in p.points]]
                     for p in got.polygons],
        "circles": [[int(c.fence_type.value), c.point.latitude_deg, c.point.longitude_deg, c.radius]
                    for c in got.circles]}
    # the plugin's own upload: a square inclusion polygon about home, and an exclusion circle north of it
    d = 1e-4
    poly = Polygon()
    poly.points = [_point(lat - d, lon - d), _point(lat - d, lon + d), _point(lat + d, lon + d),
                   _point(lat + d, lon - d)]
    poly.fence_type = FenceType.INCLUSION
    circ = Circle()
    circ.point, circ.radius, circ.fence_type = _point(lat + 5.4e-5, lon), 2.5, FenceType.EXCLUSION
    gd = GeofenceData()
    gd.polygons, gd.circles = [poly], [circ]
    _retry(fence.upload_geofence, gd)
    out["plugin_uploaded"] = {"center": [lat, lon], "d": d}
    out["after_plugin_upload"] = _items(_retry(raw.download_geofence))
    result(out)


def _point(lat: float, lon: float) -> Point:
    p = Point()
    p.latitude_deg, p.longitude_deg = lat, lon
    return p


if __name__ == "__main__":
    main()
