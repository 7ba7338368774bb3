"""The gcs library and the tricopter-gcs CLI against the kinematic stand-in over UDP (MAVLink only),
including a 20-item upload through a lossy proxy and the 100-item upload time."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

import gcs
from gcs.missionfile import MissionFileError, format_wpl, load_mission, parse_wpl, pose_items
from sim.harness.mavlink_testing import LossyUdpProxy, StandInHarness, free_udp_port

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parent.parent
FIG_R = ROOT / "gcs" / "missions" / "figure_r.yaml"
SQUARE = ROOT / "gcs" / "missions" / "square.waypoints"


@pytest.fixture
def rig():
    h = StandInHarness()
    v = gcs.Vehicle(f"udpin:127.0.0.1:{h.gcs_port}")
    v.wait_heartbeat(5)
    yield h, v
    v.close()
    h.close()


def circle_items(n: int, r: float = 3.0, z: float = -2.0) -> list[gcs.MissionItem]:
    """A takeoff and n - 1 NAV_WAYPOINTs on a circle (LOCAL_NED), flown through."""
    out = [gcs.MissionItem(6, 22, 0, 0, 0, math.nan, 0.0, 0.0, -z)]
    for k in range(n - 1):
        a = 2 * math.pi * k / (n - 1)
        out.append(gcs.MissionItem(1, 16, 0, 0, 0, math.nan, r * math.cos(a), r * math.sin(a), z))
    return out


def test_mission_files() -> None:
    items = load_mission(FIG_R)
    assert len(items) == 7 and all(it.command == 31000 and it.frame == 1 for it in items)
    # ENU [1, 1, 2] -> NED x = north = 1, y = east = 1, z = -2; h = [yaw, pitch, roll] -> param4, 3, 2
    it = items[3]
    assert (it.x, it.y, it.z) == (1.0, 3.0, -2.0) and (it.param1, it.param4, it.param3, it.param2) == (
        30,
        -360,
        -64,
        0,
    )
    sq = load_mission(SQUARE)
    assert [i.command for i in sq] == [22, 16, 16, 16, 16, 21] and sq[1].frame == 3
    assert parse_wpl(format_wpl(sq)) == sq or all(
        a.command == b.command for a, b in zip(parse_wpl(format_wpl(sq)), sq, strict=True)
    )
    with pytest.raises(MissionFileError, match="waypoint 0: missing 't'"):
        pose_items({"frame": "ENU", "waypoints": [{"x": 0, "y": 0, "z": 1}]})
    with pytest.raises(MissionFileError, match="frame"):
        pose_items({"frame": "XYZ", "waypoints": []})


def test_status_commands_modes_and_goto(rig) -> None:
    h, v = rig
    time.sleep(1.2)
    s = v.status()
    assert s["mode"] == "POSCTL" and not s["armed"] and s["landed_state"] == "MAV_LANDED_STATE_ON_GROUND"
    assert s["global"][0] == pytest.approx(47.397742) and s["position_ned"][2] == pytest.approx(
        -0.0965, abs=1e-3
    )
    with pytest.raises(gcs.CommandDeniedError, match="not armed"):
        v.takeoff(1.5)
    v.arm()
    v.takeoff(1.5)
    v.wait_message("HEARTBEAT", 10, lambda m: v.mode == "LOITER")
    assert v.latest["LOCAL_POSITION_NED"].z == pytest.approx(-1.5, abs=0.05)
    pos = v.goto(1.0, -0.5, -2.0, yaw=45.0, pitch=-20.0, roll=5.0, tolerance=0.05, timeout=15)
    assert pos == pytest.approx((1.0, -0.5, -2.0), abs=0.05)
    yaw, pitch, roll = gcs.euler_deg_from_quat(
        [getattr(v.latest["ATTITUDE_QUATERNION"], f"q{i}") for i in range(1, 5)]
    )
    assert (yaw, pitch, roll) == pytest.approx((45.0, -20.0, 5.0), abs=3.0)
    assert v.mode == "LOITER"  # goto ends in position hold
    with pytest.raises(gcs.GcsError, match="unknown mode"):
        v.set_mode("SPORT")
    v.set_mode("LAND")
    with pytest.raises(gcs.CommandDeniedError, match="not landed"):
        v.disarm()


def test_params_through_the_library(rig) -> None:
    h, v = rig
    assert v.param_get("TRI_KX") == pytest.approx(106.97, rel=1e-6)
    assert v.param_set("COM_OF_LOSS_T", 2.0) == 2.0 and h.vehicle.params["COM_OF_LOSS_T"] == 2.0
    with pytest.raises(gcs.ParamRefusedError, match="outside"):
        v.param_set("COM_OF_LOSS_T", 1000.0)
    assert h.vehicle.params["COM_OF_LOSS_T"] == 2.0
    assert v.param_set("NAV_DLL_ACT", 3) == 3 and h.vehicle.params["NAV_DLL_ACT"] == 3  # INT32 bytewise
    with pytest.raises(gcs.GcsTimeoutError, match="NO_SUCH_PARAM"):
        v.param_get("NO_SUCH_PARAM", timeout=0.2)
    allp = v.param_list()
    assert len(allp) == len(h.vehicle.params) and allp["TRI_GAMMA"] == 1000.0


def test_mission_upload_download_start_and_reached(rig) -> None:
    h, v = rig
    items = load_mission(FIG_R)
    v.upload_mission(items)
    back = v.download_mission()
    assert len(back) == 7 and all(
        a.command == b.command and a.param4 == b.param4 for a, b in zip(items, back, strict=True)
    )
    assert back[3].x == pytest.approx(1.0) and back[3].y == pytest.approx(3.0)
    # an infeasible mission is refused with the vehicle's reason; the old one stays
    bad = list(items)
    bad[2] = gcs.MissionItem(1, 31000, 10.5, 0, -64, -270, 2.0, 10.0, -2.0)
    with pytest.raises(gcs.MissionRejectedError, match="INVALID.*item 2"):
        v.upload_mission(bad)
    assert len(v.download_mission()) == 7 and h.vehicle.mission_store.items[2].y == pytest.approx(2.0)
    # a short pose mission from the ground: arm, start, items reached in order, then hold
    short = pose_items(
        {
            "frame": "ENU",
            "waypoints": [
                {"t": 0, "x": 0, "y": 0, "z": 0.0965, "yaw": 0, "pitch": 0, "roll": 0},
                {"t": 4, "x": 0, "y": 0, "z": 1.0, "yaw": 0, "pitch": 0, "roll": 0},
                {"t": 8, "x": 1, "y": 0, "z": 1.0, "yaw": -90, "pitch": -10, "roll": 0},
            ],
        }
    )
    v.upload_mission(short)
    with pytest.raises(gcs.CommandDeniedError, match="not armed"):
        v.start_mission()
    v.arm()
    assert v.armed
    modes = []
    assert v.fly_mission(3, timeout=15, on_reached=lambda seq: modes.append(v.mode)) == [0, 1, 2]
    assert "MISSION" in modes
    v.wait_mode("LOITER", 3)
    p = v.latest["LOCAL_POSITION_NED"]
    assert (p.x, p.y, p.z) == pytest.approx((0.0, 1.0, -1.0), abs=0.05)
    v.land()
    v.wait_landed(timeout=20)  # on the ground and auto-disarmed (COM_DISARM_LAND)
    assert not v.armed


def test_a_local_pose_mission_sent_as_global_items_plans_the_same_trajectory(rig) -> None:
    import numpy as np

    from flightstack.mission import StartPose
    from gcs.missionfile import to_global

    h, v = rig
    local = load_mission(FIG_R)
    glob = to_global(local, v.global_origin(), v.home().altitude / 1000.0)
    assert all(it.frame == 6 for it in glob) and glob[1].x == pytest.approx(47.397751, abs=1e-6)
    store = h.vehicle.mission_store
    start = StartPose(np.array([0.0, 0.0, 0.0965]), np.eye(3))
    v.upload_mission(local)
    tl = store.start(start, 0.0).trajectory
    v.upload_mission(glob)
    assert store.items[3].frame == 6
    tg = store.start(start, 0.0).trajectory
    t = np.linspace(0, 60, 121)
    # MISSION_ITEM_INT carries 1e-7 deg: about 1.1 cm north, 0.75 cm east
    assert np.abs(tl.evaluate_many(t).x - tg.evaluate_many(t).x).max() < 1.2e-2


def test_twenty_items_through_a_lossy_link() -> None:
    client_port = free_udp_port()
    proxy = LossyUdpProxy(client_port, loss=0.10, seed=5)
    h = StandInHarness(gcs_port=proxy.vehicle_side_port)
    v = gcs.Vehicle(f"udpin:127.0.0.1:{client_port}")
    try:
        v.wait_heartbeat(5)
        items = circle_items(20)
        dt = v.upload_mission(items, retries=3)
        assert h.vehicle.mission_store.count == 20
        back = v.download_mission(retries=3)
        assert len(back) == 20 and back[7].x == pytest.approx(items[7].x, abs=1e-4)
        print(
            f"\n20 items over a 10 % lossy link: upload {dt:.2f} s; dropped {proxy.dropped}, "
            f"passed {proxy.passed}, "
            f"vehicle re-requests {h.bridge.stats()['mission_rerequests']}"
        )
        assert sum(proxy.dropped.values()) > 0
    finally:
        v.close()
        h.close()
        proxy.close()


def test_upload_time_of_100_items(rig) -> None:
    h, v = rig
    items = circle_items(100, r=4.0)
    times = [v.upload_mission(items) for _ in range(2)]
    assert h.vehicle.mission_store.count == 100
    t0 = time.perf_counter()
    h.vehicle.mission_store.validate(list(h.vehicle.mission_store.items))
    val = time.perf_counter() - t0
    print(f"\n100-item upload: {min(times):.2f} s (validation {val:.2f} s)")  # measured, not asserted


def _cli(port: int, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--timeout",
            "5",
            "--no-progress",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
    )


def test_cli(tmp_path: Path) -> None:
    with StandInHarness() as h:
        r = _cli(h.gcs_port, "status")
        assert r.returncode == 0, r.stderr
        assert "POSCTL" in r.stdout and "position_ned" in r.stdout
        r = _cli(h.gcs_port, "mission", "upload", str(FIG_R))
        assert r.returncode == 0 and "uploaded 7 items" in r.stdout, r.stderr
        r = _cli(h.gcs_port, "params", "set", "TRI_KX", "1e9")
        assert r.returncode == 1 and "outside" in r.stderr and h.vehicle.params["TRI_KX"] == 106.97
        r = _cli(h.gcs_port, "mission", "download")
        assert r.returncode == 0 and r.stdout.startswith("QGC WPL 110") and len(r.stdout.splitlines()) == 8
        out = tmp_path / "fig_r.yaml"
        r = _cli(h.gcs_port, "mission", "download", str(out))
        assert r.returncode == 0 and load_mission(out) == load_mission(FIG_R), r.stderr
        r = _cli(h.gcs_port, "watch", "--duration", "1.5", "--rate", "4")
        assert r.returncode == 0 and "POSCTL" in r.stdout and "NED [" in r.stdout, r.stderr
        r = _cli(h.gcs_port, "mode", "OFFBOARD")
        assert r.returncode == 1 and "no setpoint stream" in r.stderr
    r = _cli(free_udp_port(), "status")
    assert r.returncode == 1 and "no vehicle heartbeat" in r.stderr


class _Msg:
    """A received MAVLink message, as the link hands it over."""

    def __init__(self, kind: str, **fields: object) -> None:
        self._kind = kind
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._kind


class _ScriptedLink:
    """The link side of one mission upload: the vehicle's answers in order (None: silence)."""

    def __init__(self, answers: list[_Msg | None]) -> None:
        from types import SimpleNamespace

        self.answers, self.sent = list(answers), []
        self.target_system, self.target_component = 1, 1
        self.conn = SimpleNamespace(mav=SimpleNamespace(srcSystem=255))

    def send(self, name: str, *args: object) -> None:
        self.sent.append((name, *args))

    def get(self, timeout: float) -> _Msg | None:
        return self.answers.pop(0) if self.answers else None

    def expect(self, types, pred=None):
        import contextlib

        return contextlib.nullcontext(self)

    def _recent_reason(self, since: float, wait: float = 0.3) -> str:
        return "the vehicle's reason"


