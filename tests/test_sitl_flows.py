"""What PX4 users send, against the REAL two-process SITL (issue 12), over seeds 1-3 with every default
on (noise, wind, parameter errors): MAVSDK offboard position steps after a takeoff; a GCS link loss
mid-mission; one MAVSDK flight of a plain mission started on the ground, goto_location and RTL; one
pymavlink flight of SET_POSITION_TARGET_LOCAL_NED steps, DO_REPOSITION and an offboard loss.

Each run starts ``tricopter sitl`` on free ports with a log folder, flies the flows with the client,
stops the SITL by its own pid and reads back the stack's report (messages: no failsafe announced), the
plant's report (``envelope_exceeded`` 0) and the flight's ULog: during each flow the TRUE attitude
(vehicle_attitude_groundtruth, the plant's truth the stack logs and never flies on) against the shaped
desired one (vehicle_attitude_setpoint), the estimate's error too, the saturated fraction of the 9 TA
axes and the XL430 envelope use. "Reached" is within NAV_ACC_RAD of the position and 2 deg of the
attitude, held for 1 s. The flows at ``--speed max`` time themselves on the vehicle's clock (ODOMETRY's
or ATTITUDE's time stamp), so a loaded machine's slower lockstep changes nothing but the wall time;
they share one xdist group, so no two run side by side.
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

# SITL-heavy: one after the other on one xdist worker (--dist loadgroup), never two side by side
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("sitl_flows")]
ROOT = Path(__file__).resolve().parent.parent


def _has_mavsdk() -> bool:
    try:
        import mavsdk  # noqa: F401
    except Exception:
        return False
    return True


class FlowSitl:
    """``tricopter sitl`` on free ports (never the defaults) with a ULog folder; stopped by its pid."""

    def __init__(self, folder: Path, seed: int, speed: str = "1", params: dict | None = None) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.gcs_port, self.api_port = free_udp_port(), free_udp_port()
        self.report_path = folder / "report.json"
        self._log = open(folder / "sitl.log", "w")  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--speed", speed, "--seed", str(seed),
               "--duration", "600", "--log-dir", str(folder / "ulog"), "--report", str(self.report_path),
               "--gcs-port", str(self.gcs_port), "--api-port", str(self.api_port),
               "--gcs-listen", str(free_udp_port()), "--api-listen", str(free_udp_port())]
        for name, value in (params or {}).items():
            cmd += ["--param", f"{name}={value}"]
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


def _att_err_deg(att: dict, sp: dict, t_from: float, t_to: float) -> np.ndarray:
    """The rotation angle [deg] between an attitude topic (q) and the shaped desired one (q_d) at each
    attitude sample in [t_from, t_to] (the setpoint sample at or before it): 2 acos |q . q_d|."""
    ta, ts = att["timestamp"] / 1e6, sp["timestamp"] / 1e6
    sel = (ta >= t_from) & (ta <= t_to)
    q = np.stack([att[f"q[{k}]"] for k in range(4)], axis=1)[sel]
    idx = np.clip(np.searchsorted(ts, ta[sel], side="right") - 1, 0, ts.size - 1)
    q_sp = np.stack([sp[f"q_d[{k}]"] for k in range(4)], axis=1)[idx]
    return np.degrees(2.0 * np.arccos(np.abs(np.sum(q * q_sp, axis=1)).clip(0.0, 1.0)))


def _ulog_metrics(path: Path, t_from: float, t_to: float) -> dict:
    """Peak attitude error [deg] between t_from and t_to [s, stack clock]: the TRUE attitude
    (vehicle_attitude_groundtruth, the plant's) against the shaped desired one
    (vehicle_attitude_setpoint), and the estimate's (vehicle_attitude); the saturated fraction of the
    TA axes (ta_state.saturated) and the XL430 envelope use (the stack's view)."""
    from pyulog import ULog

    u = ULog(str(path))
    d = {x.name + str(x.multi_id): x.data for x in u.data_list}
    sp = d["vehicle_attitude_setpoint0"]
    att_err = _att_err_deg(d["vehicle_attitude_groundtruth0"], sp, t_from, t_to)
    est_err = _att_err_deg(d["vehicle_attitude0"], sp, t_from, t_to)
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
            "att_err_est_max_deg": float(est_err.max()) if est_err.size else math.nan,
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



# ------------------------------------------------------ a plain mission, goto_location, RTL (issue 12)
MISSION_GOTO_RTL_CLIENT = r"""
import json, math, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

port, wps, goto = int(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
ACC_RAD, ACC_DEG, HOLD = 0.25, 2.0, 1.0  # NAV_ACC_RAD, 2 deg, held 1 s
m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
m.add_any_connection(f"udpin://127.0.0.1:{port}")
s = m.first_autopilot(180.0)
assert s is not None, "no autopilot"
tel, act, mis = Telemetry(s), Action(s), Mission(s)
out = {}

def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False

def ned(lat, lon, lat0, lon0):
    return (lat - lat0) * 111320.0, (lon - lon0) * 111320.0 * math.cos(math.radians(lat0))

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
t0 = time.monotonic()
mis.start_mission()  # on the ground: PX4's takeoff first
out["mission_finished"] = wait(lambda: mis.is_mission_finished(), 300)
out["mission_wall_s"] = time.monotonic() - t0
p = mis.mission_progress()
out["progress"] = [p.current, p.total]
# goto_location: AMSL altitude, NaN yaw (keeps the heading)
yaw0 = tel.attitude_euler().yaw_deg
glat, glon = lat0 + goto[0] / 111320.0, lon0 + goto[1] / (111320.0 * math.cos(math.radians(lat0)))
galt = home.absolute_altitude_m + goto[2]
def vt():  # the vehicle's clock (ODOMETRY time_usec): "held 1 s" at --speed max is 1 s of flight
    return tel.odometry().time_usec / 1e6

t0, v0 = time.monotonic(), vt()
act.goto_location(glat, glon, galt, nan)
since, out["goto_s"], dp, da = None, None, nan, nan
while time.monotonic() - t0 < 120.0:
    p, eu = tel.position(), tel.attitude_euler()
    dn, de = ned(p.latitude_deg, p.longitude_deg, glat, glon)
    dp = math.sqrt(dn * dn + de * de + (p.absolute_altitude_m - galt) ** 2)
    da = max(abs((eu.yaw_deg - yaw0 + 180.0) % 360.0 - 180.0), abs(eu.pitch_deg), abs(eu.roll_deg))
    if dp < ACC_RAD and da < ACC_DEG:
        since = since or vt()
        if vt() - since >= HOLD:
            out["goto_s"] = since - v0  # vehicle clock
            break
    else:
        since = None
    time.sleep(0.05)
out["goto_final"] = [dp, da]
t0 = time.monotonic()
act.return_to_launch()
out["rtl_landed"] = wait(lambda: not tel.armed(), 240)
out["rtl_wall_s"] = time.monotonic() - t0
p = tel.position()
out["rtl_home_m"] = math.hypot(*ned(p.latitude_deg, p.longitude_deg, lat0, lon0))
print("RESULT" + json.dumps(out), flush=True)
"""

# short legs (1.5 m at 0.5 m/s; the takeoff climbs to the first item's 1.5 m), then a goto 2.7 m away
SHORT_WPS = [(1.5, 0.0, 1.5), (1.5, 1.5, 2.0), (0.0, 1.5, 1.5)]
GOTO = (1.0, -1.0, 1.5)  # north, east [m] from home, altitude above home [m]


def _messages(path: Path) -> list[tuple[float, str]]:
    from pyulog import ULog

    return [(m.timestamp / 1e6, m.message) for m in ULog(str(path)).logged_messages]


def _after(msgs: list[tuple[float, str]], text: str, t: float = -1.0) -> float:
    """The time [s, stack clock] of the first message ``text`` after t."""
    return next(tm for tm, m in msgs if tm > t and m == text)


def _reached_at(path: Path, t_from: float, t_to: float, acc_rad: float = 0.25, acc_deg: float = 2.0,
                hold: float = 1.0) -> float | None:
    """When [s, stack clock] the vehicle reached the setpoint it held at t_to (its final target):
    within acc_rad and acc_deg of it (estimated pose), held ``hold`` s; None if never in [t_from, t_to]."""
    from pyulog import ULog

    u = ULog(str(path))
    d = {x.name: x.data for x in u.data_list if x.multi_id == 0}
    lp, sp = d["vehicle_local_position"], d["vehicle_local_position_setpoint"]
    att, asp = d["vehicle_attitude"], d["vehicle_attitude_setpoint"]
    ts = sp["timestamp"] / 1e6
    k = np.searchsorted(ts, t_to) - 1
    target = np.array([sp[c][k] for c in "xyz"])
    q_t = np.array([asp[f"q_d[{j}]"][np.searchsorted(asp["timestamp"] / 1e6, t_to) - 1] for j in range(4)])
    tl = lp["timestamp"] / 1e6
    sel = (tl >= t_from) & (tl <= t_to)
    dp = np.linalg.norm(np.stack([lp[c][sel] for c in "xyz"], axis=1) - target, axis=1)
    ta = att["timestamp"] / 1e6
    idx = np.clip(np.searchsorted(ta, tl[sel]), 0, ta.size - 1)
    q = np.stack([att[f"q[{j}]"] for j in range(4)], axis=1)[idx]
    da = np.degrees(2.0 * np.arccos(np.abs(q @ q_t).clip(0.0, 1.0)))
    ok = (dp < acc_rad) & (da < acc_deg)
    since = None
    for t, o in zip(tl[sel], ok, strict=True):
        if not o:
            since = None
        elif since is None:
            since = t
        elif t - since >= hold:
            return since
    return None


@pytest.mark.timeout(900)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mavsdk_mission_from_the_ground_goto_location_and_rtl(tmp_path: Path, seed: int) -> None:
    """One flight, the flows of MAVSDK's examples: plain global waypoints (0.5 m/s, yaw NaN) started on
    the ground (PX4's takeoff first) and flown to is_mission_finished(); goto_location (AMSL, NaN yaw)
    reached (NAV_ACC_RAD and 2 deg, held 1 s); return_to_launch() lands at home and disarms. No failsafe
    announced; during each flow the true attitude stays within 8 deg of the shaped desired one, less than
    2 % of the TA axes saturate, and the plant counts no command outside the XL430 envelope."""
    sitl = FlowSitl(tmp_path / "sitl", seed, speed="max")
    try:
        script = tmp_path / "client.py"
        script.write_text(MISSION_GOTO_RTL_CLIENT)
        r = subprocess.run([sys.executable, str(script), str(sitl.api_port), json.dumps(SHORT_WPS),
                            json.dumps(GOTO)], capture_output=True, text=True, timeout=840,
                           stdin=subprocess.DEVNULL)
    finally:
        rep = sitl.stop()
    assert r.returncode == 0 and "RESULT" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.loads(r.stdout.split("RESULT", 1)[1])
    msgs = rep.get("stack", {}).get("messages", [])
    assert res["mission_finished"] and res["progress"] == [3, 3], (res, msgs)
    assert "Takeoff to 1.5 m above home" in msgs, msgs
    assert res["goto_s"] is not None, (res, msgs)
    assert res["rtl_landed"] and res["rtl_home_m"] < 0.5, (res, msgs)
    assert not [m for m in msgs if "Failsafe" in m], msgs
    assert rep["plant"]["envelope_exceeded"] == 0, rep["plant"]
    log = sitl.ulog()
    assert log is not None
    lm = _messages(log)
    t_mis = _after(lm, "Mode MISSION")
    t_hold = _after(lm, "Mode HOLD", t_mis)  # the mission's end
    t_rtl = _after(lm, "Mode RTL", t_hold)
    t_land = _after(lm, "Landing detected", t_rtl)
    # goto_location: from the hold's first setpoint motion (the command) to its end (RTL)
    t_goto = _first_motion(log, t_hold + 0.5, t_rtl)
    t_reach = _reached_at(log, t_goto, t_rtl)
    assert t_reach is not None, (t_goto, t_rtl)
    flows = {"mission": (t_mis, t_hold, t_hold - t_mis), "goto": (t_goto, t_rtl, t_reach - t_goto),
             "rtl": (t_rtl, t_land, t_land - t_rtl)}
    line = []
    for name, (a, b, reach) in flows.items():
        m = _ulog_metrics(log, a, b)
        assert m["att_err_max_deg"] < 8.0, (name, m)
        assert m["saturated_fraction"] < 0.02, (name, m)
        assert m["envelope_use_max"] <= 1.0, (name, m)
        line.append(f"{name}: reached in {reach:.1f} s, peak attitude error {m['att_err_max_deg']:.2f} deg "
                    f"(estimate {m['att_err_est_max_deg']:.2f}), saturated "
                    f"{100 * m['saturated_fraction']:.2f} %, XL430 use {m['envelope_use_max']:.2f}")
    print(f"\n[seed {seed}] (stack clock; plant envelope_exceeded {rep['plant']['envelope_exceeded']}, "
          f"real-time factor {rep.get('real_time_factor', math.nan):.2f})\n  " + "\n  ".join(line))


def _first_motion(path: Path, t_from: float, t_to: float, v_min: float = 0.02) -> float:
    """The first time in [t_from, t_to] the shaped position setpoint moves (|v| > v_min m/s): a hold's
    new target (goto_location) has been accepted."""
    from pyulog import ULog

    sp = ULog(str(path)).get_dataset("vehicle_local_position_setpoint").data
    t = sp["timestamp"] / 1e6
    v = np.sqrt(sp["vx"] ** 2 + sp["vy"] ** 2 + sp["vz"] ** 2)
    sel = np.nonzero((t >= t_from) & (t <= t_to) & (v > v_min))[0]
    assert sel.size, "the goto never moved the setpoint"
    return float(t[sel[0]])



# -------------------------------------- pymavlink: offboard steps, DO_REPOSITION, offboard loss (issue 12)
class PymavlinkGcs:
    """A ground station on the SITL's GCS link written with pymavlink alone, timed on the vehicle's
    clock (ATTITUDE time_boot_ms): the setpoint stream is 20 Hz and "held 1 s" is 1 s of flight at any
    --speed. It sends its own HEARTBEAT (MAV_TYPE_GCS) twice a wall second, so the link never drops."""

    def __init__(self, port: int) -> None:
        import time

        from pymavlink import mavutil

        self.mavutil = mavutil
        self.mav_mod = mavutil.mavlink
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.clock = time.monotonic
        self.vt = -1.0
        self.pos = self.att = self.glob = None
        self.mode, self.texts, self.text_t = "", [], []
        self._chunks: dict[int, str] = {}
        self.last_setpoint = -1.0  # [s, vehicle clock] when the last setpoint was sent
        self._hb = -1.0

    def pump(self, timeout: float = 0.01) -> None:
        if self.clock() - self._hb >= 0.5:
            self._hb = self.clock()
            M = self.mav_mod
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        while m is not None:
            t = m.get_type()
            if t == "ATTITUDE":
                self.vt, self.att = m.time_boot_ms / 1e3, m
            elif t == "LOCAL_POSITION_NED":
                self.pos = m
            elif t == "GLOBAL_POSITION_INT":
                self.glob = m
            elif t == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.mode = self.mavutil.mode_string_v10(m)
            elif t == "STATUSTEXT":  # MAVLink 2 chunks (id > 0) joined; the last is under 50 bytes
                self._chunks[m.id] = (self._chunks.get(m.id, "") if m.chunk_seq else "") + m.text
                if m.id == 0 or len(m.text.encode()) < 50:
                    self.texts.append(self._chunks.pop(m.id))
                    self.text_t.append(self.vt)
            m = self.conn.recv_match(blocking=False)

    def command(self, cmd: int, *p: float, timeout: float = 5.0) -> int | None:
        p = list(p) + [0.0] * (7 - len(p))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        end = self.clock() + timeout
        while self.clock() < end:
            m = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
            if m is not None and m.command == cmd:
                return m.result
            self.pump(0.0)
        return None

    def setpoint(self, n: float, e: float, d: float, yaw_deg: float) -> None:
        tm = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # position and yaw (no velocity, acceleration, yaw rate)
        self.conn.mav.set_position_target_local_ned_send(int(self.vt * 1e3), 1, 1, 1, tm, n, e, d,
                                                         0, 0, 0, 0, 0, 0, math.radians(yaw_deg), 0)
        self.last_setpoint = self.vt

    def err(self, target: tuple) -> tuple[float, float]:
        p, a = self.pos, self.att
        dp = math.dist((p.x, p.y, p.z), target[:3])
        dyaw = abs((math.degrees(a.yaw) - target[3] + 180.0) % 360.0 - 180.0)
        return dp, max(dyaw, abs(math.degrees(a.roll)), abs(math.degrees(a.pitch)))

    def until(self, pred, seconds: float, stream: tuple | None = None, wall: float = 300.0) -> bool:
        """Pump (and stream ``stream`` every 0.05 s of vehicle time) until pred() or ``seconds`` of
        vehicle time or ``wall`` seconds of wall time have passed."""
        t_end, w_end, nxt = self.vt + seconds, self.clock() + wall, -1.0
        while self.vt < t_end and self.clock() < w_end:
            if stream is not None and self.vt >= nxt:
                self.setpoint(*stream)
                nxt = self.vt + 0.05
            if pred():
                return True
            self.pump()
        return False

    def reach(self, target: tuple, seconds: float = 30.0, stream: bool = True,
              acc_rad: float = 0.25, acc_deg: float = 2.0, hold: float = 1.0) -> float | None:
        """Vehicle seconds until within acc_rad and acc_deg of target, held ``hold`` s (None: never)."""
        t0, since = self.vt, [None]

        def held() -> bool:
            dp, da = self.err(target)
            if dp < acc_rad and da < acc_deg:
                since[0] = self.vt if since[0] is None else since[0]
                return self.vt - since[0] >= hold
            since[0] = None
            return False

        ok = self.until(held, seconds, target if stream else None)
        return since[0] - t0 if ok else None


# (north, east, down from the start [m], yaw [deg]): the step (1 m away, 0.8 m higher, 30 deg),
# then back with a 90 deg turn
PYMAV_STEPS = [(1.0, -0.5, -0.8, 30.0), (0.0, 0.0, 0.0, -60.0)]
REPOSITION = (-1.0, 1.0, 0.5)  # north, east, up [m] from where the steps end, NaN yaw (keep heading)


def _fly_pymavlink(g: PymavlinkGcs) -> dict:
    M = g.mav_mod
    out: dict = {"steps": []}
    assert g.until(lambda: g.pos is not None and g.glob is not None and g.vt > 3.0, 60.0, wall=180.0)
    g.until(lambda: False, 2.0)  # the estimator's convergence after start-up
    for _ in range(60):
        if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
            break
        g.until(lambda: False, 1.0)
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
    out["took_off"] = g.until(lambda: g.mode == "LOITER" and abs(g.pos.z + 1.5) < 0.1, 60.0)
    g.until(lambda: False, 1.0)
    n0, e0, d0 = g.pos.x, g.pos.y, g.pos.z
    here = (n0, e0, d0, math.degrees(g.att.yaw))
    # offboard: the stream first, then the mode (PX4's rule), then the steps at 20 Hz
    g.until(lambda: False, 0.5, here)
    assert g.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    for dn, de, dd, yaw in PYMAV_STEPS:
        target = (n0 + dn, e0 + de, d0 + dd, yaw)
        out["steps"].append({"step": [dn, de, dd, yaw], "reached_s": g.reach(target)})
    # DO_REPOSITION (COMMAND_INT, global frame AMSL), as a ground station sends it: HOLD, flies, holds
    gl, lat0 = g.glob, g.glob.lat / 1e7
    dn, de, up = REPOSITION
    target = (g.pos.x + dn, g.pos.y + de, g.pos.z - up, math.degrees(g.att.yaw))
    lat = int(round(gl.lat + dn / 111320.0 * 1e7))
    lon = int(round(gl.lon + de / (111320.0 * math.cos(math.radians(lat0))) * 1e7))
    g.conn.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0,
                                M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan, lat, lon,
                                gl.alt / 1e3 + up)
    out["reposition_s"] = g.reach(target, stream=False)
    out["reposition_mode"] = g.mode
    # offboard again, then the stream stops while the heartbeat goes on: COM_OF_LOSS_T later the
    # offboard-loss failsafe (COM_OBL_ACT 0: hold), and nothing after it
    here = (g.pos.x, g.pos.y, g.pos.z, math.degrees(g.att.yaw))
    g.until(lambda: False, 0.5, here)
    assert g.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    out["offboard_again"] = g.until(lambda: g.mode == "OFFBOARD", 5.0, here)
    g.until(lambda: False, 1.0, here)
    t_stop, k = g.last_setpoint, len(g.texts)
    g.until(lambda: any("Failsafe" in t for t in g.texts[k:]), 10.0)
    fs = [(t, x) for t, x in zip(g.text_t[k:], g.texts[k:], strict=True) if "Failsafe" in x]
    out["loss_after_s"] = fs[0][0] - t_stop if fs else None
    g.until(lambda: False, 6.0)  # the failsafe's action, and what follows it
    out["after_stop"] = g.texts[k:]
    out["mode_end"] = g.mode
    out["hold_drift_m"] = math.dist((g.pos.x, g.pos.y, g.pos.z), here[:3])
    return out


@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pymavlink_offboard_steps_reposition_and_offboard_loss(tmp_path: Path, seed: int) -> None:
    """One flight with pymavlink alone: takeoff, SET_POSITION_TARGET_LOCAL_NED steps at 20 Hz (each
    reached: NAV_ACC_RAD and 2 deg, held 1 s), DO_REPOSITION (HOLD, flown, reached), offboard again and
    the stream stopped with the heartbeat going on: exactly one failsafe, the offboard loss, COM_OF_LOSS_T
    after the last setpoint, its action (COM_OBL_ACT 0: hold) flown and nothing after. During each flow
    the true attitude stays within 8 deg of the shaped desired one, under 2 % of the TA axes saturate,
    the plant counts no command outside the XL430 envelope."""
    sitl = FlowSitl(tmp_path / "sitl", seed, speed="max", params={"MIS_TAKEOFF_ALT": 1.5})
    g = None
    try:
        g = PymavlinkGcs(sitl.gcs_port)
        res = _fly_pymavlink(g)
    finally:
        if g is not None:
            g.conn.close()
        rep = sitl.stop()
    msgs = rep.get("stack", {}).get("messages", [])
    assert res["took_off"], msgs
    for st in res["steps"]:
        assert st["reached_s"] is not None, (res, msgs)
    assert res["reposition_s"] is not None and res["reposition_mode"] == "LOITER", (res, msgs)
    assert res["offboard_again"], (res, msgs)
    fs = [t for t in res["after_stop"] if "Failsafe" in t]
    assert len(fs) == 1 and "offboard setpoints lost" in fs[0] and "holding position" in fs[0], res
    assert res["after_stop"][res["after_stop"].index(fs[0]) + 1:] == ["Mode HOLD"], res
    # COM_OF_LOSS_T = 1 s after the last setpoint (vehicle clock read from ATTITUDE at 20 Hz: +-0.05 s,
    # and the next stack cycle)
    assert 0.9 <= res["loss_after_s"] <= 1.3, res
    assert res["mode_end"] == "LOITER" and res["hold_drift_m"] < 0.25, res
    assert not [m for m in msgs if "Failsafe" in m], msgs  # the commander itself raised none
    assert rep["plant"]["envelope_exceeded"] == 0, rep["plant"]
    log = sitl.ulog()
    assert log is not None
    lm = _messages(log)
    t_of = _after(lm, "Mode OFFBOARD")
    t_rp = _after(lm, "Mode HOLD", t_of)
    t_of2 = _after(lm, "Mode OFFBOARD", t_rp)
    t_loss = _after(lm, "Mode HOLD", t_of2)
    flows = {"offboard steps": (t_of, t_rp), "DO_REPOSITION": (t_rp, t_of2),
             "offboard loss -> hold": (t_loss, lm[-1][0] if lm[-1][0] > t_loss else t_loss + 5.0)}
    reach = {"offboard steps": ", ".join(f"{st['reached_s']:.1f}" for st in res["steps"]),
             "DO_REPOSITION": f"{res['reposition_s']:.1f}",
             "offboard loss -> hold": f"{res['loss_after_s']:.2f} (failsafe after the last setpoint)"}
    line = []
    from pyulog import ULog

    t_end = ULog(str(log)).last_timestamp / 1e6
    for name, (a, b) in flows.items():
        m = _ulog_metrics(log, a, t_end if name.startswith("offboard loss") else b)
        assert m["att_err_max_deg"] < 8.0, (name, m)
        assert m["saturated_fraction"] < 0.02, (name, m)
        assert m["envelope_use_max"] <= 1.0, (name, m)
        line.append(f"{name}: reached in {reach[name]} s, peak attitude error {m['att_err_max_deg']:.2f} deg "
                    f"(estimate {m['att_err_est_max_deg']:.2f}), saturated "
                    f"{100 * m['saturated_fraction']:.2f} %, XL430 use {m['envelope_use_max']:.2f}")
    print(f"\n[seed {seed}] (stack clock; plant envelope_exceeded {rep['plant']['envelope_exceeded']}, "
          f"real-time factor {rep.get('real_time_factor', math.nan):.2f}; hold drift "
          f"{res['hold_drift_m']:.3f} m)\n  " + "\n  ".join(line))
