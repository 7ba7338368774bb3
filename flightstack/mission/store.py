"""The mission store: the accepted mission, validation into a staging copy, and the swap on acceptance.

An upload is validated as a whole (items, plan, feasibility) before it replaces the stored mission;
a refused upload leaves the stored mission exactly as it was. The stack calls :meth:`MissionStore.start`
(or :meth:`to_trajectory`) when a mission starts. Thread-safe (one lock): the bridge's receive thread
validates and swaps while the stack's thread starts runs.
"""

from __future__ import annotations

import threading
import zlib
from dataclasses import dataclass

import numpy as np

from flightstack.mission.feasibility import FeasibilityReport, VehicleModel, check_plan
from flightstack.mission.geo import GeoFrame
from flightstack.mission.items import MissionItem, MissionResult, MissionType
from flightstack.mission.plan import MissionError, MissionLimits, MissionPlan, StartPose, plan_mission
from flightstack.mission.zones import ZoneStore
from flightstack.params import INT32, ParamDef
from flightstack.trajectory.pose import PoseTrajectory

__all__ = ["MissionCheck", "MissionStore", "validate", "PARAMS", "takeoff_land_refusal"]

#: the store's parameters (PX4's names and meanings)
PARAMS: list[ParamDef] = [
    ParamDef(
        "MIS_TKO_LAND_REQ",
        INT32,
        0,
        0,
        5,
        "",
        "Mission takeoff/landing items required: 0 none, 1 takeoff, 2 landing, 3 takeoff and landing, "
        "4 both or neither, 5 as 4 on the ground, a landing in the air",
        group="mission",
    ),
]


def takeoff_land_refusal(items: list[MissionItem], req: int, landed: bool = True) -> str:
    """Why a mission fails MIS_TKO_LAND_REQ ('' when it passes), PX4's meanings (MissionFeasibilityChecker
    ::checkTakeoffLandAvailable): 0 no requirement, 1 a takeoff item, 2 a landing item, 3 both, 4 both
    or neither, 5 as 4 when landed and a landing when in the air. A takeoff is MAV_CMD_NAV_TAKEOFF, a
    landing MAV_CMD_NAV_LAND (a return-to-launch item is not a landing item in PX4's check either)."""
    from flightstack.mission.items import MavCmd

    cmds = {int(it.command) for it in items}
    tko, land = int(MavCmd.NAV_TAKEOFF) in cmds, int(MavCmd.NAV_LAND) in cmds
    req = int(req)
    if req == 5:
        req = 4 if landed else 2
    if req == 1 and not tko:
        return "a takeoff item is required (MIS_TKO_LAND_REQ 1)"
    if req == 2 and not land:
        return "a landing item is required (MIS_TKO_LAND_REQ 2)"
    if req == 3 and not (tko and land):
        return "a takeoff and a landing item are required (MIS_TKO_LAND_REQ 3)"
    if req == 4 and tko != land:
        return "a takeoff and a landing item, or neither, are required (MIS_TKO_LAND_REQ 4)"
    return ""


@dataclass
class MissionCheck:
    """Outcome of a validation: ok, the MAV_MISSION_RESULT, a text naming the item and the limit, the
    offending item seq, the plan and the feasibility report. Unpacks as ``ok, text = check``."""

    ok: bool
    result: MissionResult
    text: str = ""
    seq: int | None = None
    plan: MissionPlan | None = None
    report: FeasibilityReport | None = None

    def __iter__(self):
        return iter((self.ok, self.text))


