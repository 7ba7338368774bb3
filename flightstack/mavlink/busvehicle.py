"""The VehicleApi over the bus: what the MAVLink bridge process (``tricopter mavlink``) flies with.

The bridge's protocols call this as they call the stack in process; every call becomes a declared
topic or a query of flightstack.msg.topics, served by the stack's vehicle service
(flightstack.runtime.vehicle_service) at its commander's rate:

- telemetry: the latest ``vehicle_odometry``, ``vehicle_outputs`` and ``vehicle_status`` (50 Hz,
  flightstack.msg.topics.BRIDGE_RATE_HZ), with the ``statustext`` and ``mission_item_reached`` events
  since the last snapshot; ``now()`` is the stack time they carry;
- requests (arm ... set_mission_current, and DO_SET_HOME through ``mission_store.geo``): the
  ``vehicle/command`` query; parameters: ``param/list``, ``param/get``, ``param/set``; missions:
  ``mission/upload`` (reply deadline :data:`MISSION_UPLOAD_TIMEOUT_S`, shorter than the ground
  station's MISSION_ACK timeout :data:`GCS_MISSION_ACK_TIMEOUT_S`), ``mission/download``, ``mission/clear``;
- the logger's files (PX4's log transfer): ``log/request`` (:meth:`BusVehicle.log_request`);
- arrivals (``gcs_heartbeat``, ``offboard_setpoint_arrived``) and the paired offboard setpoint: topics.

A stack that is silent (no telemetry for :data:`STALE_S`) or does not answer in time raises
:class:`~flightstack.mavlink.vehicle.VehicleUnavailableError` at once or after the query's timeout,
which the bridge turns into a failed COMMAND_ACK (or MISSION_ACK) with a STATUSTEXT, never a hang.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from flightstack.bus.query import NoResponderError, QueryError, QueryTimeoutError, ask
from flightstack.mavlink.vehicle import (
    OffboardSetpoint,
    Result,
    Telemetry,
    VehicleUnavailableError,
    item_record,
    record_item,
)
from flightstack.mission.geo import GeoFrame
from flightstack.mission.items import MissionItem, MissionResult, MissionType
from flightstack.msg import messages as m
from flightstack.msg.topics import (
    GCS_HEARTBEAT,
    LOG_REQUEST,
    MISSION_CLEAR,
    MISSION_DOWNLOAD,
    MISSION_ITEM_REACHED,
    MISSION_UPLOAD,
    OFFBOARD_ARRIVAL,
    OFFBOARD_TARGET,
    PARAM_GET,
    PARAM_LIST,
    PARAM_SET,
    STATUSTEXT,
    VEHICLE_COMMAND,
    VEHICLE_ODOMETRY,
    VEHICLE_OUTPUTS,
    VEHICLE_STATUS,
)

__all__ = ["BusVehicle", "COMMAND_TIMEOUT_S", "MISSION_UPLOAD_TIMEOUT_S", "GCS_MISSION_ACK_TIMEOUT_S",
           "STALE_S"]

#: [s] wall seconds a request waits for the stack's reply (and the stack serves it only that long)
COMMAND_TIMEOUT_S = 1.0
#: [s] how long a ground station waits for the MISSION_ACK after its last item: it repeats the item
#: on its item timeout (0.5 s for tricopter-gcs and MAVSDK) up to 5 times
GCS_MISSION_ACK_TIMEOUT_S = 3.0
#: [s] a mission upload's reply deadline (the stack's feasibility check of every item included),
#: shorter than the ground station's MISSION_ACK timeout, so the bridge always answers the transfer it
#: is in; an upload the stack has not stored by then is dropped, the stored mission intact
MISSION_UPLOAD_TIMEOUT_S = 2.5
#: [s] wall seconds without telemetry before the stack counts as gone (requests fail at once)
STALE_S = 1.0
_Req, _Op = m.VehicleCommandRequest, m.VehicleCommandOp
#: [s] the wait for a reply beyond a request's own deadline (the way back)
_MARGIN_S = 0.25
assert MISSION_UPLOAD_TIMEOUT_S + _MARGIN_S < GCS_MISSION_ACK_TIMEOUT_S


@dataclass(frozen=True)
class _ParamDef:
    name: str
    ptype: str


@dataclass(frozen=True)
class _Check:
    """A mission validation's answer (flightstack.mission.store.MissionCheck's ok, result, text)."""

    ok: bool
    result: int
    text: str = ""


class _Model:
    def __init__(self) -> None:
        self.ground_z = 0.0


class BusParams:
    """The stack's parameter store as the parameter protocol reads it (see the module doc): values are
    asked for, the names, types and order come with the last list."""

    def __init__(self, vehicle: BusVehicle) -> None:
        self._v = vehicle
        self._lock = threading.Lock()
        self._values: dict[str, tuple[float, str, int]] = {}
        self._listed = False  # the names, types and order known from a list (a get adds one name)
        self._count = 0

    def _ask(self, name: str, req: m.ParamRequest) -> m.ParamReply:
        rep = self._v._ask(name, req)
        with self._lock:
            self._count = int(rep.count)
            for p in rep.params:
                self._values[p.name] = (float(p.value), p.ptype, int(p.index))
        return rep

    def _names(self) -> dict[str, tuple[float, str, int]]:
        # listed once: a get before it (the signing's MAV_SIGN_CFG each second) knows one name only
        if not self._listed:
            self.items()
        return self._values

    def items(self) -> list[tuple[str, float]]:
        rep = self._ask(PARAM_LIST, m.ParamRequest(op=m.ParamOp.LIST, timeout_s=COMMAND_TIMEOUT_S))
        self._listed = True
        return [(p.name, float(p.value)) for p in rep.params]

    def get(self, name: str) -> float:
        rep = self._ask(PARAM_GET, m.ParamRequest(op=m.ParamOp.GET, name=name, index=-1,
                                                  timeout_s=COMMAND_TIMEOUT_S))
        if not rep.ok or not rep.params:
            raise KeyError(name)
        return float(rep.params[0].value)

    __getitem__ = get

    def by_index(self, i: int) -> tuple[str, float]:
        req = m.ParamRequest(op=m.ParamOp.GET, index=int(i), timeout_s=COMMAND_TIMEOUT_S)
        rep = self._ask(PARAM_GET, req)
        if not rep.ok or not rep.params:
            raise IndexError(i)
        return rep.params[0].name, float(rep.params[0].value)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        rep = self._ask(PARAM_SET, m.ParamRequest(op=m.ParamOp.SET, name=name, value=float(value),
                                                  timeout_s=COMMAND_TIMEOUT_S))
        return bool(rep.ok), rep.reason

    def definition(self, name: str) -> _ParamDef:
        return _ParamDef(name, self._names()[name][1])

    def index(self, name: str) -> int:
        return self._names()[name][2]

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __len__(self) -> int:
        self._names()
        return self._count


class BusGeo(GeoFrame):
    """The stack's global origin and home (from ``vehicle_status``); moving home asks the stack."""

    def __init__(self, vehicle: BusVehicle) -> None:
        super().__init__()
        self._v = vehicle

    def update(self, origin: np.ndarray, home: np.ndarray) -> None:
        self.lat0, self.lon0, self.alt0 = (float(v) for v in origin)
        with self._lock:
            self.home_enu = np.array(home, dtype=float)

    def set_home_enu(self, x_enu: np.ndarray) -> None:
        ok, why = self._v._command(_Req(op=_Op.SET_HOME, x=np.array(x_enu, dtype=float)))
        if not ok:
            raise VehicleUnavailableError(why)
        super().set_home_enu(x_enu)


