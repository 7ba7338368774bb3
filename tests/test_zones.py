"""The fence and rally plans on the vehicle (flightstack.mission.zones): each malformed item refused with
its MAV_MISSION_RESULT and a text naming the item and the field; a refused plan leaves the stored one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.mission import MissionStore
from flightstack.mission.items import MissionItem, MissionResult

LAT0, LON0 = 47.397742, 8.545594
D = 1e-4


def _poly(cmd: int = 5001, n: int = 4, seq0: int = 0) -> list[MissionItem]:
    corners = [(-1, -1), (-1, 1), (1, 1), (1, -1), (0, -1.5)][:n]
    return [MissionItem(seq0 + k, 0, cmd, float(n), x=LAT0 + a * D, y=LON0 + b * D)
            for k, (a, b) in enumerate(corners)]


R = MissionResult


@pytest.mark.parametrize(("items", "result", "text"), [
    ([MissionItem(0, 0, 16, x=LAT0, y=LON0)], R.UNSUPPORTED, "item 0: command 16 is not a fence item"),
    ([MissionItem(0, 2, 5003, 5.0, x=LAT0, y=LON0)], R.UNSUPPORTED_FRAME, "item 0: frame 2"),
    ([MissionItem(0, 0, 5003, 5.0, x=95.0, y=LON0)], R.INVALID_PARAM5_X, "item 0: x (latitude)"),
    ([MissionItem(0, 0, 5003, 5.0, x=LAT0, y=math.nan)], R.INVALID_PARAM6_Y, "item 0: y (longitude)"),
    ([MissionItem(0, 0, 5004, 0.0, x=LAT0, y=LON0)], R.INVALID_PARAM1, "item 0: circle radius"),
    (_poly(n=4)[:3] + [MissionItem(3, 0, 5001, 2.0, x=LAT0, y=LON0)], R.INVALID_PARAM1,
     "item 3: vertex count (param1) 2.0 must be an integer >= 3"),
    (_poly(n=4)[:3], R.INVALID_PARAM1, "item 0: polygon of 4 vertices (param1) but only 3 items left"),
    (_poly(n=4)[:3] + [MissionItem(3, 0, 5002, 4.0, x=LAT0, y=LON0)], R.INVALID_PARAM1,
     "item 3: vertex 3 of the polygon starting at item 0 has command 5002"),
])
def test_a_malformed_fence_is_refused_naming_the_item_and_the_stored_one_kept(items, result, text) -> None:
    store = MissionStore()
    assert store.fence.replace(_poly()).ok
    before = store.fence.items
    chk = store.fence.replace(items)
    assert not chk.ok and chk.result == result and chk.text.startswith(text), chk.text
    assert store.fence.items == before and len(store.fence.zones.polygons) == 1


def test_rally_points_in_enu_and_a_bad_one_refused() -> None:
    store = MissionStore()
    ok = [MissionItem(0, 3, 5100, x=LAT0 + D, y=LON0, z=2.0), MissionItem(1, 4, 5100, x=3.0, y=-1.0, z=0.5)]
    assert store.rally.replace(ok).ok
    pts = store.rally.points
    assert pts.shape == (2, 3) and pts[0][1] == pytest.approx(D * 111_132.0, rel=0.01)
    assert np.allclose(pts[1], [3.0, -1.0, 0.5])  # LOCAL_ENU as given
    chk = store.rally.replace([MissionItem(0, 3, 5100, x=LAT0, y=LON0, z=math.nan)])
    assert not chk.ok and chk.result == MissionResult.INVALID_PARAM7 and "item 0: z (altitude)" in chk.text
    chk = store.rally.replace([MissionItem(0, 3, 5001, 4.0, x=LAT0, y=LON0)])
    assert not chk.ok and "is not a rally item" in chk.text and len(store.rally.points) == 2
    assert store.of_type(2) is store.rally and store.of_type(1) is store.fence and store.of_type(0) is store
