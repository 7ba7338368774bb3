"""The main job end to end: ``tricopter demo`` flies figure R over MAVLink through the gcs library
against the SITL (two processes over zenoh), lands and leaves its log and plots."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pyulog import ULog

from sim.harness.demo import run_demo


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_flies_figure_r_over_mavlink_and_lands(tmp_path) -> None:
    s = run_demo(tmp_path / "demo", speed=None, progress=False)
    assert s["reached"] == list(range(7))  # MISSION_ITEM_REACHED for every waypoint, in order
    st = s["status_after_landing"]
    assert st["armed"] is False and st["position_ned"][2] > -0.2  # landed and disarmed
    assert json.loads((tmp_path / "demo" / "summary.json").read_text())["items"] == 7
    assert len(s["plots"]) >= 3
    # tracking, from the flight log: the pose followed the mission's setpoint within a few cm
    log = ULog(s["log"])
    pos = log.get_dataset("vehicle_local_position").data
    sp = log.get_dataset("vehicle_local_position_setpoint").data
    t_sp = sp["timestamp"]
    k = np.searchsorted(pos["timestamp"], t_sp).clip(0, len(pos["timestamp"]) - 1)
    err = np.sqrt((pos["x"][k] - sp["x"]) ** 2 + (pos["y"][k] - sp["y"]) ** 2 + (pos["z"][k] - sp["z"]) ** 2)
    assert np.percentile(err, 99) < 0.1
    assert any(m.message == "Mode MISSION" for m in log.logged_messages)
