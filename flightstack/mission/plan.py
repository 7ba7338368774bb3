"""Mission items -> full-pose waypoints -> a minimum-snap PoseTrajectory (docs/mavlink.md, Missions).

Supported items (anything else is refused with MAV_MISSION_UNSUPPORTED):

- MAV_CMD_WAYPOINT_USER_1 (31000), the full-pose waypoint: param1 arrival time [s from the mission's
  start, takeoff included], param2 roll, param3 pitch, param4 yaw [deg] (ZYX angles of FRD in NED,
  Appendix A.6's h), x/y/z in the item's frame. The vehicle stops at it (zero velocity, acceleration and
  jerk, as A.6). Its yaw is unwrapped: the vehicle turns by the difference to the previous waypoint's
  yaw, in that direction, even for exactly 180 deg; only the first full-pose item of a run is shifted by
  a whole number of turns to lie within 180 deg of the yaw the vehicle has then.
- MAV_CMD_NAV_WAYPOINT (16): position and yaw (param4 [deg], NaN keeps the yaw; the shortest turn);
  roll and pitch level. param1 hold time [s]: 0 flies through (free derivatives), > 0 stops and waits.
- MAV_CMD_NAV_TAKEOFF (22): climb to z (x, y unset -> the present horizontal position), level, param4
  yaw (already as high or higher: reached at once). MAV_CMD_NAV_LAND (21): fly level to above x, y
  (unset -> here) and land there (the mission's trajectory ends above the spot; the stack's land mode
  descends). MAV_CMD_NAV_LOITER_TIME (19): go to
  x, y, z (unset -> here) and wait param1 s. MAV_CMD_NAV_RETURN_TO_LAUNCH (20): the mission ends and
  the vehicle returns as in RTL mode (RTL_RETURN_ALT, RTL_DESCEND_ALT, RTL_LAND_DELAY), as PX4 hands
  a mission's return item to its RTL mode. MAV_CMD_DO_CHANGE_SPEED (178): param1 speed type (0/1
  horizontal, 2 climb, 3 descent), param2 speed [m/s] for the untimed segments that follow. Items
  after a land or return are refused.

"Unset" x, y: NaN, or lat = lon = 0 in a global frame (as PX4). Untimed segments last

    T = max(T_min, 2.1875 d_xy / v_xy, 2.1875 d_up / v_up, 2.1875 d_down / v_down,
            sqrt(7.513 d / a_max), 2.1875 max|dh| / w_max)

where 2.1875 = 35/16 and 7.513 are the peak speed and acceleration of a rest-to-rest minimum-snap
segment of length 1 and duration 1 (speeds: PX4's cruise speeds MPC_XY_CRUISE, MPC_Z_V_AUTO_UP/DN,
each capped by its MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN; MPC_ACC_HOR; angle rate MPC_YAWRAUTO_MAX).
The run starts at the vehicle's pose at the start time; a timed item at t = 0
must coincide with it (within NAV_ACC_RAD and 10 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightstack import frames
from flightstack.mission.geo import GeoFrame
from flightstack.mission.items import (
    GLOBAL_FRAMES,
    LOCAL_FRAMES,
    MavCmd,
    MissionItem,
    MissionResult,
)
from flightstack.params import INT32, REAL32, ParamDef
from flightstack.trajectory.pose import PoseTrajectory, PoseWaypoint

__all__ = [
    "PARAMS",
    "MissionLimits",
    "StartPose",
    "MissionError",
    "MissionPlan",
    "plan_mission",
    "check_item",
    "MissionProgress",
    "PEAK_SPEED",
    "PEAK_ACCEL",
]

PEAK_SPEED = 35.0 / 16.0  # rest-to-rest minimum-snap peak speed, in d / T
PEAK_ACCEL = 7.513  # its peak acceleration, in d / T^2
START_ATT_TOL_DEG = 10.0  # a t = 0 item may differ this much in attitude from the vehicle
_NAV = {
    MavCmd.NAV_WAYPOINT,
    MavCmd.NAV_LOITER_TIME,
    MavCmd.NAV_RETURN_TO_LAUNCH,
    MavCmd.NAV_LAND,
    MavCmd.NAV_TAKEOFF,
    MavCmd.WAYPOINT_USER_1,
}
_SUPPORTED = _NAV | {MavCmd.DO_CHANGE_SPEED}

#: the planner's parameters (PX4's names and meanings; MissionLimits.from_params reads them)
PARAMS: list[ParamDef] = [
    ParamDef("MPC_XY_CRUISE", REAL32, 1.0, 0.05, 20.0, "m/s", "Horizontal cruise speed of missions",
             group="mission"),
    ParamDef("MPC_Z_V_AUTO_UP", REAL32, 0.5, 0.05, 8.0, "m/s", "Climb speed of missions", group="mission"),
    ParamDef("MPC_Z_V_AUTO_DN", REAL32, 0.5, 0.05, 4.0, "m/s", "Descent speed of missions", group="mission"),
    ParamDef("MPC_ACC_HOR", REAL32, 1.0, 0.05, 10.0, "m/s^2", "Acceleration for mission timing",
             group="mission"),
    ParamDef("MPC_YAWRAUTO_MAX", REAL32, 30.0, 1.0, 360.0, "deg/s",
             "Attitude-angle rate (yaw, pitch, roll) for mission timing", group="mission"),
    ParamDef("NAV_ACC_RAD", REAL32, 0.25, 0.01, 10.0, "m", "Acceptance radius of a waypoint",
             group="mission"),
    ParamDef("TRI_MIS_MARGIN", REAL32, 0.8, 0.1, 1.0, "",
             "Fraction of thrust, torque and gimbal limits a mission may use", group="mission"),
    ParamDef(
        "MPC_YAW_MODE",
        INT32,
        0,
        0,
        5,
        "",
        "Heading of a position item whose yaw is NaN (PX4's meanings): 0 towards the waypoint, 1 towards "
        "home, 2 away from home, 3 along the trajectory, 4 towards the waypoint, turning first, 5 fixed",
        group="mission",
    ),
]


class MissionError(ValueError):
    """A mission refused: ``result`` (MAV_MISSION_RESULT), ``seq`` (the item, or None) and the text."""

    def __init__(self, result: int, text: str, seq: int | None = None) -> None:
        super().__init__(text)
        self.result = MissionResult(result)
        self.text = text
        self.seq = seq


@dataclass(frozen=True)
class MissionLimits:
    """Limits for timing and checking (PX4 parameter names in brackets).

    v_xy [MPC_XY_CRUISE], v_up [MPC_Z_V_AUTO_UP], v_down [MPC_Z_V_AUTO_DN] m/s (each capped by
    MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / _DN, as PX4); acc [MPC_ACC_HOR]
    m/s^2; ang_rate [MPC_YAWRAUTO_MAX] deg/s; acc_rad [NAV_ACC_RAD] m; gf_hor [GF_MAX_HOR_DIST],
    gf_ver [GF_MAX_VER_DIST] m (0: off); margin [TRI_MIS_MARGIN] fraction of the actuator limits a
    mission may use; min_segment s; max_items.
    """

    v_xy: float = 1.0
    v_up: float = 0.5
    v_down: float = 0.5
    acc: float = 1.0
    ang_rate: float = 30.0
    acc_rad: float = 0.25
    gf_hor: float = 20.0
    gf_ver: float = 10.0
    margin: float = 0.8
    min_segment: float = 1.0
    max_items: int = 1000
    yaw_mode: int = 0  # MPC_YAW_MODE

    @classmethod
    def from_params(cls, p: object) -> MissionLimits:
        """From a ParamStore (or any mapping with the PX4 names)."""
        return cls(
            v_xy=min(float(p["MPC_XY_CRUISE"]), float(p["MPC_XY_VEL_MAX"])),
            v_up=min(float(p["MPC_Z_V_AUTO_UP"]), float(p["MPC_Z_VEL_MAX_UP"])),
            v_down=min(float(p["MPC_Z_V_AUTO_DN"]), float(p["MPC_Z_VEL_MAX_DN"])),
            acc=float(p["MPC_ACC_HOR"]),
            ang_rate=float(p["MPC_YAWRAUTO_MAX"]),
            acc_rad=float(p["NAV_ACC_RAD"]),
            gf_hor=float(p["GF_MAX_HOR_DIST"]),
            gf_ver=float(p["GF_MAX_VER_DIST"]),
            margin=float(p["TRI_MIS_MARGIN"]),
            yaw_mode=int(p["MPC_YAW_MODE"]) if "MPC_YAW_MODE" in p else 0,
        )


@dataclass(frozen=True)
class StartPose:
    """The vehicle's pose when a run starts: x (3,) ENU [m], R0 (3, 3) ^I R_0."""

    x: np.ndarray
    R0: np.ndarray

    @classmethod
    def ground(cls, geo: GeoFrame, ground_z: float = 0.0965) -> StartPose:
        """Standing level at home, facing north."""
        return cls(geo.home_enu + np.array([0.0, 0.0, ground_z]), np.eye(3))


