"""Three vehicles in one SITL (``tricopter sitl --vehicles 3``): one world process with every plant on
one clock, three flight stacks and three MAVLink bridges, on PX4's multi-instance ports moved to a free
block (``--base-port``; the default ports are never bound here).

One flight, three seeds: vehicle i flies seed S + i (the launcher gives each vehicle its own), so the
run covers three noise draws at once. The three missions differ in length (vehicle i: a takeoff and
i + 1 waypoints, in a column north of its own spawn point) and are uploaded and flown in parallel,
each by a gcs client on that vehicle's API port (14540 + i, PX4's convention). Each vehicle must reach
exactly its own items and end at its own last waypoint; on the ground stations' port, which all
three share, each answers only what is addressed to it, from its own local port (18570 + i), and
``tricopter-gcs --sysid K`` addresses vehicle K.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import gcs

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("sitl_fleet")]

ROOT = Path(__file__).resolve().parent.parent
N = 3
SEED = 5
SPACING = 2.0  # [m] the default row, along east
STEP = 0.6  # [m] between a vehicle's waypoints, north
ALT = 1.0  # [m] above home
WAYPOINTS = (1, 2, 1)  # per vehicle: missions of different lengths, each in its own column
mavlink = gcs.vehicle.mavlink
T0 = time.monotonic()


def _ports(base: int, i: int) -> dict[str, int]:
    """PX4's multi-instance table moved by base - 14540 (docs/mavlink.md)."""
    d = base - 14540
    return {"gcs": 14550 + d, "gcs_listen": 18570 + d + i, "api": 14540 + d + i, "api_listen": 14580 + d + i}


def _free_base() -> int:
    """A base port whose whole table for N instances is free on loopback now."""
    from sim.harness.fleet_bench import free_base_port

    return free_base_port(N)


def _mission(i: int) -> list[gcs.MissionItem]:
    """Vehicle i's: take off where it stands, then WAYPOINTS[i] waypoints north of its spawn (LOCAL_NED)."""
    out = [gcs.MissionItem(6, 22, 0, 0, 0, math.nan, 0.0, 0.0, ALT)]
    for k in range(1, WAYPOINTS[i] + 1):
        out.append(gcs.MissionItem(1, 16, 0, 0, 0, math.nan, STEP * k, SPACING * i, -ALT))
    return out


def _arm(v: gcs.Vehicle, timeout: float) -> None:
    end = time.monotonic() + timeout
    while True:
        try:
            v.arm(wait=20.0)
            return
        except gcs.CommandDeniedError:  # the estimator still converging after the start
            if time.monotonic() > end:
                raise
            time.sleep(0.5)


def _fly(i: int, base: int, out: dict, errors: dict) -> None:
    """Vehicle i's client: upload, arm, fly; what it saw into out[i]."""
    try:
        with gcs.Vehicle(f"udpin:127.0.0.1:{_ports(base, i)['api']}") as v:
            v.wait_heartbeat(120.0)
            print(f"T hb {i} {time.monotonic() - T0:.1f}")
            items = _mission(i)
            v.upload_mission(items)
            back = v.download_mission()
            _arm(v, 60.0)
            print(f"T armed {i} {time.monotonic() - T0:.1f}")
            reached = v.fly_mission(len(items), timeout=120.0)
            print(f"T flown {i} {time.monotonic() - T0:.1f}")
            time.sleep(0.5)
            pos = v.wait_message("LOCAL_POSITION_NED", 5.0)
            out[i] = {"sysid": v.target_system, "reached": reached, "uploaded": len(items), "back": len(back),
                      "ned": (pos.x, pos.y, pos.z),
                      "sources": {m.get_srcSystem() for m in v.latest.values()}}
    except Exception as exc:  # noqa: BLE001 - reported by the test thread
        errors[i] = repr(exc)


def _stop(p: subprocess.Popen) -> None:
    from tests.procs import stop

    stop(p, 40.0, group=True)


