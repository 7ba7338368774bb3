"""QGroundControl .plan files (gcs.planfile): QGC's documented schema read and written, the fence and
rally parts as their wire items, and malformed files refused with the field named."""

from __future__ import annotations

import copy
import json
import math

import pytest

from gcs.missionfile import MissionFileError
from gcs.missions import MissionItem
from gcs.planfile import Plan, format_plan, load_plan, parse_plan, save_plan

LAT0, LON0 = 47.397742, 8.545594

#: a plan as QGC writes one (fields QGC adds that the vehicle has no use for included)
QGC_PLAN = {
    "fileType": "Plan",
    "geoFence": {
        "circles": [{"circle": {"center": [LAT0, LON0], "radius": 15.5}, "inclusion": True, "version": 1}],
        "polygons": [{"inclusion": False, "polygon": [[LAT0 + 1e-5, LON0], [LAT0 + 2e-5, LON0],
                                                      [LAT0 + 2e-5, LON0 + 2e-5]], "version": 1}],
        "version": 2,
    },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 2, "firmwareType": 12, "globalPlanAltitudeMode": 1, "hoverSpeed": 1,
        "items": [
            {"AMSLAltAboveTerrain": None, "Altitude": 2, "AltitudeMode": 1, "autoContinue": True,
             "command": 22, "doJumpId": 1, "frame": 3, "params": [0, 0, 0, None, LAT0, LON0, 2],
             "type": "SimpleItem"},
            {"autoContinue": True, "command": 16, "doJumpId": 2, "frame": 3,
             "params": [0, 0, 0, None, LAT0 + 3e-5, LON0 + 3e-5, 2], "type": "SimpleItem"},
            {"autoContinue": True, "command": 21, "doJumpId": 3, "frame": 3,
             "params": [0, 0, 0, None, 0, 0, 0], "type": "SimpleItem"},
        ],
        "plannedHomePosition": [LAT0, LON0, 488], "vehicleType": 15, "version": 2,
    },
    "rallyPoints": {"points": [[LAT0 - 4e-5, LON0, 3], [LAT0, LON0 - 5e-5, 2.5]], "version": 2},
    "version": 1,
}


def test_a_qgc_plan_reads_into_its_three_parts() -> None:
    p = parse_plan(json.dumps(QGC_PLAN))
    assert [it.command for it in p.mission] == [22, 16, 21]
    assert math.isnan(p.mission[0].param4) and p.mission[1].x == LAT0 + 3e-5 and p.mission[0].z == 2
    assert p.home == (LAT0, LON0, 488)
    # polygon vertices first, each with the vertex count; then the circle with its radius (QGC's order)
    assert [(it.command, it.param1) for it in p.fence] == [(5002, 3.0)] * 3 + [(5003, 15.5)]
    assert [(it.command, it.frame, it.z) for it in p.rally] == [(5100, 3, 3.0), (5100, 3, 2.5)]


def test_written_and_read_back_the_same_and_nan_as_null(tmp_path) -> None:
    p = parse_plan(json.dumps(QGC_PLAN))
    path = tmp_path / "a.plan"
    save_plan(path, p)
    text = path.read_text()
    doc = json.loads(text)
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert (m["version"], m["firmwareType"], m["vehicleType"]) == (2, 12, 15)
    assert m["items"][0]["params"][3] is None and "NaN" not in text
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    assert doc["geoFence"]["polygons"][0]["inclusion"] is False
    assert doc["geoFence"]["circles"][0]["circle"] == {"center": [LAT0, LON0], "radius": 15.5}
    back = load_plan(path)
    assert format_plan(back) == text and len(back.fence) == 4 and len(back.rally) == 2


def test_an_empty_fence_and_rally_are_written_as_qgc_does() -> None:
    doc = json.loads(format_plan(Plan([MissionItem(3, 22, z=2.0)])))
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    assert doc["mission"]["plannedHomePosition"] is None


def _bad(edit) -> dict:
    d = copy.deepcopy(QGC_PLAN)
    edit(d)
    return d


def _set(path: list, value):
    def edit(d):
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
    return edit


def _drop(path: list):
    def edit(d):
        for k in path[:-1]:
            d = d[k]
        del d[path[-1]]
    return edit


@pytest.mark.parametrize(("edit", "field", "why"), [
    (_set(["fileType"], "Mission"), "fileType", "expected 'Plan'"),
    (_set(["version"], 2), "version", "not supported"),
    (_drop(["mission"]), "mission", "missing"),
    (_set(["mission", "version"], 1), "mission.version", "not supported"),
    (_set(["mission", "firmwareType"], 3), "mission.firmwareType", "not PX4"),
    (_set(["mission", "items", 1, "type"], "ComplexItem"), "mission.items[1].type", "ComplexItem"),
    (_set(["mission", "items", 1, "params"], [0, 0, 0]), "mission.items[1].params", "expected 7 numbers"),
    (_set(["mission", "items", 2, "params", 4], "north"), "mission.items[2].params[4]", "expected a number"),
    (_drop(["mission", "items", 0, "command"]), "mission.items[0].command", "missing"),
    (_set(["mission", "items", 0, "autoContinue"], 1), "mission.items[0].autoContinue", "true or false"),
    (_set(["mission", "plannedHomePosition"], [91, 8, 488]), "mission.plannedHomePosition[0]", "latitude"),
    (_set(["geoFence", "version"], 1), "geoFence.version", "not supported"),
    (_set(["geoFence", "polygons", 0, "polygon"], [[LAT0, LON0], [LAT0, LON0 + 1e-5]]),
     "geoFence.polygons[0].polygon", "3 vertices"),
    (_set(["geoFence", "circles", 0, "circle", "radius"], -2), "geoFence.circles[0].circle.radius", "> 0"),
    (_drop(["geoFence", "circles", 0, "inclusion"]), "geoFence.circles[0].inclusion", "missing"),
    (_set(["rallyPoints", "points", 1], [LAT0, 200.0, 2]), "rallyPoints.points[1][1]", "longitude"),
    (_set(["rallyPoints", "version"], 1), "rallyPoints.version", "not supported"),
])
def test_a_malformed_plan_names_its_field(edit, field: str, why: str) -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_plan(json.dumps(_bad(edit)), "x.plan")
    msg = str(exc.value)
    assert msg.startswith(f"x.plan: {field}: ") and why in msg, msg


def test_not_json_and_nan_tokens_are_refused() -> None:
    with pytest.raises(MissionFileError, match=r"x.plan: not JSON: .*line 1"):
        parse_plan('{"fileType": "Plan",', "x.plan")
    text = json.dumps(QGC_PLAN).replace("null", "NaN", 1)
    with pytest.raises(MissionFileError, match="NaN is not JSON"):
        parse_plan(text, "x.plan")
