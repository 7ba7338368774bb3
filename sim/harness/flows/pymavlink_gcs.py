"""A ground station written with pymavlink alone, on the SITL's GCS link: SET_POSITION_TARGET_LOCAL_NED
steps at 20 Hz, DO_REPOSITION and an offboard loss, timed on the vehicle's clock (ATTITUDE
time_boot_ms): "held 1 s" is 1 s of flight at any ``--speed``."""

from __future__ import annotations

import math
import threading
import time

from pymavlink import mavutil


class PymavlinkGcs:
    """A ground station on the SITL's GCS link written with pymavlink alone, timed on the vehicle's
    clock (ATTITUDE time_boot_ms): the setpoint stream is 20 Hz and "held 1 s" is 1 s of flight at any
    --speed. It sends its own HEARTBEAT (MAV_TYPE_GCS) twice a wall second, so the link never drops."""

    def __init__(self, port: int) -> None:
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


def fly(g: PymavlinkGcs) -> dict:
    """Takeoff, the steps, DO_REPOSITION, offboard again and the stream stopped (heartbeat on)."""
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
    # offboard-loss failsafe (COM_OBL_ACT 1: hold, its PX4 code), and nothing after it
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


def watch_until(port: int, text: str, then_s: float, timeout: float) -> tuple[bool, list[str]]:
    """A passive listener where the SITL's GCS link sends (it sends nothing itself, so it is no ground
    station to the vehicle): waits for a STATUSTEXT containing ``text``, then ``then_s`` seconds of the
    vehicle's own clock (ATTITUDE time_boot_ms). Returns (seen, texts)."""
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


class Watcher:
    """A second ground station beside the one under test (as QGC open next to a script): on the API
    link, sending a GCS HEARTBEAT each wall second, reading altitude, arming state and the vehicle's
    clock (ATTITUDE time_boot_ms)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254,
                                               source_component=190)
        self.vt, self.rel_alt, self.armed = -1.0, math.nan, False
        # the heartbeat from a thread of its own, as a ground station keeps it while the script under
        # test runs its commands (one process each): pumping it only between them left the GCS link
        # silent for COM_DL_LOSS_T while a command's process started under load
        self._stop = threading.Event()
        self._hb = threading.Thread(target=self._heartbeat, name="watcher-heartbeat", daemon=True)
        self._hb.start()

    def _heartbeat(self) -> None:
        M = mavutil.mavlink
        while not self._stop.is_set():
            # udpin: sent to every address heard from (none yet: nothing sent)
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._stop.wait(1.0)

    def close(self) -> None:
        self._stop.set()
        self._hb.join(2.0)
        self.conn.close()

    def pump(self) -> None:
        m = self.conn.recv_match(blocking=True, timeout=0.05)
        while m is not None:
            t = m.get_type()
            if t == "ATTITUDE":
                self.vt = m.time_boot_ms / 1e3
            elif t == "GLOBAL_POSITION_INT":
                self.rel_alt = m.relative_alt / 1e3
            elif t == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            m = self.conn.recv_match(blocking=False)

    def until(self, pred, seconds: float, wall: float = 300.0) -> bool:
        """Pump until pred() or ``seconds`` of vehicle time (or ``wall`` wall seconds)."""
        # after a pause the socket's buffer holds old telemetry (and dropped the newest once full):
        # drain it, then read the vehicle's clock from what arrives next
        self.pump()
        time.sleep(0.1)
        self.pump()
        t_end, w_end = self.vt + seconds, time.monotonic() + wall
        while time.monotonic() < w_end and (self.vt < 0.0 or self.vt < t_end):
            if pred():
                return True
            self.pump()
        return False