def _upload(answers: list[_Msg | None], items: list[gcs.MissionItem]) -> _ScriptedLink:
    from gcs.missions import _Upload

    link = _ScriptedLink(answers)
    _Upload(link, items, item_timeout=0.0, bar=None).run()
    return link


def test_upload_answers_each_request_in_its_form_and_ignores_a_stale_ack() -> None:
    items = circle_items(2)
    ack = _Msg("MISSION_ACK", type=0, target_system=255)
    link = _upload(
        [
            ack,  # stale: of an earlier attempt, before any item went out
            _Msg("MISSION_REQUEST_INT", seq=0, target_system=255),
            _Msg("MISSION_REQUEST", seq=1, target_system=255),
            _Msg("MISSION_REQUEST", seq=7, target_system=255),  # out of range: not answered
            ack,
        ],
        items,
    )
    names = [s[0] for s in link.sent]
    assert names == ["mission_count", "mission_item_int", "mission_item"]
    assert link.sent[0][3] == 2
    assert link.sent[2][12:14] == (items[1].x, items[1].y)  # the float form: physical x, y
    assert link.sent[1][12:14] == items[0].xy_int()


def test_upload_repeats_the_last_message_five_times_then_gives_up() -> None:
    items = circle_items(2)
    with pytest.raises(gcs.GcsTimeoutError, match="no request after item 0"):
        _upload([_Msg("MISSION_REQUEST_INT", seq=0, target_system=255)], items)
    link = _ScriptedLink([_Msg("MISSION_REQUEST_INT", seq=0, target_system=255)])
    from gcs.missions import _Upload

    with pytest.raises(gcs.GcsTimeoutError):
        _Upload(link, items, item_timeout=0.0, bar=None).run()
    assert [s[0] for s in link.sent] == ["mission_count"] + ["mission_item_int"] * 6


def test_upload_refusal_carries_the_vehicle_s_reason() -> None:
    with pytest.raises(gcs.MissionRejectedError, match="INVALID_SEQUENCE.*the vehicle's reason"):
        _upload([_Msg("MISSION_ACK", type=13, target_system=255)], circle_items(2))