@dataclass
class MissionPlan:
    """A run of a mission: waypoints (absolute times), the item each knot reaches and the trajectory.

    knot_seq[k]: item seq reached at knot k (-1: the start, or an extra knot of a hold);
    item_time: relative arrival time [s] of every item of the run (DO items: when they take effect);
    final_action: "hold", "land" or "rtl" (the RTL mode's return) once the trajectory ends;
    start_time [s] (stack clock).
    """

    waypoints: list[PoseWaypoint]
    knot_seq: list[int]
    item_time: dict[int, float]
    final_action: str
    start_time: float
    first_item: int
    trajectory: PoseTrajectory
    report: object = None
    knot_stop: list[bool] = field(default_factory=list)
    #: acceptance radius [m] of each knot: the item's param2 when > 0 (a position item), else NAV_ACC_RAD
    knot_acc_rad: list[float] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.trajectory.t_end - self.trajectory.t_start

    def segment_item(self, k: int) -> int:
        """Item seq of segment k (the item the segment flies to; skips hold knots)."""
        for j in range(k + 1, len(self.knot_seq)):
            if self.knot_seq[j] >= 0:
                return self.knot_seq[j]
        return self.knot_seq[-1]


def _finite(v: float) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


def _unset_xy(it: MissionItem) -> bool:
    if not (_finite(it.x) and _finite(it.y)):
        return True
    return it.frame in GLOBAL_FRAMES and it.x == 0.0 and it.y == 0.0


