"""The other two mission types: the geofence (MAV_MISSION_TYPE_FENCE) and the rally points
(MAV_MISSION_TYPE_RALLY), as PX4 stores and reads them.

A fence plan is a list of MAV_CMD_NAV_FENCE_* items: a polygon is ``param1`` consecutive vertex items
(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION, each carrying the vertex count), a circle one
item (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION, ``param1`` the radius [m]); x, y are latitude
and longitude in a global frame (or metres in a local one). A rally plan is a list of
MAV_CMD_NAV_RALLY_POINT items (x, y, z in the item's frame). Both are checked as a whole and swapped
in only when accepted, as the mission is (:class:`ZoneStore`); a refused upload leaves the stored one.

Inside the fence, PX4's rule (Geofence::checkPolygons): inside at least one inclusion zone, when there
is one, and inside no exclusion zone. The zones are kept in the local ENU frame (x, y east and north
[m]); altitude limits stay GF_MAX_VER_DIST's.
"""

from __future__ import annotations

import enum
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from flightstack.mission.geo import GeoFrame
from flightstack.mission.items import GLOBAL_FRAMES, LOCAL_FRAMES, MissionItem, MissionResult, MissionType
from flightstack.mission.plan import MissionError

__all__ = ["FenceCmd", "FenceZones", "ZoneStore", "fence_zones", "rally_points", "check_zone_item"]


class FenceCmd(enum.IntEnum):
    """The MAV_CMD values of fence and rally plans (MAVLink's common dialect)."""

    POLYGON_VERTEX_INCLUSION = 5001
    POLYGON_VERTEX_EXCLUSION = 5002
    CIRCLE_INCLUSION = 5003
    CIRCLE_EXCLUSION = 5004
    RALLY_POINT = 5100


_POLY = (FenceCmd.POLYGON_VERTEX_INCLUSION, FenceCmd.POLYGON_VERTEX_EXCLUSION)
_CIRCLE = (FenceCmd.CIRCLE_INCLUSION, FenceCmd.CIRCLE_EXCLUSION)
_INCLUSION = (FenceCmd.POLYGON_VERTEX_INCLUSION, FenceCmd.CIRCLE_INCLUSION)
_COMMANDS = {MissionType.FENCE: set(_POLY) | set(_CIRCLE), MissionType.RALLY: {FenceCmd.RALLY_POINT}}


