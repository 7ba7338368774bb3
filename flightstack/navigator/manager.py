"""The navigator's runtime: which pose the vehicle flies in each navigation mode (PX4's navigator).

``Navigator`` answers the mode requests of the commander's clients (the MAVLink bridge, the
stack's own automation): take off, land, return, hold, offboard, mission, and turns them into
the pose setpoint of the moment (``setpoint(t)``). It holds the trajectory being flown and what
follows it, the offboard setpoint, and the mission run's progress (MISSION_CURRENT /
MISSION_ITEM_REACHED). The vehicle's estimated pose comes in through ``observe``; everything runs
on the stack's clock. Frames: ENU, body RFU.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from flightstack.commander import ArmingDeniedError, Commander, LandState
from flightstack.mission import MissionError, MissionProgress, MissionStore, StartPose
from flightstack.msg.messages import ArmingState, Failsafe, NavState
from flightstack.navigator.modes import hold_setpoint, transition
from flightstack.navigator.trajectory import PoseSetpoint, PoseTrajectory
from flightstack.params import ParamStore

__all__ = ["Navigator", "Result"]

Result = tuple[bool, str]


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
        self.last: PoseSetpoint | None = None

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
    def arm(self, force: bool, checks: dict[str, bool]) -> Result:
        with self.lock:
            try:
                self.commander.arm(self.t, checks, force)
            except ArmingDeniedError as exc:
                return False, str(exc)
            self.hold_here()
            return True, ""

    def disarm(self, force: bool) -> Result:
        with self.lock:
            try:
                self.commander.disarm(self.t, force)
            except ArmingDeniedError as exc:
                return False, str(exc)
            self.traj = None
            return True, ""

    def hold_here(self) -> None:
        with self.lock:
            self.hold_x = self.x.copy()
            self.hold_R = self.R0.copy()
            self.traj = None

    def fly_to(self, x1: np.ndarray, speed: float, after: str, R1: np.ndarray | None = None) -> None:
        with self.lock:
            start = self.last.x if self.last is not None and self.armed else self.x
            self.traj = transition(self.t, start, self.R0, x1, speed, R1=R1)
            self.after = after

    def takeoff(self, alt_m: float) -> Result:
        with self.lock:
            if not self.armed:
                return False, "Takeoff denied: not armed"
            if not math.isfinite(alt_m) or alt_m <= 0.0:
                return False, f"Takeoff denied: altitude {alt_m}"
            home = self.mission_store.geo.home_enu
            x1 = np.array([self.x[0], self.x[1], home[2] + alt_m])
            self.commander.takeoff(self.t)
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
            if not self.armed:
                return False, "Land denied: not armed"
            self.commander.set_mode(self.t, NavState.LAND)
            # level out on the way down; aim a little below the gear so the land detector sees the
            # touchdown
            x1 = np.array([self.x[0], self.x[1], self.ground_height - 0.05])
            self.fly_to(x1, float(self.params["MPC_LAND_SPEED"]), "landed", R1=self.level())
            self.progress = None
            return True, ""

    def rtl(self) -> Result:
        with self.lock:
            if not self.armed:
                return False, "Return denied: not armed"
            home = self.mission_store.geo.home_enu
            self.commander.set_mode(self.t, NavState.RTL)
            x1 = np.array([home[0], home[1], max(self.x[2], home[2] + 1.0)])
            self.fly_to(x1, float(self.params["MPC_XY_VEL_MAX"]), "land", R1=self.level())
            self.progress = None
            return True, ""

    def hold(self) -> Result:
        with self.lock:
            self.commander.set_mode(self.t, NavState.HOLD if self.armed else NavState.IDLE)
            self.hold_here()
            self.progress = None
            if self.mission_state == 3:
                self.mission_state = 4  # paused
            return True, ""

    def set_offboard(self, enabled: bool) -> Result:
        with self.lock:
            if not enabled:
                return self.hold()
            if self.offboard is None:
                return False, "Offboard denied: no setpoint"
            self.commander.set_mode(self.t, NavState.OFFBOARD)
            self.hold_here()
            self.progress = None
            return True, ""

    def offboard_setpoint(self, sp) -> None:
        with self.lock:
            self.offboard = sp

    def mission_start(self, first_item: int = 0) -> Result:
        with self.lock:
            if not self.armed:
                return False, "Mission start denied: not armed"
            try:
                plan = self.mission_store.start(StartPose(self.x.copy(), self.R0.copy()), self.t, first_item)
            except MissionError as exc:
                return False, f"Mission start denied: {exc.text}"
            self.commander.set_mode(self.t, NavState.MISSION)
            self.traj = plan.trajectory
            self.after = "land" if plan.final_action == "land" else "hold"
            self.progress = MissionProgress(plan, float(self.params["NAV_ACC_RAD"]))
            self.mission_state = 3
            return True, ""

    def set_failsafe(self, flag: Failsafe, active: bool) -> None:
        with self.lock:
            if active:
                self.commander.failsafe |= flag
            else:
                self.commander.failsafe &= ~flag

    # --- output ----------------------------------------------------------------------------------
    def setpoint(self, t: float) -> PoseSetpoint:
        """The pose to fly at t."""
        with self.lock:
            nav = self.commander.nav
            if nav == NavState.OFFBOARD and self.offboard is not None:
                sp = self.offboard
                v = np.where(np.isfinite(sp.v), sp.v, 0.0)
                dt = max(t - self.t, 0.0) if self.last is not None else 0.0
                # velocity-only axes integrate from the held position
                self.hold_x = np.where(np.isfinite(sp.x), sp.x, self.hold_x + v * dt)
                R = sp.R_d if sp.R_d is not None else self.hold_R
                out = dataclasses.replace(hold_setpoint(t, self.hold_x, R), v=v)
            elif self.traj is not None:
                out = self.traj.evaluate(t)
            else:
                out = hold_setpoint(t, self.hold_x, self.hold_R)
            self.last = out
            return out

    def update(self, t: float) -> None:
        """Trajectory ends and mission progress (call at the commander rate, after commander.update)."""
        with self.lock:
            c = self.commander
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
                if after == "land":
                    self.land()
                elif after == "landed":
                    pass  # on the ground: the commander's auto-disarm follows
                elif (c.nav == NavState.TAKEOFF and c.land == LandState.ON_GROUND
                      and self.takeoff_climb > 2.0 * c.params.LNDMC_ALT_MAX):
                    # the climb is over and the land detector never saw the vehicle leave the ground:
                    # do not hold a setpoint in the air it cannot reach; land (then auto-disarm)
                    c.say("Takeoff failed: still on the ground, landing")
                    self.land()
                elif c.nav in (NavState.TAKEOFF, NavState.MISSION, NavState.RTL):
                    c.set_mode(t, NavState.HOLD)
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
        """MAVLink MISSION_STATE: 1 no mission, 2 not started, 3 active, 4 paused, 5 complete."""
        return 1 if self.mission_store.count == 0 else (self.mission_state or 2)