@pytest.mark.timeout(240)
def test_three_vehicles_fly_their_own_missions_in_one_sitl(tmp_path) -> None:
    from pymavlink.dialects.v20 import common as mav2

    global T0
    T0 = time.monotonic()
    base = _free_base()
    report = tmp_path / "sitl.json"
    log = open(tmp_path / "sitl.log", "w")  # noqa: SIM115 - closed below
    cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--vehicles", str(N), "--speed", "max", "--seed",
           str(SEED), "--duration", "600", "--log-dir", "", "--base-port", str(base), "--report", str(report)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True)
    seen: dict[int, dict] = {}
    errors: dict[int, str] = {}
    try:
        # -- the three missions, uploaded and flown at once, each over its vehicle's API link
        threads = [threading.Thread(target=_fly, args=(i, base, seen, errors)) for i in range(N)]
        for t in threads:
            t.start()

        # -- meanwhile, the ground stations' port, shared: every vehicle sends there from its own local
        # port and answers only the requests addressed to it
        gcs_port = _ports(base, 0)["gcs"]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", gcs_port))
        sock.settimeout(0.2)
        parser = mav2.MAVLink(None)
        parser.robust_parsing = True
        me = mav2.MAVLink(None, srcSystem=255, srcComponent=190)

        def receive(until: float):
            while time.monotonic() < until:
                try:
                    data, addr = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                for m in parser.parse_buffer(data) or []:
                    yield m, addr

        try:
            origin: dict[int, int] = {}
            for m, addr in receive(time.monotonic() + 150.0):
                if m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS:
                    origin[m.get_srcSystem()] = addr[1]
                    if len(origin) == N:
                        break
            assert origin == {i + 1: _ports(base, i)["gcs_listen"] for i in range(N)}, origin
            # one request for each vehicle, each sent to all three (as pymavlink's udpin sends): a vehicle
            # answering another's would answer twice
            for k in range(1, N + 1):
                req = mav2.MAVLink_command_long_message(k, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                        0, 0, 0, 0, 0, 0).pack(me)
                for port in origin.values():
                    sock.sendto(req, ("127.0.0.1", port))
            acks = sorted((m.get_srcSystem(), addr[1]) for m, addr in receive(time.monotonic() + 6.0)
                          if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)
            assert acks == sorted(origin.items()), acks
        finally:
            sock.close()

        print(f"T shared {time.monotonic() - T0:.1f}")
        # -- tricopter-gcs --sysid K on the shared port: vehicle K's status
        out = subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", f"udpin:127.0.0.1:{gcs_port}",
                              "--sysid", "3", "--timeout", "30", "status"], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        fields = {k.strip(): v.strip() for k, v in (line.split(": ", 1) for line in out.stdout.splitlines()
                                                    if ": " in line)}
        assert fields["system"] == "3", out.stdout
        print(f"T cli {time.monotonic() - T0:.1f}")
        for t in threads:
            t.join(200.0)
        assert not errors, (errors, (tmp_path / "sitl.log").read_text()[-3000:])
        for i in range(N):
            s = seen[i]
            assert s["sysid"] == i + 1 and s["sources"] == {i + 1}, s  # instance i is system i + 1, alone
            assert s["back"] == s["uploaded"] == WAYPOINTS[i] + 1
            assert s["reached"] == list(range(WAYPOINTS[i] + 1)), s  # its own items, all, in order
            # at its own last waypoint (north, east, down), not another's
            assert s["ned"][0] == pytest.approx(STEP * WAYPOINTS[i], abs=0.15), s
            assert s["ned"][1] == pytest.approx(SPACING * i, abs=0.15), s
            assert s["ned"][2] == pytest.approx(-ALT, abs=0.15), s
    finally:
        _stop(p)
        log.close()
        print(f"T stop {time.monotonic() - T0:.1f}")
    rep = json.loads(report.read_text())
    assert rep["vehicles_n"] == N and not rep["stack_lost"], rep["errors"]
    assert {v["system_id"] for v in rep["vehicles"].values()} == {1, 2, 3}
    seeds = [rep["world"]["vehicles"][f"default_{i}"]["seed"] for i in range(N)]
    assert seeds == [SEED + i for i in range(N)]
    print(f"\n{N} vehicles: real-time factor {rep['real_time_factor']:.2f}, memory {rep['memory_mb']}")
