"""The MAVLink bridge: MAVLink 2 over UDP to ground stations and offboard APIs, PX4-compatible.

Endpoints as PX4 SITL: the vehicle sends to udp 127.0.0.1:14550 (ground stations) and :14540
(offboard API, where MAVSDK listens) and listens on its own ports (18570 and 14580 by default; pass 0
to get free ports, see :attr:`Bridge.ports`); it answers each peer at the address the peer writes from
(every peer that wrote to a link also gets that link's telemetry). Frames at the boundary: local NED
and body FRD (flightstack.frames converts to the stack's ENU / RFU).

Services: HEARTBEAT (1 Hz, MAV_AUTOPILOT_PX4, MAV_TYPE_TRICOPTER, PX4 custom_mode), AUTOPILOT_VERSION,
telemetry streams with default rates, SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE,
the command protocol (COMMAND_LONG and COMMAND_INT, COMMAND_ACK), the parameter protocol, the mission
protocol (upload with 250 ms item re-requests up to 5 retries, download, clear, set current) and
offboard pairing (SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET -> one full-pose setpoint),
offboard loss (COM_OF_LOSS_T) and GCS link loss (COM_DL_LOSS_T, NAV_DLL_ACT) failsafes.

Threads (see also flightstack.mavlink.vehicle):

- the receive thread (started by :meth:`Bridge.start`) reads both sockets (select, 10 ms timeout),
  decodes, drops and counts malformed frames, filters target ids, and serves what needs no vehicle
  call: parameter reads, the mission protocol (validation into a staging copy, swap on acceptance),
  message-interval requests, and it stores offboard setpoints. Its timers run on ``vehicle.now()``.
- :meth:`Bridge.poll` is called by the stack on its own thread (50-100 Hz): it takes the telemetry
  snapshot, executes the queued vehicle actions (commands, PARAM_SET, MISSION_SET_CURRENT) on the
  VehicleApi and answers them, forwards the paired offboard setpoint, runs the offboard and link-loss
  timers and sends the telemetry that is due. So every VehicleApi call except ``now()`` happens on the
  stack's thread; shared bridge state is guarded by one lock, each socket's sends by another.

Telemetry: ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY (pose in local NED, velocity in
body FRD, as PX4), GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION,
GPS_GLOBAL_ORIGIN, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED, MISSION_CURRENT, MISSION_ITEM_REACHED,
STATUSTEXT (chunked above 50 characters) and ACTUATOR_OUTPUT_STATUS with actuator[0:9] the nine TA torques
^i u_ij [N m] (TA-major: u_11, u_12, u_13, u_21, ...), actuator[9:15] the gimbal angles [rad] (TA-major,
2 per TA) and actuator[15:18] the rotor spins [rad/s].

Parameters: INT32 values travel bytewise in PARAM_VALUE's float (PX4's
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); a PARAM_SET typed REAL32 for an INT32 parameter is
read as a plain number.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink import px4
from flightstack.mavlink.vehicle import OffboardSetpoint, Severity, Telemetry, VehicleApi
from flightstack.mission.items import (
    GLOBAL_FRAMES,
    MissionItem,
    MissionResult,
    MissionType,
    xy_from_int,
    xy_to_int,
)
from flightstack.mission.plan import MissionError, StartPose, check_item
from flightstack.msg.messages import Failsafe, NavState

__all__ = ["Bridge", "BridgeConfig", "DEFAULT_RATES_GCS", "DEFAULT_RATES_API", "MAV"]

MAV = mavlink2
FORCE_MAGIC = 21196.0
MIS_ITEM_TIMEOUT = 0.25  # [s] re-request a mission item after this long (MAVLink mission protocol)
MIS_RETRIES = 5
MIS_TIMEOUT = 1.5  # [s] default timeout of a transfer waiting for the other side

_ID = {
    name: getattr(MAV, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "ODOMETRY",
        "GLOBAL_POSITION_INT",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "ATTITUDE_TARGET",
        "POSITION_TARGET_LOCAL_NED",
        "MISSION_CURRENT",
        "ACTUATOR_OUTPUT_STATUS",
        "VFR_HUD",
        "AUTOPILOT_VERSION",
    )
}

#: default stream rates [Hz] of the ground-station link (PX4 "normal" mode flavour)
DEFAULT_RATES_GCS = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "ODOMETRY": 0.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 0.2,
    "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 5.0,
    "MISSION_CURRENT": 1.0,
    "ACTUATOR_OUTPUT_STATUS": 5.0,
    "VFR_HUD": 4.0,
}
#: default stream rates [Hz] of the offboard-API link (PX4 "onboard" flavour: faster state)
DEFAULT_RATES_API = {
    **DEFAULT_RATES_GCS,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ATTITUDE_TARGET": 30.0,
    "POSITION_TARGET_LOCAL_NED": 30.0,
}

#: how many MISSION_CURRENTs repeat the last MISSION_ITEM_REACHED (PX4's MavlinkMissionManager::send)
REACHED_REPEATS = 10

_CAPS = 0
for _c in (
    "MISSION_FLOAT",
    "PARAM_FLOAT",
    "MISSION_INT",
    "COMMAND_INT",
    "PARAM_ENCODE_BYTEWISE",
    "SET_ATTITUDE_TARGET",
    "SET_POSITION_TARGET_LOCAL_NED",
    "MAVLINK2",
):
    _CAPS |= getattr(MAV, f"MAV_PROTOCOL_CAPABILITY_{_c}")

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET
_PT_X, _PT_Y, _PT_Z, _PT_VX, _PT_VY, _PT_VZ, _PT_AX, _PT_AY, _PT_AZ = (1 << i for i in range(9))
_PT_FORCE, _PT_YAW, _PT_YAW_RATE = 512, 1024, 2048
_AT_ROLL_RATE, _AT_PITCH_RATE, _AT_YAW_RATE, _AT_THROTTLE, _AT_ATTITUDE = 1, 2, 4, 64, 128

_MAV_TYPE_GCS = MAV.MAV_TYPE_GCS
_INT_TYPES = {
    MAV.MAV_PARAM_TYPE_INT8,
    MAV.MAV_PARAM_TYPE_INT16,
    MAV.MAV_PARAM_TYPE_INT32,
    MAV.MAV_PARAM_TYPE_UINT8,
    MAV.MAV_PARAM_TYPE_UINT16,
    MAV.MAV_PARAM_TYPE_UINT32,
}


@dataclass
class BridgeConfig:
    """Endpoints and identity of the bridge.

    system_id / component_id: the vehicle's MAVLink ids. host: where the default remotes are
    (127.0.0.1). gcs_port / api_port: remote ports the vehicle sends to (14550 / 14540; None disables a
    link). gcs_listen / api_listen: local ports it binds (18570 / 14580; 0 = a free port). bind: local
    address. rates_gcs / rates_api: stream rates [Hz] by message name.
    """

    system_id: int = 1
    component_id: int = 1
    host: str = "127.0.0.1"
    gcs_port: int | None = 14550
    api_port: int | None = 14540
    gcs_listen: int = 18570
    api_listen: int = 14580
    bind: str = "0.0.0.0"
    rates_gcs: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_GCS))
    rates_api: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_API))
    peer_timeout: float = 30.0  # [s] a peer silent this long stops getting telemetry (not the default one)


class _Link:
    """One UDP endpoint: socket, default remote, peers that wrote to it, parsers, stream table."""

    def __init__(
        self,
        name: str,
        bind: str,
        listen: int,
        default: tuple[str, int] | None,
        rates: dict[str, float],
        sysid: int,
        compid: int,
    ) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((bind, listen))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.default = default
        self.peers: dict[tuple[str, int], float] = {}
        self.parsers: dict[tuple[str, int], MAV.MAVLink] = {}
        self.mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.send_lock = threading.Lock()
        self.default_rates = {_ID[k]: float(v) for k, v in rates.items()}
        self.interval: dict[int, float] = {
            k: (1.0 / v if v > 0 else 0.0) for k, v in self.default_rates.items()
        }
        self.next_due: dict[int, float] = {}
        self.heartbeat_wall: float | None = None  # wall time of the last HEARTBEAT (see _streams)
        # PX4's mission manager (one per link) repeats the last MISSION_ITEM_REACHED with each of the
        # next REACHED_REPEATS MISSION_CURRENTs, so a ground station that missed it, or reset its
        # progress on a heartbeat timeout (MAVSDK), still learns it
        self.reached_seq = -1
        self.reached_repeats = REACHED_REPEATS
        self.tx = 0
        self.rx = 0

    def targets(self, now_wall: float, timeout: float) -> list[tuple[str, int]]:
        out = [a for a, t in self.peers.items() if now_wall - t <= timeout]
        if self.default is not None and self.default not in out:
            out.append(self.default)
        return out


@dataclass
class _Upload:
    link: _Link
    addr: tuple[str, int]
    sysid: int
    compid: int
    count: int
    items: list
    next: int = 0
    last: float = 0.0
    retries: int = 0


@dataclass
class _Action:
    kind: str
    link: _Link
    addr: tuple[str, int]
    msg: object


def _f(v: float) -> bool:
    return isinstance(v, float | int) and math.isfinite(v)


def _text_severity(text: str) -> int:
    low = text.lower()
    if low.startswith("failsafe") or "emergency" in low:
        return Severity.CRITICAL
    if any(w in low for w in ("denied", "refused", "rejected", "infeasible", "lost", "error", "timed out")):
        return Severity.WARNING
    return Severity.INFO


class Bridge:
    """MAVLink bridge bound to a :class:`~flightstack.mavlink.vehicle.VehicleApi` (see module doc)."""

    def __init__(self, vehicle: VehicleApi, config: BridgeConfig | None = None) -> None:
        self.vehicle = vehicle
        self.cfg = BridgeConfig() if config is None else config
        c = self.cfg
        self.links: list[_Link] = []
        if c.gcs_port is not None:
            self.links.append(
                _Link(
                    "gcs",
                    c.bind,
                    c.gcs_listen,
                    (c.host, c.gcs_port),
                    c.rates_gcs,
                    c.system_id,
                    c.component_id,
                )
            )
        if c.api_port is not None:
            self.links.append(
                _Link(
                    "api",
                    c.bind,
                    c.api_listen,
                    (c.host, c.api_port),
                    c.rates_api,
                    c.system_id,
                    c.component_id,
                )
            )
        self._lock = threading.RLock()
        self._actions: queue.SimpleQueue[_Action] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tel: Telemetry | None = None
        self._prev_nav: NavState | None = None
        self._mission_generation = vehicle.mission_store.generation
        self._upload: _Upload | None = None
        self._last_upload_ack: tuple[tuple[str, int], int, int, float] | None = None  # addr, count, result, t
        self._downloads: dict[tuple[str, int], tuple[tuple[MissionItem, ...], float]] = {}
        # offboard halves
        self._pos_half: dict | None = None
        self._att_half: dict | None = None
        self._of_last: float | None = None
        self._of_new = False
        self._of_lost_announced = False
        self._bad_setpoint_t: float | None = None
        # GCS link
        self._gcs_hb: float | None = None
        self._gcs_lost = False
        self._text_id = 0
        self.counters = {
            "rx": 0,
            "tx": 0,
            "parse_errors": 0,
            "wrong_target": 0,
            "bad_setpoints": 0,
            "commands": 0,
            "mission_rerequests": 0,
        }
        self.on_message: Callable[[object], None] | None = None  # test/diagnostic hook (receive thread)

    # ------------------------------------------------------------------------------- lifecycle
    @property
    def ports(self) -> dict[str, int]:
        """Bound local ports by link name ("gcs", "api")."""
        return {lk.name: lk.port for lk in self.links}

    def start(self) -> Bridge:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for lk in self.links:
            lk.sock.close()

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counters)

    # ---------------------------------------------------------------------------------- sending
    def _send(self, link: _Link, msg: object, addr: tuple[str, int] | None = None) -> None:
        """Send to one peer, or to every peer of the link (telemetry)."""
        with link.send_lock:
            buf = msg.pack(link.mav)
            link.mav.seq = (link.mav.seq + 1) % 256
        if addr is None:
            targets = link.targets(time.monotonic(), self.cfg.peer_timeout)
        else:
            targets = [addr]
        for a in targets:
            try:
                link.sock.sendto(buf, a)
                link.tx += 1
            except OSError:
                pass
        with self._lock:
            self.counters["tx"] += len(targets)

    def _send_all(self, build: Callable[[_Link], object]) -> None:
        for lk in self.links:
            self._send(lk, build(lk))

    def statustext(
        self,
        text: str,
        severity: int | None = None,
        link: _Link | None = None,
        addr: tuple[str, int] | None = None,
    ) -> None:
        """STATUSTEXT to every link (or one peer); texts over 50 characters are chunked (MAVLink 2)."""
        sev = _text_severity(text) if severity is None else int(severity)
        data = text.encode("utf-8", "replace")
        if len(data) <= 50:
            chunks, tid = [data], 0
        else:
            with self._lock:
                self._text_id = self._text_id % 65535 + 1
                tid = self._text_id
            chunks = [data[i : i + 50] for i in range(0, len(data), 50)]
            if len(chunks[-1]) == 50:
                chunks.append(b"")
        for seq, ch in enumerate(chunks):

            def build(lk: _Link, ch: bytes = ch, seq: int = seq) -> object:
                return lk.mav.statustext_encode(sev, ch, id=tid, chunk_seq=seq)

            if link is not None:
                self._send(link, build(link), addr)
            else:
                self._send_all(build)

    # ------------------------------------------------------------------------------ receive thread
    def _run(self) -> None:
        socks = {lk.sock: lk for lk in self.links}
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(list(socks), [], [], 0.01)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            for s in ready:
                lk = socks[s]
                for _ in range(64):
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    self._datagram(lk, data, addr)
            try:
                self._mission_tick(self.vehicle.now())
            except Exception as exc:  # never let the receive thread die
                self._log_exc("mission timer", exc)

    def _log_exc(self, where: str, exc: BaseException) -> None:
        with self._lock:
            self.counters[f"exceptions_{where}"] = self.counters.get(f"exceptions_{where}", 0) + 1

    def _datagram(self, link: _Link, data: bytes, addr: tuple[str, int]) -> None:
        with self._lock:
            link.peers[addr] = time.monotonic()  # wall time only to expire silent peers, not a protocol timer
            parser = link.parsers.get(addr)
            if parser is None:
                parser = MAV.MAVLink(None)
                parser.robust_parsing = True
                link.parsers[addr] = parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            with self._lock:
                self.counters["parse_errors"] += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                with self._lock:
                    self.counters["parse_errors"] += 1
                continue
            with self._lock:
                self.counters["rx"] += 1
            link.rx += 1
            try:
                self._handle(link, addr, m)
            except Exception as exc:
                self._log_exc(m.get_type(), exc)
            if self.on_message is not None:
                self.on_message(m)

    def _for_us(self, m: object) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok = ts in (0, self.cfg.system_id) and tc in (0, self.cfg.component_id)
        if not ok:
            with self._lock:
                self.counters["wrong_target"] += 1
        return ok

    def _handle(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        t = m.get_type()
        if m.get_srcSystem() == self.cfg.system_id and m.get_srcComponent() == self.cfg.component_id:
            return  # our own echo
        if t == "HEARTBEAT":
            if m.type == _MAV_TYPE_GCS:
                now = self.vehicle.now()
                with self._lock:
                    self._gcs_hb = now
            return
        if hasattr(m, "target_system") and not self._for_us(m):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            with self._lock:
                self.counters["commands"] += 1
            if not self._command_now(link, addr, m):
                self._actions.put(_Action("command", link, addr, m))
        elif t == "SET_MODE":
            self._actions.put(_Action("set_mode", link, addr, m))
        elif t == "PARAM_REQUEST_LIST":
            self._param_list(link, addr)
        elif t == "PARAM_REQUEST_READ":
            self._param_read(link, addr, m)
        elif t == "PARAM_SET":
            self._actions.put(_Action("param_set", link, addr, m))
        elif t == "MISSION_COUNT":
            self._mission_count(link, addr, m)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._mission_item(link, addr, m)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._mission_request(link, addr, m)
        elif t == "MISSION_REQUEST_LIST":
            self._mission_request_list(link, addr, m)
        elif t == "MISSION_ACK":
            self._mission_ack_in(link, addr, m)
        elif t == "MISSION_CLEAR_ALL":
            self._mission_clear(link, addr, m)
        elif t == "MISSION_SET_CURRENT":
            self._actions.put(_Action("mission_set_current", link, addr, m))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(m)
        elif t == "SET_ATTITUDE_TARGET":
            self._attitude_target(m)

    # ------------------------------------------------------------------------------------ params
    def _param_value_msg(self, link: _Link, name: str, value: float, index: int) -> object:
        store = self.vehicle.params
        d = store.definition(name)
        if d.ptype == "INT32":
            ptype = MAV.MAV_PARAM_TYPE_INT32
            fval = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            ptype = MAV.MAV_PARAM_TYPE_REAL32
            fval = float(value)
        return link.mav.param_value_encode(name.encode(), fval, ptype, len(store), index)

    def _param_list(self, link: _Link, addr: tuple[str, int]) -> None:
        store = self.vehicle.params
        for i, (name, value) in enumerate(store.items()):
            self._send(link, self._param_value_msg(link, name, value, i), addr)

    @staticmethod
    def _param_id(m: object) -> str:
        pid = m.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("utf-8", "replace")
        return pid.split("\x00", 1)[0]

    def _param_read(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        store = self.vehicle.params
        try:
            if m.param_index >= 0:
                name, value = store.by_index(m.param_index)
            else:
                name = self._param_id(m)
                value = store.get(name)
        except (KeyError, IndexError):
            what = m.param_index if m.param_index >= 0 else repr(self._param_id(m))
            self.statustext(f"Parameter {what} unknown", Severity.WARNING, link, addr)
            return
        self._send(link, self._param_value_msg(link, name, value, store.index(name)), addr)

    def _param_set(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        store = self.vehicle.params
        name = self._param_id(m)
        if name not in store:
            self.statustext(f"Param set refused: {name!r} unknown", Severity.WARNING, link, addr)
            return
        raw = float(m.param_value)
        if m.param_type in _INT_TYPES:
            value: float = struct.unpack("<i", struct.pack("<f", raw))[0]
        else:
            value = raw
        ok, reason = store.set(name, value)
        if not ok:
            self.statustext(f"Param set refused: {reason}", Severity.WARNING, link, addr)
        # echo the value now in force (the old one when refused) to the setter, and to all on change
        msg = self._param_value_msg(link, name, store.get(name), store.index(name))
        if ok:
            for lk in self.links:
                self._send(lk, self._param_value_msg(lk, name, store.get(name), store.index(name)))
        else:
            self._send(link, msg, addr)

    # ----------------------------------------------------------------------------------- mission
    def _mission_ack(
        self, link: _Link, addr: tuple[str, int], sysid: int, compid: int, result: int, mtype: int = 0
    ) -> None:
        self._send(link, link.mav.mission_ack_encode(sysid, compid, int(result), mtype), addr)

    def _request_item(self, up: _Upload) -> None:
        # MISSION_REQUEST_INT as the spec recommends; from the 3rd retry alternate with the float form
        if up.retries >= 3 and up.retries % 2 == 1:
            msg = up.link.mav.mission_request_encode(up.sysid, up.compid, up.next, MissionType.MISSION)
        else:
            msg = up.link.mav.mission_request_int_encode(up.sysid, up.compid, up.next, MissionType.MISSION)
        self._send(up.link, msg, up.addr)

    def _mission_count(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        now = self.vehicle.now()
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype != MissionType.MISSION:
            self._mission_ack(link, addr, *src, MissionResult.UNSUPPORTED, mtype)
            self.statustext(
                f"Mission type {mtype} not supported (only missions)", Severity.WARNING, link, addr
            )
            return
        with self._lock:
            up = self._upload
            if up is not None and up.addr != addr and now - up.last < MIS_TIMEOUT:
                busy = True
            else:
                busy = False
                if up is not None and up.addr == addr and up.count == m.count and up.next == 0:
                    self._upload.last = now  # a repeated MISSION_COUNT: just ask again
                    self._request_item(up)
                    return
                self._upload = None
        if busy:
            self._mission_ack(link, addr, *src, MissionResult.DENIED)
            self.statustext(
                "Mission upload denied: another transfer in progress", Severity.WARNING, link, addr
            )
            return
        store = self.vehicle.mission_store
        if m.count == 0:
            store.clear()
            self._mission_ack(link, addr, *src, MissionResult.ACCEPTED)
            return
        if m.count > store.max_items:
            self._mission_ack(link, addr, *src, MissionResult.NO_SPACE)
            self.statustext(
                f"Mission rejected: {m.count} items > {store.max_items}", Severity.WARNING, link, addr
            )
            return
        up = _Upload(link, addr, src[0], src[1], int(m.count), [None] * int(m.count), 0, now, 0)
        with self._lock:
            self._upload = up
            self._downloads.pop(addr, None)
        self._request_item(up)

    @staticmethod
    def _item_from_msg(m: object) -> MissionItem:
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = xy_from_int(m.frame, m.x), xy_from_int(m.frame, m.y)
        else:
            x, y = float(m.x), float(m.y)
        return MissionItem(
            seq=int(m.seq),
            frame=int(m.frame),
            command=int(m.command),
            param1=float(m.param1),
            param2=float(m.param2),
            param3=float(m.param3),
            param4=float(m.param4),
            x=x,
            y=y,
            z=float(m.z),
            autocontinue=int(m.autocontinue),
            current=int(m.current),
            mission_type=int(getattr(m, "mission_type", 0)),
        )

    def _mission_item(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        now = self.vehicle.now()
        with self._lock:
            up = self._upload
            if up is None or up.addr != addr:
                last = self._last_upload_ack
                if last is not None and last[0] == addr and m.seq == last[1] - 1 and now - last[3] < 3.0:
                    resend = last[2]
                else:
                    resend = None
                up = None
        if up is None:
            if resend is not None:  # our ACK was lost and the GCS repeats the last item
                self._mission_ack(link, addr, m.get_srcSystem(), m.get_srcComponent(), resend)
            return
        if getattr(m, "mission_type", 0) != MissionType.MISSION:
            return
        if m.seq != up.next:
            if m.seq >= up.count or m.seq < up.next - 1:
                return  # stale
            # the previous item again (our request was lost and the GCS repeated itself), or one out of
            # sequence: ask again for the expected item at once
            up.last = now
            self._request_item(up)
            return
        item = self._item_from_msg(m)
        try:
            check_item(item)
        except MissionError as exc:
            self._finish_upload(up, exc.result, f"Mission rejected: {exc.text}")
            return
        up.items[up.next] = item
        up.next += 1
        up.retries = 0
        up.last = now
        if up.next < up.count:
            self._request_item(up)
            return
        # complete: validate into the staging copy and swap only if accepted
        store = self.vehicle.mission_store
        tel = self._tel
        fallback = StartPose(np.array(tel.x), np.array(tel.R0)) if tel is not None else None
        # MIS_TKO_LAND_REQ 5 asks a landing item of a mission uploaded in the air
        landed = tel is None or tel.landed is not False
        chk = store.replace(up.items, fallback_start=fallback, landed=landed)
        if chk.ok:
            self._finish_upload(up, MissionResult.ACCEPTED, "")
        else:
            self._finish_upload(up, chk.result, f"Mission rejected: {chk.text}")

    def _finish_upload(self, up: _Upload, result: int, text: str) -> None:
        with self._lock:
            if self._upload is up:
                self._upload = None
            self._last_upload_ack = (up.addr, up.count, int(result), self.vehicle.now())
        self._mission_ack(up.link, up.addr, up.sysid, up.compid, result)
        if text:
            self.statustext(text, Severity.WARNING, up.link, up.addr)
        elif result == MissionResult.ACCEPTED:
            self.statustext(f"Mission accepted: {up.count} items", Severity.INFO, up.link, up.addr)

    def _mission_tick(self, now: float) -> None:
        with self._lock:
            up = self._upload
            for a, (_, t0) in list(self._downloads.items()):
                if now - t0 > MIS_TIMEOUT:
                    del self._downloads[a]
        if up is None or now - up.last < MIS_ITEM_TIMEOUT:
            return
        if up.retries >= MIS_RETRIES:
            self._finish_upload(
                up,
                MissionResult.OPERATION_CANCELLED,
                f"Mission upload timed out waiting for item {up.next}; kept the old mission",
            )
            return
        up.retries += 1
        up.last = now
        with self._lock:
            self.counters["mission_rerequests"] += 1
        self._request_item(up)

    def _mission_request_list(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype == MissionType.MISSION:
            items = self.vehicle.mission_store.items
            with self._lock:
                self._downloads[addr] = (items, self.vehicle.now())
            count = len(items)
        else:
            count = 0  # no fence or rally points: an empty plan of that type
        self._send(link, link.mav.mission_count_encode(*src, count, mtype), addr)

    def _mission_request(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        with self._lock:
            dl = self._downloads.get(addr)
            if dl is not None:
                self._downloads[addr] = (dl[0], self.vehicle.now())
        items = dl[0] if dl is not None else self.vehicle.mission_store.items
        if mtype != MissionType.MISSION or not 0 <= m.seq < len(items):
            self._mission_ack(link, addr, *src, MissionResult.INVALID_SEQUENCE, mtype)
            return
        it = items[m.seq]
        current = 1 if it.seq == self.vehicle.mission_store.current else 0
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = link.mav.mission_item_int_encode(
                *src,
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                xy_to_int(it.frame, it.x),
                xy_to_int(it.frame, it.y),
                it.z,
                MissionType.MISSION,
            )
        else:
            msg = link.mav.mission_item_encode(
                *src,
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                MissionType.MISSION,
            )
        self._send(link, msg, addr)

    def _mission_ack_in(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        with self._lock:
            self._downloads.pop(addr, None)
            up = self._upload
            if up is not None and up.addr == addr:
                self._upload = None  # the GCS cancelled its upload: the stored mission stays
                cancelled = True
            else:
                cancelled = False
        if cancelled:
            self.statustext(
                "Mission upload cancelled by the ground station; kept the old mission",
                Severity.WARNING,
                link,
                addr,
            )

    def _mission_clear(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        mtype = getattr(m, "mission_type", 0)
        if mtype in (MissionType.MISSION, MissionType.ALL):
            self.vehicle.mission_store.clear()
        self._mission_ack(link, addr, m.get_srcSystem(), m.get_srcComponent(), MissionResult.ACCEPTED, mtype)

    # ----------------------------------------------------------------------------------- offboard
    def _bad_setpoint(self, why: str) -> None:
        now = self.vehicle.now()
        with self._lock:
            self.counters["bad_setpoints"] += 1
            announce = self._bad_setpoint_t is None or now - self._bad_setpoint_t > 5.0
            if announce:
                self._bad_setpoint_t = now
            n = self.counters["bad_setpoints"]
        if announce:
            self.statustext(f"Offboard setpoint ignored ({why}); {n} so far", Severity.WARNING)

    def _position_target(self, m: object) -> None:
        tm = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in (
            MAV.MAV_FRAME_LOCAL_NED,
            MAV.MAV_FRAME_LOCAL_OFFSET_NED,
            MAV.MAV_FRAME_BODY_NED,
            MAV.MAV_FRAME_BODY_OFFSET_NED,
        ):
            self._bad_setpoint(f"frame {frame} unsupported")
            return
        pos = np.array([m.x, m.y, m.z], dtype=float)
        vel = np.array([m.vx, m.vy, m.vz], dtype=float)
        acc = np.array([m.afx, m.afy, m.afz], dtype=float)
        pos_use = np.array([not tm & _PT_X, not tm & _PT_Y, not tm & _PT_Z])
        vel_use = np.array([not tm & _PT_VX, not tm & _PT_VY, not tm & _PT_VZ])
        acc_use = np.array([not tm & _PT_AX, not tm & _PT_AY, not tm & _PT_AZ]) & (not tm & _PT_FORCE)
        yaw_use = not tm & _PT_YAW
        rate_use = not tm & _PT_YAW_RATE
        vals = [*pos[pos_use], *vel[vel_use], *acc[acc_use]]
        if yaw_use:
            vals.append(float(m.yaw))
        if rate_use:
            vals.append(float(m.yaw_rate))
        if not vals:
            return  # everything ignored
        if not all(math.isfinite(v) for v in vals):
            self._bad_setpoint("NaN or inf in SET_POSITION_TARGET_LOCAL_NED")
            return
        pos = np.where(pos_use, pos, np.nan)
        vel = np.where(vel_use, vel, np.nan)
        acc = np.where(acc_use, acc, np.nan)
        tel = self._tel
        if frame != MAV.MAV_FRAME_LOCAL_NED and tel is not None:
            cur = frames.enu_to_ned(np.asarray(tel.x))
            if frame in (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED):
                yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0)))[0]
                c, s = math.cos(yaw), math.sin(yaw)
                Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                pos, vel, acc = Rz @ np.nan_to_num(pos), Rz @ vel, Rz @ acc
                pos = np.where(pos_use, pos, np.nan)
            pos = cur + pos
        half = {
            "x": frames.ned_to_enu(pos),
            "v": frames.ned_to_enu(vel),
            "a": frames.ned_to_enu(acc),
            "yaw": float(m.yaw) if yaw_use else math.nan,
            "yaw_rate": -float(m.yaw_rate) if rate_use else math.nan,
        }
        now = self.vehicle.now()
        with self._lock:
            self._pos_half = half  # each message replaces the position half (ignored = not commanded)
            self._of_last = now
            self._of_new = True

    def _attitude_target(self, m: object) -> None:
        tm = int(m.type_mask)
        att_use = not tm & _AT_ATTITUDE
        rates = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], dtype=float)
        rate_use = np.array([not tm & _AT_ROLL_RATE, not tm & _AT_PITCH_RATE, not tm & _AT_YAW_RATE])
        q = np.array(m.q, dtype=float)
        vals = list(rates[rate_use]) + (list(q) if att_use else [])
        if not vals:
            return
        if not all(math.isfinite(v) for v in vals):
            self._bad_setpoint("NaN or inf in SET_ATTITUDE_TARGET")
            return
        R_d = None
        if att_use:
            n = float(np.linalg.norm(q))
            if not 0.5 < n < 1.5:
                self._bad_setpoint(f"quaternion norm {n:.2f}")
                return
            R_d = frames.R0_from_quat_ned_frd(q / n)
        w = frames.frd_to_body_rfu(np.where(rate_use, rates, np.nan))
        now = self.vehicle.now()
        with self._lock:
            if R_d is None and self._att_half is not None:
                R_d = self._att_half["R_d"]
            self._att_half = {"R_d": R_d, "w_d": w}
            self._of_last = now
            self._of_new = True

    def _paired_setpoint(self, now: float) -> OffboardSetpoint:
        """Latest position half + latest attitude half (its attitude wins over the position yaw)."""
        nan3 = np.full(3, np.nan)
        ph, ah = self._pos_half, self._att_half
        x = ph["x"] if ph else nan3
        v = ph["v"] if ph else nan3
        a = ph["a"] if ph else nan3
        yaw_rate = ph["yaw_rate"] if ph else math.nan
        R_d = None
        w_d = nan3
        if ah is not None:
            R_d = ah["R_d"]
            w_d = ah["w_d"]
        if R_d is None and ph is not None and math.isfinite(ph["yaw"]):
            R_d = frames.R0_from_h_deg(np.array([math.degrees(ph["yaw"]), 0.0, 0.0]))
        source = "both" if (ph and ah) else ("position" if ph else "attitude")
        return OffboardSetpoint(
            t=now,
            x=x.copy(),
            v=v.copy(),
            a=a.copy(),
            R_d=None if R_d is None else R_d.copy(),
            w_d=np.array(w_d),
            yaw_rate=yaw_rate,
            source=source,
        )

    # ------------------------------------------------------------------------------------ commands
    _NOW_COMMANDS = {
        MAV.MAV_CMD_REQUEST_MESSAGE,
        MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
        MAV.MAV_CMD_GET_MESSAGE_INTERVAL,
        MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    }
    _VEHICLE_COMMANDS = {
        MAV.MAV_CMD_COMPONENT_ARM_DISARM,
        MAV.MAV_CMD_NAV_TAKEOFF,
        MAV.MAV_CMD_NAV_LAND,
        MAV.MAV_CMD_DO_SET_MODE,
        MAV.MAV_CMD_MISSION_START,
        MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        MAV.MAV_CMD_DO_SET_HOME,
        MAV.MAV_CMD_DO_SET_MISSION_CURRENT,
        MAV.MAV_CMD_NAV_LOITER_UNLIM,
        MAV.MAV_CMD_DO_REPOSITION,
    }

    def _ack(self, link: _Link, addr: tuple[str, int], m: object, result: int, text: str = "") -> None:
        self._send(
            link,
            link.mav.command_ack_encode(
                m.command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent()
            ),
            addr,
        )
        if text:
            self.statustext(text, None, link, addr)

    @staticmethod
    def _params7(m: object) -> tuple[list[float], int]:
        """[p1..p7] with p5, p6 as physical numbers (COMMAND_INT: x, y scaled by the frame), and frame."""
        p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
        if m.get_type() == "COMMAND_INT":
            fr = int(m.frame)
            if fr in GLOBAL_FRAMES:
                p += [m.x / 1e7, m.y / 1e7, float(m.z)]
            else:
                p += [m.x / 1e4, m.y / 1e4, float(m.z)]
            return p, fr
        return p + [float(m.param5), float(m.param6), float(m.param7)], MAV.MAV_FRAME_GLOBAL

    def _command_now(self, link: _Link, addr: tuple[str, int], m: object) -> bool:
        """Commands answered on the receive thread; False for those queued for poll()."""
        cmd = int(m.command)
        if cmd in self._VEHICLE_COMMANDS:
            return False
        if cmd not in self._NOW_COMMANDS:
            self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
            return True
        p, _ = self._params7(m)
        if cmd == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            self._send(link, self._autopilot_version(link), addr)
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            if not _f(p[0]):
                self._ack(
                    link, addr, m, MAV.MAV_RESULT_DENIED, "Request message denied: message id not a number"
                )
                return True
            msg = self._build(link, int(p[0]), self._tel, self.vehicle.now())
            if msg is None:
                self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
                return True
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            self._send(link, msg, addr)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (_f(p[0]) and _f(p[1])):
                self._ack(link, addr, m, MAV.MAV_RESULT_DENIED, "Message interval denied: NaN parameter")
                return True
            mid, us = int(p[0]), p[1]
            if mid not in link.default_rates:
                self._ack(link, addr, m, MAV.MAV_RESULT_UNSUPPORTED)
                return True
            if us < -1:
                self._ack(link, addr, m, MAV.MAV_RESULT_DENIED, f"Message interval denied: {us:g} us")
                return True
            with self._lock:
                if us == -1:
                    link.interval[mid] = 0.0
                elif us == 0:
                    r = link.default_rates[mid]
                    link.interval[mid] = 1.0 / r if r > 0 else 0.0
                else:
                    link.interval[mid] = us / 1e6
                link.next_due.pop(mid, None)
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if _f(p[0]) else -1
            self._ack(link, addr, m, MAV.MAV_RESULT_ACCEPTED)
            iv = link.interval.get(mid)
            us = 0 if iv is None else (-1 if iv == 0.0 else int(iv * 1e6))
            self._send(link, link.mav.message_interval_encode(mid, us), addr)
        return True

    def _exec_command(self, link: _Link, addr: tuple[str, int], m: object) -> None:
        cmd = int(m.command)
        p, frame = self._params7(m)
        V = self.vehicle
        tel = self._tel
        R = MAV
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return self._ack(
                    link,
                    addr,
                    m,
                    R.MAV_RESULT_DENIED,
                    f"Arming denied: param1 must be 1 (arm) or 0 (disarm), got {p[0]:g}",
                )
            force = p[1] == FORCE_MAGIC
            ok, why = V.arm(force) if p[0] == 1.0 else V.disarm(force)
        elif cmd == R.MAV_CMD_NAV_TAKEOFF:
            if math.isnan(p[6]):
                alt = float(V.params["MIS_TAKEOFF_ALT"])
            elif not math.isfinite(p[6]):
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Takeoff denied: altitude not finite")
            else:
                home_amsl = V.mission_store.geo.home_alt_amsl
                alt = p[6] - home_amsl
                if alt < 0.2:
                    return self._ack(
                        link,
                        addr,
                        m,
                        R.MAV_RESULT_DENIED,
                        f"Takeoff denied: param7 {p[6]:g} m AMSL is not above home "
                        f"({home_amsl:.1f} m AMSL); NaN uses MIS_TAKEOFF_ALT",
                    )
            gf = float(V.params["GF_MAX_VER_DIST"])
            if gf > 0 and alt > gf:
                return self._ack(
                    link,
                    addr,
                    m,
                    R.MAV_RESULT_DENIED,
                    f"Takeoff denied: {alt:.1f} m above home > GF_MAX_VER_DIST {gf:g} m",
                )
            ok, why = V.takeoff(alt)
        elif cmd == R.MAV_CMD_NAV_LAND:
            if (_f(p[4]) and p[4] != 0.0) or (_f(p[5]) and p[5] != 0.0):
                return self._ack(
                    link,
                    addr,
                    m,
                    R.MAV_RESULT_DENIED,
                    "Land denied: landing at a given position is not supported (use a mission)",
                )
            ok, why = V.land()
        elif cmd == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok, why = V.rtl()
        elif cmd == R.MAV_CMD_NAV_LOITER_UNLIM:
            ok, why = V.hold()
        elif cmd == R.MAV_CMD_DO_REPOSITION:
            ok, why = self._reposition(p, frame)
        elif cmd == R.MAV_CMD_MISSION_START:
            first = 0 if not _f(p[0]) else int(p[0])
            if first < 0:
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, f"Mission start denied: item {first}")
            ok, why = V.mission_start(first)
        elif cmd == R.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not _f(p[0]) or p[0] < 0:
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Set current denied: bad item number")
            ok, why = V.set_mission_current(int(p[0]))
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            if not (_f(p[0]) and _f(p[1]) and _f(p[2])):
                return self._ack(link, addr, m, R.MAV_RESULT_DENIED, "Mode change denied: NaN parameter")
            ok, why = self._set_mode(int(p[0]), int(p[1]), int(p[2]))
        elif cmd == R.MAV_CMD_DO_SET_HOME:
            ok, why = self._set_home(p, frame, tel)
        else:  # pragma: no cover - guarded by _VEHICLE_COMMANDS
            return self._ack(link, addr, m, R.MAV_RESULT_UNSUPPORTED)
        self._ack(link, addr, m, R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED, "" if ok else why)

    def _reposition(self, p: list[float], frame: int) -> tuple[bool, str]:
        """MAV_CMD_DO_REPOSITION as PX4: param1 ground speed (-1 the default), param4 yaw [deg] (NaN
        keeps the heading), lat, lon (NaN keeps the horizontal position), altitude in the frame (AMSL
        for MAV_FRAME_GLOBAL, as MAVSDK's goto_location sends it; NaN keeps the altitude). The vehicle
        switches to HOLD and flies there (PX4 changes mode whatever param2's flag says)."""
        geo = self.vehicle.mission_store.geo
        lat, lon, alt = p[4], p[5], p[6]
        if not all(math.isnan(v) or math.isfinite(v) for v in (p[0], p[3], lat, lon, alt)):
            return False, "Reposition denied: parameters must be finite or NaN"
        if int(frame) not in GLOBAL_FRAMES:
            return False, f"Reposition denied: frame {frame} is not a global frame"
        have_xy = _f(lat) and _f(lon) and not (lat == 0.0 and lon == 0.0)
        if have_xy and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return False, "Reposition denied: latitude or longitude out of range"
        home = geo.home_geodetic
        lat_q, lon_q = (lat, lon) if have_xy else (home[0], home[1])
        x = geo.item_to_enu(frame, lat_q, lon_q, alt if _f(alt) else 0.0)
        if not have_xy:
            x[0] = x[1] = math.nan
        if not _f(alt):
            x[2] = math.nan
        return self.vehicle.reposition(x, p[0] if _f(p[0]) else -1.0, p[3])

    def _set_home(self, p: list[float], frame: int, tel: Telemetry | None) -> tuple[bool, str]:
        geo = self.vehicle.mission_store.geo
        if p[0] == 1.0:
            if tel is None:
                return False, "Set home denied: no position yet"
            x = np.array(tel.x, dtype=float)
            x[2] = (
                geo.home_enu[2] if tel.landed is False else x[2] - self.vehicle.mission_store.model.ground_z
            )
            geo.set_home_enu(x)
            return True, ""
        lat, lon, alt = p[4], p[5], p[6]
        if not (_f(lat) and _f(lon) and _f(alt)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return False, "Set home denied: latitude, longitude and altitude must be finite and in range"
        geo.set_home_geodetic(lat, lon, alt)
        return True, ""

    def _set_mode(self, base: int, main: int, sub: int) -> tuple[bool, str]:
        V = self.vehicle
        if not base & px4.FLAG_CUSTOM:
            return False, f"Mode change denied: base mode {base} without the custom-mode flag"
        name = px4.mode_name(main, sub)
        if main == px4.MAIN["POSCTL"] or (main == px4.MAIN["AUTO"] and sub == px4.SUB["LOITER"]):
            return V.hold()
        if main == px4.MAIN["OFFBOARD"]:
            return self._enter_offboard()
        if main == px4.MAIN["AUTO"]:
            if sub == px4.SUB["MISSION"]:
                return V.mission_start(int(V.mission_store.current))
            if sub == px4.SUB["LAND"]:
                return V.land()
            if sub == px4.SUB["RTL"]:
                return V.rtl()
            if sub == px4.SUB["TAKEOFF"]:
                return V.takeoff(float(V.params["MIS_TAKEOFF_ALT"]))
        return False, f"Mode change denied: {name} not available on this vehicle"

    def _enter_offboard(self) -> tuple[bool, str]:
        now = self.vehicle.now()
        with self._lock:
            last = self._of_last
            sp = self._paired_setpoint(now) if last is not None else None
        loss_t = float(self.vehicle.params["COM_OF_LOSS_T"])
        if last is None or now - last > loss_t:
            return False, (
                "Offboard denied: no setpoint stream (send SET_POSITION_TARGET_LOCAL_NED or "
                "SET_ATTITUDE_TARGET first)"
            )
        self.vehicle.offboard_setpoint(sp)
        ok, why = self.vehicle.set_offboard(True)
        if ok:
            with self._lock:
                self._of_lost_announced = False
            self.vehicle.set_failsafe(Failsafe.OFFBOARD_LOST, False)
        return ok, why

    # ----------------------------------------------------------------------------------------- poll
    def poll(self, now: float | None = None) -> None:
        """Run on the stack's thread (see module doc): actions, timers, telemetry."""
        V = self.vehicle
        now = V.now() if now is None else float(now)
        tel = V.telemetry()
        with self._lock:
            self._tel = tel
        for entry in tel.text:
            if isinstance(entry, tuple):
                self.statustext(str(entry[1]), int(entry[0]))
            else:
                self.statustext(str(entry))
        gen = V.mission_store.generation
        if gen != self._mission_generation:  # a new mission: nothing of it reached yet
            self._mission_generation = gen
            for lk in self.links:
                lk.reached_seq, lk.reached_repeats = -1, REACHED_REPEATS
        for seq in tel.mission_reached:
            self._send_all(lambda lk, s=seq: lk.mav.mission_item_reached_encode(int(s)))
            for lk in self.links:
                lk.reached_seq, lk.reached_repeats = int(seq), 0
        while True:
            try:
                act = self._actions.get_nowait()
            except queue.Empty:
                break
            try:
                self._execute(act)
            except Exception as exc:
                self._log_exc(f"action_{act.kind}", exc)
        with self._lock:
            new_sp = self._of_new
            self._of_new = False
            sp = self._paired_setpoint(now) if new_sp else None
            of_last = self._of_last
        if sp is not None:
            V.offboard_setpoint(sp)
        self._offboard_timer(now, tel, of_last)
        self._link_timer(now, tel)
        if self._prev_nav is not None and tel.nav_state != self._prev_nav:
            self._send_all(lambda lk: self._heartbeat(lk, tel))  # announce a mode change at once
        self._prev_nav = tel.nav_state
        self._streams(now, tel)

    def _execute(self, act: _Action) -> None:
        if act.kind == "command":
            self._exec_command(act.link, act.addr, act.msg)
        elif act.kind == "param_set":
            self._param_set(act.link, act.addr, act.msg)
        elif act.kind == "set_mode":
            m = act.msg
            main, sub = px4.decode_custom_mode(m.custom_mode)
            ok, why = self._set_mode(int(m.base_mode), main, sub)
            self._send(
                act.link,
                act.link.mav.command_ack_encode(
                    MAV.MAV_CMD_DO_SET_MODE,
                    MAV.MAV_RESULT_ACCEPTED if ok else MAV.MAV_RESULT_DENIED,
                    0,
                    0,
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                ),
                act.addr,
            )
            if not ok:
                self.statustext(why, None, act.link, act.addr)
        elif act.kind == "mission_set_current":
            m = act.msg
            ok, why = self.vehicle.set_mission_current(int(m.seq))
            if not ok:
                self.statustext(f"Set current refused: {why}", Severity.WARNING, act.link, act.addr)
            seq = self.vehicle.mission_store.current
            self._send(
                act.link, act.link.mav.mission_current_encode(seq, self.vehicle.mission_store.count), act.addr
            )

    def _offboard_timer(self, now: float, tel: Telemetry, of_last: float | None) -> None:
        if tel.nav_state != NavState.OFFBOARD or self._of_lost_announced:
            return
        loss_t = float(self.vehicle.params["COM_OF_LOSS_T"])
        if of_last is not None and now - of_last <= loss_t:
            return
        with self._lock:
            self._of_lost_announced = True
        act = int(self.vehicle.params["COM_OBL_ACT"])
        self.vehicle.set_failsafe(Failsafe.OFFBOARD_LOST, True)
        if act == 1:
            ok, why = self.vehicle.land()
            what = "landing"
        elif act == 2:
            ok, why = self.vehicle.rtl()
            what = "returning"
        else:
            ok, why = self.vehicle.hold()
            what = "holding position"
        self.statustext(
            f"Failsafe: offboard setpoints lost for {loss_t:g} s, {what}" + ("" if ok else f" ({why})"),
            Severity.CRITICAL,
        )

    def _link_timer(self, now: float, tel: Telemetry) -> None:
        with self._lock:
            hb = self._gcs_hb
            lost = self._gcs_lost
        if hb is None:
            return  # no ground station ever seen: nothing to lose (as PX4)
        loss_t = float(self.vehicle.params["COM_DL_LOSS_T"])
        if not lost and now - hb > loss_t:
            with self._lock:
                self._gcs_lost = True
            self.vehicle.set_failsafe(Failsafe.GCS_LINK_LOST, True)
            act = int(self.vehicle.params["NAV_DLL_ACT"])
            text = f"Failsafe: GCS link lost for {loss_t:g} s"
            if tel.armed and not tel.landed and act:
                ok, why = {1: self.vehicle.hold, 2: self.vehicle.rtl, 3: self.vehicle.land}[act]()
                text += {1: ", holding position", 2: ", returning", 3: ", landing"}[act]
                if not ok:
                    text += f" ({why})"
            self.statustext(text, Severity.CRITICAL)
        elif lost and now - hb <= loss_t:
            with self._lock:
                self._gcs_lost = False
            self.vehicle.set_failsafe(Failsafe.GCS_LINK_LOST, False)
            self.statustext("GCS link regained", Severity.INFO)

    # ------------------------------------------------------------------------------------ streams
    def _streams(self, now: float, tel: Telemetry) -> None:
        wall = time.monotonic()
        hb = _ID["HEARTBEAT"]
        for lk in self.links:
            with self._lock:
                due = []
                for mid, iv in lk.interval.items():
                    if iv <= 0.0:
                        continue
                    nd = lk.next_due.get(mid)
                    if nd is None or now >= nd:
                        due.append(mid)
                        lk.next_due[mid] = now + iv if nd is None or now - nd > iv else nd + iv
                    elif mid == hb and lk.heartbeat_wall is not None and wall - lk.heartbeat_wall >= iv:
                        # the heartbeat is also due once per interval of wall time: ground stations
                        # time a link out on their wall clock (MAVSDK after 3 s, then resets its
                        # plugins' state, the mission progress included), and lockstep at --speed
                        # max on a loaded machine runs slower than 1/3 real time. It still comes from
                        # the stack's own loop (this poll), so a stalled stack still falls silent.
                        # Either clock's beat restarts both, so the rate stays 1 Hz at speed 1.
                        due.append(mid)
                        lk.next_due[mid] = now + iv
            for mid in due:
                msg = self._build(lk, mid, tel, now)
                if msg is not None:
                    self._send(lk, msg)
                if mid == hb:
                    lk.heartbeat_wall = wall
                elif mid == _ID["MISSION_CURRENT"] and lk.reached_seq >= 0 \
                        and lk.reached_repeats < REACHED_REPEATS:
                    lk.reached_repeats += 1
                    self._send(lk, lk.mav.mission_item_reached_encode(lk.reached_seq))

    def _heartbeat(self, lk: _Link, tel: Telemetry) -> object:
        base, cm = px4.heartbeat_mode(tel.nav_state, tel.landed, tel.armed)
        if tel.nav_state == NavState.EMERGENCY:
            status = MAV.MAV_STATE_EMERGENCY
        elif tel.failsafe:
            status = MAV.MAV_STATE_CRITICAL
        elif tel.armed:
            status = MAV.MAV_STATE_ACTIVE
        else:
            status = MAV.MAV_STATE_STANDBY
        return lk.mav.heartbeat_encode(MAV.MAV_TYPE_TRICOPTER, MAV.MAV_AUTOPILOT_PX4, base, cm, status)

    def _autopilot_version(self, lk: _Link) -> object:
        ver = (1 << 24) | (14 << 16) | (0 << 8) | 255  # reports PX4 1.14.0 release semantics
        return lk.mav.autopilot_version_encode(
            _CAPS, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x7472690000000000 | self.cfg.system_id
        )

    def _build(self, lk: _Link, mid: int, tel: Telemetry | None, now: float) -> object | None:
        """The message ``mid`` from a telemetry snapshot (None: not a message this bridge sends)."""
        if mid == _ID["AUTOPILOT_VERSION"]:
            return self._autopilot_version(lk)
        if tel is None:
            return None
        mav = lk.mav
        tb = int(now * 1000) & 0xFFFFFFFF
        geo = self.vehicle.mission_store.geo
        if mid == _ID["HEARTBEAT"]:
            return self._heartbeat(lk, tel)
        if mid in (_ID["ATTITUDE"], _ID["ATTITUDE_QUATERNION"], _ID["ODOMETRY"], _ID["VFR_HUD"]):
            Rn = frames.R0_to_ned_frd(np.asarray(tel.R0))
            w = frames.body_rfu_to_frd(np.asarray(tel.w0))
            if mid == _ID["ATTITUDE"]:
                y, p, r = frames.euler_zyx_from_R(Rn)
                return mav.attitude_encode(tb, r, p, y, *w)
            q = frames.quat_from_R(Rn)
            if mid == _ID["ATTITUDE_QUATERNION"]:
                return mav.attitude_quaternion_encode(tb, *q, *w)
            x = frames.enu_to_ned(np.asarray(tel.x))
            v = frames.enu_to_ned(np.asarray(tel.v))
            if mid == _ID["VFR_HUD"]:
                yaw = frames.euler_zyx_from_R(Rn)[0]
                hdg = int(round(math.degrees(yaw))) % 360
                return mav.vfr_hud_encode(
                    float(math.hypot(v[0], v[1])),
                    float(math.hypot(v[0], v[1])),
                    hdg,
                    0,
                    float(geo.geodetic_from_enu(tel.x)[2]),
                    float(-v[2]),
                )
            vb = Rn.T @ v  # ODOMETRY velocity in the child frame (body FRD), as PX4
            nan21 = [math.nan] + [0.0] * 20
            return mav.odometry_encode(
                int(now * 1e6),
                MAV.MAV_FRAME_LOCAL_NED,
                MAV.MAV_FRAME_BODY_FRD,
                *x,
                list(q),
                *vb,
                *w,
                nan21,
                nan21,
                0,
                MAV.MAV_ESTIMATOR_TYPE_MOCAP,
                100,
            )
        if mid == _ID["LOCAL_POSITION_NED"]:
            x = frames.enu_to_ned(np.asarray(tel.x))
            v = frames.enu_to_ned(np.asarray(tel.v))
            return mav.local_position_ned_encode(tb, *x, *v)
        if mid == _ID["GLOBAL_POSITION_INT"]:
            lat, lon, alt = geo.geodetic_from_enu(tel.x)
            rel = alt - geo.home_alt_amsl
            v = frames.enu_to_ned(np.asarray(tel.v))
            yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0)))[0]
            hdg = int(round(math.degrees(yaw) * 100)) % 36000
            return mav.global_position_int_encode(
                tb,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                int(round(rel * 1000)),
                *(int(round(c * 100)) for c in v),
                hdg,
            )
        if mid == _ID["HOME_POSITION"]:
            lat, lon, alt = geo.home_geodetic
            h = frames.enu_to_ned(geo.home_enu)
            return mav.home_position_encode(
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                *h,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(now * 1e6),
            )
        if mid == _ID["GPS_GLOBAL_ORIGIN"]:
            return mav.gps_global_origin_encode(
                int(round(geo.lat0 * 1e7)),
                int(round(geo.lon0 * 1e7)),
                int(round(geo.alt0 * 1000)),
                int(now * 1e6),
            )
        if mid == _ID["SYS_STATUS"]:
            sensors = (
                MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | MAV.MAV_SYS_STATUS_AHRS
            )
            health = sensors if tel.estimator_ok else sensors & ~MAV.MAV_SYS_STATUS_AHRS
            mv = 0xFFFF if not math.isfinite(tel.battery_v) else int(round(tel.battery_v * 1000))
            with self._lock:
                errs = min(self.counters["parse_errors"], 0xFFFF)
            return mav.sys_status_encode(sensors, sensors, health, 0, mv, -1, -1, 0, errs, 0, 0, 0, 0)
        if mid == _ID["EXTENDED_SYS_STATE"]:
            if tel.landed:
                ls = MAV.MAV_LANDED_STATE_ON_GROUND
            elif tel.nav_state == NavState.TAKEOFF:
                ls = MAV.MAV_LANDED_STATE_TAKEOFF
            elif tel.nav_state in (NavState.LAND, NavState.EMERGENCY):
                ls = MAV.MAV_LANDED_STATE_LANDING
            else:
                ls = MAV.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(MAV.MAV_VTOL_STATE_UNDEFINED, ls)
        if mid == _ID["ATTITUDE_TARGET"]:
            q = frames.quat_ned_frd_from_R0(np.asarray(tel.R0_d))
            w = frames.body_rfu_to_frd(np.nan_to_num(np.asarray(tel.w_d)))
            return mav.attitude_target_encode(tb, _AT_THROTTLE, list(q), *w, 0.0)
        if mid == _ID["POSITION_TARGET_LOCAL_NED"]:
            x = frames.enu_to_ned(np.asarray(tel.x_d))
            v = frames.enu_to_ned(np.asarray(tel.v_d))
            yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0_d)))[0]
            tm = _PT_AX | _PT_AY | _PT_AZ | _PT_YAW_RATE
            return mav.position_target_local_ned_encode(
                tb, MAV.MAV_FRAME_LOCAL_NED, tm, *x, *v, 0.0, 0.0, 0.0, yaw, 0.0
            )
        if mid == _ID["MISSION_CURRENT"]:
            store = self.vehicle.mission_store
            n = store.count
            state = tel.mission_state or (
                MAV.MISSION_STATE_NO_MISSION
                if n == 0
                else MAV.MISSION_STATE_ACTIVE
                if tel.nav_state == NavState.MISSION
                else MAV.MISSION_STATE_NOT_STARTED
            )
            mode = 1 if tel.nav_state == NavState.MISSION else 0
            return mav.mission_current_encode(int(tel.mission_current), n, int(state), mode)
        if mid == _ID["ACTUATOR_OUTPUT_STATUS"]:
            act = [0.0] * 32
            act[0:9] = np.asarray(tel.ta_u, dtype=float).reshape(9).tolist()
            act[9:15] = np.asarray(tel.ta_angles, dtype=float).reshape(6).tolist()
            act[15:18] = np.asarray(tel.ta_spin, dtype=float).reshape(3).tolist()
            return mav.actuator_output_status_encode(int(now * 1e6), (1 << 18) - 1, act)
        return None
