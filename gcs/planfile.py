"""QGroundControl ``.plan`` files (QGC's documented JSON schema, "Plan File Format"): the mission, the
geofence and the rally points of one flight, read and written with the standard library's json.

The file: ``fileType`` "Plan", ``version`` 1, ``groundStation``, and three parts:

- ``mission``: ``version`` 2, ``firmwareType`` 12 (MAV_AUTOPILOT_PX4), ``vehicleType`` 15
  (MAV_TYPE_TRICOPTER), ``cruiseSpeed``, ``hoverSpeed``, ``plannedHomePosition`` [lat, lon, alt AMSL],
  and ``items``: SimpleItems, each ``type`` "SimpleItem", ``command``, ``frame``, ``autoContinue``,
  ``doJumpId`` and ``params``, the seven numbers of MISSION_ITEM_INT (param1-4, x, y, z; x, y as
  degrees in global frames, metres in local ones) with NaN written as ``null``. ComplexItems (QGC's
  surveys, corridor and structure scans) are refused, naming the item: only the vehicle plans here.
- ``geoFence``: ``version`` 2, ``polygons`` (each ``inclusion``, ``polygon`` [[lat, lon], ...],
  ``version`` 1) and ``circles`` (each ``inclusion``, ``circle`` {``center`` [lat, lon], ``radius`` m},
  ``version`` 1). On the wire (MAV_MISSION_TYPE_FENCE) a polygon is one
  MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION item per vertex, param1 the vertex count, and
  a circle one MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION item, param1 the radius, as QGC and
  MAVSDK's ``MissionRaw.import_qgroundcontrol_mission`` send them.
- ``rallyPoints``: ``version`` 2, ``points`` [[lat, lon, alt above home], ...], on the wire
  MAV_CMD_NAV_RALLY_POINT items in MAV_FRAME_GLOBAL_RELATIVE_ALT (MAV_MISSION_TYPE_RALLY).

A malformed file raises :class:`~gcs.missionfile.MissionFileError` naming the file and the field
(``mission.items[2].params[4]``), before anything is sent, so the vehicle's stored plan stays as it
was. NaN and Infinity are not JSON: a file that writes them is refused (QGC writes ``null``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from gcs.missionfile import MissionFileError
from gcs.missions import MissionItem

__all__ = ["Plan", "parse_plan", "format_plan", "load_plan", "save_plan", "fence_items", "fence_json",
           "rally_items", "rally_json", "FENCE", "RALLY", "MISSION"]

MISSION, FENCE, RALLY = 0, 1, 2  # MAV_MISSION_TYPE
_PX4, _TRICOPTER = 12, 15  # MAV_AUTOPILOT_PX4, MAV_TYPE_TRICOPTER
_POLY_IN, _POLY_EX, _CIRCLE_IN, _CIRCLE_EX, _RALLY = 5001, 5002, 5003, 5004, 5100
_GLOBAL, _GLOBAL_REL = 0, 3  # MAV_FRAME_GLOBAL (fence vertices, as QGC), GLOBAL_RELATIVE_ALT (rally)


@dataclass
class Plan:
    """One flight's three parts as MAVLink items (``mission``, ``fence``, ``rally``: lists of
    gcs.MissionItem, each part's wire form) and the mission's metadata."""

    mission: list[MissionItem] = field(default_factory=list)
    fence: list[MissionItem] = field(default_factory=list)
    rally: list[MissionItem] = field(default_factory=list)
    home: tuple[float, float, float] | None = None  # plannedHomePosition: lat, lon [deg], alt AMSL [m]
    cruise_speed: float = 1.0  # [m/s] QGC's planning speeds (the vehicle plans with its own parameters)
    hover_speed: float = 1.0


class _Where:
    """The file and the field being read, for the error message."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, text: str) -> MissionFileError:
        return MissionFileError(f"{self.source}: {path}: {text}")

    def obj(self, v: object, path: str) -> dict:
        if not isinstance(v, dict):
            raise self.fail(path, f"expected an object, got {type(v).__name__}")
        return v

    def key(self, d: dict, k: str, path: str) -> object:
        if k not in d:
            raise self.fail(f"{path}.{k}" if path else k, "missing")
        return d[k]

    def list(self, v: object, path: str, n: int | None = None) -> list:
        if not isinstance(v, list):
            raise self.fail(path, f"expected a list, got {type(v).__name__}")
        if n is not None and len(v) != n:
            raise self.fail(path, f"expected {n} numbers, got {len(v)}")
        return v

    def num(self, v: object, path: str, null_ok: bool = False) -> float:
        if v is None and null_ok:
            return math.nan
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(path, f"expected a number{' or null' if null_ok else ''}, got {v!r}")
        return float(v)

    def int(self, v: object, path: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(path, f"expected an integer, got {v!r}")
        return v

    def version(self, d: dict, path: str, want: int) -> None:
        p = f"{path}.version" if path else "version"
        v = self.key(d, "version", path)
        if v != want or isinstance(v, bool):
            raise self.fail(p, f"version {v!r} not supported (expected {want})")

    def latlon(self, v: object, path: str, n: int = 2) -> list[float]:
        vals = [self.num(x, f"{path}[{k}]") for k, x in enumerate(self.list(v, path, n))]
        if not -90.0 <= vals[0] <= 90.0:
            raise self.fail(f"{path}[0]", f"latitude {vals[0]} out of range")
        if not -180.0 <= vals[1] <= 180.0:
            raise self.fail(f"{path}[1]", f"longitude {vals[1]} out of range")
        return vals


def _mission(w: _Where, m: dict) -> tuple[list[MissionItem], tuple | None, float, float]:
    w.version(m, "mission", 2)
    fw = w.key(m, "firmwareType", "mission")
    if fw != _PX4:
        raise w.fail("mission.firmwareType", f"{fw!r} is not PX4 ({_PX4})")
    home = None
    if m.get("plannedHomePosition") is not None:
        home = tuple(w.latlon(m["plannedHomePosition"], "mission.plannedHomePosition", 3))
    cruise = w.num(m.get("cruiseSpeed", 1.0), "mission.cruiseSpeed")
    hover = w.num(m.get("hoverSpeed", 1.0), "mission.hoverSpeed")
    items = []
    for k, raw in enumerate(w.list(w.key(m, "items", "mission"), "mission.items")):
        p = f"mission.items[{k}]"
        it = w.obj(raw, p)
        kind = w.key(it, "type", p)
        if kind == "ComplexItem":
            what = it.get("complexItemType", "?")
            raise w.fail(f"{p}.type", f"ComplexItem ({what}) not supported: only SimpleItems (surveys and "
                         "structure scans are not planned on this vehicle)")
        if kind != "SimpleItem":
            raise w.fail(f"{p}.type", f"expected 'SimpleItem', got {kind!r}")
        cmd = w.int(w.key(it, "command", p), f"{p}.command")
        frame = w.int(w.key(it, "frame", p), f"{p}.frame")
        ac = w.key(it, "autoContinue", p)
        if not isinstance(ac, bool):
            raise w.fail(f"{p}.autoContinue", f"expected true or false, got {ac!r}")
        params = w.list(w.key(it, "params", p), f"{p}.params", 7)
        v = [w.num(x, f"{p}.params[{j}]", null_ok=True) for j, x in enumerate(params)]
        items.append(MissionItem(frame, cmd, v[0], v[1], v[2], v[3], v[4], v[5], v[6], int(ac), 0))
    return items, home, cruise, hover


def _fence(w: _Where, g: dict) -> list[MissionItem]:
    w.version(g, "geoFence", 2)
    items: list[MissionItem] = []
    for k, raw in enumerate(w.list(g.get("polygons", []), "geoFence.polygons")):
        p = f"geoFence.polygons[{k}]"
        poly = w.obj(raw, p)
        incl = w.key(poly, "inclusion", p)
        if not isinstance(incl, bool):
            raise w.fail(f"{p}.inclusion", f"expected true or false, got {incl!r}")
        verts = w.list(w.key(poly, "polygon", p), f"{p}.polygon")
        if len(verts) < 3:
            raise w.fail(f"{p}.polygon", f"a polygon needs 3 vertices or more, got {len(verts)}")
        cmd = _POLY_IN if incl else _POLY_EX
        for j, v in enumerate(verts):
            lat, lon = w.latlon(v, f"{p}.polygon[{j}]")
            items.append(MissionItem(_GLOBAL, cmd, float(len(verts)), x=lat, y=lon))
    for k, raw in enumerate(w.list(g.get("circles", []), "geoFence.circles")):
        p = f"geoFence.circles[{k}]"
        c = w.obj(raw, p)
        incl = w.key(c, "inclusion", p)
        if not isinstance(incl, bool):
            raise w.fail(f"{p}.inclusion", f"expected true or false, got {incl!r}")
        circ = w.obj(w.key(c, "circle", p), f"{p}.circle")
        lat, lon = w.latlon(w.key(circ, "center", f"{p}.circle"), f"{p}.circle.center")
        r = w.num(w.key(circ, "radius", f"{p}.circle"), f"{p}.circle.radius")
        if not r > 0.0:
            raise w.fail(f"{p}.circle.radius", f"must be > 0, got {r:g}")
        items.append(MissionItem(_GLOBAL, _CIRCLE_IN if incl else _CIRCLE_EX, r, x=lat, y=lon))
    return items


def _rally(w: _Where, r: dict) -> list[MissionItem]:
    w.version(r, "rallyPoints", 2)
    out = []
    for k, v in enumerate(w.list(r.get("points", []), "rallyPoints.points")):
        lat, lon, alt = w.latlon(v, f"rallyPoints.points[{k}]", 3)
        out.append(MissionItem(_GLOBAL_REL, _RALLY, x=lat, y=lon, z=alt))
    return out


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (QGC writes NaN as null)")


def parse_plan(text: str, source: str = "<plan>") -> Plan:
    """The Plan of a ``.plan`` document (see the module doc); MissionFileError naming the field."""
    w = _Where(source)
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}: not JSON: {exc}") from None
    except ValueError as exc:
        raise MissionFileError(f"{source}: {exc}") from None
    doc = w.obj(doc, "the file")
    ft = w.key(doc, "fileType", "")
    if ft != "Plan":
        raise w.fail("fileType", f"expected 'Plan', got {ft!r}")
    w.version(doc, "", 1)
    mission, home, cruise, hover = _mission(w, w.obj(w.key(doc, "mission", ""), "mission"))
    fence = _fence(w, w.obj(doc["geoFence"], "geoFence")) if doc.get("geoFence") is not None else []
    rally = _rally(w, w.obj(doc["rallyPoints"], "rallyPoints")) if doc.get("rallyPoints") is not None else []
    return Plan(mission, fence, rally, home, cruise, hover)


