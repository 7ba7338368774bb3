"""QGroundControl plans, geofences and rally points against the REAL SITL (``tricopter sitl --hover 1``:
plant and stack processes, the bridge process, free ports) with real clients: ``tricopter-gcs`` uploads
and downloads a ``.plan`` (mission, geofence, rally points: the same items after MISSION_ITEM_INT's
1e-7 deg quantisation and the float32 params), MAVSDK (in its own process) imports that file with
``MissionRaw.import_qgroundcontrol_mission``, uploads its three parts and uses its geofence plugin, and a
fence uploaded around the hovering vehicle makes the commander return it to the nearest rally point.

One SITL for the module, at ``--speed max``; NAV_DLL_ACT 0, so the ground stations coming and going
(each CLI call is one) start no link-loss failsafe; a faster landing and disarm keep the flight short.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gcs
from gcs.missions import MissionItem
from gcs.planfile import Plan, load_plan, save_plan
from sim.harness.flows.sitl import run_client
from sim.harness.mavlink_testing import free_udp_port
from tests.procs import stop

# one SITL for the module: its tests on one worker (one SITL start, not one per worker)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(600), pytest.mark.xdist_group("plan_sitl")]
ROOT = Path(__file__).resolve().parent.parent
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0  # PX4 SITL's origin, the vehicle's home
M_PER_DEG = 111_195.0


def _ll(north: float, east: float) -> tuple[float, float]:
    return LAT0 + north / M_PER_DEG, LON0 + east / (M_PER_DEG * math.cos(math.radians(LAT0)))


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan_sitl")
    gcs_port, api_port = free_udp_port(), free_udp_port()
    log = open(folder / "sitl.log", "w")  # noqa: SIM115 - closed below
    cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--hover", "1", "--speed", "max", "--seed", "1",
           "--duration", "900", "--log-dir", "", "--report", str(folder / "report.json"),
           "--gcs-port", str(gcs_port), "--api-port", str(api_port), "--gcs-listen", str(free_udp_port()),
           "--api-listen", str(free_udp_port()), "--param", "NAV_DLL_ACT=0", "--param", "COM_DISARM_LAND=0.5",
           "--param", "MPC_LAND_SPEED=0.6", "--param", "MPC_XY_CRUISE=1.5"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        yield {"gcs": gcs_port, "api": api_port, "folder": folder, "log": folder / "sitl.log"}
    finally:
        stop(proc, 60.0, group=True)
        log.close()


def _gcs(port: int, *args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", f"udpin:127.0.0.1:{port}",
                           "--timeout", "180", "--no-progress", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _plan() -> Plan:
    """Three waypoints, an inclusion square of 40 m, an inclusion circle of 30 m, an exclusion polygon and
    an exclusion circle away from home, two rally points: global items, as QGC plans them."""
    nan = math.nan
    mission = [MissionItem(3, 16, 0.0, 0.0, 0.0, nan, *_ll(n, e), 1.5)
               for n, e in [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]]
    sq = [_ll(n, e) for n, e in [(-20, -20), (-20, 20), (20, 20), (20, -20)]]
    ex = [_ll(n, e) for n, e in [(10, 10), (10, 12), (12, 12)]]
    fence = [MissionItem(0, 5001, 4.0, x=a, y=b) for a, b in sq]
    fence += [MissionItem(0, 5002, 3.0, x=a, y=b) for a, b in ex]
    fence += [MissionItem(0, 5003, 30.0, x=LAT0, y=LON0), MissionItem(0, 5004, 1.5, *(0, 0, 0), *_ll(-8, 8))]
    rally = [MissionItem(3, 5100, x=a, y=b, z=z) for (a, b), z in [(_ll(4, 0), 0.0), (_ll(-6, 6), 1.0)]]
    return Plan(mission, fence, rally, (LAT0, LON0, ALT0), 1.0, 0.5)


def _quantised(it: MissionItem) -> tuple:
    f32 = lambda v: float(np.float32(v)) if math.isfinite(v) else "nan"  # noqa: E731
    return (it.frame, it.command, f32(it.param1), f32(it.param2), f32(it.param3), f32(it.param4),
            round(it.x * 1e7), round(it.y * 1e7), f32(it.z), it.autocontinue)


def test_tricopter_gcs_uploads_and_downloads_a_plan_s_three_parts(sitl, tmp_path) -> None:
    up, down = tmp_path / "up.plan", tmp_path / "down.plan"
    plan = _plan()
    save_plan(up, plan)
    r = _gcs(sitl["gcs"], "mission", "upload", str(up))
    assert r.returncode == 0, r.stderr + Path(sitl["log"]).read_text()[-3000:]
    assert "uploaded 3 mission items, 9 geofence items and 2 rally points" in r.stdout
    r = _gcs(sitl["gcs"], "mission", "download", str(down))
    assert r.returncode == 0, r.stderr
    back = load_plan(down)
    for part in ("mission", "fence", "rally"):
        got, want = getattr(back, part), getattr(plan, part)
        assert [_quantised(a) for a in got] == [_quantised(b) for b in want], part
    doc = json.loads(down.read_text())
    assert doc["mission"]["items"][0]["params"][3] is None  # NaN yaw written as null
    assert len(doc["geoFence"]["polygons"]) == 2 and len(doc["geoFence"]["circles"]) == 2
    assert back.home is not None and abs(back.home[0] - LAT0) < 1e-6
    # a malformed plan: refused before anything is sent, the stored plan intact
    bad = json.loads(up.read_text())
    bad["geoFence"]["circles"][1]["circle"]["radius"] = 0
    (tmp_path / "bad.plan").write_text(json.dumps(bad))
    r = _gcs(sitl["gcs"], "mission", "upload", str(tmp_path / "bad.plan"))
    assert r.returncode == 1 and "geoFence.circles[1].circle.radius: must be > 0" in r.stderr
    # a polygon the vehicle refuses (a vertex count that does not add up): its reason, the fence kept
    with gcs.Vehicle(f"udpin:127.0.0.1:{sitl['gcs']}", progress=False) as v:
        v.wait_heartbeat(60)
        with pytest.raises(gcs.MissionRejectedError, match="item 0"):
            v.upload_mission(plan.fence[:3], mission_type=1)
        kept = v.download_mission(mission_type=1)
        assert [_quantised(a) for a in kept] == [_quantised(b) for b in plan.fence]


def test_mavsdk_imports_the_project_s_plan_and_uses_its_geofence_plugin(sitl, tmp_path) -> None:
    path = tmp_path / "p.plan"
    plan = _plan()
    save_plan(path, plan)
    out = run_client("mavsdk_plan", str(sitl["api"]), str(path), str(LAT0), str(LON0), timeout=300)
    imp = out["imported"]
    want = {k: [[t, it.command, it.frame, float(np.float32(it.param1)), round(it.x * 1e7), round(it.y * 1e7),
                 float(np.float32(it.z))] for it in getattr(plan, k)]
            for k, t in (("mission", 0), ("fence", 1), ("rally", 2))}
    # MAVSDK writes fence vertices and circles in MAV_FRAME_GLOBAL and rally points in
    # GLOBAL_RELATIVE_ALT, as the project does
    assert imp == want
    assert out["downloaded"] == want  # through the vehicle and back, MISSION_ITEM_INT's integers
    polys = out["plugin_download"]["polygons"]
    assert [p[0] for p in polys] == [0, 1] and len(polys[0][1]) == 4 and len(polys[1][1]) == 3
    circles = out["plugin_download"]["circles"]
    assert [(c[0], c[3]) for c in circles] == [(0, 30.0), (1, 1.5)]
    after = out["after_plugin_upload"]
    assert [i[1] for i in after] == [5001] * 4 + [5004] and after[4][3] == 2.5
    assert all(i[0] == 1 for i in after)


def _mavproxy() -> str | None:
    exe = Path(sys.executable).parent / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed")
def test_mavproxy_s_fence_and_rally_modules_load_and_save(sitl, tmp_path) -> None:
    """MAVProxy's fence module uploads a fence (``fence load``, QGC WPL 110 rows of fence items) and its
    fence and rally modules download what the vehicle holds (``fence save``, ``rally save``); the gcs
    library checks the vehicle's side on the API link."""
    from gcs.missionfile import format_wpl, parse_wpl

    sq = [_ll(n, e) for n, e in [(-15, -15), (-15, 15), (15, 15), (15, -15)]]
    fence = [MissionItem(0, 5001, 4.0, x=a, y=b) for a, b in sq]
    fence.append(MissionItem(0, 5004, 2.0, *(0, 0, 0), *_ll(-6, 6)))
    (tmp_path / "fence.txt").write_text(format_wpl(fence))
    out: list[str] = []
    mp = subprocess.Popen([sys.executable, _mavproxy(), f"--master=udpin:127.0.0.1:{sitl['gcs']}",
                           "--default-modules=fence,rally,param,link", "--nowait"], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                          cwd=tmp_path)

    def read() -> None:
        for line in mp.stdout:
            out.append(line)

    threading.Thread(target=read, daemon=True).start()

    def say(cmd: str, *words: str, timeout: float = 90.0, again: float = 15.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cmd:
                mp.stdin.write(cmd + "\n")
                mp.stdin.flush()
            t_again = min(end, time.monotonic() + again)
            while time.monotonic() < t_again:
                if any(all(w in line for w in words) for line in list(out)):
                    return True
                time.sleep(0.1)
        return False

    try:
        assert say("", "Received", "parameters", timeout=120), "".join(out)[-2000:]
        assert say("fence load fence.txt", "Sent all 5 fence items"), "".join(out)[-2000:]
        assert say("fence save fence_back.txt", "Saved 5 fence items"), "".join(out)[-2000:]
        assert say("rally save rally_back.txt", "Saved", "rally items"), "".join(out)[-2000:]
    finally:
        mp.stdin.close()
        stop(mp, 10.0)
    back = parse_wpl((tmp_path / "fence_back.txt").read_text())
    with gcs.Vehicle(f"udpin:127.0.0.1:{sitl['api']}", progress=False) as v:
        v.wait_heartbeat(60)
        stored = v.download_mission(mission_type=1)
        rally = v.download_mission(mission_type=2)
    # MAVProxy's waypoint loader carries latitude and longitude through single precision both ways:
    # within 2e-6 deg (0.2 m) of the file (the gcs and MAVSDK round trips above are exact to 1e-7 deg)
    for got, want in ((stored, fence), (back, stored)):
        assert [(a.command, a.param1) for a in got] == [(b.command, b.param1) for b in want]
        assert max(max(abs(a.x - b.x), abs(a.y - b.y)) for a, b in zip(got, want, strict=True)) < 2e-6
    saved = parse_wpl((tmp_path / "rally_back.txt").read_text())
    assert len(rally) == 2 and [a.command for a in saved] == [5100, 5100]
    assert max(max(abs(a.x - b.x), abs(a.y - b.y)) for a, b in zip(saved, rally, strict=True)) < 2e-6


def test_a_fence_breach_returns_to_the_nearest_rally_point(sitl) -> None:
    """The vehicle hovers at home; a fence that excludes home makes the commander's GF_ACTION (3, return)
    fly it to the nearer rally point, 2.5 m north, where it lands and disarms."""
    t0 = time.monotonic()
    with gcs.Vehicle(f"udpin:127.0.0.1:{sitl['gcs']}", progress=False) as v:
        v.wait_heartbeat(180)
        end = time.monotonic() + 240
        while v.mode != "LOITER" and time.monotonic() < end:  # the automatic take-off, then hold
            time.sleep(0.2)
        assert v.mode == "LOITER"
        t1 = time.monotonic()
        rally = [MissionItem(3, 5100, x=a, y=b, z=0.0) for a, b in (_ll(2.5, 0), _ll(-9, -9))]
        v.upload_mission(rally, mission_type=2)
        v.upload_mission([MissionItem(0, 5004, 1.5, x=LAT0, y=LON0)], mission_type=1)  # home excluded
        seen = set()
        end = time.monotonic() + 300
        while v.armed and time.monotonic() < end:
            seen |= {txt for _, _, txt in list(v.texts)}
            time.sleep(0.2)
        seen |= {txt for _, _, txt in list(v.texts)}
        print(f"\nhovering after {t1 - t0:.1f} s wall; breach to disarmed at the rally point "
              f"{time.monotonic() - t1:.1f} s wall")
        assert not v.armed, sorted(seen)
        assert any(t.startswith("Failsafe: geofence breached, returning") for t in seen), sorted(seen)
        assert "Returning to rally point 0" in seen
        p = v.latest["LOCAL_POSITION_NED"]
        assert math.hypot(p.x - 2.5, p.y) < 0.3 and p.z > -0.2  # landed at the rally point (NED)
