"""What PX4 users send, against the REAL two-process SITL (issue 12): MAVSDK offboard position steps
after a takeoff, over several seeds, with every default on (noise, wind, parameter errors).

Each run starts ``tricopter sitl`` on free ports with a log folder, flies the flow with MAVSDK (in a
subprocess, wall-clock timers: ``--speed 1``), stops the SITL by its own pid and reads back the
stack's report (messages: no failsafe announced), the plant's report (``envelope_exceeded`` 0) and
the flight's ULog: the attitude error (estimated attitude against the shaped desired one, the
vehicle's own view) and the saturated fraction of the 9 TA axes during the flow. "Reached" is within
NAV_ACC_RAD of the position and 2 deg of the attitude, held for 1 s (MAVSDK's telemetry).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightstack.mavlink.testing import free_udp_port

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def _has_mavsdk() -> bool:
    try:
        import mavsdk  # noqa: F401
    except Exception:
        return False
    return True


class FlowSitl:
    """``tricopter sitl`` on free ports (never the defaults) with a ULog folder; stopped by its pid."""

    def __init__(self, folder: Path, seed: int, speed: str = "1") -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.gcs_port, self.api_port = free_udp_port(), free_udp_port()
        self.report_path = folder / "report.json"
        self._log = open(folder / "sitl.log", "w")  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--speed", speed, "--seed", str(seed),
               "--duration", "600", "--log-dir", str(folder / "ulog"), "--report", str(self.report_path),
               "--gcs-port", str(self.gcs_port), "--api-port", str(self.api_port),
               "--gcs-listen", str(free_udp_port()), "--api-listen", str(free_udp_port())]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)  # the launcher's own process group
                self.proc.wait(10)
        self._log.close()
        try:
            return json.loads(self.report_path.read_text())
        except (OSError, ValueError):
            return {}

    def ulog(self) -> Path | None:
        files = sorted((self.folder / "ulog").rglob("*.ulg"), key=lambda p: p.stat().st_size)
        return files[-1] if files else None


OFFBOARD_CLIENT = r"""
import json, math, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.offboard import Offboard, PositionNedYaw
from mavsdk.plugins.telemetry import Telemetry

port, steps = int(sys.argv[1]), json.loads(sys.argv[2])
ACC_RAD, ACC_DEG, HOLD = 0.25, 2.0, 1.0  # NAV_ACC_RAD, 2 deg, held 1 s
m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
m.add_any_connection(f"udpin://127.0.0.1:{port}")
s = m.first_autopilot(180.0)
assert s is not None, "no autopilot"
tel, act, off = Telemetry(s), Action(s), Offboard(s)
out = {"steps": []}

def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False

wait(lambda: abs(tel.position().latitude_deg) > 1.0, 120)  # telemetry flowing
time.sleep(2.0)  # the estimator's convergence after start-up (arming at t = 0 excites the TA observer)
act.set_takeoff_altitude(1.5)
end = time.monotonic() + 90
while True:
    try:
        act.arm()
        break
    except ActionError:
        if time.monotonic() > end:
            raise
        time.sleep(1.0)
act.takeoff()
out["took_off"] = wait(lambda: abs(tel.position().relative_altitude_m - 1.5) < 0.1 and tel.in_air(), 60)
time.sleep(2.0)

def pose():
    pv = tel.position_velocity_ned().position
    return (pv.north_m, pv.east_m, pv.down_m), tel.attitude_euler()

def err(target):
    (n, e, d), eu = pose()
    dp = math.dist((n, e, d), target[:3])
    dyaw = abs((eu.yaw_deg - target[3] + 180.0) % 360.0 - 180.0)
    return dp, max(dyaw, abs(eu.pitch_deg), abs(eu.roll_deg))

