"""The MAVLink bridge against real pymavlink clients over real UDP sockets (free ports).

The vehicle is the KINEMATIC STAND-IN (sim.harness.standin) with the real Commander,
ParamStore and MissionStore; the SITL end-to-end tests live elsewhere.
"""

from __future__ import annotations

import math
import socket
import statistics
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil

import gcs.vehicle  # noqa: F401  (selects pymavlink's MAVLink 2 common dialect)
from flightstack import frames
from flightstack.msg.messages import NavState
from sim.harness.mavlink_testing import StandInHarness

pytestmark = pytest.mark.timeout(120)
mavlink = mavutil.mavlink
FIG_R = [
    (0, [0, 0, 0.0965], [0, 0, 0]),
    (10, [1, 1, 2], [-180, -64, 0]),
    (20, [2, 2, 2], [-270, -64, 0]),
    (30, [3, 1, 2], [-360, -64, 0]),
    (40, [2, 0, 2], [-450, -64, 0]),
    (50, [1, 1, 2], [-540, -64, 0]),
    (60, [0, 1, 2], [-540, -45, 0]),
]


class Client:
    """A raw pymavlink ground station listening where the vehicle sends."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
        )
        self.mav = self.c.mav
        self.texts: list[str] = []
        self.backlog: list = []

    def recv(self, types, cond=None, timeout: float = 3.0):
        types = [types] if isinstance(types, str) else types
        for m in list(self.backlog):
            if m.get_type() in types and (cond is None or cond(m)):
                self.backlog.remove(m)
                return m
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.c.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def drain(self) -> None:
        while self.c.recv_match(blocking=False) is not None:
            pass

    def pump(self) -> None:
        """Read what is waiting (keeps the socket buffer from overflowing), keeping the STATUSTEXTs."""
        while (m := self.c.recv_match(blocking=False)) is not None:
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            elif m.get_type() == "COMMAND_ACK":
                self.backlog.append(m)

    def command(self, cmd: int, *p: float, target=(1, 1), timeout: float = 2.0):
        p = list(p) + [0.0] * (7 - len(p))
        self.mav.command_long_send(target[0], target[1], cmd, 0, *p)
        return self.recv("COMMAND_ACK", lambda m: m.command == cmd, timeout)

    def text_matching(self, word: str, timeout: float = 1.0) -> str | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t in self.texts:
                if word.lower() in t.lower():
                    return t
            self.recv("STATUSTEXT", timeout=0.1)
        return None

    def close(self) -> None:
        self.c.close()


@pytest.fixture
def rig():
    h = StandInHarness()
    c = Client(h.gcs_port)
    assert c.recv("HEARTBEAT", timeout=5) is not None  # the vehicle now answers us where we listen
    yield h, c
    c.close()
    h.close()


def wait_mode(c: Client, name: str, timeout: float = 8.0) -> bool:
    return c.recv("HEARTBEAT", lambda m: mavutil.mode_string_v10(m) == name, timeout) is not None


def test_heartbeat_fields_and_px4_modes(rig) -> None:
    h, c = rig
    hb = c.recv("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_TRICOPTER and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert mavutil.mode_string_v10(hb) == "POSCTL" and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    assert wait_mode(c, "TAKEOFF")
    assert wait_mode(c, "LOITER", 10.0)  # hold in the air
    hb = c.recv("HEARTBEAT")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    # DO_SET_MODE with PX4 main/sub modes, as pymavlink's set_mode does
    c.c.target_system, c.c.target_component = 1, 1
    c.c.set_mode("RTL")
    assert wait_mode(c, "RTL")
    c.c.set_mode("POSCTL")
    assert wait_mode(c, "LOITER")  # POSCTL in the air is the stack's position hold
    c.c.set_mode("LAND")
    assert wait_mode(c, "LAND")
    es = c.recv("EXTENDED_SYS_STATE", lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING)
    assert es is not None


def test_commands_accept_deny_and_unsupported(rig) -> None:
    h, c = rig
    # unknown command -> UNSUPPORTED
    assert c.command(12345).result == mavlink.MAV_RESULT_UNSUPPORTED
    # bad parameters -> DENIED with a STATUSTEXT saying why
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan).result == mavlink.MAV_RESULT_DENIED
    assert c.text_matching("param1 must be")
    nan4 = (math.nan,) * 4
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, *nan4).result == mavlink.MAV_RESULT_DENIED
    assert c.text_matching("not armed")
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 2.0)
    assert ack.result == mavlink.MAV_RESULT_DENIED and c.text_matching("AMSL")
    # COMMAND_INT: DO_SET_MODE to OFFBOARD without a setpoint stream is denied, as PX4
    c.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 1, 6, 0, 0, 0, 0, 0)
    ack = c.recv("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_DENIED and c.text_matching("no setpoint stream")
    # COMMAND_INT NAV_TAKEOFF at home + 1.5 m (param z is AMSL)
    c.mav.command_int_send(
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        0,
        0,
        0,
        0,
        0,
        math.nan,
        0,
        0,
        488.0 + 1.5,
    )
    ack = c.recv("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    # REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES -> AUTOPILOT_VERSION
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    av = c.recv("AUTOPILOT_VERSION")
    for cap in (
        "MISSION_INT",
        "PARAM_FLOAT",
        "COMMAND_INT",
        "SET_ATTITUDE_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "MAVLINK2",
    ):
        assert av.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{cap}")
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_command_round_trip_time(rig) -> None:
    """COMMAND_LONG -> COMMAND_ACK, measured for a command served on the receive thread (REQUEST_MESSAGE
    of HOME_POSITION) and for one executed on the stack's thread (arm / disarm, poll at 100 Hz)."""
    h, c = rig
    rx, vx = [], []
    for k in range(20):
        c.drain()
        t0 = time.perf_counter()
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
        rx.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1 - k % 2 * 0 if k % 2 == 0 else 0).result == 0
        vx.append(time.perf_counter() - t0)
    print(
        f"\nCOMMAND_LONG -> ACK: receive-thread median {statistics.median(rx) * 1e3:.2f} ms, "
        f"stack-thread (arm/disarm, 100 Hz poll) median {statistics.median(vx) * 1e3:.2f} ms, "
        f"max {max(vx) * 1e3:.1f} ms"
    )
    assert statistics.median(rx) < 0.1 and statistics.median(vx) < 0.25


