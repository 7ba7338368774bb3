"""Real ground-station clients against the REAL SITL: ``tricopter sitl`` (the plant and the flight-stack
processes over zenoh, the stack's MAVLink bridge on free UDP ports picked here) driven by MAVProxy
(piped stdin), MAVSDK 4.x (native binding, in a subprocess), pymavlink / the gcs library (bad input
while flying, a 20-item upload over a lossy link) and the speed numbers (printed, not
asserted; run with ``-s`` to see them).

Notes (see also tests/test_mavlink_clients.py for the client quirks):
- The SITL's clock is the simulation's: on a loaded 2-core machine its real-time factor is 0.3-1, and
  every vehicle-side timer (heartbeat and stream rates, mission re-requests, COM_DL_LOSS_T) runs on it.
  Ground-station timeouts here are therefore generous (minutes), and every wait is on the vehicle's own
  messages (heartbeat, mode, MISSION_ITEM_REACHED); fixed sleeps are only observation windows.
- ``--speed max`` (as fast as the machine goes) where wall-clock pacing is not needed; ``--speed 1``
  for MAVProxy and MAVSDK, whose timers are wall-clock (it only caps the pace: where the machine is
  slower than real time the two are the same).
- MAVSDK drops a system after 3 s (wall) without a HEARTBEAT; at a real-time factor under 0.33 the
  vehicle's 1 Hz (simulated) heartbeat is slower than that. The MAVSDK test therefore asks the API link
  for a 4 Hz heartbeat first (SET_MESSAGE_INTERVAL, an ordinary MAVLink request).
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import gcs
from gcs.missionfile import load_mission
from sim.harness.mavlink_testing import LossyUdpProxy, free_udp_port

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
mavlink = gcs.vehicle.mavlink

HEARTBEAT_WAIT = 180.0  # [s] wall: SITL start-up (two processes, zenoh, numba cache) on a loaded machine


# ----------------------------------------------------------------------------------------- helpers
class Sitl:
    """``tricopter sitl`` as a subprocess on free ports (never the defaults), no log folder."""

    def __init__(
        self,
        folder: Path,
        speed: str = "max",
        gcs_port: int | None = None,
        seed: int = 1,
        duration: float = 900.0,
    ) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.gcs_port = free_udp_port() if gcs_port is None else gcs_port
        self.api_port = free_udp_port()
        self.gcs_listen, self.api_listen = free_udp_port(), free_udp_port()
        self.report_path = folder / "sitl_report.json"
        self.log_path = folder / "sitl.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        cmd = [
            sys.executable,
            "-m",
            "sim.harness.cli",
            "sitl",
            "--speed",
            speed,
            "--seed",
            str(seed),
            "--duration",
            str(duration),
            "--log-dir",
            "",
            "--report",
            str(self.report_path),
            "--gcs-port",
            str(self.gcs_port),
            "--api-port",
            str(self.api_port),
            "--gcs-listen",
            str(self.gcs_listen),
            "--api-listen",
            str(self.api_listen),
        ]
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.report: dict | None = None

    def log_tail(self, n: int = 3000) -> str:
        try:
            return self.log_path.read_text()[-n:]
        except OSError:
            return ""

    def stop(self) -> dict:
        """SIGTERM (the launcher stops both children and writes its report); the merged report."""
        if self.report is not None:
            return self.report
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(40)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)  # the launcher's own process group
                self.proc.wait(10)
        self._log.close()
        try:
            self.report = json.loads(self.report_path.read_text())
        except (OSError, ValueError):
            self.report = {}
        return self.report


@pytest.fixture
def start_sitl(tmp_path, request):
    started: list[Sitl] = []

    def start(**kw) -> Sitl:
        s = Sitl(tmp_path / f"sitl{len(started)}", **kw)
        started.append(s)
        return s

    yield start
    for s in started:
        rep = s.stop()
        rtf = rep.get("real_time_factor")
        print(
            f"\n[{request.node.name}] SITL real-time factor with the bridge and the clients attached: "
            f"{rtf:.2f}"
            if rtf
            else f"\n[{request.node.name}] no SITL report; log:\n{s.log_tail()}"
        )


def connect(port: int, sitl: Sitl, **kw) -> gcs.Vehicle:
    """A gcs.Vehicle listening where the SITL sends (udpin), with its heartbeat awaited."""
    v = gcs.Vehicle(f"udpin:127.0.0.1:{port}", **kw)
    try:
        v.wait_heartbeat(HEARTBEAT_WAIT)
    except gcs.GcsTimeoutError:
        v.close()
        pytest.fail(f"no heartbeat from the SITL on {port}; log:\n{sitl.log_tail()}")
    return v


def arm_when_ready(v: gcs.Vehicle, timeout: float = 90.0) -> None:
    """Arm, retrying while the arming checks (estimator converging after start-up) deny it."""
    end = time.monotonic() + timeout
    while True:
        try:
            v.arm(wait=20.0)
            return
        except gcs.CommandDeniedError:
            if time.monotonic() > end:
                raise
            time.sleep(1.0)


def drain(w) -> list:
    """Everything a ``Vehicle.expect`` waiter has collected so far."""
    out = []
    while (m := w.get(0.0)) is not None:
        out.append(m)
    return out


def same_mission(a: list[gcs.MissionItem], b: list[gcs.MissionItem]) -> bool:
    """Equal up to the wire encoding (x, y as 1e4 m or 1e7 deg integers, floats as float32), ``current``
    ignored."""
    if len(a) != len(b):
        return False
    for p, q in zip(a, b, strict=True):
        if (p.frame, p.command, p.autocontinue) != (q.frame, q.command, q.autocontinue):
            return False
        xy_tol = 1.01e-7 if p.frame in (0, 3, 5, 6) else 1.01e-4
        for f in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            u, w = float(getattr(p, f)), float(getattr(q, f))
            if math.isnan(u) and math.isnan(w):
                continue
            tol = xy_tol if f in ("x", "y") else 1e-6
            if not math.isclose(u, w, rel_tol=1e-6, abs_tol=tol):
                return False
    return True


def circle_items(n: int, r: float = 3.0, z: float = -2.0) -> list[gcs.MissionItem]:
    """A takeoff and n - 1 NAV_WAYPOINTs on a circle (LOCAL_NED), as tests/test_gcs.py."""
    out = [gcs.MissionItem(6, 22, 0, 0, 0, math.nan, 0.0, 0.0, -z)]
    for k in range(n - 1):
        a = 2 * math.pi * k / (n - 1)
        out.append(gcs.MissionItem(1, 16, 0, 0, 0, math.nan, r * math.cos(a), r * math.sin(a), z))
    return out


def _mavproxy() -> str | None:
    import shutil

    exe = BIN / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def _has_mavsdk() -> bool:
    try:
        import mavsdk  # noqa: F401
    except Exception:
        return False
    return True


# -------------------------------------------------------------------------------------- 1. MAVProxy
@pytest.mark.timeout(420)
@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed")
def test_mavproxy_loads_a_wpl_file_arms_and_flies_the_mission_on_the_sitl(start_sitl, tmp_path) -> None:
    import pymap3d

    sitl = start_sitl(speed="1")  # MAVProxy's timers are wall-clock
    api = connect(sitl.api_port, sitl)  # the second connection: watches and downloads on the API link
    mp = None
    out: list[str] = []
    try:
        lat0, lon0, alt0 = api.global_origin(timeout=10)
        # takeoff to 1 m, then 1 m north and 1 m east of it at 1 m (QGC WPL 110, relative altitudes)
        ned = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
        ll = [pymap3d.ned2geodetic(n, e, 0.0, lat0, lon0, alt0)[:2] for n, e in ned]
        rows = [(22, *ll[0], math.nan), (16, *ll[1], 0.0), (16, *ll[2], 0.0)]
        wpl = tmp_path / "small.waypoints"
        wpl.write_text(
            "QGC WPL 110\n"
            + "".join(
                f"{k}\t{int(k == 0)}\t3\t{cmd}\t0\t0\t0\t{yaw}\t{lat:.8f}\t{lon:.8f}\t1.0\t1\n"
                for k, (cmd, lat, lon, yaw) in enumerate(rows)
            )
        )
        mp = subprocess.Popen(
            [
                sys.executable,
                _mavproxy(),
                f"--master=udpin:127.0.0.1:{sitl.gcs_port}",
                "--default-modules=wp,mode,arm,param,cmdlong,misc,log,link",
                "--nowait",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            cwd=tmp_path,
        )

        def read() -> None:
            for line in mp.stdout:
                out.append(line)

        threading.Thread(target=read, daemon=True).start()

        def printed(*words: str) -> bool:
            return any(all(w in line for w in words) for line in list(out))

        def say(cmd: str, until, timeout: float, again: float = 10.0) -> bool:
            """Pipe ``cmd`` (repeated every ``again`` s) until ``until()`` or ``timeout``."""
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                mp.stdin.write(cmd + "\n")
                mp.stdin.flush()
                t_again = min(end, time.monotonic() + again)
                while time.monotonic() < t_again:
                    if until():
                        return True
                    time.sleep(0.1)
            return until()

        def wait(until, timeout: float) -> bool:
            return say("", until, timeout, again=timeout)

        def why(step: str) -> str:
            st = {k: v for k, v in api.status().items() if k in ("mode", "armed", "position_ned", "mission")}
            return (
                f"{step}; vehicle {st}; texts {[t for _, _, t in api.texts]}\nMAVProxy:\n"
                f"{''.join(out)[-2500:]}\nSITL:\n{sitl.log_tail(1500)}"
            )

        # the link is up when MAVProxy has fetched the parameters (its --cmd would run before that)
        assert wait(lambda: printed("Received", "parameters"), 120), why("no parameters")
        assert say(
            f"wp load {wpl}", lambda: printed("Sent all 3 waypoints") and printed("ACCEPTED"), 120, again=30
        ), why("wp load")
        assert same_mission(api.download_mission(), load_mission(wpl)), why("stored mission")
        with api.expect(["MISSION_ITEM_REACHED"]) as reached_w:
            assert say("arm throttle", lambda: api.armed, 90), why("arm")
            # MAVProxy's "mode MISSION" is broken for PX4 (tests/test_mavlink_clients.py); DO_SET_MODE works
            assert say("long DO_SET_MODE 29 4 4", lambda: api.mode == "MISSION", 60), why("mission mode")
            reached: list[int] = []
            end = time.monotonic() + 240
            while (not reached or reached[-1] < 2) and time.monotonic() < end:
                m = reached_w.get(1.0)
                if m is not None and m.seq not in reached:
                    reached.append(int(m.seq))
        assert reached == [0, 1, 2], why(f"reached {reached}")
        api.wait_mode("LOITER", 60)  # the mission done, the vehicle holds at its last item
        time.sleep(1.0)
        p = api.latest["LOCAL_POSITION_NED"]
        assert (p.x, p.y, p.z) == pytest.approx((1.0, 1.0, -1.0), abs=0.1), why("tracking")
        assert printed("Mode MISSION")
    finally:
        if mp is not None:
            try:
                mp.stdin.close()
            except OSError:
                pass
            mp.terminate()
            try:
                mp.wait(10)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait(5)
        api.close()


# ---------------------------------------------------------------------------------------- 2. MAVSDK
MAVSDK_CLIENT = r"""
import json, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
from mavsdk.plugins.telemetry import Telemetry