def check_item(it: MissionItem) -> None:
    """Per-item checks done as each item arrives: frame, command and parameter validity.

    Raises MissionError with MAV_MISSION_UNSUPPORTED_FRAME, UNSUPPORTED or INVALID_PARAMn.
    """
    s = it.seq
    try:
        cmd = MavCmd(it.command)
    except ValueError:
        raise MissionError(
            MissionResult.UNSUPPORTED, f"item {s}: command {it.command} unsupported", s
        ) from None
    if cmd == MavCmd.DO_CHANGE_SPEED:
        if not _finite(it.param2):
            raise MissionError(MissionResult.INVALID_PARAM2, f"item {s}: speed must be finite", s)
        return
    if it.frame not in GLOBAL_FRAMES | LOCAL_FRAMES:
        raise MissionError(MissionResult.UNSUPPORTED_FRAME, f"item {s}: frame {it.frame} unsupported", s)
    needs_xy = cmd in (MavCmd.NAV_WAYPOINT, MavCmd.WAYPOINT_USER_1)
    if needs_xy:
        if not _finite(it.x):
            raise MissionError(MissionResult.INVALID_PARAM5_X, f"item {s}: x must be finite", s)
        if not _finite(it.y):
            raise MissionError(MissionResult.INVALID_PARAM6_Y, f"item {s}: y must be finite", s)
    if it.frame in GLOBAL_FRAMES:
        if _finite(it.x) and not -90.0 <= it.x <= 90.0:
            raise MissionError(MissionResult.INVALID_PARAM5_X, f"item {s}: latitude {it.x} out of range", s)
        if _finite(it.y) and not -180.0 <= it.y <= 180.0:
            raise MissionError(MissionResult.INVALID_PARAM6_Y, f"item {s}: longitude {it.y} out of range", s)
    if cmd not in (MavCmd.NAV_LAND, MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_LOITER_TIME) and not _finite(
        it.z
    ):
        raise MissionError(MissionResult.INVALID_PARAM7, f"item {s}: z must be finite", s)
    if cmd == MavCmd.WAYPOINT_USER_1:
        if not _finite(it.param1) or it.param1 < 0.0:
            raise MissionError(
                MissionResult.INVALID_PARAM1,
                f"item {s}: arrival time must be finite and >= 0, got {it.param1}",
                s,
            )
        for k, res in (
            (2, MissionResult.INVALID_PARAM2),
            (3, MissionResult.INVALID_PARAM3),
            (4, MissionResult.INVALID_PARAM4),
        ):
            v = getattr(it, f"param{k}")
            if not _finite(v):
                raise MissionError(
                    res, f"item {s}: param{k} ({('roll', 'pitch', 'yaw')[k - 2]}) must be finite", s
                )
    if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
        p1 = it.param1
        if _finite(p1) and p1 < 0.0 or (cmd == MavCmd.NAV_LOITER_TIME and not _finite(p1)):
            raise MissionError(MissionResult.INVALID_PARAM1, f"item {s}: time must be >= 0, got {p1}", s)
    if cmd != MavCmd.WAYPOINT_USER_1 and not (math.isnan(it.param4) or _finite(it.param4)):
        raise MissionError(MissionResult.INVALID_PARAM4, f"item {s}: yaw must be finite or NaN", s)