class BusZoneStore:
    """The stack's fence or rally plan (flightstack.mission.zones.ZoneStore) as the mission protocol
    uses it: the same queries as the mission's, for its mission type."""

    def __init__(self, vehicle: BusVehicle, mission_type: int) -> None:
        self._v = vehicle
        self.mission_type = int(mission_type)
        self.max_items = 500
        self.count = 0
        self.generation = 0
        self.current = 0

    def _req(self, op: m.MissionOp, **kw) -> m.MissionRequest:
        return m.MissionRequest(op=op, mission_type=self.mission_type, **kw)

    @property
    def items(self) -> tuple[MissionItem, ...]:
        rep = self._v._ask(MISSION_DOWNLOAD, self._req(m.MissionOp.DOWNLOAD, timeout_s=COMMAND_TIMEOUT_S))
        out = tuple(record_item(r) for r in rep.items)
        self.count = len(out)
        return out

    def replace(self, items: list[MissionItem], **_ignored) -> _Check:
        """Validate and store (only if accepted) on the stack, as BusMissionStore.replace."""
        req = self._req(m.MissionOp.UPLOAD, items=[item_record(it) for it in items],
                        timeout_s=MISSION_UPLOAD_TIMEOUT_S)
        rep = self._v._ask(MISSION_UPLOAD, req, MISSION_UPLOAD_TIMEOUT_S)
        if rep.ok:
            self.generation, self.count = int(rep.generation), len(items)
        return _Check(bool(rep.ok), MissionResult(int(rep.result)) if not rep.ok else MissionResult.ACCEPTED,
                      rep.text)

    def clear(self) -> None:
        rep = self._v._ask(MISSION_CLEAR, self._req(m.MissionOp.CLEAR, timeout_s=COMMAND_TIMEOUT_S))
        self.generation, self.count = int(rep.generation), 0