def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.2)
    return pred()

out = {}
m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
out["connection"] = int(m.add_any_connection(f"udpin://127.0.0.1:{int(sys.argv[1])}"))
s = m.first_autopilot(120.0)
assert s is not None, "no autopilot"
tel = Telemetry(s)
wait(lambda: abs(tel.position().latitude_deg) > 1.0, 60)
p = tel.position()
out["position"] = [p.latitude_deg, p.longitude_deg, p.relative_altitude_m, p.absolute_altitude_m]
out["in_air"], out["armed"], out["mode"] = bool(tel.in_air()), bool(tel.armed()), int(tel.flight_mode())
mr = MissionRaw(s)
rows = [(0, 0, 0.0, 0.0965, 0.0), (1, 4, 0.0, 1.0, 0.0), (2, 8, 1.0, 1.0, -90.0)]  # seq, t, north, up, yaw
items = [MissionItem(seq=k, frame=1, command=31000, current=int(k == 0), autocontinue=1, param1=float(t),
                     param2=0.0, param3=0.0, param4=yaw, x=int(round(n * 1e4)), y=0, z=-up)
         for k, t, n, up, yaw in rows]
t0 = time.monotonic()
mr.upload_mission(items)
out["upload_s"] = time.monotonic() - t0
t0 = time.monotonic()
out["download"] = [[i.seq, i.frame, i.command, i.param1, i.param4, i.x, i.y, i.z]
                   for i in mr.download_mission()]
