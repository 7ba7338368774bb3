"""The navigator's runtime: which pose the vehicle flies in each navigation mode (PX4's navigator).

``Navigator`` answers the mode requests of the commander's clients (the MAVLink bridge, the
stack's own automation): take off, land, return, hold, offboard, mission, and turns them into
the pose setpoint of the moment (``setpoint(t)``). The commander is above it: arming and every
failsafe are the commander's (flightstack.commander); the navigator flies the mode a failsafe decided
(``Commander.take_request``, at each ``update``) and reports a takeoff climb's end, whose failure the
commander decides. It holds the trajectory being flown and what
follows it, the offboard setpoint, and the mission run's progress (MISSION_CURRENT /
MISSION_ITEM_REACHED). The vehicle's estimated pose comes in through ``observe``; everything runs
on the stack's clock. Frames: ENU, body RFU.

Every setpoint leaves through the shaper (flightstack.navigator.shaper): hold points, offboard
setpoints, takeoff / land / return / mission trajectories are its references, and what the pose law
flies is the shaped, feasible pose (limits min(parameter, derived envelope)). A mode change in flight
starts from the shaped pose, with its velocity; a hold in flight holds the shaped braking point.
Offboard setpoints outside the geofence or the reachable attitude set (tilt above TRI_TILT_MAX) are
refused: the last accepted one stays, and a STATUSTEXT says why (at most one per
``REFUSE_TEXT_PERIOD`` seconds per reason, so a 20 Hz stream does not flood the link).
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from flightstack.commander import Commander, LandState
from flightstack.mission import MissionError, MissionProgress, MissionStore, StartPose
from flightstack.mission.items import MavCmd
from flightstack.msg.messages import ArmingState, NavState
from flightstack.navigator.modes import hold_setpoint, transition
from flightstack.navigator.shaper import SetpointShaper, ShapeLimits, derived_limits, limits_from_params
from flightstack.params import REAL32, ParamDef, ParamStore
from flightstack.trajectory.pose import PoseSetpoint, PoseTrajectory

__all__ = ["Navigator", "Result", "PARAMS"]

#: the return's parameters (PX4's names and meanings; defaults for a vehicle flown in a lab, inside
#: GF_MAX_VER_DIST 10 m, where PX4's 60 m / 30 m would leave the geofence)
PARAMS: list[ParamDef] = [
    ParamDef("RTL_RETURN_ALT", REAL32, 1.0, 0.0, 100.0, "m",
             "Return altitude above home: climb to it first when lower (higher: return at the present "
             "altitude)", group="return"),
    ParamDef("RTL_DESCEND_ALT", REAL32, 1.0, 0.0, 100.0, "m",
             "Above home, descend to this altitude (at most the return altitude) before the landing delay",
             group="return"),
    ParamDef("RTL_LAND_DELAY", REAL32, 0.0, -1.0, 300.0, "s",
             "Hover above home this long before landing (-1: hover until told otherwise)", group="return"),
]

Result = tuple[bool, str]


REFUSE_TEXT_PERIOD = 2.0  # [s] between two STATUSTEXTs of the same refusal
_NAV_COMMANDS = {int(MavCmd.NAV_WAYPOINT), int(MavCmd.NAV_LOITER_TIME), int(MavCmd.NAV_RETURN_TO_LAUNCH),
                 int(MavCmd.NAV_LAND), int(MavCmd.NAV_TAKEOFF), int(MavCmd.WAYPOINT_USER_1)}


@dataclasses.dataclass
class _Target:
    """A position to check against the geofence (``Navigator._refusal``)."""

    x: np.ndarray
    R_d: np.ndarray | None = None


class Navigator:
    """Mode requests -> pose setpoints (see module doc). Thread-safe (one re-entrant lock)."""

    def __init__(self, commander: Commander, params: ParamStore, mission_store: MissionStore,
                 ground_z: float = 0.0965) -> None:
        self.commander = commander
        self.params = params
        self.mission_store = mission_store
        self.ground_z = float(ground_z)
        self.lock = threading.RLock()
        self.t = 0.0
        self.x = np.zeros(3)
        self.v = np.zeros(3)
        self.R0 = np.eye(3)
        self.traj: PoseTrajectory | None = None
        self.after = "hold"  # what follows the trajectory: hold / land / landed
        self.takeoff_climb = 0.0  # [m] the climb the latest takeoff asked for
        self.hold_x = np.zeros(3)
        self.hold_R = np.eye(3)
        self.offboard = None  # the latest OffboardSetpoint
        self.progress: MissionProgress | None = None
        self.reached: list[int] = []
        self.mission_state = 0
        self._mission_generation = mission_store.generation  # the stored mission mission_state is about
        self.last: PoseSetpoint | None = None
        self.shaper = SetpointShaper(self.effective_limits(), float(params["TRI_SP_BW"]))
        self.refused = 0  # offboard setpoints refused
        self._mission_first = 0  # the item a mission started on the ground flies after its takeoff
        self._refuse_said: dict[str, float] = {}
        # False from arming until the control chain has aligned the gimbals (the stack says so,
        # ``set_actuators_ready``): a trajectory asked for meanwhile (takeoff, mission, land) starts then,
        # from where the vehicle stands (PX4 likewise holds navigation until the motors spooled up,
        # COM_SPOOLUP_TIME)
        self.actuators_ready = True
        self._deferred = None  # the request to re-plan when the actuators are ready
        self._rtl_legs: list[tuple[np.ndarray, float]] = []  # the return's legs still to fly
        self._rtl_land_at: float | None = None  # when the return's hover above home ends
        self.rtl_target: np.ndarray | None = None  # where the latest return lands (home or a rally point)
        if commander.fence is None:
            # the fence plan the commander's geofence failsafe reads is the one this store holds
            commander.fence = mission_store.fence
        params.on_change(self._on_param)

    # --- shaping limits --------------------------------------------------------------------------
    def derived_limits(self) -> ShapeLimits:
        """The envelope of the vehicle model the mission check uses (TRI_MIS_MARGIN of its limits)."""
        return derived_limits(self.mission_store.model, float(self.params["TRI_MIS_MARGIN"]))

    def effective_limits(self) -> ShapeLimits:
        """min(parameter, derived envelope), limit by limit."""
        return limits_from_params(self.params).min(self.derived_limits())

    def shaping_report(self) -> dict:
        """The shaper's limits (parameter, derived, effective; SI units, None = unbounded) and the peaks
        its references reached."""
        return {"parameter": limits_from_params(self.params).as_dict(),
                "derived": self.derived_limits().as_dict(),
                "effective": self.shaper.limits.as_dict(), "peaks": dict(self.shaper.peak),
                "refused_setpoints": self.refused}

    def _on_param(self, name: str, old: float, value: float) -> None:
        with self.lock:
            self.shaper.limits = self.effective_limits()
            self.shaper.set_bandwidth(float(self.params["TRI_SP_BW"]))

    # --- feedback ---------------------------------------------------------------------------------
    def observe(self, t: float, x: np.ndarray, v: np.ndarray, R0: np.ndarray) -> None:
        """The estimated pose now (ENU position and velocity, ^I R_0)."""
        with self.lock:
            self.t, self.x, self.v, self.R0 = t, np.array(x), np.array(v), np.array(R0)

    @property
    def armed(self) -> bool:
        return self.commander.arming == ArmingState.ARMED

    @property
    def ground_height(self) -> float:
        return float(self.mission_store.geo.home_enu[2]) + self.ground_z

    # --- requests ----------------------------------------------------------------------------------
    def disarmed(self) -> None:
        """The commander disarmed: nothing is flown any more."""
        with self.lock:
            self.traj = None

    @property
    def _shaping(self) -> bool:
        return self.armed and self.shaper.started and bool(self.params["TRI_SP_SHAPE"])

    def hold_here(self) -> None:
        """Hold: in flight the shaped braking point and attitude (PX4's loiter brakes to a stop, no
        step back to where the vehicle was); otherwise (disarmed, arming) the estimated pose, where the
        shaper restarts."""
        with self.lock:
            if self._shaping and self.commander.land == LandState.IN_AIR:
                self.hold_x = self.shaper.stopping_point()
                self.hold_R = self.shaper.R.copy()
            else:
                self.hold_x = self.x.copy()
                self.hold_R = self.R0.copy()
                self.shaper.reset(self.t, self.x, self.R0)
            self.traj = None
            self._deferred = None

    def set_actuators_ready(self, ready: bool) -> None:
        """The control chain's actuators can follow a trajectory (False: arming, gimbals aligning).
        Becoming ready re-plans the trajectory asked for meanwhile from now."""
        with self.lock:
            self.actuators_ready = bool(ready)
            if ready and self._deferred is not None:
                again, self._deferred = self._deferred, None
                again()

    def fly_to(self, x1: np.ndarray, speed: float, after: str, R1: np.ndarray | None = None) -> None:
        """A rest-to-rest transition from the shaped pose (the shaper blends in any motion left)."""
        with self.lock:
            if not self.actuators_ready:  # holds; planned (from the pose then) once they are
                self._deferred = lambda: self.fly_to(x1, speed, after, R1)
                self.traj = None
                self.after = after
                return
            if self._shaping:
                start, R_start = self.shaper.x, self.shaper.R
            else:
                start = self.last.x if self.last is not None and self.armed else self.x
                R_start = self.R0
            self.traj = transition(self.t, start, R_start, x1, speed, R1=R1)
            self.after = after

    def takeoff(self, alt_m: float) -> Result:
        with self.lock:
            # the commander decides (armed, the altitude, the geofence's height)
            ok, why = self.commander.request_mode(self.t, NavState.TAKEOFF, alt_m=alt_m)
            if not ok:
                return False, why
            home = self.mission_store.geo.home_enu
            x1 = np.array([self.x[0], self.x[1], home[2] + alt_m])
            self.takeoff_climb = float(x1[2] - self.x[2])
            self.fly_to(x1, float(self.params["MPC_TKO_SPEED"]), "hold")
            return True, ""

    def level(self) -> np.ndarray:
        """The present heading with zero pitch and roll (the attitude to land and return in): the
        rotation about E3 that keeps body 0's right axis ^0e1 where it points horizontally."""
        e1 = self.R0[:, 0]
        psi = math.atan2(e1[1], e1[0]) if math.hypot(e1[0], e1[1]) > 1e-6 else 0.0
        c, s = math.cos(psi), math.sin(psi)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def land(self) -> Result:
        with self.lock:
            ok, why = self.commander.request_mode(self.t, NavState.LAND)
            if not ok:
                return False, why
            # level out on the way down; aim a little below the gear so the land detector sees the
            # touchdown
            x1 = np.array([self.x[0], self.x[1], self.ground_height - 0.05])
            self.fly_to(x1, float(self.params["MPC_LAND_SPEED"]), "landed", R1=self.level())
            self.progress = None
            return True, ""

    def return_point(self, start: np.ndarray) -> tuple[np.ndarray, str]:
        """Where a return goes from ``start`` (3,) ENU: the horizontally nearest rally point when the
        rally plan has one, else home; with its name for the announcement."""
        pts = self.mission_store.rally.points
        if len(pts) == 0:
            return np.array(self.mission_store.geo.home_enu, dtype=float), "home"
        k = int(np.argmin(np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1])))
        return np.array(pts[k], dtype=float), f"rally point {k}"

    def rtl(self) -> Result:
        """PX4's return (RTL_TYPE 0) to the nearest rally point, or home when there is none: climb to
        RTL_RETURN_ALT above home when lower (else keep the altitude), fly to above the return point at
        it, descend to RTL_DESCEND_ALT (at most the return altitude), hover RTL_LAND_DELAY s (-1: until
        told otherwise), land. Heights count from home (PX4's rally altitudes are relative to home too).
        Level, heading held; each leg a shaped rest-to-rest transition at the mission speeds
        (MPC_Z_V_AUTO_UP, MPC_XY_CRUISE, MPC_Z_V_AUTO_DN)."""
        with self.lock:
            ok, why = self.commander.request_mode(self.t, NavState.RTL)
            if not ok:
                return False, why
            P = self.params
            home = self.mission_store.geo.home_enu
            start = self.shaper.x if self._shaping else self.x
            dest, name = self.return_point(start)
            self.rtl_target = dest
            if name != "home":
                self.commander.say(f"Returning to {name}")
            z_ret = max(float(start[2]), float(home[2]) + float(P["RTL_RETURN_ALT"]))
            z_desc = min(float(home[2]) + float(P["RTL_DESCEND_ALT"]), z_ret)
            legs = []
            if z_ret > start[2] + 0.05:
                legs.append((np.array([start[0], start[1], z_ret]), float(P["MPC_Z_V_AUTO_UP"])))
            legs.append((np.array([dest[0], dest[1], z_ret]), float(P["MPC_XY_CRUISE"])))
            if z_desc < z_ret - 0.05:
                legs.append((np.array([dest[0], dest[1], z_desc]), float(P["MPC_Z_V_AUTO_DN"])))
            self._rtl_legs = legs
            self._rtl_land_at = None
            self._rtl_next(self.t)
            self.progress = None
            return True, ""

    def _rtl_next(self, t: float) -> None:
        """The return's next leg, or (legs flown) the landing delay, then the landing."""
        if self._rtl_legs:
            x1, v = self._rtl_legs.pop(0)
            self.fly_to(x1, v, "rtl", R1=self.level())
            return
        delay = float(self.params["RTL_LAND_DELAY"])
        if delay == 0.0:
            self.land()
        elif delay > 0.0:
            self._rtl_land_at = t + delay  # hovering (update() lands then, if still returning)

    def reposition(self, x1: np.ndarray, speed: float = -1.0, yaw_deg: float = math.nan) -> Result:
        """MAV_CMD_DO_REPOSITION as PX4 flies it: switch to HOLD and fly to x1 (3,) ENU [m] (a NaN
        component keeps the present one), at ``speed`` m/s (-1 or not positive: the cruise speed
        MPC_XY_CRUISE), level, turning to ``yaw_deg`` (NED yaw, NaN keeps the heading); then hold
        there. Refused outside the geofence and on the ground."""
        from flightstack.frames import R0_from_h_deg

        with self.lock:
            why = self.commander.mode_refusal(self.t, NavState.HOLD, reposition=True)
            if why:
                return False, why
            x = np.asarray(x1, dtype=float)
            start = self.shaper.x if self._shaping else self.x
            x = np.where(np.isfinite(x), x, start)
            why = self._refusal(_Target(x))
            if why:
                return False, f"Reposition denied: {why}"
            if math.isfinite(yaw_deg):
                R1 = R0_from_h_deg(np.array([float(yaw_deg), 0.0, 0.0]))
            else:
                R1 = self.level()
            v = float(speed) if math.isfinite(speed) and speed > 0.0 else float(self.params["MPC_XY_CRUISE"])
            v = min(v, float(self.params["MPC_XY_VEL_MAX"]))
            ok, why = self.commander.request_mode(self.t, NavState.HOLD, reposition=True)
            if not ok:
                return False, why
            self.progress = None
            if self.mission_state == 3:
                self.mission_state = 4  # paused
            self.fly_to(x, v, "hold", R1=R1)
            return True, ""

    def hold(self) -> Result:
        with self.lock:
            self.commander.request_mode(self.t, NavState.HOLD)  # (IDLE while disarmed)
            self.hold_here()
            self.progress = None
            if self.mission_state == 3:
                self.mission_state = 4  # paused
            return True, ""

    def set_offboard(self, enabled: bool) -> Result:
        with self.lock:
            if not enabled:
                return self.hold()
            why = self.commander.mode_refusal(self.t, NavState.OFFBOARD)  # the commander decides
            if why:
                return False, why
            if self.offboard is None:
                return False, "Offboard denied: no setpoint"
            ok, why = self.commander.request_mode(self.t, NavState.OFFBOARD)
            if not ok:
                return False, why
            self.hold_here()
            self.progress = None
            return True, ""

    def offboard_setpoint(self, sp) -> None:
        """Accept an offboard setpoint, or refuse it (see module doc) and keep the last accepted."""
        with self.lock:
            why = self._refusal(sp)
            if why:
                self.refused += 1
                last = self._refuse_said.get(why)
                if last is None or self.t - last >= REFUSE_TEXT_PERIOD or self.t < last:
                    self._refuse_said[why] = self.t
                    self.commander.say(f"Offboard setpoint refused: {why}; holding the last one")
                return
            self.offboard = sp

    def _refusal(self, sp) -> str:
        """Why an offboard setpoint is refused ('' when accepted): a position outside the geofence
        (GF_MAX_HOR_DIST, GF_MAX_VER_DIST about home, 0 = off; the fence plan's zones), or an attitude
        tilted beyond TRI_TILT_MAX (the body's up axis from the inertial up axis)."""
        home = self.mission_store.geo.home_enu
        x = np.asarray(sp.x, dtype=float)
        hor_lim, ver_lim = float(self.params["GF_MAX_HOR_DIST"]), float(self.params["GF_MAX_VER_DIST"])
        if np.all(np.isfinite(x[:2])) and hor_lim > 0.0:
            d = math.hypot(x[0] - home[0], x[1] - home[1])
            if d > hor_lim:
                return f"{d:.1f} m from home > GF_MAX_HOR_DIST {hor_lim:g} m"
        if math.isfinite(x[2]) and ver_lim > 0.0 and x[2] - home[2] > ver_lim:
            return f"{x[2] - home[2]:.1f} m above home > GF_MAX_VER_DIST {ver_lim:g} m"
        if np.all(np.isfinite(x[:2])):
            why = self.mission_store.fence.zones.breach(x)
            if why:
                return f"outside the geofence ({why})"
        if sp.R_d is not None:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(sp.R_d)[2, 2])))))
            lim = float(self.params["TRI_TILT_MAX"])
            if tilt > lim:
                return f"attitude tilted {tilt:.0f} deg > TRI_TILT_MAX {lim:g} deg"
        return ""

    def _needs_takeoff(self, first_item: int) -> bool:
        """PX4's mission start on the ground: the first navigation item from ``first_item`` is not a
        takeoff."""
        if self.commander.land != LandState.ON_GROUND:
            return False
        for it in self.mission_store.items[max(int(first_item), 0):]:
            if int(it.command) in _NAV_COMMANDS:
                # the tricopter's timed full-pose items (WAYPOINT_USER_1) start at the vehicle's pose on
                # the ground and are their own takeoff; a landing or a return first has nothing to climb to
                return int(it.command) in (int(MavCmd.NAV_WAYPOINT), int(MavCmd.NAV_LOITER_TIME))
        return False

    def _mission_takeoff(self, first_item: int) -> Result:
        """A vertical takeoff where the vehicle stands, holding its heading, to max(first item's
        altitude, current altitude + MIS_TAKEOFF_ALT) above home (PX4's
        Mission::calculate_takeoff_altitude), then the items (planned at the top of the climb)."""
        home_z = float(self.mission_store.geo.home_enu[2])
        try:  # the run from here: validates the mission and gives the first item's altitude
            plan = self.mission_store.start(StartPose(self.x.copy(), self.R0.copy()), self.t, first_item)
        except MissionError as exc:
            return False, f"Mission start denied: {exc.text}"
        first_z = next((wp.x[2] for wp, seq in zip(plan.waypoints, plan.knot_seq, strict=False) if seq >= 0),
                       self.x[2])
        alt = max(float(first_z) - home_z, float(self.x[2]) - home_z + float(self.params["MIS_TAKEOFF_ALT"]))
        x1 = np.array([self.x[0], self.x[1], home_z + alt])
        ok, why = self.commander.request_mode(self.t, NavState.MISSION)
        if not ok:
            return False, why
        self.commander.say(f"Takeoff to {alt:.1f} m above home")
        self.takeoff_climb = float(x1[2] - self.x[2])
        self.fly_to(x1, float(self.params["MPC_TKO_SPEED"]), "mission", R1=self.level())
        self._mission_first = int(first_item)
        self.progress = None
        self.mission_state = 3
        return True, ""

    def mission_start(self, first_item: int = 0) -> Result:
        with self.lock:
            why = self.commander.mode_refusal(self.t, NavState.MISSION)  # the commander decides
            if why:
                return False, why
            if self._needs_takeoff(first_item):
                return self._mission_takeoff(first_item)
            try:
                # from the shaped pose in flight (where the reference is), else the estimated one
                x0, R0 = ((self.shaper.x.copy(), self.shaper.R.copy()) if self._shaping
                          and self.commander.land == LandState.IN_AIR else (self.x.copy(), self.R0.copy()))
                plan = self.mission_store.start(StartPose(x0, R0), self.t, first_item)
            except MissionError as exc:
                return False, f"Mission start denied: {exc.text}"
            ok, why = self.commander.request_mode(self.t, NavState.MISSION)
            if not ok:
                return False, why
            if not self.actuators_ready:  # validated now, timed from when the actuators are ready
                self._deferred = lambda: self._deferred_start(first_item)
                self.traj = None
                self.mission_state = 3
                return True, ""
            self.traj = plan.trajectory
            self.after = {"land": "land", "rtl": "mission_rtl"}.get(plan.final_action, "hold")
            self.progress = MissionProgress(plan, float(self.params["NAV_ACC_RAD"]))
            self.mission_state = 3
            return True, ""

    def _deferred_start(self, first_item: int) -> None:
        if self.commander.nav != NavState.MISSION:
            return
        ok, why = self.mission_start(first_item)
        if not ok:
            self.commander.say(why)
            self.commander.request_mode(self.t, NavState.HOLD)

    def _follow(self) -> None:
        """Fly the mode a failsafe of the commander decided (PX4's navigator on a new nav_state); a
        landing already being flown goes on."""
        req = self.commander.take_request()
        if req == NavState.LAND and self.after != "landed":
            self.land()
        elif req == NavState.RTL:
            self.rtl()
        elif req == NavState.HOLD:
            self.hold()

    # --- output ----------------------------------------------------------------------------------
    def setpoint(self, t: float) -> PoseSetpoint:
        """The pose to fly at t."""
        with self.lock:
            nav = self.commander.nav
            vel_only = None
            shaping = self._shaping
            if nav == NavState.OFFBOARD and self.offboard is not None:
                sp = self.offboard
                v = np.where(np.isfinite(sp.v), sp.v, 0.0)
                pos = np.isfinite(sp.x)
                if shaping:
                    # velocity-only axes: the shaper's own position follows the commanded velocity
                    vel_only = ~pos
                    self.hold_x = np.where(pos, sp.x, self.shaper.x)
                else:
                    dt = max(t - self.t, 0.0) if self.last is not None else 0.0
                    # velocity-only axes integrate from the held position
                    self.hold_x = np.where(pos, sp.x, self.hold_x + v * dt)
                R = sp.R_d if sp.R_d is not None else self.hold_R
                out = dataclasses.replace(hold_setpoint(t, self.hold_x, R), v=v)
            elif self.traj is not None:
                out = self.traj.evaluate(t)
            else:
                out = hold_setpoint(t, self.hold_x, self.hold_R)
            if shaping:
                out = self.shaper.step(t, out, vel_only)
            self.last = out
            return out

    def update(self, t: float) -> None:
        """The commander's failsafe mode, trajectory ends and mission progress (call at the commander
        rate, after commander.update)."""
        with self.lock:
            c = self.commander
            self._follow()
            if self.progress is not None:
                self.reached.extend(self.progress.update(t, self.x))
            if self.traj is not None and t >= self.traj.t_end:
                after = self.after
                end = self.traj.evaluate(t)
                self.traj = None
                self.hold_x, self.hold_R = np.array(end.x), np.array(end.R_d)
                if c.nav == NavState.MISSION and self.progress is not None:
                    self.reached.extend(self.progress.update(t + 10.0, self.x))
                    self.mission_state = 5
                    self.progress = None
                if after == "mission" and c.nav == NavState.MISSION:
                    if c.takeoff_ended(t, self.takeoff_climb):  # still on the ground: the commander lands
                        self._follow()
                    else:
                        ok, why = self.mission_start(self._mission_first)  # from the top of the climb
                        if not ok:
                            c.say(why)
                            c.request_mode(t, NavState.HOLD)
                elif after == "land":
                    self.land()
                elif after == "mission_rtl" and c.nav == NavState.MISSION:
                    self.rtl()  # a mission's return item: RTL mode's return, with its parameters
                elif after == "rtl" and c.nav == NavState.RTL:
                    self._rtl_next(t)
                elif after == "landed":
                    pass  # on the ground: the commander's auto-disarm follows
                elif c.nav == NavState.TAKEOFF and c.takeoff_ended(t, self.takeoff_climb):
                    self._follow()  # the land detector never saw it leave the ground: the commander lands
                elif c.nav in (NavState.TAKEOFF, NavState.MISSION, NavState.RTL):
                    c.request_mode(t, NavState.HOLD)  # the mode's plan ended: the commander holds
            if self._rtl_land_at is not None and (c.nav != NavState.RTL or t >= self._rtl_land_at):
                land_now = c.nav == NavState.RTL
                self._rtl_land_at = None
                if land_now:
                    self.land()
            if not self.armed:
                self.traj = None
                self.hold_x, self.hold_R = self.x.copy(), self.R0.copy()

    def drain_reached(self) -> tuple[int, ...]:
        with self.lock:
            out = tuple(self.reached)
            self.reached.clear()
            return out

    @property
    def mission_current(self) -> int:
        return self.progress.current if self.progress is not None else self.mission_store.current

    def mission_status(self) -> int:
        """MAVLink MISSION_STATE: 1 no mission, 2 not started, 3 active, 4 paused, 5 complete. A newly
        stored mission (upload or clear) has not started, as PX4's mission_result after an upload
        (seq_reached -1, not finished), unless a run is being flown."""
        with self.lock:
            gen = self.mission_store.generation
            if gen != self._mission_generation:
                self._mission_generation = gen
                if self.commander.nav != NavState.MISSION:
                    self.mission_state = 0
            return 1 if self.mission_store.count == 0 else (self.mission_state or 2)