def test_wrong_target_and_malformed_frames_are_ignored(rig) -> None:
    h, c = rig
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(7, 1), timeout=0.6) is None
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 99), timeout=0.6) is None
    assert not h.vehicle.commander.armed and h.bridge.stats()["wrong_target"] >= 2
    # garbage, a truncated frame and a frame with a broken CRC, straight to the vehicle's port
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dst = ("127.0.0.1", h.ports["gcs"])
    good = c.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        c.mav
    )
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    for junk in (b"\xfd\x09garbage-not-mavlink", good[:7], bytes(bad_crc), bytes(range(256))):
        s.sendto(junk, dst)
    time.sleep(0.3)
    assert h.bridge.stats()["parse_errors"] >= 2 and not h.vehicle.commander.armed
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0  # still answering
    s.close()


def _pv(m) -> float:
    if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
    return m.param_value


def test_parameter_protocol(rig) -> None:
    h, c = rig
    store = h.vehicle.params
    c.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + 3
    while len(got) < len(store) and time.monotonic() < end:
        m = c.recv("PARAM_VALUE", timeout=0.5)
        if m is not None:
            got[m.param_id] = (_pv(m), m.param_index, m.param_count)
    assert len(got) == len(store) and all(v[2] == len(store) for v in got.values())
    assert got["TRI_KX"][0] == pytest.approx(store["TRI_KX"]) and got["TRI_INT_EN"][0] == 1
    # read by name and by index
    c.mav.param_request_read_send(1, 1, b"COM_DL_LOSS_T", -1)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "COM_DL_LOSS_T").param_value == 10.0
    i = store.index("TRI_KR")
    c.mav.param_request_read_send(1, 1, b"", i)
    assert c.recv("PARAM_VALUE", lambda m: m.param_index == i).param_id == "TRI_KR"
    # set: accepted and echoed
    c.mav.param_set_send(1, 1, b"TRI_KR", 45.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "TRI_KR").param_value == 45.0
    assert store["TRI_KR"] == 45.0
    # refused out of range: PARAM_VALUE with the old value and a STATUSTEXT
    c.mav.param_set_send(1, 1, b"TRI_KR", 1e6, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "TRI_KR").param_value == 45.0
    assert store["TRI_KR"] == 45.0 and c.text_matching("outside")
    # INT32 bytewise (PX4 encoding)
    wire = struct.unpack("<f", struct.pack("<i", 0))[0]
    c.mav.param_set_send(1, 1, b"TRI_INT_EN", wire, mavlink.MAV_PARAM_TYPE_INT32)
    assert _pv(c.recv("PARAM_VALUE", lambda m: m.param_id == "TRI_INT_EN")) == 0 and store["TRI_INT_EN"] == 0


