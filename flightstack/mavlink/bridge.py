"""The MAVLink bridge: MAVLink 2 over UDP to ground stations and offboard APIs, PX4-compatible.

Endpoints as PX4 SITL: the vehicle sends to udp 127.0.0.1:14550 (ground stations) and :14540
(offboard API, where MAVSDK listens) and listens on its own ports (18570 and 14580 by default; pass 0
to get free ports, see :attr:`Bridge.ports`); it answers each peer at the address the peer writes from
(every peer that wrote to a link also gets that link's telemetry). Several vehicles on one host follow
PX4's multi-instance convention (:func:`instance_ports`): instance i has system id i + 1, sends to the
ground stations' 14550 from 18570 + i and to the API's 14540 + i from 14580 + i. Frames at the
boundary: local NED and body FRD (flightstack.frames converts to the stack's ENU / RFU).

Services: HEARTBEAT (1 Hz, MAV_AUTOPILOT_PX4, MAV_TYPE_TRICOPTER, PX4 custom_mode), AUTOPILOT_VERSION,
telemetry streams with default rates, SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE,
the command protocol (COMMAND_LONG and COMMAND_INT, COMMAND_ACK), the parameter protocol, the mission
protocol (upload with 250 ms item re-requests up to 5 retries, download, clear, set current) and
offboard pairing (SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET -> one full-pose setpoint).
The bridge decides no failsafe: it forwards each GCS heartbeat and each offboard setpoint as it
arrives (``VehicleApi.gcs_heartbeat``, ``VehicleApi.offboard_setpoint``), and the commander stamps
them on its own clock and applies the loss timers (flightstack.commander.failsafe).

One protocol per module, as PX4's mavlink module (the bridge composes them and keeps the dispatch):

- :mod:`flightstack.mavlink.link`: the links (socket, address book, targets, MAVLink encoder, stream
  table), sending and STATUSTEXT;
- :mod:`flightstack.mavlink.parameters`, :mod:`~flightstack.mavlink.missions`,
  :mod:`~flightstack.mavlink.commands` (COMMAND_*, SET_MODE, message intervals),
  :mod:`~flightstack.mavlink.offboard` (setpoint checks and pairing);
- :mod:`flightstack.mavlink.streams`: one file per telemetry stream (message, default rates, builder)
  and their registry.

This module keeps the socket loop, the message-type -> handler table, the action queue served from
:meth:`Bridge.poll` and the stream scheduler.

Threads (see also flightstack.mavlink.vehicle):

- the receive thread (started by :meth:`Bridge.start`) reads both sockets (select, 10 ms timeout),
  decodes, drops and counts malformed frames, filters target ids, and serves what needs no vehicle
  call: parameter reads, the mission protocol (validation into a staging copy, swap on acceptance),
  message-interval requests, and it stores offboard setpoints. Its timers run on ``vehicle.now()``.
- :meth:`Bridge.poll` is called by the stack on its own thread (50-100 Hz): it takes the telemetry
  snapshot, executes the queued vehicle actions (commands, PARAM_SET, MISSION_SET_CURRENT) on the
  VehicleApi and answers them, forwards the paired offboard setpoint and sends the telemetry that is
  due. So every VehicleApi call except ``now()`` and ``gcs_heartbeat()`` (which only enqueue) happens
  on the stack's thread; shared bridge state is guarded by one lock, each socket's sends by another.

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

import queue
import select
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink import streams
from flightstack.mavlink.commands import Commands
from flightstack.mavlink.link import Link, Links
from flightstack.mavlink.logs import Logs
from flightstack.mavlink.missions import Missions
from flightstack.mavlink.offboard import Offboard
from flightstack.mavlink.parameters import Parameters
from flightstack.mavlink.signing import Signing
from flightstack.mavlink.streams import DEFAULT_RATES_API, DEFAULT_RATES_GCS, heartbeat
from flightstack.mavlink.vehicle import Severity, Telemetry, VehicleApi, VehicleUnavailableError
from flightstack.msg.messages import NavState

__all__ = ["Bridge", "BridgeConfig", "DEFAULT_RATES_GCS", "DEFAULT_RATES_API", "MAV", "instance_ports",
           "PX4_BASE_PORT"]

MAV = mavlink2
_MAV_TYPE_GCS = MAV.MAV_TYPE_GCS

#: a message handler: (the link it came on, the peer's address, the message)
Handler = Callable[[Link, tuple[str, int], object], None]


#: the API link's remote port of instance 0 in PX4 SITL; the other ports keep their distance from it
PX4_BASE_PORT = 14540


def instance_ports(instance: int = 0, base_port: int = PX4_BASE_PORT) -> dict[str, int]:
    """PX4's multi-instance UDP ports (``px4-rc.mavlink``) of vehicle ``instance`` (from 0): every instance
    sends to the ground stations' port 14550 from its local port 18570 + i, and to the offboard API at
    14540 + i from 14580 + i. ``base_port`` moves the whole table by base_port - 14540 (tests, or a host
    where PX4 itself runs): the BridgeConfig fields gcs_port, gcs_listen, api_port, api_listen."""
    if instance < 0:
        raise ValueError(f"instance {instance}: counted from 0")
    d = int(base_port) - PX4_BASE_PORT
    ports = {"gcs_port": 14550 + d, "gcs_listen": 18570 + d + instance, "api_port": 14540 + d + instance,
             "api_listen": 14580 + d + instance}
    if not all(0 < p < 65536 for p in ports.values()):
        raise ValueError(f"base port {base_port}, instance {instance}: ports {ports} out of range")
    return ports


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
    state_dir: str | None = None  # where the signing key persists (flightstack.mavlink.signing); None: memory


@dataclass
class _Action:
    kind: str
    link: Link
    addr: tuple[str, int]
    msg: object


class Bridge:
    """MAVLink bridge bound to a :class:`~flightstack.mavlink.vehicle.VehicleApi` (see module doc)."""

    def __init__(self, vehicle: VehicleApi, config: BridgeConfig | None = None) -> None:
        self.vehicle = vehicle
        self.cfg = BridgeConfig() if config is None else config
        c = self.cfg
        self.links: list[Link] = []
        if c.gcs_port is not None:
            self.links.append(
                Link("gcs", c.bind, c.gcs_listen, (c.host, c.gcs_port), c.rates_gcs, c.system_id,
                     c.component_id)
            )
        if c.api_port is not None:
            self.links.append(
                Link("api", c.bind, c.api_listen, (c.host, c.api_port), c.rates_api, c.system_id,
                     c.component_id)
            )
        self._lock = threading.RLock()
        self._actions: queue.SimpleQueue[_Action] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tel: Telemetry | None = None
        self._prev_nav: NavState | None = None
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
        # the protocols, sharing the links, the lock and the counters
        self.io = Links(self.links, c.peer_timeout, self._lock, self.counters)
        self.signing = Signing(c.system_id, c.state_dir, self.counters, self._lock,
                               lambda text: self.statustext(text, Severity.WARNING))
        for i, lk in enumerate(self.links):
            lk.mav.signing = self.signing.tx(i)
        self.stream_context = streams.StreamContext(vehicle, c.system_id, self._lock, self.counters)

        def telemetry() -> Telemetry | None:
            return self._tel

        self.parameters = Parameters(vehicle, self.io)
        self.missions = Missions(vehicle, self.io, telemetry)
        self.offboard = Offboard(vehicle, self.io, telemetry)
        self.commands = Commands(vehicle, self.io, telemetry, self.stream_context, self.offboard)
        self.logs = Logs(vehicle, self.io, telemetry)
        # message type -> handler, on the receive thread (the queued ones run in poll(), see _executors)
        self._handlers: dict[str, Handler] = {
            "COMMAND_LONG": self._command,
            "COMMAND_INT": self._command,
            "SET_MODE": self._queued("set_mode"),
            "PARAM_REQUEST_LIST": self.parameters.request_list,
            "PARAM_REQUEST_READ": self.parameters.request_read,
            "PARAM_SET": self._queued("param_set"),
            "MISSION_COUNT": self.missions.count,
            "MISSION_ITEM_INT": self.missions.item,
            "MISSION_ITEM": self.missions.item,
            "MISSION_REQUEST_INT": self.missions.request,
            "MISSION_REQUEST": self.missions.request,
            "MISSION_REQUEST_LIST": self.missions.request_list,
            "MISSION_ACK": self.missions.ack_in,
            "MISSION_CLEAR_ALL": self.missions.clear,
            "MISSION_SET_CURRENT": self._queued("mission_set_current"),
            "SET_POSITION_TARGET_LOCAL_NED": self.offboard.position_target,
            "SET_ATTITUDE_TARGET": self.offboard.attitude_target,
            "SETUP_SIGNING": self._setup_signing,
            "LOG_REQUEST_LIST": self.logs.request_list,
            "LOG_REQUEST_DATA": self.logs.request_data,
            "LOG_REQUEST_END": self.logs.request_end,
            "LOG_ERASE": self.logs.erase,
        }
        # queued action kind -> handler, on the stack's thread
        self._executors: dict[str, Handler] = {
            "command": self.commands.execute,
            "param_set": self.parameters.set,
            "set_mode": self.commands.set_mode_msg,
            "mission_set_current": self.missions.set_current,
        }

    # ------------------------------------------------------------------------------- lifecycle
    @property
    def ports(self) -> dict[str, int]:
        """Bound local ports by link name ("gcs", "api")."""
        return {lk.name: lk.port for lk in self.links}

    def start(self) -> Bridge:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
            self._thread.start()
            self.logs.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.logs.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for lk in self.links:
            lk.sock.close()
        self.signing.save()

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counters)

    def statustext(
        self,
        text: str,
        severity: int | None = None,
        link: Link | None = None,
        addr: tuple[str, int] | None = None,
    ) -> None:
        """STATUSTEXT to every link (or one peer); texts over 50 characters are chunked (MAVLink 2)."""
        self.io.statustext(text, severity, link, addr)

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
                self.missions.tick(self.vehicle.now())
            except Exception as exc:  # never let the receive thread die
                self._log_exc("mission timer", exc)

    def _log_exc(self, where: str, exc: BaseException) -> None:
        with self._lock:
            self.counters[f"exceptions_{where}"] = self.counters.get(f"exceptions_{where}", 0) + 1

    def _datagram(self, link: Link, data: bytes, addr: tuple[str, int]) -> None:
        with self._lock:
            link.peers[addr] = time.monotonic()  # wall time only to expire silent peers, not a protocol timer
            parser = link.parsers.get(addr)
            if parser is None:
                parser = MAV.MAVLink(None)
                parser.robust_parsing = True
                self.signing.attach(parser)
                link.parsers[addr] = parser
        try:
            msgs = self.signing.parse(parser, data)
        except Exception:
            with self._lock:
                self.counters["parse_errors"] += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            return
        for m in msgs:
            if self.signing.refused(m):
                continue  # counted and announced by the signing callback; no protocol sees it
            if m.get_type() == "BAD_DATA":
                with self._lock:
                    self.counters["parse_errors"] += 1
                continue
            with self._lock:
                self.counters["rx"] += 1
            link.rx += 1
            try:
                self._handle(link, addr, m)
            except VehicleUnavailableError as exc:  # a vehicle over the bus that does not answer
                self._log_exc("vehicle_unavailable", exc)
                self.statustext(f"{m.get_type()} failed: {exc}", Severity.ERROR, link, addr)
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

    def _handle(self, link: Link, addr: tuple[str, int], m: object) -> None:
        t = m.get_type()
        if m.get_srcSystem() == self.cfg.system_id and m.get_srcComponent() == self.cfg.component_id:
            return  # our own echo
        if t == "HEARTBEAT":
            if m.type == _MAV_TYPE_GCS:
                self.vehicle.gcs_heartbeat()  # the commander stamps it and runs the link-loss timer
            return
        if hasattr(m, "target_system") and not self._for_us(m):
            return
        handler = self._handlers.get(t)
        if handler is not None:
            handler(link, addr, m)

    def _setup_signing(self, link: Link, addr: tuple[str, int], m: object) -> None:
        tel = self._tel
        silent = getattr(self.vehicle, "silent_for", None)  # a vehicle over the bus may have gone quiet
        unknown = tel is None or (silent is not None and silent() > 1.0)
        armed = None if unknown else bool(tel.armed)
        ok, text = self.signing.setup(m, armed)
        self.statustext(text, Severity.INFO if ok else Severity.WARNING, None if ok else link,
                        None if ok else addr)

    def _command(self, link: Link, addr: tuple[str, int], m: object) -> None:
        with self._lock:
            self.counters["commands"] += 1
        if not self.commands.now(link, addr, m):
            self._actions.put(_Action("command", link, addr, m))

    def _queued(self, kind: str) -> Handler:
        """A handler that queues the message for poll() (the stack's thread) as action ``kind``."""

        def put(link: Link, addr: tuple[str, int], m: object) -> None:
            self._actions.put(_Action(kind, link, addr, m))

        return put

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
        self.missions.reached(tel)
        self.signing.tick()
        self.serve_actions()
        sp, _ = self.offboard.take(now)
        if sp is not None:
            V.offboard_setpoint(sp)  # an arrival: the commander stamps it and runs the offboard-loss timer
        if self._prev_nav is not None and tel.nav_state != self._prev_nav:
            # announce a mode change at once
            self.io.send_all(lambda lk: heartbeat.build(self.stream_context, lk.mav, tel, now))
        self._prev_nav = tel.nav_state
        self._streams(now, tel)

    def serve_actions(self) -> None:
        """Execute the queued vehicle actions (part of :meth:`poll`; a bridge whose vehicle sends no
        telemetry calls it alone, so each request still gets its answer: a failure when the vehicle
        cannot be asked)."""
        while True:
            try:
                act = self._actions.get_nowait()
            except queue.Empty:
                break
            try:
                self._executors[act.kind](act.link, act.addr, act.msg)
            except VehicleUnavailableError as exc:
                self._log_exc("vehicle_unavailable", exc)
                if act.kind in ("command", "set_mode"):
                    self.commands.failed(act.link, act.addr, act.msg, str(exc))
                else:
                    self.statustext(f"{act.msg.get_type()} failed: {exc}", Severity.ERROR, act.link, act.addr)
            except Exception as exc:
                self._log_exc(f"action_{act.kind}", exc)

    # ------------------------------------------------------------------------------------ streams
    def _streams(self, now: float, tel: Telemetry) -> None:
        wall = time.monotonic()
        hb = streams.ID["HEARTBEAT"]
        mission_current = streams.ID["MISSION_CURRENT"]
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
                msg = streams.build(self.stream_context, lk.mav, mid, tel, now)
                if msg is not None:
                    try:
                        self.io.send(lk, msg)
                    except (OverflowError, struct.error):
                        # a value its MAVLink field cannot hold (a diverged estimate's spin beyond
                        # float32): this message is dropped and counted, the other streams go on
                        key = f"unencodable_{type(msg).__name__}"
                        self.counters[key] = self.counters.get(key, 0) + 1
                if mid == hb:
                    lk.heartbeat_wall = wall
                elif mid == mission_current:
                    self.missions.mission_current_sent(lk)