out["download_s"] = time.monotonic() - t0
end = time.monotonic() + 90
while True:  # the arming checks may still wait for the estimator after start-up
    try:
        Action(s).arm()
        break
    except ActionError:
        if time.monotonic() > end:
            raise
        time.sleep(1.0)
out["armed_after_arm"] = wait(lambda: tel.armed(), 30)
mr.start_mission()
out["in_air_after_start"] = wait(lambda: tel.in_air(), 90)
out["mode_after_start"] = int(tel.flight_mode())
def at_end():
    p = tel.position()
    n = (p.latitude_deg - out["position"][0]) * 111194.9
    return abs(n - 1.0) < 0.05 and abs(p.relative_altitude_m - 1.0) < 0.05
out["reached_end"] = wait(at_end, 150)
p = tel.position()
out["position_after"] = [p.latitude_deg, p.longitude_deg, p.relative_altitude_m]
print("RESULT" + json.dumps(out), flush=True)
"""


@pytest.mark.timeout(420)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
def test_mavsdk_reads_telemetry_and_uploads_with_mission_raw_on_the_sitl(start_sitl, tmp_path) -> None:
    from pymavlink import mavutil

    sitl = start_sitl(speed="1")  # MAVSDK's timers are wall-clock
    # a 4 Hz (simulated) heartbeat on the API link, so MAVSDK's 3 s (wall) timeout holds at any real-time
    # factor above 1/12 (see the module doc): SET_MESSAGE_INTERVAL to the API link's port
    c = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{sitl.api_listen}", source_system=254, source_component=190, dialect="common"
    )
    try:
        ack = None
        end = time.monotonic() + HEARTBEAT_WAIT
        while ack is None and time.monotonic() < end:
            c.mav.command_long_send(
                1,
                1,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                250_000,
                0,
                0,
                0,
                0,
                0,
            )
            ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        assert ack is not None and ack.result == 0, sitl.log_tail()
    finally:
        c.close()
    script = tmp_path / "mavsdk_client.py"
    script.write_text(MAVSDK_CLIENT)
    r = subprocess.run(
        [sys.executable, str(script), str(sitl.api_port)],
        capture_output=True,
        text=True,
        timeout=360,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0 and "RESULT" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.loads(r.stdout.split("RESULT", 1)[1])
    assert res["connection"] == 0  # ConnectionResult.SUCCESS
    assert res["position"][:2] == pytest.approx([47.397742, 8.545594], abs=1e-6)  # PX4 SITL's home
    assert res["position"][2] == pytest.approx(0.0965, abs=0.03)  # the CM on its gear, under noise
    assert res["in_air"] is False and res["armed"] is False
    assert res["mode"] == 11  # MAVSDK FlightMode.POSCTL
    dl = res["download"]
    assert [d[0] for d in dl] == [0, 1, 2] and {d[1] for d in dl} == {1} and {d[2] for d in dl} == {31000}
    assert [d[3] for d in dl] == [0.0, 4.0, 8.0] and [d[4] for d in dl] == [0.0, 0.0, -90.0]
    assert [d[5] for d in dl] == [0, 0, 10000] and [d[7] for d in dl] == pytest.approx([-0.0965, -1, -1])
    assert res["armed_after_arm"] and res["in_air_after_start"]
    assert res["mode_after_start"] == 4  # FlightMode.MISSION (MAVSDK starts missions with DO_SET_MODE)
    assert res["reached_end"], res["position_after"]
    print(
        f"\nMAVSDK mission_raw against the SITL: upload of 3 items {res['upload_s']:.2f} s, "
        f"download {res['download_s']:.2f} s"
    )


# ----------------------------------------------------------------------------- 3. bad input in flight
@pytest.mark.timeout(360)
def test_bad_input_while_holding_keeps_the_vehicle_flying_and_its_mission(start_sitl) -> None:
    from pymavlink.dialects.v20 import common as mav2

    sitl = start_sitl(speed="max")
    v = connect(sitl.gcs_port, sitl)
    watch = connect(sitl.api_port, sitl)  # an independent observer on the API link
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    attacker.settimeout(0.05)
    try:
        good = [
            gcs.MissionItem(1, 16, 0, 0, 0, 0.0, 0.0, 0.0, -1.0),
            gcs.MissionItem(1, 16, 0, 0, 0, 0.0, 1.0, 0.0, -1.0),
            gcs.MissionItem(1, 16, 0, 0, 0, 90.0, 1.0, 1.0, -1.0),
        ]
        v.upload_mission(good)
        assert same_mission(v.download_mission(), good)
        kx = v.param_get("TRI_KX")
        loss_t = v.param_get("COM_OF_LOSS_T")
        arm_when_ready(v)
        v.takeoff(1.0)
        v.wait_mode("LOITER", 120)
        time.sleep(2.0)  # settle
        with watch.expect(["LOCAL_POSITION_NED"]) as pos_w:
            z0 = statistics.fmean(
                m.z for m in [watch.wait_message("LOCAL_POSITION_NED", 5) for _ in range(10)]
            )
            assert z0 == pytest.approx(-1.0, abs=0.05)
            ts, tc = v.target_system, v.target_component

            # -- malformed frames from another peer, to both links: random bytes, truncated MAVLink 2
            # frames (of a force-disarm), a bad CRC, a 60 kB datagram, last a header announcing 255 bytes
            rng = random.Random(5)
            amav = mav2.MAVLink(None, srcSystem=77, srcComponent=1)
            kill = mav2.MAVLink_command_long_message(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0).pack(amav)
            bad = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(60)]
            bad += [kill[:n] for n in (1, 2, 5, 9, 10, 11, 20, len(kill) - 2, len(kill) - 1)]
            bad += [kill[:-1] + bytes([kill[-1] ^ 0xFF]), rng.randbytes(60_000), b"\xfd\xff" + bytes(10)]
            for port in (sitl.gcs_listen, sitl.api_listen):
                for b in bad:
                    attacker.sendto(b, ("127.0.0.1", port))
            # ... and the link recovers for that peer: a valid request is answered (a stream parser
            # may lose the frames swallowed by a bogus header announcing 255 bytes: retried)
            req = mav2.MAVLink_command_long_message(
                1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
            )
            parser = mav2.MAVLink(None)
            parser.robust_parsing = True
            tries = 0
            answered = False
            while not answered and tries < 15:
                tries += 1
                attacker.sendto(req.pack(amav), ("127.0.0.1", sitl.gcs_listen))
                end = time.monotonic() + 0.5
                while not answered and time.monotonic() < end:
                    try:
                        data, _ = attacker.recvfrom(65535)
                    except TimeoutError:
                        continue
                    answered = any(
                        m.get_type() == "COMMAND_ACK" and m.command == mav2.MAV_CMD_REQUEST_MESSAGE
                        for m in parser.parse_buffer(data) or []
                    )
            assert answered, "no answer to a valid request after the malformed frames"

            # -- wrong target ids: force-disarm, land, mode change, parameter set, mission clear and an
            # empty upload (which would clear the mission), to system 42 and to component 99
            with v.expect(["COMMAND_ACK", "MISSION_ACK", "PARAM_VALUE"]) as wrong_w:
                for sys_id, comp in ((42, 1), (42, 0), (1, 99)):
                    v.send("command_long", sys_id, comp, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                    v.send(
                        "command_long", sys_id, comp, 21, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
                    )
                    v.send("command_long", sys_id, comp, 176, 0, 29, 4, 6, 0, 0, 0, 0)
                    v.send("param_set", sys_id, comp, b"TRI_KX", 50.0, mavlink.MAV_PARAM_TYPE_REAL32)
                    v.send("mission_clear_all", sys_id, comp, 0)
                    v.send("mission_count", sys_id, comp, 0, 0)
                # the control: the same link answers a request addressed to the vehicle
                v.send("command_long", ts, tc, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
                time.sleep(3.0)
                answers = drain(wrong_w)
            assert [(m.get_type(), getattr(m, "command", None)) for m in answers] == [
                ("COMMAND_ACK", mavlink.MAV_CMD_REQUEST_MESSAGE)
            ], answers
            assert v.armed and v.mode == "LOITER"

            # -- NaN / inf in commands and offboard setpoints
            assert v.command(400, [math.nan], check=False) == mavlink.MAV_RESULT_DENIED
            assert v.command(176, [math.nan, 4, 6], check=False) == mavlink.MAV_RESULT_DENIED
            with v.expect(["STATUSTEXT"], lambda m: "setpoint ignored" in m._full_text) as sp_w:
                for k in range(40):
                    bad_xyz = [(math.nan, 0.0, -1.0), (0.0, math.inf, -1.0), (0.0, 0.0, -math.inf)][k % 3]
                    v.send(
                        "set_position_target_local_ned",
                        k,
                        ts,
                        tc,
                        1,
                        0b0000_1101_1111_1000,
                        *bad_xyz,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0.0,
                        0.0,
                    )
                    v.send("set_attitude_target", k, ts, tc, 0b0100_0111, [math.nan, 0, 0, 0], 0, 0, 0, 0.5)
                    time.sleep(0.02)
                assert sp_w.get(10.0) is not None  # announced
            with pytest.raises(gcs.CommandDeniedError, match="no setpoint stream"):
                v.set_mode("OFFBOARD")  # NaN setpoints are no stream

            # -- out-of-range and non-finite parameters: refused, the old value kept
            for name, value in (
                ("TRI_KX", 1e9),
                ("TRI_KX", 0.0),
                ("TRI_KX", math.nan),
                ("TRI_KX", math.inf),
                ("COM_OF_LOSS_T", -1.0),
                ("COM_OF_LOSS_T", 1e6),
            ):
                with pytest.raises(gcs.ParamRefusedError):
                    v.param_set(name, value)
            assert v.param_get("TRI_KX") == kx and v.param_get("COM_OF_LOSS_T") == loss_t

            # -- an infeasible mission is refused (the vehicle names the item), the old one kept
            infeasible = [
                gcs.MissionItem(1, 31000, 0.0, 0, 0, 0, 0.0, 0.0, -1.0),
                gcs.MissionItem(1, 31000, 0.5, 0, 0, 0, 20.0, 0.0, -1.0),
            ]  # 20 m in 0.5 s
            with pytest.raises(gcs.MissionRejectedError, match=r"INVALID.*item 1"):
                v.upload_mission(infeasible)
            # -- an upload abandoned half-way times out on the vehicle, the old mission kept
            with v.expect(["MISSION_ACK"]) as abandon_w:
                v.send("mission_count", ts, tc, 5, 0)
                time.sleep(1.0)
                v.send("mission_item_int", ts, tc, 0, 1, 16, 0, 1, 0, 0, 0, 0, 0, 0, -3.0, 0)
                ack = abandon_w.get(60.0)
            assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
            assert same_mission(v.download_mission(), good)
            assert same_mission(watch.download_mission(), good)
            time.sleep(3.0)  # room for a late effect of any of the above
            samples = drain(pos_w)
        dz = [abs(m.z - z0) for m in samples]
        print(
            f"\nbad input in flight: {len(samples)} LOCAL_POSITION_NED samples over "
            f"{(samples[-1].time_boot_ms - samples[0].time_boot_ms) / 1000:.1f} s simulated, "
            f"max |z - z0| {max(dz) * 100:.1f} cm; the malformed-frame peer answered after {tries} tries"
        )
        assert len(samples) > 50 and max(dz) < 0.1
        assert v.armed and v.mode == "LOITER" and watch.armed
        assert v.param_get("TRI_KX") == kx
    finally:
        attacker.close()
        watch.close()
        v.close()


# ------------------------------------------------------------------------------------ 4. lossy link
@pytest.mark.timeout(300)
def test_twenty_items_through_a_lossy_link_to_the_sitl(start_sitl) -> None:
    client_port = free_udp_port()
    proxy = LossyUdpProxy(client_port, loss=0.10, seed=7)
    sitl = start_sitl(speed="max", gcs_port=proxy.vehicle_side_port)
    v = None
    watch = None
    try:
        v = connect(client_port, sitl)
        items = circle_items(20)
        dt = v.upload_mission(items, retries=3)
        back = v.download_mission(retries=3)
        assert same_mission(back, items)
        watch = connect(sitl.api_port, sitl)  # the stored mission, seen over a clean link
        assert same_mission(watch.download_mission(), items)
        print(
            f"\n20 items over a 10 % lossy link to the SITL: upload {dt:.2f} s; dropped {proxy.dropped}, "
            f"passed {proxy.passed}"
        )
        assert sum(proxy.dropped.values()) > 0
    finally:
        for c in (v, watch):
            if c is not None:
                c.close()
        proxy.close()


# -------------------------------------------------------------------------------------- 5. the speed
RATE_TYPES = (
    "HEARTBEAT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "GLOBAL_POSITION_INT",
    "HOME_POSITION",
    "ATTITUDE_TARGET",
    "POSITION_TARGET_LOCAL_NED",
    "MISSION_CURRENT",
    "ACTUATOR_OUTPUT_STATUS",
    "VFR_HUD",
)


@pytest.mark.timeout(300)
def test_speed_numbers_against_the_sitl(start_sitl) -> None:
    """Printed, not asserted: command round trips, a 100-item upload, telemetry rates, real-time factor."""
    from flightstack.mavlink.bridge import DEFAULT_RATES_API, DEFAULT_RATES_GCS

    sitl = start_sitl(speed="max")
    v = connect(sitl.gcs_port, sitl)
    api = connect(sitl.api_port, sitl)
    lines = ["", "speed against the SITL (--speed max):"]
    try:
        time.sleep(2.0)
        # telemetry rates on both links, per wall second and per simulated second
        window = 8.0
        with v.expect(RATE_TYPES) as wg, api.expect(RATE_TYPES) as wa:
            t0 = time.monotonic()
            time.sleep(window)
            wall = time.monotonic() - t0
            got = {"gcs": drain(wg), "api": drain(wa)}
        for link, msgs, want in (
            ("gcs", got["gcs"], DEFAULT_RATES_GCS),
            ("api", got["api"], DEFAULT_RATES_API),
        ):
            stamped = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
            sim = (max(stamped) - min(stamped)) / 1000.0 if len(stamped) > 1 else float("nan")
            counts = {t: sum(m.get_type() == t for m in msgs) for t in RATE_TYPES}
            lines.append(
                f"  telemetry on the {link} link over {wall:.1f} s wall = {sim:.1f} s simulated "
                f"(factor {sim / wall:.2f}); Hz wall / Hz simulated (configured):"
            )
            lines += [
                f"    {t:<26}{n / wall:7.1f} /{n / sim:7.1f}  ({want.get(t, 0):g})"
                for t, n in counts.items()
                if n or want.get(t, 0)
            ]
        # COMMAND_LONG -> COMMAND_ACK: one answered on the bridge's receive thread (REQUEST_MESSAGE) and
        # one executed on the stack's thread at its next poll (DO_SET_MODE to position control)
        for name, cmd, params in (
            (
                "REQUEST_MESSAGE (receive thread)",
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION],
            ),
            ("DO_SET_MODE POSCTL (stack thread)", mavlink.MAV_CMD_DO_SET_MODE, [81, 3, 0]),
        ):
            rtt = []
            for _ in range(30):
                t0 = time.perf_counter()
                v.command(cmd, params, timeout=5.0, retries=0, check=False)
                rtt.append(time.perf_counter() - t0)
            rtt.sort()
            lines.append(
                f"  COMMAND_LONG -> COMMAND_ACK {name}: median {statistics.median(rtt) * 1e3:.1f} ms, "
                f"p90 {rtt[int(0.9 * len(rtt))] * 1e3:.1f} ms, max {rtt[-1] * 1e3:.1f} ms (n 30)"
            )
        # the 100-item mission (upload includes the vehicle's feasibility check of the whole mission)
        items = circle_items(100, r=4.0)
        up = [v.upload_mission(items) for _ in range(2)]
        t0 = time.monotonic()
        back = v.download_mission()
        down = time.monotonic() - t0
        assert same_mission(back, items)
        lines.append(
            f"  100-item mission: upload {min(up):.2f} s (best of 2; {up[0]:.2f} / {up[1]:.2f}), "
            f"download {down:.2f} s"
        )
    finally:
        api.close()
        v.close()
    rep = sitl.stop()
    lines.append(
        f"  SITL real-time factor with the bridge and two clients attached: {rep.get('real_time_factor')}"
        f" (exchange latency p50 {rep.get('exchange_latency_p50_s')} s, "
        f"p99 {rep.get('exchange_latency_p99_s')} s)"
    )
    print("\n".join(lines))
    assert rep.get("exit_codes") == {"plant": 0, "stack": 0, "bridge": 0}, sitl.log_tail()