def _fig_r(c: Client, as_int: bool = True) -> list:
    out = []
    for k, (t, x, hh) in enumerate(FIG_R):
        n, e, d = x[1], x[0], -x[2]
        if as_int:
            out.append(
                c.mav.mission_item_int_encode(
                    1,
                    1,
                    k,
                    1,
                    31000,
                    0,
                    1,
                    t,
                    hh[2],
                    hh[1],
                    hh[0],
                    int(round(n * 1e4)),
                    int(round(e * 1e4)),
                    d,
                    0,
                )
            )
        else:
            out.append(c.mav.mission_item_encode(1, 1, k, 1, 31000, 0, 1, t, hh[2], hh[1], hh[0], n, e, d, 0))
    return out


def upload(c: Client, items: list, drop_first: bool = False, timeout: float = 5.0, mtype: int = 0):
    """Answer the vehicle's requests; returns (MISSION_ACK, request times by seq)."""
    c.mav.mission_count_send(1, 1, len(items), mtype)
    req_t: dict[int, list[float]] = {}
    dropped = False
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                   lambda m: m.mission_type == mtype, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m, req_t
        req_t.setdefault(m.seq, []).append(time.monotonic())
        if drop_first and not dropped:
            dropped = True
            continue
        c.c.write(items[m.seq].pack(c.mav))
    return None, req_t