def _h_of(R0: np.ndarray) -> np.ndarray:
    return frames.h_deg_from_R0(R0)


def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _att_angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _segment_time(
    x0: np.ndarray,
    h0: np.ndarray,
    x1: np.ndarray,
    h1: np.ndarray,
    L: MissionLimits,
    v_xy: float,
    v_up: float,
    v_down: float,
) -> float:
    d = x1 - x0
    dxy = float(math.hypot(d[0], d[1]))
    dz = float(d[2])
    dist = float(np.linalg.norm(d))
    dang = float(np.max(np.abs(h1 - h0)))
    T = max(
        L.min_segment,
        PEAK_SPEED * dxy / v_xy,
        PEAK_SPEED * max(dz, 0.0) / v_up,
        PEAK_SPEED * max(-dz, 0.0) / v_down,
        math.sqrt(PEAK_ACCEL * dist / L.acc),
        PEAK_SPEED * dang / L.ang_rate,
    )
    return T


def plan_mission(
    items: list[MissionItem],
    geo: GeoFrame,
    limits: MissionLimits,
    start: StartPose,
    start_time: float = 0.0,
    first_item: int = 0,
) -> MissionPlan:
    """The run of ``items`` from ``first_item``, starting at ``start`` at ``start_time`` (see module doc).

    Raises MissionError (with the MAV_MISSION_RESULT and the item) for a malformed mission. Does not
    check feasibility (flightstack.mission.feasibility does).
    """
    if not items:
        raise MissionError(MissionResult.ERROR, "mission is empty")
    for k, it in enumerate(items):
        if it.seq != k:
            raise MissionError(MissionResult.INVALID_SEQUENCE, f"item {k} has seq {it.seq}", k)
        check_item(it)
    if not 0 <= first_item < len(items):
        raise MissionError(
            MissionResult.INVALID_SEQUENCE, f"first item {first_item} not in 0..{len(items) - 1}"
        )
    run = items[first_item:]
    # time base of a run started mid-mission: timed items count from the previous item's nominal arrival
    t_base = 0.0
    if first_item > 0:
        nominal = plan_mission(items, geo, limits, StartPose.ground(geo), 0.0, 0)
        t_base = nominal.item_time.get(first_item - 1, 0.0)

    x_cur = np.array(start.x, dtype=float)
    h_cur = _h_of(start.R0)
    R_start = np.array(start.R0, dtype=float)
    t_cur = 0.0
    knots: list[tuple[float, np.ndarray, np.ndarray, bool, int]] = [
        (0.0, x_cur.copy(), h_cur.copy(), True, -1)
    ]
    acc_rad: list[float] = [limits.acc_rad]  # per knot
    item_time: dict[int, float] = {}
    v_xy, v_up, v_down = limits.v_xy, limits.v_up, limits.v_down
    yaw_offset: float | None = None
    final_action = "hold"
    ended_by: int | None = None

    def add(T: float, x: np.ndarray, h: np.ndarray, stop: bool, seq: int,
            radius: float | None = None) -> None:
        nonlocal t_cur, x_cur, h_cur
        t_cur = t_cur + T
        knots.append((t_cur, x.copy(), h.copy(), stop, seq))
        acc_rad.append(limits.acc_rad if radius is None else radius)
        x_cur, h_cur = x.copy(), h.copy()

    def target_xyz(it: MissionItem, keep_z: bool = False) -> np.ndarray:
        if _unset_xy(it):
            cx, cy, _ = geo.enu_to_item(it.frame, x_cur)
        else:
            cx, cy = it.x, it.y
        if keep_z or not _finite(it.z):
            _, _, cz = geo.enu_to_item(it.frame, x_cur)
        else:
            cz = it.z
        x = geo.item_to_enu(it.frame, cx, cy, cz)
        if keep_z or not _finite(it.z):
            x[2] = x_cur[2]
        return x

    def bearing(a: np.ndarray, b: np.ndarray) -> float | None:
        """The NED yaw [deg] of the horizontal line from a to b (ENU x east, y north: atan2(east,
        north)); None when they are within NAV_ACC_RAD of each other (no direction to face: PX4 keeps
        the heading there too)."""
        d = b - a
        if math.hypot(d[0], d[1]) <= limits.acc_rad:
            return None
        return math.degrees(math.atan2(d[0], d[1]))

    def yaw_to(param4: float, x1: np.ndarray | None = None) -> float:
        """The item's yaw, unwrapped to the shortest turn from the present one. NaN: MPC_YAW_MODE
        (PX4's meanings) for a position item (x1 given), else the present yaw: 0 and 4 towards the
        waypoint, 3 along the trajectory (the same on the straight leg of a knot-to-knot segment), 1
        towards home and 2 away from home (from the waypoint), 5 fixed."""
        if not _finite(param4):
            mode = int(limits.yaw_mode)
            yaw = None
            if x1 is not None and mode in (0, 3, 4):
                yaw = bearing(x_cur, x1)
            elif x1 is not None and mode == 1:
                yaw = bearing(x1, geo.home_enu)
            elif x1 is not None and mode == 2:
                yaw = bearing(geo.home_enu, x1)
            if yaw is None:
                return float(h_cur[0])
            param4 = yaw
        return float(h_cur[0] + _wrap180(param4 - h_cur[0]))

    for it in run:
        s = it.seq
        if ended_by is not None:
            raise MissionError(
                MissionResult.UNSUPPORTED,
                f"item {s}: follows the landing of item {ended_by} (the mission ends there)",
                s,
            )
        cmd = MavCmd(it.command)
        if cmd == MavCmd.DO_CHANGE_SPEED:
            v = it.param2
            if v > 0.0:
                kind = int(it.param1) if _finite(it.param1) else 1
                if kind in (0, 1):
                    v_xy = v
                elif kind == 2:
                    v_up = v
                elif kind == 3:
                    v_down = v
            item_time[s] = t_cur
            continue
        if cmd == MavCmd.WAYPOINT_USER_1:
            x1 = geo.item_to_enu(it.frame, it.x, it.y, it.z)
            yaw = float(it.param4)
            if yaw_offset is None:
                yaw_offset = 360.0 * round((h_cur[0] - yaw) / 360.0)
            h1 = np.array([yaw + yaw_offset, it.param3, it.param2], dtype=float)
            t1 = float(it.param1) - t_base
            if t1 <= 1e-9 and len(knots) == 1:
                # a timed item at the run's start: it must be where the vehicle is
                dist = float(np.linalg.norm(x1 - knots[0][1]))
                if dist > limits.acc_rad:
                    raise MissionError(
                        MissionResult.INVALID,
                        f"item {s}: at t = 0 s but {dist:.2f} m from the vehicle "
                        f"(NAV_ACC_RAD {limits.acc_rad:g} m)",
                        s,
                    )
                ang = _att_angle_deg(frames.R0_from_h_deg(h1), R_start)
                if ang > START_ATT_TOL_DEG:
                    raise MissionError(
                        MissionResult.INVALID,
                        f"item {s}: at t = 0 s but its attitude is {ang:.0f} deg from the "
                        f"vehicle's (> {START_ATT_TOL_DEG:g} deg step)",
                        s,
                    )
                h0 = knots[0][2].copy()
                h0[0] = h1[0] + _wrap180(h0[0] - h1[0])
                knots[0] = (0.0, knots[0][1], h0, True, s)
                h_cur = h0
                item_time[s] = 0.0
                continue
            if t1 <= t_cur + 1e-6:
                raise MissionError(
                    MissionResult.INVALID_PARAM1,
                    f"item {s}: arrival time {it.param1:g} s is not after the previous item's "
                    f"({t_cur + t_base:.2f} s)",
                    s,
                )
            add(t1 - t_cur, x1, h1, True, s)
        elif cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LOITER_TIME):
            x1 = target_xyz(it)
            positional = cmd != MavCmd.NAV_TAKEOFF  # a takeoff climbs holding its heading, as PX4's
            h1 = np.array([yaw_to(it.param4, x1 if positional else None), 0.0, 0.0])
            if cmd == MavCmd.NAV_TAKEOFF and x1[2] <= x_cur[2] + 0.05:
                item_time[s] = t_cur  # already at or above the takeoff altitude: reached (as PX4)
                continue
            hold = 0.0
            if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME) and _finite(it.param1):
                hold = float(it.param1)
            stop = cmd != MavCmd.NAV_WAYPOINT or hold > 0.0
            # PX4's acceptance radius: the waypoint's param2 when set (> 0), else NAV_ACC_RAD
            radius = float(it.param2) if cmd == MavCmd.NAV_WAYPOINT and _finite(it.param2) \
                and it.param2 > 0.0 else None
            if positional and not _finite(it.param4) and limits.yaw_mode == 4 and h1[0] != h_cur[0]:
                # MPC_YAW_MODE 4: turn towards the waypoint on the spot first, then fly the leg
                add(_segment_time(x_cur, h_cur, x_cur, h1, limits, v_xy, v_up, v_down), x_cur, h1, True, -1)
            T = _segment_time(x_cur, h_cur, x1, h1, limits, v_xy, v_up, v_down)
            if cmd == MavCmd.NAV_LOITER_TIME and float(np.linalg.norm(x1 - x_cur)) < 1e-6 and len(knots) > 1:
                T = 0.0  # loiter here: only the wait
            T_turn = PEAK_SPEED * abs(float(h1[0] - h_cur[0])) / limits.ang_rate
            if (positional and not _finite(it.param4) and limits.yaw_mode in (0, 3) and T > 0.0
                    and limits.min_segment <= T_turn <= T - limits.min_segment):
                # MPC_YAW_MODE 0 / 3 as PX4 flies them: the heading turns towards the waypoint at the
                # start of the leg (at MPC_YAWRAUTO_MAX), not over the whole leg (a turn shorter than a
                # segment's minimum is spread over the leg); the knot where the turn
                # ends lies where the leg's rest-to-rest profile is then (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7)
                f = T_turn / T
                frac = f**4 * (35.0 - 84.0 * f + 70.0 * f * f - 20.0 * f**3)
                add(T_turn, x_cur + frac * (x1 - x_cur), h1, False, -1, radius)
                T -= T_turn
            if T > 0.0:
                add(T, x1, h1, stop, s, radius)
            if hold > 0.0:
                add(hold, x1, h1, True, -1 if T > 0.0 else s, radius)
        elif cmd == MavCmd.NAV_LAND:
            x1 = target_xyz(it, keep_z=True)
            h1 = np.array([yaw_to(it.param4), 0.0, 0.0])
            add(_segment_time(x_cur, h_cur, x1, h1, limits, v_xy, v_up, v_down), x1, h1, True, s)
            final_action = "land"
            ended_by = s
        elif cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            # the return is the RTL mode's (its climb, descent and landing delay), not a mission leg
            final_action = "rtl"
            ended_by = s
        if s not in item_time:
            item_time[s] = t_cur
    if len(knots) == 1:
        # nothing to fly (a lone t = 0 item or only DO items): hold the start pose briefly
        add(limits.min_segment, knots[0][1], knots[0][2], True, -1)

    wps: list[PoseWaypoint] = []
    z3 = np.zeros(3)
    for t, x, h, stop, _ in knots:
        if stop:
            wps.append(
                PoseWaypoint(t=start_time + t, x=x, h=h, v=z3, a=z3, j=z3, h_dot=z3, h_ddot=z3, h_dddot=z3)
            )
        else:
            wps.append(PoseWaypoint(t=start_time + t, x=x, h=h))
    try:
        traj = PoseTrajectory.from_waypoints(wps)
    except ValueError as exc:
        raise MissionError(MissionResult.ERROR, f"trajectory: {exc}") from None
    return MissionPlan(
        waypoints=wps,
        knot_seq=[k[4] for k in knots],
        item_time=item_time,
        final_action=final_action,
        start_time=start_time,
        first_item=first_item,
        trajectory=traj,
        knot_stop=[k[3] for k in knots],
        knot_acc_rad=acc_rad,
    )