(n0, e0, d0), eu0 = pose()
off.set_position_ned(PositionNedYaw(n0, e0, d0, eu0.yaw_deg))
off.start()
for dn, de, dd, yaw in steps:
    target = (n0 + dn, e0 + de, d0 + dd, yaw)
    t0 = time.monotonic()
    off.set_position_ned(PositionNedYaw(*target))
    reached, since = None, None
    while time.monotonic() - t0 < 40.0:
        off.set_position_ned(PositionNedYaw(*target))  # the 20 Hz stream MAVSDK users send
        dp, da = err(target)
        if dp < ACC_RAD and da < ACC_DEG:
            since = since or time.monotonic()
            if time.monotonic() - since >= HOLD:
                reached = since - t0
                break
        else:
            since = None
        time.sleep(0.05)
    out["steps"].append({"step": [dn, de, dd, yaw], "reached_s": reached, "final": err(target)})
off.stop()
act.land()
out["landed"] = wait(lambda: not tel.armed(), 90)
print("RESULT" + json.dumps(out), flush=True)
"""

# (north, east, down from the start [m], yaw [deg]): 0.5-3 m with yaw changes up to 90 deg, the first
# is the (about 1 m away, 0.8 m higher, 30 deg)
STEPS = [(1.0, -0.5, -0.8, 30.0), (-0.5, 0.0, 0.0, 30.0), (2.5, 1.5, 0.0, -60.0), (0.0, 0.0, 0.0, 0.0)]


def _ulog_metrics(path: Path, t_from: float, t_to: float) -> dict:
    """Peak attitude error [deg] (vehicle_attitude against vehicle_attitude_setpoint) and the saturated
    fraction of the TA axes (ta_state.saturated) between t_from and t_to [s, stack clock]."""
    from pyulog import ULog

    u = ULog(str(path))
    d = {x.name + str(x.multi_id): x.data for x in u.data_list}
    att, sp = d["vehicle_attitude0"], d["vehicle_attitude_setpoint0"]
    ts = sp["timestamp"] / 1e6
    ta = att["timestamp"] / 1e6
    sel = (ts >= t_from) & (ts <= t_to)
    q_sp = np.stack([sp[f"q_d[{k}]"] for k in range(4)], axis=1)[sel]
    idx = np.clip(np.searchsorted(ta, ts[sel]), 0, ta.size - 1)
    q = np.stack([att[f"q[{k}]"] for k in range(4)], axis=1)[idx]
    dot = np.abs(np.sum(q * q_sp, axis=1)).clip(0.0, 1.0)
    att_err = np.degrees(2.0 * np.arccos(dot))
    sat = []
    for i in range(3):
        s = d[f"ta_state{i}"]
        t = s["timestamp"] / 1e6
        w = (t >= t_from) & (t <= t_to)
        sat.append(np.stack([s[f"saturated[{j}]"][w] for j in range(3)], axis=1))
    n = min(len(x) for x in sat)
    sat_any = np.concatenate([x[:n] for x in sat], axis=1)
    # the XL430 line on the gimbal axes as the stack sees them (its torque command, its TA-rate estimate)
    from flightstack.model import XL430

    xl = XL430()
    use = 0.0
    for i in range(3):
        s = d[f"ta_state{i}"]
        t = s["timestamp"] / 1e6
        w = (t >= t_from) & (t <= t_to)
        for j in range(2):
            env = xl.max_torque(s[f"w_rel[{j}]"][w])
            use = max(use, float(np.max(np.abs(s[f"u[{j}]"][w]) / np.maximum(env, 1e-9), initial=0.0)))
    return {"att_err_max_deg": float(att_err.max()) if att_err.size else math.nan,
            "saturated_fraction": float(sat_any.mean()) if sat_any.size else math.nan,
            "envelope_use_max": use}


def _flight_window(path: Path) -> tuple[float, float]:
    """From 'Mode OFFBOARD' to the following mode change (the steps)."""
    from pyulog import ULog

    msgs = [(m.timestamp / 1e6, m.message) for m in ULog(str(path)).logged_messages]
    t0 = next(t for t, m in msgs if m == "Mode OFFBOARD")
    t1 = next((t for t, m in msgs if t > t0 and m.startswith("Mode ")), msgs[-1][0])
    return t0, t1


@pytest.mark.timeout(600)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mavsdk_offboard_position_steps_fly_without_failsafe(tmp_path: Path, seed: int) -> None:
    sitl = FlowSitl(tmp_path / "sitl", seed)
    try:
        script = tmp_path / "client.py"
        script.write_text(OFFBOARD_CLIENT)
        r = subprocess.run([sys.executable, str(script), str(sitl.api_port), json.dumps(STEPS)],
                           capture_output=True, text=True, timeout=480, stdin=subprocess.DEVNULL)
    finally:
        rep = sitl.stop()
    assert r.returncode == 0 and "RESULT" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.loads(r.stdout.split("RESULT", 1)[1])
    msgs = rep.get("stack", {}).get("messages", [])
    assert res["took_off"], msgs
    assert not [m for m in msgs if "Failsafe" in m], msgs
    for st in res["steps"]:
        assert st["reached_s"] is not None, (st, msgs)
    assert res["landed"], msgs
    log = sitl.ulog()
    assert log is not None
    t0, t1 = _flight_window(log)
    m = _ulog_metrics(log, t0, t1)
    assert m["att_err_max_deg"] < 8.0, m
    assert m["saturated_fraction"] < 0.02, m
    # inside the XL430 envelope during the flow (the stack's view) and over the whole run, arming
    # included (the plant's count of commands outside the XL430 line)
    assert m["envelope_use_max"] <= 1.0, m
    assert rep["plant"]["envelope_exceeded"] == 0, rep["plant"]
    times = ", ".join(f"{st['reached_s']:.1f}" for st in res["steps"])
    print(f"\n[seed {seed}] offboard steps reached in {times} s (wall, speed 1); peak attitude error "
          f"{m['att_err_max_deg']:.2f} deg; saturated fraction {100 * m['saturated_fraction']:.2f} %; "
          f"XL430 envelope use {m['envelope_use_max']:.2f}; plant envelope_exceeded "
          f"{rep['plant']['envelope_exceeded']}; estimator {rep['stack'].get('estimator')}")


# ------------------------------------------------------------------ a failsafe's own transition (issue 12)
MISSION_QUIT_CLIENT = r"""
import json, math, os, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