def download(c: Client, as_int: bool = True, mtype: int = 0) -> list:
    c.mav.mission_request_list_send(1, 1, mtype)
    n = c.recv("MISSION_COUNT", lambda m: m.mission_type == mtype).count
    out = []
    for seq in range(n):
        if as_int:
            c.mav.mission_request_int_send(1, 1, seq, mtype)
            out.append(c.recv("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s))
        else:
            c.mav.mission_request_send(1, 1, seq, mtype)
            out.append(c.recv("MISSION_ITEM", lambda m, s=seq: m.seq == s))
    c.mav.mission_ack_send(1, 1, 0, mtype)
    return out


def test_mission_round_trip_int_and_float_forms(rig) -> None:
    h, c = rig
    ack, _ = upload(c, _fig_r(c, as_int=True))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    store = h.vehicle.mission_store
    assert (
        store.count == 7
        and store.items[1].x == pytest.approx(1.0)
        and store.items[1].z == pytest.approx(-2.0)
    )
    items = download(c, as_int=True)
    assert [m.command for m in items] == [31000] * 7
    assert (items[3].x, items[3].y, items[3].z) == (10000, 30000, -2.0)  # local x, y in m * 1e4
    assert items[1].param4 == -180.0 and items[1].param3 == -64.0 and items[0].current == 1
    floats = download(c, as_int=False)
    assert floats[3].x == pytest.approx(1.0) and floats[3].y == pytest.approx(3.0)
    # the float form uploads the same mission
    ack, _ = upload(c, _fig_r(c, as_int=False))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and store.items[3].y == pytest.approx(3.0)
    # MISSION_CURRENT streams seq and total; MISSION_SET_CURRENT answers with it
    c.mav.mission_set_current_send(1, 1, 2)
    assert c.recv("MISSION_CURRENT", lambda m: m.seq == 2 and m.total == 7) is not None
    # no fence stored: an empty fence on download; an unknown mission type: UNSUPPORTED on upload
    c.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    assert c.recv("MISSION_COUNT", lambda m: m.mission_type == 1).count == 0
    c.mav.mission_count_send(1, 1, 3, 7)
    assert c.recv("MISSION_ACK", lambda m: m.mission_type == 7).type == mavlink.MAV_MISSION_UNSUPPORTED
    # clear
    c.mav.mission_clear_all_send(1, 1, 0)
    assert c.recv("MISSION_ACK").type == 0 and store.count == 0


def _fence_items(c: Client, lat0: float, lon0: float) -> list:
    """An inclusion square of 20 m and an exclusion circle of 2 m (MAVSDK's / QGC's wire form)."""
    d = 10.0 / 111_195.0
    dl = d / math.cos(math.radians(lat0))
    out = [c.mav.mission_item_int_encode(1, 1, k, 0, 5001, 0, 1, 4, 0, 0, 0, int(round((lat0 + a * d) * 1e7)),
                                         int(round((lon0 + b * dl) * 1e7)), 0, 1)
           for k, (a, b) in enumerate([(-1, -1), (-1, 1), (1, 1), (1, -1)])]
    out.append(c.mav.mission_item_int_encode(1, 1, 4, 0, 5004, 0, 1, 2.0, 0, 0, 0, int(round(lat0 * 1e7)),
                                             int(round(lon0 * 1e7)), 0, 1))
    return out


def test_fence_and_rally_round_trip_and_a_bad_one_keeps_the_stored_one(rig) -> None:
    h, c = rig
    store = h.vehicle.mission_store
    lat0, lon0 = store.geo.lat0, store.geo.lon0
    ack, _ = upload(c, _fence_items(c, lat0, lon0), mtype=1)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 1
    zones = store.fence.zones
    assert len(zones.polygons) == 1 and zones.polygons[0][0] and len(zones.circles) == 1
    assert zones.breach(np.array([0.0, 0.0, 1.0])) == "inside exclusion circle 0"
    back = download(c, mtype=1)
    assert [m.command for m in back] == [5001] * 4 + [5004] and all(m.mission_type == 1 for m in back)
    assert back[4].param1 == 2.0 and back[4].x == int(round(lat0 * 1e7))
    rally = [c.mav.mission_item_int_encode(1, 1, 0, 6, 5100, 0, 1, 0, 0, 0, 0,
                                           int(round((lat0 + 5e-5) * 1e7)), int(round(lon0 * 1e7)), 2.0, 2)]
    ack, _ = upload(c, rally, mtype=2)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 2
    assert store.rally.points[0][1] == pytest.approx(5e-5 * 111_195.0, rel=0.01)
    assert [m.command for m in download(c, mtype=2)] == [5100]
    # a polygon whose vertex count does not match: refused naming the item, the stored fence kept
    bad = _fence_items(c, lat0, lon0)[:3]
    ack, _ = upload(c, bad, mtype=1)
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM1 and len(store.fence.items) == 5
    text = c.text_matching("Geofence rejected")
    assert text is not None and "item 0" in text
    # a mission item in a fence plan: UNSUPPORTED, the fence kept
    wrong = _fig_r(c)[:1]
    wrong[0].mission_type = 1
    ack, _ = upload(c, wrong, mtype=1)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and len(store.fence.items) == 5
    # clear one type, then all
    c.mav.mission_clear_all_send(1, 1, 2)
    assert c.recv("MISSION_ACK", lambda m: m.mission_type == 2).type == 0 and store.rally.count == 0
    assert store.fence.count == 5
    c.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_ALL)
    assert c.recv("MISSION_ACK", lambda m: m.mission_type == 255).type == 0 and store.fence.count == 0


def test_infeasible_or_malformed_upload_keeps_the_stored_mission(rig) -> None:
    h, c = rig
    store = h.vehicle.mission_store
    assert upload(c, _fig_r(c))[0].type == 0
    before = store.items
    fast = _fig_r(c)
    fast[2] = c.mav.mission_item_int_encode(
        1, 1, 2, 1, 31000, 0, 1, 10.5, 0, -64, -270, 20000 + 80000, 20000, -2.0, 0
    )  # 8 m in 0.5 s after item 1
    ack, _ = upload(c, fast)
    assert ack.type == mavlink.MAV_MISSION_INVALID
    text = c.text_matching("Mission rejected")
    assert text is not None and "item 2" in text
    assert store.items == before
    bad = _fig_r(c)
    bad[1] = c.mav.mission_item_int_encode(1, 1, 1, 1, 31000, 0, 1, math.nan, 0, 0, 0, 0, 0, -2.0, 0)
    ack, _ = upload(c, bad)
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM1 and store.items == before
    unsupported = _fig_r(c)[:2]
    unsupported[1] = c.mav.mission_item_int_encode(1, 1, 1, 12, 16, 0, 1, 0, 0, 0, 0, 0, 0, -2.0, 0)
    ack, _ = upload(c, unsupported)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME and store.items == before
    assert [m.command for m in download(c)] == [31000] * 7


def test_lost_item_is_re_requested_after_250_ms_and_a_dead_upload_is_cancelled(rig) -> None:
    h, c = rig
    ack, req_t = upload(c, _fig_r(c), drop_first=True)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    dt = req_t[0][1] - req_t[0][0]
    print(f"\nre-request of a lost item after {dt * 1e3:.0f} ms")
    assert 0.2 <= dt <= 0.6  # 250 ms on the vehicle clock plus the receive loop and a loaded machine
    before = h.vehicle.mission_store.items
    # a GCS that never answers: 5 re-requests, then MAV_MISSION_OPERATION_CANCELLED, mission kept
    c.mav.mission_count_send(1, 1, 4, 0)
    t0 = time.monotonic()
    reqs = 0
    while True:
        m = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=3)
        assert m is not None
        if m.get_type() == "MISSION_ACK":
            break
        reqs += 1
    assert m.type == mavlink.MAV_MISSION_OPERATION_CANCELLED and reqs == 6
    assert 1.1 < time.monotonic() - t0 < 4.0 and h.vehicle.mission_store.items == before
    assert c.text_matching("timed out")