class MissionProgress:
    """MISSION_CURRENT / MISSION_ITEM_REACHED bookkeeping of a run on the stack's clock.

    ``update(t, x)`` returns the item seqs newly reached: a knot is reached when its time has come and
    the vehicle (x (3,) ENU [m]) is within ``acc_rad`` of it, or at the latest when the next knot's time
    has come (a lagging vehicle does not stall the bookkeeping). ``current`` is the item flown to next;
    ``done`` is True once every knot is reached and the trajectory has ended.
    """

    def __init__(self, plan: MissionPlan, acc_rad: float) -> None:
        self.plan = plan
        self.acc_rad = float(acc_rad)
        self._times = [wp.t for wp in plan.waypoints]
        self._next = 0
        self.reached: list[int] = []
        self.current = plan.first_item

    def update(self, t: float, x: np.ndarray) -> list[int]:
        out: list[int] = []
        n = len(self._times)
        while self._next < n:
            k = self._next
            if t < self._times[k] - 1e-9:
                break
            radii = self.plan.knot_acc_rad
            rad = radii[k] if k < len(radii) else self.acc_rad
            near = float(np.linalg.norm(np.asarray(x) - self.plan.waypoints[k].x)) <= rad
            late = k + 1 < n and t >= self._times[k + 1]
            final_late = k + 1 == n and t >= self._times[k] + 5.0
            if not (near or late or final_late):
                break
            seq = self.plan.knot_seq[k]
            if seq >= 0 and seq not in self.reached:
                self.reached.append(seq)
                out.append(seq)
            self._next += 1
        for j in range(self._next, n):
            if self.plan.knot_seq[j] >= 0:
                self.current = self.plan.knot_seq[j]
                break
        return out

    @property
    def done(self) -> bool:
        return self._next >= len(self._times)
