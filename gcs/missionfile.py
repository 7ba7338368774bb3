"""Mission files: QGC WPL 110 text files and the readable pose-mission YAML / JSON.

QGC WPL 110 (QGroundControl / MAVProxy waypoint files): a first line ``QGC WPL 110``, then one item per
line, tab (or space) separated: index, current, frame, command, param1..param4, x/lat, y/lon, z/alt,
autocontinue. Items are uploaded in file order, as written (no home line is inserted or dropped: PX4
missions have none).

Pose mission (YAML or JSON), one full-pose waypoint per entry, uploaded as MAV_CMD_WAYPOINT_USER_1
(31000): param1 = t [s from the mission's start], param2 roll, param3 pitch, param4 yaw [deg]::

    frame: ENU        # x east, y north, z up [m] in the vehicle's local frame (origin on the ground at
                      # the global origin); or NED (x north, y east, z down); or GLOBAL (lat, lon [deg],
                      # alt [m above home])
    waypoints:
      - {t: 0, x: 0, y: 0, z: 0.0965, yaw: 0, pitch: 0, roll: 0}

yaw, pitch, roll are ZYX Euler angles of body FRD in local NED [deg], unwrapped as Appendix A.6's h
(the vehicle turns the way the numbers go). Entries may instead be ``{takeoff: ALT}`` (NAV_TAKEOFF to
ALT m above home), ``{land: true}`` (NAV_LAND here) or ``{waypoint: [x, y, z], yaw: deg}``
(NAV_WAYPOINT, position and yaw only) in the file's frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pymap3d
import yaml

from gcs.missions import MissionItem

__all__ = [
    "load_mission",
    "save_mission",
    "parse_wpl",
    "format_wpl",
    "pose_items",
    "MissionFileError",
    "USER_1",
]

USER_1 = 31000
_NED, _ENU, _GREL = 1, 4, 6


class MissionFileError(ValueError):
    """A mission file could not be read; the message names the file and the line or entry."""


def parse_wpl(text: str, source: str = "<text>") -> list[MissionItem]:
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines or not lines[0].strip().startswith("QGC WPL"):
        raise MissionFileError(f"{source}: not a QGC WPL file (first line must be 'QGC WPL 110')")
    items = []
    for n, ln in enumerate(lines[1:], start=2):
        f = ln.split("\t") if "\t" in ln else ln.split()
        if len(f) < 12:
            raise MissionFileError(f"{source}: line {n}: expected 12 fields, got {len(f)}")
        try:
            _, cur, frame, cmd = (int(float(v)) for v in f[:4])
            p = [float(v) for v in f[4:11]]
            ac = int(float(f[11]))
        except ValueError as exc:
            raise MissionFileError(f"{source}: line {n}: {exc}") from None
        items.append(MissionItem(frame, cmd, p[0], p[1], p[2], p[3], p[4], p[5], p[6], ac, cur))
    return items


def format_wpl(items: list[MissionItem]) -> str:
    out = ["QGC WPL 110"]
    for i, it in enumerate(items):
        vals = [
            i,
            it.current,
            it.frame,
            it.command,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.x,
            it.y,
            it.z,
            it.autocontinue,
        ]
        out.append("\t".join(f"{v:.8f}" if isinstance(v, float) else str(v) for v in vals))
    return "\n".join(out) + "\n"


def _num(entry: dict, key: str, where: str, default: float | None = None) -> float:
    v = entry.get(key, default)
    if v is None:
        raise MissionFileError(f"{where}: missing {key!r}")
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise MissionFileError(f"{where}: {key} must be a number, got {v!r}") from None
    if not math.isfinite(v):
        raise MissionFileError(f"{where}: {key} must be finite")
    return v


def pose_items(doc: dict, source: str = "<mission>") -> list[MissionItem]:
    """Mission items of a pose-mission document (see module doc)."""
    if not isinstance(doc, dict) or "waypoints" not in doc:
        raise MissionFileError(f"{source}: expected a mapping with 'waypoints'")
    frame = str(doc.get("frame", "ENU")).upper()
    if frame not in ("ENU", "NED", "GLOBAL"):
        raise MissionFileError(f"{source}: frame must be ENU, NED or GLOBAL, got {frame!r}")

    def local(e: dict, where: str) -> tuple[int, float, float, float]:
        if frame == "GLOBAL":
            return _GREL, _num(e, "lat", where), _num(e, "lon", where), _num(e, "alt", where)
        x, y, z = _num(e, "x", where), _num(e, "y", where), _num(e, "z", where)
        if frame == "ENU":
            return _NED, y, x, -z
        return _NED, x, y, z

    items: list[MissionItem] = []
    for k, e in enumerate(doc["waypoints"]):
        where = f"{source}: waypoint {k}"
        if not isinstance(e, dict):
            raise MissionFileError(f"{where}: expected a mapping")
        if "takeoff" in e:
            items.append(MissionItem(_GREL, 22, 0, 0, 0, math.nan, 0.0, 0.0, _num(e, "takeoff", where)))
        elif "land" in e:
            items.append(MissionItem(_GREL, 21, 0, 0, 0, math.nan, 0.0, 0.0, 0.0))
        elif "waypoint" in e:
            w = e["waypoint"]
            if not isinstance(w, list | tuple) or len(w) != 3:
                raise MissionFileError(f"{where}: waypoint must be [x, y, z]")
            keys = ("lat", "lon", "alt") if frame == "GLOBAL" else ("x", "y", "z")
            fr, x, y, z = local(dict(zip(keys, w, strict=True)), where)
            yaw = _num(e, "yaw", where, math.nan) if "yaw" in e else math.nan
            items.append(MissionItem(fr, 16, _num(e, "hold", where, 0.0), 0, 0, yaw, x, y, z))
        else:
            fr, x, y, z = local(e, where)
            items.append(
                MissionItem(
                    fr,
                    USER_1,
                    _num(e, "t", where),
                    _num(e, "roll", where, 0.0),
                    _num(e, "pitch", where, 0.0),
                    _num(e, "yaw", where, 0.0),
                    x,
                    y,
                    z,
                )
            )
    return items


def load_mission(path: str | Path) -> list[MissionItem]:
    """Items of a QGC WPL file or a pose-mission YAML / JSON file (by content and extension)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise MissionFileError(f"{p}: {exc.strerror}") from None
    if text.lstrip().startswith("QGC WPL"):
        return parse_wpl(text, str(p))
    try:
        doc = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise MissionFileError(f"{p}: not valid YAML/JSON: {exc}") from None
    return pose_items(doc, str(p))