def test_telemetry_streams_rates_and_values(rig) -> None:
    h, c = rig
    c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000)  # 50 Hz
    c.command(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ODOMETRY, 50000
    )  # 20 Hz (off by default)
    c.drain()
    counts: dict[str, int] = {}
    t0 = time.monotonic()
    last = {}
    while time.monotonic() - t0 < 3.0:
        m = c.c.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
            last[m.get_type()] = m
    dur = time.monotonic() - t0
    rates = {k: v / dur for k, v in counts.items()}
    print("\ntelemetry rates [Hz]: " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(rates.items())))
    assert rates["HEARTBEAT"] == pytest.approx(1.0, abs=0.4)
    assert rates["ATTITUDE"] == pytest.approx(50.0, rel=0.35)  # 2 shared cores: scheduling jitter
    assert rates["ODOMETRY"] == pytest.approx(20.0, rel=0.35)
    assert rates["LOCAL_POSITION_NED"] == pytest.approx(10.0, rel=0.35)
    for name in (
        "ATTITUDE_QUATERNION",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "GLOBAL_POSITION_INT",
        "HOME_POSITION",
        "ATTITUDE_TARGET",
        "POSITION_TARGET_LOCAL_NED",
        "MISSION_CURRENT",
        "ACTUATOR_OUTPUT_STATUS",
    ):
        assert name in counts, name
    g = last["GLOBAL_POSITION_INT"]
    assert (g.lat, g.lon) == (473977420, 85455940) and g.relative_alt == pytest.approx(96, abs=2)
    assert last["LOCAL_POSITION_NED"].z == pytest.approx(-0.0965, abs=1e-4)
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN).result == 0
    o = c.recv("GPS_GLOBAL_ORIGIN")
    assert (o.latitude, o.longitude, o.altitude) == (473977420, 85455940, 488000)
    assert last["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    # GET_MESSAGE_INTERVAL and disabling a stream
    c.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert c.recv("MESSAGE_INTERVAL").interval_us == 20000
    c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    time.sleep(0.2)
    c.drain()
    assert c.recv("ATTITUDE", timeout=0.6) is None


# ----------------------------------------------------------- offboard and failsafes on the vehicle clock
class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def manual():
    clk = ManualClock()
    h = StandInHarness(clock=clk, run=False)
    c = Client(h.gcs_port)

    def tick(dt: float = 0.02, n: int = 1) -> None:
        for _ in range(n):
            clk.t += dt
            h.vehicle.step(clk.t)
            h.bridge.poll(clk.t)
            c.pump()

    tick()
    end = time.monotonic() + 3.0
    while "HEARTBEAT" not in c.c.messages and time.monotonic() < end:
        time.sleep(0.05)
        c.pump()
    assert "HEARTBEAT" in c.c.messages
    yield h, c, clk, tick
    c.close()
    h.close()


def settle(tick, wall: float = 0.15) -> None:
    """Let the receive thread take the datagrams in, then run one stack cycle (vehicle clock)."""
    time.sleep(wall)
    tick()


def _send_pose(c: Client, pos=None, yaw=None, q=None, vel=None) -> None:
    if pos is not None or vel is not None or yaw is not None:
        tm = 0
        p = pos if pos is not None else (0, 0, 0)
        v = vel if vel is not None else (0, 0, 0)
        if pos is None:
            tm |= 1 | 2 | 4
        if vel is None:
            tm |= 8 | 16 | 32
        tm |= 64 | 128 | 256 | 2048
        if yaw is None:
            tm |= 1024
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, tm, *p, *v, 0, 0, 0, 0.0 if yaw is None else yaw, 0
        )
    if q is not None:
        c.mav.set_attitude_target_send(0, 1, 1, 1 | 2 | 4 | 64, q, 0, 0, 0, 0.5)