def validate(
    items: list[MissionItem],
    vehicle_model: VehicleModel,
    limits: MissionLimits | None = None,
    geo: GeoFrame | None = None,
    start: StartPose | None = None,
    start_time: float = 0.0,
    first_item: int = 0,
    fallback_start: StartPose | None = None,
) -> MissionCheck:
    """Plan and check ``items``: MAV_MISSION_ACCEPTED, or the error (malformed: the specific result;
    infeasible: MAV_MISSION_INVALID) with a text naming the item and the limit.

    ``start``: the vehicle's pose at the start. Without it (an upload): item 0 when it is a full pose
    at t = 0, else ``fallback_start`` (the vehicle's present pose), else standing at home.
    """
    limits = MissionLimits() if limits is None else limits
    geo = GeoFrame() if geo is None else geo
    if len(items) > limits.max_items:
        return MissionCheck(
            False, MissionResult.NO_SPACE, f"mission has {len(items)} items > {limits.max_items}"
        )
    if not items:
        return MissionCheck(True, MissionResult.ACCEPTED, "")
    if start is None:
        start = _nominal_start(items, geo, vehicle_model, fallback_start)
    try:
        plan = plan_mission(items, geo, limits, start, start_time, first_item)
    except MissionError as exc:
        return MissionCheck(False, exc.result, exc.text, exc.seq)
    rep = check_plan(plan, vehicle_model, limits, geo)
    plan.report = rep
    if not rep.ok:
        return MissionCheck(False, MissionResult.INVALID, f"infeasible: {rep.text}", rep.seq, plan, rep)
    return MissionCheck(True, MissionResult.ACCEPTED, "", None, plan, rep)


def _nominal_start(
    items: list[MissionItem], geo: GeoFrame, model: VehicleModel, fallback: StartPose | None = None
) -> StartPose:
    """The start a plan is checked from at upload: item 0 itself when it is a full pose at t = 0,
    else standing at home."""
    from flightstack import frames
    from flightstack.mission.items import MavCmd

    it = items[0]
    if it.command == MavCmd.WAYPOINT_USER_1 and it.param1 == 0.0:
        try:
            x = geo.item_to_enu(it.frame, it.x, it.y, it.z)
            R = frames.R0_from_h_deg(np.array([it.param4, it.param3, it.param2], dtype=float))
            if np.all(np.isfinite(x)) and np.all(np.isfinite(R)):
                return StartPose(x, R)
        except ValueError:
            pass
    if fallback is not None:
        return fallback
    return StartPose.ground(geo, model.ground_z)


def plan_id(items: list[MissionItem]) -> int:
    """A 32-bit id of a mission's content (MISSION_ACK / MISSION_CURRENT opaque id); 0 for none."""
    if not items:
        return 0
    h = 0
    for it in items:
        rec = (
            f"{it.seq},{it.frame},{it.command},{it.param1!r},{it.param2!r},{it.param3!r},{it.param4!r},"
            f"{it.x!r},{it.y!r},{it.z!r},{it.autocontinue}"
        )
        h = zlib.crc32(rec.encode(), h)
    return h or 1