class BusMissionStore:
    """The stack's mission store as the mission protocol uses it (see the module doc)."""

    def __init__(self, vehicle: BusVehicle) -> None:
        self._v = vehicle
        self.geo = BusGeo(vehicle)
        self.model = _Model()
        self.max_items = 1000
        self.count = 0
        self.current = 0
        self.generation = 0
        self.fence = BusZoneStore(vehicle, MissionType.FENCE)
        self.rally = BusZoneStore(vehicle, MissionType.RALLY)

    def of_type(self, mission_type: int):
        """The store of a MAV_MISSION_TYPE (as flightstack.mission.MissionStore.of_type)."""
        return {MissionType.MISSION: self, MissionType.FENCE: self.fence, MissionType.RALLY: self.rally}[
            MissionType(mission_type)]

    def update(self, s: m.VehicleStatus) -> None:
        self.count, self.current = int(s.mission_count), int(s.mission_current)
        self.generation, self.max_items = int(s.mission_generation), int(s.mission_max_items)
        self.model.ground_z = float(s.ground_z)
        self.geo.update(s.geo_origin, s.home_enu)

    @property
    def items(self) -> tuple[MissionItem, ...]:
        req = m.MissionRequest(op=m.MissionOp.DOWNLOAD, timeout_s=COMMAND_TIMEOUT_S)
        rep = self._v._ask(MISSION_DOWNLOAD, req)
        self.current = int(rep.current)
        return tuple(record_item(r) for r in rep.items)

    def replace(self, items: list[MissionItem], start=None, fallback_start=None,
                landed: bool = True) -> _Check:
        """Validate and store (only if accepted) on the stack; a reply later than
        MISSION_UPLOAD_TIMEOUT_S raises VehicleUnavailableError and the stack then drops the
        upload."""
        fb = fallback_start
        req = m.MissionRequest(op=m.MissionOp.UPLOAD, items=[item_record(it) for it in items],
                               has_start=fb is not None,
                               start_x=np.array(fb.x if fb is not None else np.zeros(3), dtype=float),
                               start_R=np.array(fb.R0 if fb is not None else np.eye(3), dtype=float),
                               landed=bool(landed), timeout_s=MISSION_UPLOAD_TIMEOUT_S)
        rep = self._v._ask(MISSION_UPLOAD, req, MISSION_UPLOAD_TIMEOUT_S)
        if rep.ok:
            self.generation, self.count, self.current = int(rep.generation), len(items), int(rep.current)
        return _Check(bool(rep.ok), MissionResult(int(rep.result)) if not rep.ok else MissionResult.ACCEPTED,
                      rep.text)

    def clear(self) -> None:
        rep = self._v._ask(MISSION_CLEAR, m.MissionRequest(op=m.MissionOp.CLEAR, timeout_s=COMMAND_TIMEOUT_S))
        self.generation, self.count, self.current = int(rep.generation), 0, 0