def test_offboard_pairing_and_loss_fallback_on_the_vehicle_clock(manual) -> None:
    h, c, clk, tick = manual
    V = h.vehicle
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=0.01)
    settle(tick)
    assert V.commander.armed
    # position target (NED 1, 2, -3, yaw 90 deg) and a full attitude (yaw 30, pitch -20, roll 10)
    q = list(frames.quat_from_R(frames.R_from_euler_zyx(*np.radians([30.0, -20.0, 10.0]))))
    _send_pose(c, pos=(1.0, 2.0, -3.0), yaw=math.pi / 2)
    _send_pose(c, q=q)
    settle(tick)
    sp = V.nav.offboard
    assert sp.source == "both" and np.allclose(sp.x, [2.0, 1.0, 3.0])  # ENU
    assert np.allclose(frames.quat_ned_frd_from_R0(sp.R_d), q)  # the attitude target's yaw wins
    # only the position stream goes on: the attitude half holds its last value
    _send_pose(c, pos=(0.0, 0.0, -2.0), yaw=0.0)
    settle(tick)
    sp = V.nav.offboard
    assert np.allclose(sp.x, [0.0, 0.0, 2.0]) and np.allclose(frames.quat_ned_frd_from_R0(sp.R_d), q)
    # enter offboard (COMMAND_LONG DO_SET_MODE 6)
    c.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    settle(tick)
    assert (
        c.recv("COMMAND_ACK", lambda m: m.command == 176).result == 0 and V.commander.nav == NavState.OFFBOARD
    )
    # 5 s of flight with the position stream going on: to the paired pose (the 1.9 m climb is shaped:
    # MPC_Z_VEL_MAX_UP, MPC_ACC_UP_MAX, MPC_JERK_MAX)
    for _ in range(12):
        _send_pose(c, pos=(0.0, 0.0, -2.0), yaw=0.0)
        settle(tick, 0.05)
        tick(0.02, 19)
    assert np.allclose(V.x, [0.0, 0.0, 2.0], atol=0.01)
    _send_pose(c, pos=(0.0, 0.0, -2.0), yaw=0.0)  # the last setpoint
    time.sleep(0.1)
    # streams stop; 0.8 s later (vehicle clock) still offboard, after COM_OF_LOSS_T = 1 s: position hold
    tick(0.1, 8)
    assert V.commander.nav == NavState.OFFBOARD
    tick(0.1, 3)
    assert V.commander.nav == NavState.HOLD
    assert c.text_matching("offboard setpoints lost")


def test_nan_setpoints_are_ignored_and_the_setpoint_kept(manual) -> None:
    h, c, clk, tick = manual
    _send_pose(c, pos=(1.0, 0.0, -2.0), yaw=0.0)
    settle(tick)
    kept = h.vehicle.nav.offboard.x.copy()
    for _ in range(3):
        _send_pose(c, pos=(math.nan, 0.0, -2.0), yaw=0.0)
        c.mav.set_attitude_target_send(0, 1, 1, 1 | 2 | 4 | 64, [math.inf, 0, 0, 0], 0, 0, 0, 0.5)
    settle(tick)
    assert np.allclose(h.vehicle.nav.offboard.x, kept) and h.bridge.stats()["bad_setpoints"] == 6
    assert c.text_matching("setpoint ignored")
    assert len([t for t in c.texts if "ignored" in t]) == 1  # announced once


def test_gcs_link_loss_failsafe(manual) -> None:
    h, c, clk, tick = manual
    V = h.vehicle
    c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=0.01)
    settle(tick)
    c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, timeout=0.01)
    settle(tick)
    tick(0.05, 160)  # 8 s: up and holding
    assert not V.commander.land == 1 and V.x[2] > 0.9
    tick(0.05, 50)  # 10.5 s since the last GCS heartbeat
    assert V.commander.nav == NavState.HOLD
    assert c.text_matching("GCS link lost", 3.0), c.texts
    c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    settle(tick)
    assert c.text_matching("regained")