def _r(v: float) -> float:
    """6 decimals: float32 wire values (z, params) back to the numbers a person wrote."""
    return round(float(v), 6) + 0.0


def save_mission(path: str | Path, items: list[MissionItem]) -> None:
    """Write a QGC WPL file, or (``.yaml`` / ``.json``) a pose mission when every item is a full-pose
    waypoint in LOCAL_NED (written back in ENU)."""
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml", ".json"):
        if not all(it.command == USER_1 and it.frame == _NED for it in items):
            raise MissionFileError(
                f"{p}: only full-pose LOCAL_NED missions can be saved as pose missions; "
                f"use a .waypoints (QGC WPL) name"
            )
        doc = {
            "frame": "ENU",
            "waypoints": [
                {
                    "t": _r(it.param1),
                    "x": _r(it.y),
                    "y": _r(it.x),
                    "z": _r(-it.z),
                    "yaw": _r(it.param4),
                    "pitch": _r(it.param3),
                    "roll": _r(it.param2),
                }
                for it in items
            ],
        }
        p.write_text(
            json.dumps(doc, indent=1) if p.suffix.lower() == ".json" else yaml.safe_dump(doc, sort_keys=False)
        )
    else:
        p.write_text(format_wpl(items))


def to_global(
    items: list[MissionItem], origin: tuple[float, float, float], home_alt: float
) -> list[MissionItem]:
    """Local (LOCAL_NED / LOCAL_ENU) items as MAV_FRAME_GLOBAL_RELATIVE_ALT_INT about the vehicle's
    global origin (lat [deg], lon [deg], alt AMSL [m], its GPS_GLOBAL_ORIGIN) with altitudes above home
    (``home_alt`` AMSL [m], its HOME_POSITION), via pymap3d; QGroundControl draws global missions on
    its map. Other items are returned unchanged."""
    lat0, lon0, alt0 = origin
    out = []
    for it in items:
        if it.frame == _NED:
            e, n, u = it.y, it.x, -it.z
        elif it.frame == _ENU:
            e, n, u = it.x, it.y, it.z
        else:
            out.append(it)
            continue
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, lat0, lon0, alt0)
        out.append(replace(it, frame=_GREL, x=float(lat), y=float(lon), z=float(alt) - home_alt))
    return out