def _inside_polygon(x: float, y: float, xy: np.ndarray) -> bool:
    """Even-odd crossing test (PX4's Geofence::insidePolygon). By hand: a few lines at the commander
    rate, where a geometry library's import and per-call overhead would sit in the flight path."""
    inside = False
    n = len(xy)
    j = n - 1
    for i in range(n):
        (xi, yi), (xj, yj) = xy[i], xy[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


@dataclass(frozen=True)
class FenceZones:
    """The geofence in the local frame: polygons as (inclusion, (n, 2) ENU x, y [m]) and circles as
    (inclusion, (2,) centre ENU x, y [m], radius [m])."""

    polygons: tuple[tuple[bool, np.ndarray], ...] = ()
    circles: tuple[tuple[bool, np.ndarray, float], ...] = ()

    @property
    def empty(self) -> bool:
        return not self.polygons and not self.circles

    def breach(self, x: np.ndarray) -> str:
        """Why the ENU point ``x`` is outside the fence ('' when inside, or no fence)."""
        px, py = float(x[0]), float(x[1])
        had_inclusion = inside_inclusion = False
        for k, (incl, xy) in enumerate(self.polygons):
            inside = _inside_polygon(px, py, xy)
            if incl:
                had_inclusion = True
                inside_inclusion |= inside
            elif inside:
                return f"inside exclusion polygon {k}"
        for k, (incl, c, r) in enumerate(self.circles):
            inside = math.hypot(px - float(c[0]), py - float(c[1])) <= r
            if incl:
                had_inclusion = True
                inside_inclusion |= inside
            elif inside:
                return f"inside exclusion circle {k}"
        if had_inclusion and not inside_inclusion:
            return "outside every inclusion zone"
        return ""


def _fail(result: MissionResult, seq: int, text: str) -> MissionError:
    return MissionError(result, f"item {seq}: {text}", seq)


def check_zone_item(it: MissionItem, mission_type: int) -> None:
    """Per-item checks of a fence or rally item as it arrives: command, frame, coordinates, and a
    circle's radius or a vertex's count. Raises MissionError naming the item and the field."""
    s = it.seq
    kind = "fence" if mission_type == MissionType.FENCE else "rally"
    if it.command not in _COMMANDS[MissionType(mission_type)]:
        raise _fail(MissionResult.UNSUPPORTED, s, f"command {it.command} is not a {kind} item")
    if it.frame not in GLOBAL_FRAMES | LOCAL_FRAMES:
        raise _fail(MissionResult.UNSUPPORTED_FRAME, s, f"frame {it.frame} unsupported")
    if not math.isfinite(it.x) or (it.frame in GLOBAL_FRAMES and not -90.0 <= it.x <= 90.0):
        raise _fail(MissionResult.INVALID_PARAM5_X, s, f"x (latitude) {it.x} invalid")
    if not math.isfinite(it.y) or (it.frame in GLOBAL_FRAMES and not -180.0 <= it.y <= 180.0):
        raise _fail(MissionResult.INVALID_PARAM6_Y, s, f"y (longitude) {it.y} invalid")
    if it.command in _CIRCLE and not (math.isfinite(it.param1) and it.param1 > 0.0):
        raise _fail(MissionResult.INVALID_PARAM1, s, f"circle radius (param1) {it.param1} must be > 0")
    if it.command in _POLY and not (math.isfinite(it.param1) and it.param1 >= 3
                                    and it.param1 == int(it.param1)):
        raise _fail(MissionResult.INVALID_PARAM1, s,
                    f"vertex count (param1) {it.param1} must be an integer >= 3")
    if it.command == FenceCmd.RALLY_POINT and not math.isfinite(it.z):
        raise _fail(MissionResult.INVALID_PARAM7, s, "z (altitude) must be finite")


def fence_zones(items: list[MissionItem], geo: GeoFrame) -> FenceZones:
    """The zones of a fence plan, in ENU (raises MissionError naming the item)."""
    polygons: list[tuple[bool, np.ndarray]] = []
    circles: list[tuple[bool, np.ndarray, float]] = []
    k = 0
    while k < len(items):
        it = items[k]
        check_zone_item(it, MissionType.FENCE)
        if it.command in _CIRCLE:
            c = geo.item_to_enu(it.frame, it.x, it.y, 0.0)[:2]
            circles.append((it.command in _INCLUSION, c, float(it.param1)))
            k += 1
            continue
        n = int(it.param1)
        if k + n > len(items):
            raise _fail(MissionResult.INVALID_PARAM1, it.seq,
                        f"polygon of {n} vertices (param1) but only {len(items) - k} items left")
        xy = []
        for v in items[k:k + n]:
            check_zone_item(v, MissionType.FENCE)
            if v.command != it.command or int(v.param1) != n:
                raise _fail(MissionResult.INVALID_PARAM1, v.seq,
                            f"vertex {len(xy)} of the polygon starting at item {it.seq} has command "
                            f"{v.command} and count {v.param1}, expected {int(it.command)} and {n}")
            xy.append(geo.item_to_enu(v.frame, v.x, v.y, 0.0)[:2])
        polygons.append((it.command in _INCLUSION, np.array(xy)))
        k += n
    return FenceZones(tuple(polygons), tuple(circles))


def rally_points(items: list[MissionItem], geo: GeoFrame) -> np.ndarray:
    """(n, 3) ENU [m] of a rally plan's points (raises MissionError naming the item)."""
    pts = []
    for it in items:
        check_zone_item(it, MissionType.RALLY)
        pts.append(geo.item_to_enu(it.frame, it.x, it.y, it.z))
    return np.array(pts, dtype=float).reshape(-1, 3)


@dataclass
class _Check:
    """A fence or rally validation's answer (MissionCheck's ok, result, text, seq)."""

    ok: bool
    result: MissionResult
    text: str = ""
    seq: int | None = None
    value: object = None

    def __iter__(self):
        return iter((self.ok, self.text))


@dataclass
class ZoneStore:
    """The vehicle's fence or rally plan (``mission_type``): the items as uploaded and what they mean
    in the local frame (``zones``: FenceZones; ``points``: (n, 3) ENU rally points). Thread-safe;
    ``generation`` counts the stored plans (uploads and clears)."""

    mission_type: MissionType
    geo: GeoFrame
    max_items: int = 500
    _items: tuple[MissionItem, ...] = ()
    _value: object = None
    _generation: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self._value = self._empty()

    def _empty(self) -> object:
        return FenceZones() if self.mission_type == MissionType.FENCE else np.zeros((0, 3))

    @property
    def items(self) -> tuple[MissionItem, ...]:
        with self._lock:
            return self._items

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def generation(self) -> int:
        with self._lock:
            return self._generation

    @property
    def current(self) -> int:
        return 0

    @property
    def zones(self) -> FenceZones:
        """The geofence (FENCE stores)."""
        with self._lock:
            return self._value

    @property
    def points(self) -> np.ndarray:
        """The rally points, (n, 3) ENU [m] (RALLY stores)."""
        with self._lock:
            return self._value

    def validate(self, items: list[MissionItem], **_ignored) -> _Check:
        """Check a plan as a whole without storing it."""
        if len(items) > self.max_items:
            return _Check(False, MissionResult.NO_SPACE, f"{len(items)} items > {self.max_items}")
        try:
            if self.mission_type == MissionType.FENCE:
                value = fence_zones(list(items), self.geo)
            else:
                value = rally_points(list(items), self.geo)
        except MissionError as exc:
            return _Check(False, exc.result, exc.text, exc.seq)
        return _Check(True, MissionResult.ACCEPTED, "", None, value)

    def commit(self, items: list[MissionItem], chk: _Check) -> bool:
        if not chk.ok:
            return False
        with self._lock:
            self._items, self._value = tuple(items), chk.value
            self._generation += 1
        return True

    def replace(self, items: list[MissionItem], **_ignored) -> _Check:
        """Validate ``items`` and, only if accepted, make them the stored plan."""
        chk = self.validate(items)
        self.commit(list(items), chk)
        return chk

    def clear(self) -> None:
        with self._lock:
            self._items, self._value = (), self._empty()
            self._generation += 1
