"""The stack's side of the MAVLink bridge process: its queryables, its subscriptions, its telemetry.

The bridge (``tricopter mavlink``, flightstack.mavlink.busvehicle) reaches the stack only through the
bus: the queries of flightstack.msg.topics.QUERIES (commands, parameters, missions) and the topics it
publishes (GCS heartbeats, offboard arrivals and setpoints). Their callbacks, in the transport's
threads, only enqueue; :meth:`VehicleService.serve` runs from the commander task, on the stack's
thread at the commander's rate, and calls the in-process VehicleApi (flightstack.mavlink.vehicle:
the FlightStack's own methods) as the bridge did when it ran inside the stack.

A request is served only within its ``timeout_s`` of its arrival: one the bridge has stopped waiting
for (it told the ground station it failed) is dropped unserved, so a mission upload that timed out
never replaces the stored mission. A mission's validation (the feasibility check of every item, up
to seconds for a long mission on a loaded machine) runs on a worker thread, so the lockstep exchange
goes on meanwhile; the commander's rate then stores the checked mission, if its request is still
within its deadline, and replies.

The logger's files (PX4's log transfer) are served on ``log/request`` by flightstack.logger.files in
the transport's thread, never on the stack's: a block read from disk does not wait for, or delay, the
commander's rate.

Each serve then publishes the bridge's state topics (vehicle_odometry, vehicle_outputs,
vehicle_status at the commander's rate, flightstack.msg.topics.BRIDGE_RATE_HZ), each new announcement
on ``statustext`` and each mission item reached on ``mission_item_reached``.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable

import numpy as np

from flightstack.bus.query import Query, serve
from flightstack.logger.files import LogFiles, LogServer
from flightstack.mavlink.vehicle import OffboardSetpoint, VehicleApi, item_record, record_item, text_severity
from flightstack.mission.items import MissionResult
from flightstack.mission.plan import StartPose
from flightstack.msg import messages as m
from flightstack.msg.topics import (
    GCS_HEARTBEAT,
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

__all__ = ["VehicleService"]

log = logging.getLogger("flightstack.runtime")

_QUERIES = (VEHICLE_COMMAND, PARAM_LIST, PARAM_GET, PARAM_SET, MISSION_UPLOAD, MISSION_DOWNLOAD,
            MISSION_CLEAR)
_TOPICS = (GCS_HEARTBEAT, OFFBOARD_ARRIVAL, OFFBOARD_TARGET)


def _severity(entry) -> tuple[int, str]:
    """A Telemetry.text entry as (MAV_SEVERITY, text)."""
    if isinstance(entry, tuple):
        return int(entry[0]), str(entry[1])
    return text_severity(str(entry)), str(entry)


def _set_home(V: VehicleApi, r: m.VehicleCommandRequest) -> tuple[bool, str]:
    V.mission_store.geo.set_home_enu(np.array(r.x, dtype=float))
    return True, ""


def _yaw_deg(yaw: float) -> float:
    return math.degrees(yaw) if math.isfinite(yaw) else math.nan


_O = m.VehicleCommandOp
#: each request of the ``vehicle/command`` query -> the VehicleApi call that serves it (a user's command:
#: forwarded as it came, deciding nothing)
_REQUESTS = {
    _O.ARM: lambda V, r: V.arm(bool(r.force)),
    _O.DISARM: lambda V, r: V.disarm(bool(r.force)),
    _O.TAKEOFF: lambda V, r: V.takeoff(float(r.value)),
    _O.LAND: lambda V, r: V.land(),
    _O.RTL: lambda V, r: V.rtl(),
    _O.HOLD: lambda V, r: V.hold(),
    _O.REPOSITION: lambda V, r: V.reposition(np.array(r.x, dtype=float), float(r.speed), _yaw_deg(r.yaw)),
    _O.SET_OFFBOARD: lambda V, r: V.set_offboard(bool(r.enabled)),
    _O.MISSION_START: lambda V, r: V.mission_start(int(r.seq)),
    _O.SET_MISSION_CURRENT: lambda V, r: V.set_mission_current(int(r.seq)),
    _O.SET_HOME: _set_home,
}


class VehicleService:
    """Serves a MAVLink bridge process for ``vehicle`` (the stack's in-process VehicleApi) on ``bus``."""

    def __init__(self, bus, vehicle: VehicleApi, log_dir: str | None = None,
                 current_log: Callable[[], object] = lambda: None) -> None:
        """``log_dir``: the flight logs the bridge may list and download (None: none);
        ``current_log()``: the path of the one being written (marked as such)."""
        self.bus = bus
        self.vehicle = vehicle
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._checked: queue.SimpleQueue = queue.SimpleQueue()  # (query, items, check) from the worker
        self.counters = {"served": 0, "expired": 0, "heartbeats": 0, "offboard": 0}
        self._subs = [serve(bus, name, self._inbox.put) for name in _QUERIES]
        self._subs += [bus.subscribe(name, lambda msg, n=name: self._inbox.put((n, msg))) for name in _TOPICS]
        self.logs = None
        if log_dir:  # the vehicle's logger writes there: its files, the one being written marked
            self.logs = LogServer(bus, LogFiles(log_dir, current_log))

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self._subs = []
        if self.logs is not None:
            self.logs.close()
            self.logs = None

    # ------------------------------------------------------------------------- the commander's rate
    def serve(self, t: float) -> None:
        """Serve what arrived (on the stack's thread), then publish the bridge's topics."""
        while True:
            try:
                q, items, chk = self._checked.get_nowait()
            except queue.Empty:
                break
            self._store_checked(q, items, chk)
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                break
            try:
                if isinstance(item, Query):
                    self._query(item)
                else:
                    self._topic(*item)
            except Exception:  # noqa: BLE001 - a bad request must not stop the commander task
                log.exception("vehicle service: serving %r failed", getattr(item, "name", item))
        self._publish(t)

    def _topic(self, name: str, msg) -> None:
        V = self.vehicle
        if name == GCS_HEARTBEAT:
            self.counters["heartbeats"] += 1
            V.gcs_heartbeat()  # the commander stamps it on its clock (COM_DL_LOSS_T)
        elif name == OFFBOARD_ARRIVAL:
            self.counters["offboard"] += 1
            V.offboard_setpoint_arrived()  # (COM_OF_LOSS_T)
        elif name == OFFBOARD_TARGET:
            V.offboard_setpoint(OffboardSetpoint(t=msg.t, x=msg.x, v=msg.v, a=msg.a, R_d=msg.R_d, w_d=msg.w_d,
                                                 yaw_rate=msg.yaw_rate, source=msg.source))

    def _query(self, q: Query) -> None:
        req = q.request
        if q.expired(req.timeout_s):
            self.counters["expired"] += 1
            log.warning("vehicle service: a %s request waited past its %.2f s: not served (the bridge "
                        "gave up on it)", q.name, req.timeout_s)
            return
        self.counters["served"] += 1
        if q.name == VEHICLE_COMMAND:
            ok, why = self._command(req)
            q.reply(m.CommandReply(t=self.vehicle.now(), ok=ok, reason=why))
        elif q.name in (PARAM_LIST, PARAM_GET, PARAM_SET):
            q.reply(self._param(q.name, req))
        elif q.name == MISSION_UPLOAD:
            threading.Thread(target=self._check, args=(q,), name="mission-check", daemon=True).start()
        else:
            q.reply(self._mission(q.name, req))

    def _command(self, r: m.VehicleCommandRequest) -> tuple[bool, str]:
        run = _REQUESTS.get(r.op)
        return run(self.vehicle, r) if run is not None else (False, f"unknown request {int(r.op)}")

    def _param(self, name: str, r: m.ParamRequest) -> m.ParamReply:
        store = self.vehicle.params

        def value(n: str) -> m.ParamValue:
            return m.ParamValue(name=n, value=float(store.get(n)), ptype=store.definition(n).ptype,
                                index=store.index(n))

        if name == PARAM_LIST:
            return m.ParamReply(ok=True, count=len(store), params=[value(n) for n, _ in store.items()])
        if name == PARAM_GET:
            try:
                n = store.by_index(r.index)[0] if r.index >= 0 else r.name
                return m.ParamReply(ok=True, count=len(store), params=[value(n)])
            except (KeyError, IndexError):
                return m.ParamReply(ok=False, reason="unknown", count=len(store))
        if r.name not in store:
            return m.ParamReply(ok=False, reason=f"{r.name!r} unknown", count=len(store))
        ok, why = store.set(r.name, float(r.value))
        return m.ParamReply(ok=ok, reason=why, count=len(store), params=[value(r.name)])

    def _store(self, r: m.MissionRequest):
        """The store of the request's mission type: the mission, the fence or the rally plan."""
        return self.vehicle.mission_store.of_type(int(r.mission_type))

    def _mission(self, name: str, r: m.MissionRequest) -> m.MissionReply:
        store = self._store(r)
        if name == MISSION_CLEAR:
            store.clear()
        items = [item_record(it) for it in store.items] if name == MISSION_DOWNLOAD else []
        return m.MissionReply(ok=True, generation=store.generation, current=store.current, items=items)

    def _check(self, q: Query) -> None:
        """The worker: validate an uploaded mission (MissionStore.validate, which stores nothing)."""
        r = q.request
        store = self._store(r)
        fallback = StartPose(np.array(r.start_x), np.array(r.start_R)) if r.has_start else None
        items = [record_item(x) for x in r.items]
        try:
            chk = store.validate(items, fallback_start=fallback, landed=bool(r.landed))
        except Exception:  # noqa: BLE001 - answered as a failed check, never a dead worker
            log.exception("vehicle service: checking an uploaded mission failed")
            chk = None
        self._checked.put((q, items, chk))

    def _store_checked(self, q: Query, items: list, chk) -> None:
        """On the stack's thread: store a checked mission (as MissionStore.replace does after its own
        check) only while its request is within its deadline, and reply."""
        store = self._store(q.request)
        if q.expired(q.request.timeout_s):
            self.counters["expired"] += 1
            log.warning("vehicle service: a mission check outlasted its %.2f s: not stored (the bridge "
                        "kept the old mission)", q.request.timeout_s)
            return
        if chk is None:
            q.reply(m.MissionReply(ok=False, result=int(MissionResult.ERROR), text="the mission check failed",
                                   generation=store.generation, current=store.current))
            return
        store.commit(items, chk)  # the check was made off this thread
        q.reply(m.MissionReply(ok=bool(chk.ok), result=int(chk.result), text=chk.text or "",
                               generation=store.generation, current=store.current))

    # ------------------------------------------------------------------------------- telemetry
    def _publish(self, t: float) -> None:
        V, bus = self.vehicle, self.bus
        tel = V.telemetry()  # drains the announcements and the items reached since the last serve
        for entry in tel.text:
            sev, text = _severity(entry)
            bus.publish(STATUSTEXT, m.StatusText(t=tel.t, severity=sev, text=text))
        for seq in tel.mission_reached:
            bus.publish(MISSION_ITEM_REACHED, m.MissionItemReached(t=tel.t, seq=int(seq)))
        bus.publish(VEHICLE_ODOMETRY, m.VehicleOdometry(t=tel.t, x=tel.x, v=tel.v, R0=tel.R0, w0=tel.w0))
        bus.publish(VEHICLE_OUTPUTS, m.VehicleOutputs(t=tel.t, x_d=tel.x_d, v_d=tel.v_d, R0_d=tel.R0_d,
                                                      w_d=tel.w_d, ta_u=tel.ta_u, ta_spin=tel.ta_spin,
                                                      ta_angles=tel.ta_angles))
        store = V.mission_store
        geo = store.geo
        bus.publish(VEHICLE_STATUS, m.VehicleStatus(
            t=tel.t, armed=bool(tel.armed), nav_state=tel.nav_state, landed=bool(tel.landed),
            estimator_ok=bool(tel.estimator_ok), failsafe=tel.failsafe, battery_v=float(tel.battery_v),
            mission_current=int(tel.mission_current), mission_state=int(tel.mission_state),
            mission_count=store.count, mission_generation=store.generation, mission_max_items=store.max_items,
            geo_origin=np.array([geo.lat0, geo.lon0, geo.alt0]), home_enu=np.array(geo.home_enu, dtype=float),
            ground_z=float(store.model.ground_z)))