def _null(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def fence_json(items: list[MissionItem], source: str = "fence") -> dict:
    """The ``geoFence`` object of fence items (vertices grouped by their count, as on the wire)."""
    polygons, circles = [], []
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in (_CIRCLE_IN, _CIRCLE_EX):
            circles.append({"circle": {"center": [it.x, it.y], "radius": it.param1},
                            "inclusion": it.command == _CIRCLE_IN, "version": 1})
            k += 1
        elif it.command in (_POLY_IN, _POLY_EX):
            n = int(it.param1)
            verts = items[k:k + n]
            if n < 3 or len(verts) < n or any(v.command != it.command for v in verts):
                raise MissionFileError(f"{source}: item {k}: a polygon of {n} vertices is incomplete")
            polygons.append({"inclusion": it.command == _POLY_IN, "polygon": [[v.x, v.y] for v in verts],
                             "version": 1})
            k += n
        else:
            raise MissionFileError(f"{source}: item {k}: command {it.command} is not a fence item")
    return {"circles": circles, "polygons": polygons, "version": 2}


def fence_items(doc: dict, source: str = "<geoFence>") -> list[MissionItem]:
    """The wire items of a ``geoFence`` object."""
    return _fence(_Where(source), doc)


def rally_json(items: list[MissionItem]) -> dict:
    return {"points": [[it.x, it.y, it.z] for it in items], "version": 2}


def rally_items(doc: dict, source: str = "<rallyPoints>") -> list[MissionItem]:
    return _rally(_Where(source), doc)


def format_plan(plan: Plan) -> str:
    """The ``.plan`` text of ``plan`` (the fence and rally items as the vehicle stores them)."""
    items = [{"autoContinue": bool(it.autocontinue), "command": int(it.command), "doJumpId": k + 1,
              "frame": int(it.frame), "type": "SimpleItem",
              "params": [_null(v) for v in (it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z)]}
             for k, it in enumerate(plan.mission)]
    mission = {"cruiseSpeed": plan.cruise_speed, "firmwareType": _PX4, "hoverSpeed": plan.hover_speed,
               "items": items, "plannedHomePosition": list(plan.home) if plan.home is not None else None,
               "vehicleType": _TRICOPTER, "version": 2}
    doc = {"fileType": "Plan", "geoFence": fence_json(plan.fence), "groundStation": "tricopter-gcs",
           "mission": mission, "rallyPoints": rally_json(plan.rally), "version": 1}
    return json.dumps(doc, indent=4, allow_nan=False) + "\n"


def load_plan(path: str | Path) -> Plan:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise MissionFileError(f"{p}: {exc.strerror}") from None
    return parse_plan(text, str(p))


def save_plan(path: str | Path, plan: Plan) -> None:
    Path(path).write_text(format_plan(plan))