port, wps, quit_at = int(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3])
m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
m.add_any_connection(f"udpin://127.0.0.1:{port}")
s = m.first_autopilot(180.0)
assert s is not None, "no autopilot"
tel, act, mis = Telemetry(s), Action(s), Mission(s)

def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False

wait(lambda: abs(tel.position().latitude_deg) > 1.0, 120)
time.sleep(2.0)
home = tel.home()
lat0, lon0 = home.latitude_deg, home.longitude_deg
nan, NONE = math.nan, MissionItem.CameraAction.NONE
items = []
for n, e, alt in wps:  # plain global waypoints, relative altitude, 0.5 m/s, yaw NaN (MAVSDK's defaults)
    lat, lon = lat0 + n / 111320.0, lon0 + e / (111320.0 * math.cos(math.radians(lat0)))
    items.append(MissionItem(lat, lon, alt, 0.5, True, nan, nan, NONE, nan, nan, nan, nan, nan,
                             MissionItem.VehicleAction.NONE))
mis.upload_mission(MissionPlan(items))
end = time.monotonic() + 90
while True:
    try:
        act.arm()
        break
    except ActionError:
        if time.monotonic() > end:
            raise
        time.sleep(1.0)
mis.start_mission()  # on the ground: PX4's takeoff first
ok = wait(lambda: mis.mission_progress().current >= quit_at, 240)
print("RESULT" + json.dumps({"progress": ok, "current": mis.mission_progress().current}), flush=True)
os._exit(0)  # the ground station goes quiet mid-mission: no more heartbeats
"""

# (north, east [m] from home, relative altitude [m]): 3-4 m legs at 0.5 m/s, longer than COM_DL_LOSS_T
MISSION_WPS = [(2.0, 0.0, 1.5), (2.0, 3.5, 2.0), (-1.0, 3.5, 1.5)]


def _watch_until(port: int, text: str, then_s: float, timeout: float) -> tuple[bool, list[str]]:
    """A passive listener where the SITL's GCS link sends (it sends nothing itself, so it is no ground
    station to the vehicle): waits for a STATUSTEXT containing ``text``, then ``then_s`` seconds of the
    vehicle's own clock (ATTITUDE time_boot_ms). Returns (seen, texts)."""
    import time

    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
    texts: list[str] = []
    seen_at = None
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            m = conn.recv_match(type=["STATUSTEXT", "ATTITUDE"], blocking=True, timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
                if seen_at is None and text in m.text:
                    seen_at = -1.0
            elif seen_at is not None:
                t = m.time_boot_ms / 1e3
                if seen_at < 0.0:
                    seen_at = t
                elif t - seen_at >= then_s:
                    return True, texts
    finally:
        conn.close()
    return False, texts


def _window_last(path: Path, text: str) -> tuple[float, float]:
    """From the last logged message ``text`` to the log's end [s, stack clock]."""
    from pyulog import ULog

    u = ULog(str(path))
    t0 = max(m.timestamp / 1e6 for m in u.logged_messages if m.message == text)
    return t0, u.last_timestamp / 1e6


@pytest.mark.timeout(600)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gcs_link_loss_mid_mission_holds_without_a_second_failsafe(tmp_path: Path, seed: int) -> None:
    """MAVSDK uploads plain waypoints, arms and starts the mission on the ground, then goes quiet after
    the first waypoint: COM_DL_LOSS_T later (mid-way to the second) the vehicle holds (NAV_DLL_ACT 1)
    and keeps holding, with no "actuators saturated" or "estimator fault" after (issue 12's last
    flow)."""
    sitl = FlowSitl(tmp_path / "sitl", seed, speed="max")
    try:
        script = tmp_path / "client.py"
        script.write_text(MISSION_QUIT_CLIENT)
        r = subprocess.run([sys.executable, str(script), str(sitl.api_port), json.dumps(MISSION_WPS), "1"],
                           capture_output=True, text=True, timeout=420, stdin=subprocess.DEVNULL)
        seen, texts = _watch_until(sitl.gcs_port, "GCS link lost", 6.0, 180.0) if r.returncode == 0 else \
            (False, [])
    finally:
        rep = sitl.stop()
    assert r.returncode == 0 and "RESULT" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.loads(r.stdout.split("RESULT", 1)[1])
    msgs = rep.get("stack", {}).get("messages", [])
    assert res["progress"], (res, msgs)
    assert seen, (texts, msgs)
    # the bridge's own STATUSTEXTs (the link-loss failsafe) reach the listener, the commander's are in
    # the report too
    fs = [m for m in texts + msgs if "Failsafe" in m]
    assert len(fs) == 1 and "GCS link lost" in fs[0] and "holding position" in fs[0], (texts, msgs)
    # the failsafe's HOLD, mid-mission (not the HOLD at a mission's end), and nothing after it
    k = texts.index(fs[0])
    assert "Mode HOLD" not in texts[:k] and texts[k + 1:] == ["Mode HOLD"], texts
    assert msgs[-1] == "Mode HOLD", msgs
    assert rep["stack"]["armed"] and rep["stack"]["nav_state"] == "HOLD", rep["stack"]["nav_state"]
    assert rep["plant"]["envelope_exceeded"] == 0, rep["plant"]
    log = sitl.ulog()
    assert log is not None
    t0, t1 = _window_last(log, "Mode HOLD")
    m = _ulog_metrics(log, t0, t1)
    assert m["att_err_max_deg"] < 8.0, m
    assert m["saturated_fraction"] < 0.02, m
    assert m["envelope_use_max"] <= 1.0, m
    print(f"\n[seed {seed}] GCS link loss mid-mission -> HOLD for {t1 - t0:.1f} s: peak attitude error "
          f"{m['att_err_max_deg']:.2f} deg; saturated fraction {100 * m['saturated_fraction']:.2f} %; "
          f"XL430 envelope use {m['envelope_use_max']:.2f}; plant envelope_exceeded "
          f"{rep['plant']['envelope_exceeded']}")