class BusVehicle:
    """A :class:`~flightstack.mavlink.vehicle.VehicleApi` over ``bus`` (see the module doc)."""

    def __init__(self, bus, stale_s: float = STALE_S) -> None:
        self.bus = bus
        self.stale_s = stale_s
        self.params = BusParams(self)
        self.mission_store = BusMissionStore(self)
        self._lock = threading.Lock()
        self._odo: m.VehicleOdometry | None = None
        self._out: m.VehicleOutputs | None = None
        self._status: m.VehicleStatus | None = None
        self._heard: float | None = None  # wall time of the last vehicle_status
        self._t = 0.0
        self._text: collections.deque = collections.deque(maxlen=256)
        self._reached: collections.deque = collections.deque(maxlen=256)
        self.new_telemetry = threading.Event()
        self.counters = {"requests": 0, "failed_requests": 0, "stack_silent": 0}
        self._subs = [
            bus.subscribe(VEHICLE_ODOMETRY, self._on_odometry),
            bus.subscribe(VEHICLE_OUTPUTS, self._on_outputs),
            bus.subscribe(VEHICLE_STATUS, self._on_status),
            bus.subscribe(STATUSTEXT, lambda s: self._text.append((int(s.severity), s.text))),
            bus.subscribe(MISSION_ITEM_REACHED, lambda r: self._reached.append(int(r.seq))),
        ]

    def close(self) -> None:
        for s in self._subs:
            s.close()

    # ------------------------------------------------------------------------------ telemetry
    def _on_odometry(self, o: m.VehicleOdometry) -> None:
        with self._lock:
            self._odo = o
            self._t = max(self._t, o.t)

    def _on_outputs(self, o: m.VehicleOutputs) -> None:
        with self._lock:
            self._out = o

    def _on_status(self, s: m.VehicleStatus) -> None:  # published last of the three
        self.mission_store.update(s)
        with self._lock:
            self._status = s
            self._t = max(self._t, s.t)
            self._heard = time.monotonic()
        self.new_telemetry.set()

    def now(self) -> float:
        """The stack time of the latest telemetry [s] (any thread)."""
        return self._t

    def silent_for(self) -> float:
        """Wall seconds since the last telemetry (inf: never heard)."""
        h = self._heard
        return math.inf if h is None else time.monotonic() - h

    def telemetry(self) -> Telemetry:
        with self._lock:
            o, u, s = self._odo, self._out, self._status
        text = [self._text.popleft() for _ in range(len(self._text))]
        reached = tuple(self._reached.popleft() for _ in range(len(self._reached)))
        if o is None or s is None:
            return Telemetry(t=self._t, text=text)
        tel = Telemetry(t=self._t, x=o.x, v=o.v, R0=o.R0, w0=o.w0, armed=bool(s.armed),
                        nav_state=s.nav_state, landed=bool(s.landed), battery_v=float(s.battery_v),
                        estimator_ok=bool(s.estimator_ok),
                        failsafe=s.failsafe, mission_current=int(s.mission_current),
                        mission_state=int(s.mission_state), mission_reached=reached, text=text)
        if u is not None:
            tel.x_d, tel.v_d, tel.R0_d, tel.w_d = u.x_d, u.v_d, u.R0_d, u.w_d
            tel.ta_u, tel.ta_spin, tel.ta_angles = u.ta_u, u.ta_spin, u.ta_angles
        return tel

    # ------------------------------------------------------------------------------- requests
    def _ask(self, name: str, req, timeout: float = COMMAND_TIMEOUT_S):
        self.counters["requests"] += 1
        silent = self.silent_for()
        if silent > self.stale_s:
            self.counters["stack_silent"] += 1
            raise VehicleUnavailableError("the flight stack sends no telemetry" if math.isinf(silent) else
                                          f"the flight stack is silent for {silent:.1f} s")
        try:
            return ask(self.bus, name, req, timeout + _MARGIN_S)
        except QueryTimeoutError:
            self.counters["failed_requests"] += 1
            raise VehicleUnavailableError(f"the flight stack did not answer within {timeout:g} s") from None
        except NoResponderError:
            self.counters["failed_requests"] += 1
            raise VehicleUnavailableError("the flight stack serves no requests (not running?)") from None
        except QueryError as exc:
            self.counters["failed_requests"] += 1
            raise VehicleUnavailableError(f"the flight stack's answer failed: {exc}") from None

    def _command(self, req: m.VehicleCommandRequest) -> Result:
        req.timeout_s = COMMAND_TIMEOUT_S
        rep = self._ask(VEHICLE_COMMAND, req)
        return bool(rep.ok), rep.reason

    def arm(self, force: bool) -> Result:
        return self._command(_Req(op=_Op.ARM, force=bool(force)))

    def disarm(self, force: bool) -> Result:
        return self._command(_Req(op=_Op.DISARM, force=bool(force)))

    def takeoff(self, alt_m: float) -> Result:
        return self._command(_Req(op=_Op.TAKEOFF, value=float(alt_m)))

    def land(self) -> Result:
        return self._command(_Req(op=_Op.LAND))

    def rtl(self) -> Result:
        return self._command(_Req(op=_Op.RTL))

    def hold(self) -> Result:
        return self._command(_Req(op=_Op.HOLD))

    def reposition(self, x_enu: np.ndarray, speed: float, yaw_deg: float) -> Result:
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else math.nan
        x = np.array(x_enu, dtype=float)
        return self._command(_Req(op=_Op.REPOSITION, x=x, speed=float(speed), yaw=yaw))

    def set_offboard(self, enabled: bool) -> Result:
        return self._command(_Req(op=_Op.SET_OFFBOARD, enabled=bool(enabled)))

    def mission_start(self, first_item: int = 0) -> Result:
        return self._command(_Req(op=_Op.MISSION_START, seq=int(first_item)))

    def set_mission_current(self, seq: int) -> Result:
        return self._command(_Req(op=_Op.SET_MISSION_CURRENT, seq=int(seq)))

    def log_request(self, req: m.LogRequest) -> m.LogReply:
        """The stack's logger: list, read a block of, or erase its files (flightstack.logger.files)."""
        req.timeout_s = COMMAND_TIMEOUT_S
        return self._ask(LOG_REQUEST, req)

    # ------------------------------------------------------------------------------- arrivals
    def gcs_heartbeat(self) -> None:
        self.bus.publish(GCS_HEARTBEAT, m.GcsHeartbeat(t=self._t))

    def offboard_setpoint_arrived(self) -> None:
        self.bus.publish(OFFBOARD_ARRIVAL, m.OffboardArrival(t=self._t))

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        f = float
        self.bus.publish(OFFBOARD_TARGET, m.OffboardTarget(
            t=sp.t, x=np.array(sp.x, dtype=f), v=np.array(sp.v, dtype=f), a=np.array(sp.a, dtype=f),
            R_d=None if sp.R_d is None else np.array(sp.R_d, dtype=float), w_d=np.array(sp.w_d, dtype=float),
            yaw_rate=float(sp.yaw_rate), source=sp.source))