class MissionStore:
    """The vehicle's mission (MAV_MISSION_TYPE_MISSION), with its geofence (``fence``) and rally
    points (``rally``), the two other mission types (flightstack.mission.zones.ZoneStore).

    model: VehicleModel for the feasibility check; params: a ParamStore (limits are read from it at
    each validation; None -> MissionLimits defaults); geo: the GeoFrame (origin and home) shared with
    the bridge and the stack.
    """

    def __init__(
        self,
        model: VehicleModel | None = None,
        params: object = None,
        geo: GeoFrame | None = None,
        max_items: int = 1000,
    ) -> None:
        self.model = VehicleModel() if model is None else model
        self.params = params
        self.geo = GeoFrame() if geo is None else geo
        self.max_items = max_items
        self._lock = threading.RLock()
        self._items: tuple[MissionItem, ...] = ()
        self._id = 0
        self._current = 0
        self._report: FeasibilityReport | None = None
        # counts the stored missions (each accepted upload, each clear): a new mission restarts the
        # progress report (PX4 resets its mission_result: not started, nothing reached), even when
        # its content (plan_id) is the same as before
        self._generation = 0
        self.fence = ZoneStore(MissionType.FENCE, self.geo)
        self.rally = ZoneStore(MissionType.RALLY, self.geo)

    def of_type(self, mission_type: int):
        """The store of a MAV_MISSION_TYPE: this one (MISSION), ``fence`` or ``rally``."""
        return {MissionType.MISSION: self, MissionType.FENCE: self.fence, MissionType.RALLY: self.rally}[
            MissionType(mission_type)]

    def limits(self) -> MissionLimits:
        if self.params is None:
            return MissionLimits(max_items=self.max_items)
        L = MissionLimits.from_params(self.params)
        return MissionLimits(**{**L.__dict__, "max_items": self.max_items})

    # ------------------------------------------------------------------------------ the mission
    @property
    def items(self) -> tuple[MissionItem, ...]:
        with self._lock:
            return self._items

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def plan_id(self) -> int:
        with self._lock:
            return self._id

    @property
    def generation(self) -> int:
        """How many missions have been stored (accepted uploads and clears) so far."""
        with self._lock:
            return self._generation

    @property
    def current(self) -> int:
        with self._lock:
            return self._current

    @property
    def report(self) -> FeasibilityReport | None:
        with self._lock:
            return self._report

    def validate(
        self,
        items: list[MissionItem],
        start: StartPose | None = None,
        fallback_start: StartPose | None = None,
        landed: bool = True,
    ) -> MissionCheck:
        """Validate without storing (the staging check): MIS_TKO_LAND_REQ (``landed``: the vehicle on
        the ground, for its value 5), then the items, the plan and its feasibility."""
        if items and self.params is not None and "MIS_TKO_LAND_REQ" in self.params:
            why = takeoff_land_refusal(list(items), int(self.params["MIS_TKO_LAND_REQ"]), landed)
            if why:
                return MissionCheck(False, MissionResult.INVALID, why)
        chk = validate(
            list(items), self.model, self.limits(), self.geo, start, fallback_start=fallback_start
        )
        if chk.ok and chk.plan is not None:
            # PX4's feasibility check (MissionFeasibilityChecker::checkGeofence): every item's position
            # inside the fence plan's zones
            zones = self.fence.zones
            for wp, seq in zip(chk.plan.waypoints, chk.plan.knot_seq, strict=True):
                why = zones.breach(wp.x) if seq >= 0 else ""
                if why:
                    return MissionCheck(False, MissionResult.INVALID,
                                        f"item {seq}: outside the geofence ({why})", seq)
        return chk

    def replace(
        self,
        items: list[MissionItem],
        start: StartPose | None = None,
        fallback_start: StartPose | None = None,
        landed: bool = True,
    ) -> MissionCheck:
        """Validate ``items`` and, only if accepted, make them the stored mission (current = 0)."""
        items = [it for it in items]
        chk = self.validate(items, start, fallback_start, landed)
        self.commit(items, chk)
        return chk

    def commit(self, items: list[MissionItem], chk: MissionCheck) -> bool:
        """Make ``items`` the stored mission (current = 0) if ``chk``, their check (:meth:`validate`,
        possibly made on another thread), accepted them; else keep the stored one. True if stored."""
        if not chk.ok:
            return False
        with self._lock:
            self._items = tuple(items)
            self._id = plan_id(items)
            self._current = 0
            self._report = chk.report
            self._generation += 1
        return True

    def clear(self) -> None:
        with self._lock:
            self._items = ()
            self._id = 0
            self._current = 0
            self._report = None
            self._generation += 1

    def set_current(self, seq: int) -> tuple[bool, str]:
        with self._lock:
            if not 0 <= seq < max(len(self._items), 1) or not self._items:
                return False, f"mission item {seq} does not exist ({len(self._items)} items)"
            self._current = int(seq)
            return True, ""

    # -------------------------------------------------------------------------------- running
    def start(self, start: StartPose, start_time: float, first_item: int | None = None) -> MissionPlan:
        """Plan and check a run from ``first_item`` (default: the current item) at the vehicle's pose.

        Raises MissionError (result and text) if there is no mission or the run is malformed or
        infeasible from this start.
        """
        with self._lock:
            items = list(self._items)
            first = self._current if first_item is None else int(first_item)
        if not items:
            raise MissionError(MissionResult.ERROR, "no mission uploaded")
        chk = validate(items, self.model, self.limits(), self.geo, start, start_time, first)
        if not chk.ok:
            raise MissionError(chk.result, chk.text, chk.seq)
        assert chk.plan is not None
        return chk.plan

    def to_trajectory(
        self, start: StartPose, start_time: float, first_item: int | None = None
    ) -> PoseTrajectory:
        """The run's PoseTrajectory (see :meth:`start`)."""
        return self.start(start, start_time, first_item).trajectory