# ----------------------------------------------------------------------------------- pure pieces
def test_px4_custom_mode_encoding_decodes_with_pymavlinks_px4_map() -> None:
    from flightstack.mavlink import px4

    cases = {
        (NavState.IDLE, True): "POSCTL",
        (NavState.HOLD, True): "POSCTL",
        (NavState.HOLD, False): "LOITER",
        (NavState.TAKEOFF, False): "TAKEOFF",
        (NavState.MISSION, False): "MISSION",
        (NavState.LAND, False): "LAND",
        (NavState.RTL, False): "RTL",
        (NavState.OFFBOARD, False): "OFFBOARD",
        (NavState.EMERGENCY, False): "LAND",
    }
    for (nav, landed), name in cases.items():
        for armed in (False, True):
            base, cm = px4.heartbeat_mode(nav, landed, armed)
            assert mavutil.interpret_px4_mode(base, cm) == name
            assert bool(base & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed
            assert base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            # the same numbers pymavlink uses to command the mode
            if name in mavutil.px4_map and nav != NavState.EMERGENCY:
                b, main, sub = mavutil.px4_map[name]
                assert px4.decode_custom_mode(cm) == (main, sub) and base & ~128 == b
    assert px4.custom_mode(4, 4) == 4 << 16 | 4 << 24 == 67371008


def test_the_stand_in_satisfies_the_vehicle_api_protocol() -> None:
    from flightstack.mavlink.vehicle import VehicleApi
    from sim.harness.standin import KinematicStandIn

    assert isinstance(KinematicStandIn(), VehicleApi)


def test_do_set_home_moves_home_and_relative_altitudes(rig) -> None:
    h, c = rig
    lat, lon = 47.39780, 8.54570  # ~6.5 m north, ~8 m east of the origin
    # COMMAND_INT carries lat / lon exactly (COMMAND_LONG's float32 params lose ~0.5 m)
    c.mav.command_int_send(
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_DO_SET_HOME,
        0,
        0,
        0,
        0,
        0,
        0,
        int(lat * 1e7),
        int(lon * 1e7),
        489.0,
    )
    assert c.recv("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_HOME).result == 0
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    hp = c.recv("HOME_POSITION", lambda m: abs(m.latitude - 473978000) <= 1)
    assert hp.longitude == 85457000 and hp.altitude == 489000 and hp.z == pytest.approx(-1.0, abs=1e-3)
    # GLOBAL_POSITION_INT's relative altitude now counts from the new home (1 m higher)
    time.sleep(0.3)
    c.drain()
    g = c.recv("GLOBAL_POSITION_INT")
    assert g.relative_alt == pytest.approx(g.alt - 489000, abs=2)


def test_a_mission_failing_mis_tko_land_req_is_refused_at_upload_with_a_statustext(rig) -> None:
    h, c = rig
    store = h.vehicle.mission_store

    def wp(seq: int, cmd: int, n: float, z: float):
        return c.mav.mission_item_int_encode(1, 1, seq, 1, cmd, 0, 1, 0, 0, 0, math.nan,
                                             int(round(n * 1e4)), 0, z, 0)

    plain = [wp(0, 16, 1.0, -1.5), wp(1, 16, 2.0, -1.5)]
    assert upload(c, plain)[0].type == mavlink.MAV_MISSION_ACCEPTED  # default 0: no requirement
    before = store.items
    assert h.vehicle.params.set("MIS_TKO_LAND_REQ", 1)[0]
    ack, _ = upload(c, plain)
    assert ack.type == mavlink.MAV_MISSION_INVALID and store.items == before
    text = c.text_matching("Mission rejected")
    assert text is not None and "takeoff item is required" in text, c.texts
    ack, _ = upload(c, [wp(0, 22, 0.0, -1.5), wp(1, 16, 1.0, -1.5), wp(2, 16, 2.0, -1.5)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and store.count == 3


def test_do_reposition_as_mavsdks_goto_location_sends_it(rig) -> None:
    """DO_REPOSITION (COMMAND_INT, MAV_FRAME_GLOBAL: altitude AMSL; param1 -1 the default speed; param2
    the mode-change flag; yaw NaN keeps the heading): HOLD, flown to, held there; refused on the
    ground and outside the geofence."""
    h, c = rig
    geo = h.vehicle.mission_store.geo
    lat0, lon0, alt0 = geo.home_geodetic
    north, east, up = 3.0, -2.0, 2.0
    lat = lat0 + north / 111320.0
    lon = lon0 + east / (111320.0 * math.cos(math.radians(lat0)))

    def reposition(lat_deg: float, lon_deg: float, alt_amsl: float, yaw: float = math.nan):
        c.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                               -1.0, 1.0, 0.0, yaw, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
                               alt_amsl)
        return c.recv("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION)

    assert reposition(lat, lon, alt0 + up).result == mavlink.MAV_RESULT_DENIED  # on the ground
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    assert wait_mode(c, "LOITER", 10.0)
    heading = h.vehicle.nav.R0[:, 0].copy()
    far = lat0 + 25.0 / 111320.0  # beyond GF_MAX_HOR_DIST (20 m)
    assert reposition(far, lon0, alt0 + up).result == mavlink.MAV_RESULT_DENIED
    assert c.text_matching("Reposition denied") is not None
    assert reposition(lat, lon, alt0 + up).result == mavlink.MAV_RESULT_ACCEPTED
    assert wait_mode(c, "LOITER")
    nav = h.vehicle.nav
    home = geo.home_enu
    end = nav.traj.evaluate(nav.traj.t_end)
    # ENU: x east, y north; z the CM at home z + 2 m
    assert end.x == pytest.approx([home[0] + east, home[1] + north, home[2] + up], abs=0.02)
    assert np.allclose(end.R_d[:, 0], heading, atol=1e-6)  # NaN yaw: the heading kept, level


def _pump_count(c: Client, seen: dict[str, list]) -> None:
    """Read what is waiting, keeping the messages of the types in ``seen``."""
    while (m := c.c.recv_match(blocking=False)) is not None:
        if m.get_type() in seen:
            seen[m.get_type()].append(m)


def test_heartbeat_also_beats_once_a_wall_second_when_the_vehicle_clock_is_slow(manual) -> None:
    """Lockstep on a loaded machine runs slower than real time: the vehicle clock here advances at 1/20
    of the wall clock, yet a ground station still sees 1 Hz heartbeats (MAVSDK times a link out after
    3 s of its wall clock and then resets its plugins, the mission progress included)."""
    h, c, clk, tick = manual
    seen: dict[str, list] = {"HEARTBEAT": []}
    time.sleep(0.05)
    c.drain()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.3:
        clk.t += 0.001  # 1 ms of vehicle time per 20 ms of wall time
        h.vehicle.step(clk.t)
        h.bridge.poll(clk.t)
        time.sleep(0.02)
        _pump_count(c, seen)
    assert clk.t < 0.3  # not one second of the vehicle's clock
    assert 3 <= len(seen["HEARTBEAT"]) <= 4, len(seen["HEARTBEAT"])


def test_mission_progress_is_reported_as_px4_does(manual) -> None:
    """MISSION_ITEM_REACHED at once, then again with each of the next 10 MISSION_CURRENTs (PX4's
    MavlinkMissionManager::send: a ground station that missed it, or reset its progress, learns it);
    MISSION_CURRENT's mission_state COMPLETE at the end (MAVSDK's is_mission_finished needs it and a
    reached item); a new upload is a mission not started, whose progress nothing of the old repeats."""
    h, c, clk, tick = manual
    V = h.vehicle
    ack, _ = upload(c, _fig_r(c))
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    seen: dict[str, list] = {"MISSION_ITEM_REACHED": [], "MISSION_CURRENT": []}

    def run(seconds: float) -> None:
        for _ in range(round(seconds / 0.25)):
            clk.t += 0.25
            V.step(clk.t)
            h.bridge.poll(clk.t)
            time.sleep(0.002)
            _pump_count(c, seen)
        time.sleep(0.05)
        _pump_count(c, seen)

    run(2.0)
    assert seen["MISSION_ITEM_REACHED"] == []
    assert seen["MISSION_CURRENT"][-1].mission_state == mavlink.MISSION_STATE_NOT_STARTED
    with V.nav.lock:  # the run's last item reached, the mission complete (as Navigator.update does)
        V.nav.reached.append(6)
        V.nav.mission_state = mavlink.MISSION_STATE_COMPLETE
    seen["MISSION_CURRENT"].clear()
    run(14.0)
    assert [m.seq for m in seen["MISSION_ITEM_REACHED"]] == [6] * 11
    assert len(seen["MISSION_CURRENT"]) >= 13
    assert {m.mission_state for m in seen["MISSION_CURRENT"]} == {mavlink.MISSION_STATE_COMPLETE}
    # reached again, then a new upload (the same content): not started, nothing repeated
    with V.nav.lock:
        V.nav.reached.append(6)
    run(1.0)
    ack, _ = upload(c, _fig_r(c))
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    run(0.25)
    for v in seen.values():
        v.clear()
    run(4.0)
    assert seen["MISSION_ITEM_REACHED"] == []
    assert {m.mission_state for m in seen["MISSION_CURRENT"]} == {mavlink.MISSION_STATE_NOT_STARTED}


def test_a_value_a_stream_cannot_encode_drops_that_message_and_the_link_goes_on(rig) -> None:
    """A diverged estimate (a rotor spin beyond float32) makes ACTUATOR_OUTPUT_STATUS unencodable:
    that message is dropped and counted, and every other stream keeps flowing."""
    import dataclasses

    import numpy as np

    h, c = rig
    real = h.vehicle.telemetry
    h.vehicle.telemetry = lambda: dataclasses.replace(real(), ta_spin=np.full(3, 1e40))
    t0 = time.monotonic()
    beats = 0
    while time.monotonic() - t0 < 2.0:
        beats += c.recv("HEARTBEAT", timeout=1.5) is not None
    assert beats >= 2 and c.recv("ATTITUDE", timeout=2.0) is not None
    assert h.bridge.counters.get("unencodable_MAVLink_actuator_output_status_message", 0) >= 2
    h.vehicle.telemetry = real
    assert c.recv("ACTUATOR_OUTPUT_STATUS", timeout=3.0) is not None
