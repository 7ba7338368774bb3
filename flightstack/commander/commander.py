"""Commander: arming, flight modes, land detection and the failsafes (PX4's commander module).

A pure state machine on the stack's clock: it is told the time, the estimate and the vehicle's health
(``update``), the arrivals of GCS heartbeats and offboard setpoints (``gcs_heartbeat``,
``offboard_setpoint_arrived``: any thread, each with the stack's clock at its arrival, queued and taken
at the next update, where the loss timers run), and the arm, disarm and mode requests; it answers with
the state. No clocks, no I/O.

The commander is above the navigator. It owns every failsafe decision (flightstack.commander.failsafe:
one rule per condition), every arming check (flightstack.commander.arming) and every change of the
navigation state: a user's mode command, and the navigator's plan ending in a hold, ask
``request_mode``, which enters the mode when its requirements hold (``mode_refusal``). A failsafe's mode is
handed to the navigator as a request (``take_request``), which the navigator flies; a disarm the
commander does itself.

States (declared with the messages, flightstack.msg.messages): arming DISARMED / ARMED; navigation
IDLE, TAKEOFF, HOLD (PX4's position hold / loiter), OFFBOARD, MISSION, LAND, RTL, EMERGENCY; and the
land detector's ON_GROUND / IN_AIR.
"""

from __future__ import annotations

import enum
import math
import threading
from dataclasses import dataclass, fields, replace

import numpy as np

from flightstack.commander import failsafe as fs
from flightstack.commander.arming import Health, preflight_checks
from flightstack.msg.messages import ActuatorFault, ArmingState, Failsafe, NavState
from flightstack.params import REAL32, ParamDef

__all__ = ["LandState", "Commander", "CommanderParams", "ArmingDeniedError", "PARAMS", "params_from_store"]


class LandState(enum.IntEnum):
    ON_GROUND = 1
    IN_AIR = 2


class ArmingDeniedError(Exception):
    """Arming refused; the message names the failing check."""


#: the state machine's parameters (PX4's names where the meaning matches); the failsafes' are
#: flightstack.commander.failsafe.PARAMS
PARAMS: list[ParamDef] = [
    ParamDef("COM_DISARM_LAND", REAL32, 2.0, 0.0, 60.0, "s", "Auto-disarm this long after landing",
             group="commander"),
    ParamDef("LNDMC_Z_VEL_MAX", REAL32, 0.15, 0.01, 2.0, "m/s", "Land detector vertical speed",
             group="commander"),
    ParamDef("LNDMC_ALT_MAX", REAL32, 0.03, 0.001, 1.0, "m", "Height above the gear counted as landed",
             group="commander"),
    ParamDef("MIS_TAKEOFF_ALT", REAL32, 1.0, 0.2, 50.0, "m", "Default takeoff height above home",
             group="commander"),
    ParamDef("MPC_TKO_SPEED", REAL32, 0.5, 0.05, 5.0, "m/s", "Takeoff climb rate", group="commander"),
    ParamDef("MPC_LAND_SPEED", REAL32, 0.3, 0.05, 3.0, "m/s", "Landing descent rate", group="commander"),
]

_DEFAULT = {d.name: d.default for d in PARAMS + fs.PARAMS}
#: the navigation state a failsafe's action puts the vehicle in
_MODE = {fs.Action.HOLD: NavState.HOLD, fs.Action.RTL: NavState.RTL, fs.Action.LAND: NavState.LAND}


@dataclass(frozen=True)
class CommanderParams:
    """The commander's parameter values (declared in ``PARAMS`` and ``failsafe.PARAMS``, which give
    their defaults, ranges, units and meanings); ``ground_z`` [m] is the body-0 CM height standing on
    the gear (the vehicle's, not a parameter)."""

    COM_DISARM_LAND: float = _DEFAULT["COM_DISARM_LAND"]
    LNDMC_Z_VEL_MAX: float = _DEFAULT["LNDMC_Z_VEL_MAX"]
    LNDMC_ALT_MAX: float = _DEFAULT["LNDMC_ALT_MAX"]
    MIS_TAKEOFF_ALT: float = _DEFAULT["MIS_TAKEOFF_ALT"]
    MPC_TKO_SPEED: float = _DEFAULT["MPC_TKO_SPEED"]
    MPC_LAND_SPEED: float = _DEFAULT["MPC_LAND_SPEED"]
    COM_OF_LOSS_T: float = _DEFAULT["COM_OF_LOSS_T"]
    COM_DL_LOSS_T: float = _DEFAULT["COM_DL_LOSS_T"]
    SAT_HOLD_T: float = _DEFAULT["SAT_HOLD_T"]
    COM_POS_FS_DELAY: float = _DEFAULT["COM_POS_FS_DELAY"]
    GF_MAX_HOR_DIST: float = _DEFAULT["GF_MAX_HOR_DIST"]
    GF_MAX_VER_DIST: float = _DEFAULT["GF_MAX_VER_DIST"]
    NAV_DLL_ACT: int = int(_DEFAULT["NAV_DLL_ACT"])
    COM_OBL_ACT: int = int(_DEFAULT["COM_OBL_ACT"])
    GF_ACTION: int = int(_DEFAULT["GF_ACTION"])
    ground_z: float = 0.0965


def params_from_store(store, base: CommanderParams | None = None) -> CommanderParams:
    """CommanderParams with the store's present values (the fields the store lacks from ``base``)."""
    base = CommanderParams() if base is None else base
    vals = store.as_dict()
    changes = {f.name: int(vals[f.name]) if f.type == "int" else float(vals[f.name])
               for f in fields(CommanderParams) if f.name in vals}
    return replace(base, **changes)


#: the modes a disarmed vehicle cannot enter, with the request's name in the refusal
_NEEDS_ARMED = {NavState.TAKEOFF: "Takeoff", NavState.LAND: "Land", NavState.RTL: "Return",
                NavState.MISSION: "Mission start"}


class Commander:
    """The commander state machine (see module doc)."""

    def __init__(self, params: CommanderParams | None = None) -> None:
        self.params = CommanderParams() if params is None else params
        self.arming = ArmingState.DISARMED
        self.nav = NavState.IDLE
        self.land = LandState.ON_GROUND
        self.text: list[str] = []  # STATUSTEXT-like announcements, drained by the caller
        self.health = Health()
        self.rules: list[fs.Rule] = fs.default_rules()
        self.takeoff_rule = fs.TakeoffFailed()
        self.gcs_heartbeat_t: float | None = None  # the latest GCS heartbeat, stamped [s]
        self.offboard_t: float | None = None  # the latest offboard setpoint, stamped [s]
        # the fence plan (flightstack.mission.zones.ZoneStore of MAV_MISSION_TYPE_FENCE; its ``zones``
        # read at each update), None: GF_MAX_HOR_DIST and GF_MAX_VER_DIST only
        self.fence = None
        self._arrivals_lock = threading.Lock()
        self._arrivals: dict[str, float | None] = {"gcs": None, "offboard": None}
        self._requested: NavState | None = None
        self._landed_since: float | None = None
        self._changed_at = 0.0

    # --- state ----------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.arming == ArmingState.ARMED

    @property
    def failsafe(self) -> Failsafe:
        """The failsafe conditions active now."""
        out = Failsafe(0)
        for r in self.rules:
            if r.active:
                out |= r.flag
        return out

    def rule(self, kind: type) -> fs.Rule:
        return next(r for r in self.rules if isinstance(r, kind))

    # --- requests -------------------------------------------------------------------------------
    def arm(self, t: float, checks: dict[str, bool] | None = None, force: bool = False) -> None:
        """Arm if every pre-arm check passes (or ``force``); else raise ArmingDeniedError naming it.
        ``checks`` default: the commander's own (flightstack.commander.arming)."""
        if self.arming == ArmingState.ARMED:
            return
        for name, ok in (preflight_checks(self.health) if checks is None else checks).items():
            if not ok and not force:
                raise ArmingDeniedError(f"Arming denied: {name}")
        self.arming = ArmingState.ARMED
        self._changed_at = t
        self._landed_since = None
        self.rule(fs.Geofence).active = False  # a breach is kept for the flight it happened in
        self.say("Armed")

    def disarm(self, t: float, force: bool = False) -> None:
        """Disarm: allowed on the ground, or anywhere with ``force`` (PX4's 21196)."""
        if self.arming == ArmingState.DISARMED:
            return
        if self.land == LandState.IN_AIR and not force:
            raise ArmingDeniedError("Disarming denied: not landed")
        self.arming = ArmingState.DISARMED
        self.nav = NavState.IDLE
        self._requested = None
        self.say("Disarmed")

    def request_arm(self, t: float, force: bool = False) -> tuple[bool, str]:
        """``arm`` with the commander's own checks, answered as (ok, reason)."""
        try:
            self.arm(t, force=force)
        except ArmingDeniedError as exc:
            return False, str(exc)
        return True, ""

    def request_disarm(self, t: float, force: bool = False) -> tuple[bool, str]:
        """``disarm`` answered as (ok, reason)."""
        try:
            self.disarm(t, force)
        except ArmingDeniedError as exc:
            return False, str(exc)
        return True, ""

    def set_mode(self, t: float, nav: NavState) -> None:
        """The commander's own switch (a request goes through ``request_mode``, a failsafe through
        its rule)."""
        if nav != self.nav:
            self.nav = nav
            self._changed_at = t
            self.say(f"Mode {nav.name}")

    # --- mode requests: the commander decides which mode is entered ------------------------------
    def mode_refusal(self, t: float, nav: NavState, *, alt_m: float | None = None,
                     reposition: bool = False) -> str:
        """Why the navigation state ``nav`` may not be entered at ``t`` ('' when it may; PX4's mode
        requirements). TAKEOFF, LAND, RTL and MISSION need an armed vehicle; a TAKEOFF a finite,
        positive ``alt_m`` [m above home] inside the geofence's height (``takeoff_allowed``); OFFBOARD a
        live setpoint stream (``offboard_available``); a ``reposition`` (HOLD at a new place) a vehicle
        in the air."""
        if reposition:
            return "" if self.armed and self.land == LandState.IN_AIR else "Reposition denied: not flying"
        what = _NEEDS_ARMED.get(nav)
        if what is not None and not self.armed:
            return f"{what} denied: not armed"
        if nav == NavState.TAKEOFF:
            if alt_m is None or not math.isfinite(alt_m) or alt_m <= 0.0:
                return f"Takeoff denied: altitude {alt_m}"
            return self.takeoff_allowed(alt_m)[1]
        if nav == NavState.OFFBOARD:
            return self.offboard_available(t)[1]
        return ""

    def request_mode(self, t: float, nav: NavState, **facts) -> tuple[bool, str]:
        """A request to enter ``nav`` (a user's command, or the navigator's plan ending in a hold):
        entered when ``mode_refusal`` finds nothing against it, as (ok, reason). A HOLD asked of a
        disarmed vehicle is IDLE. ``facts``: those ``mode_refusal`` takes."""
        why = self.mode_refusal(t, nav, **facts)
        if why:
            return False, why
        self.set_mode(t, NavState.IDLE if nav == NavState.HOLD and not self.armed else nav)
        return True, ""

    def takeoff_allowed(self, alt_m: float) -> tuple[bool, str]:
        """A takeoff to ``alt_m`` [m above home] stays inside the geofence's height (GF_MAX_VER_DIST; 0:
        off), as PX4 refuses a takeoff above it."""
        gf = float(self.params.GF_MAX_VER_DIST)
        if gf > 0.0 and alt_m > gf:
            return False, f"Takeoff denied: {alt_m:.1f} m above home > GF_MAX_VER_DIST {gf:g} m"
        return True, ""

    def say(self, msg: str) -> None:
        self.text.append(msg)

    def take_request(self) -> NavState | None:
        """The mode a failsafe decided that the navigator has not flown yet (once)."""
        req, self._requested = self._requested, None
        return req

    # --- arrivals (any thread) ------------------------------------------------------------------
    def gcs_heartbeat(self, t: float) -> None:
        """A ground station's HEARTBEAT arrived at ``t`` [s, stack clock] (taken at the next ``update``)."""
        with self._arrivals_lock:
            self._arrivals["gcs"] = t

    def offboard_setpoint_arrived(self, t: float) -> None:
        """An offboard setpoint arrived at ``t`` [s, stack clock] (taken at the next ``update``)."""
        with self._arrivals_lock:
            self._arrivals["offboard"] = t

    def offboard_available(self, t: float) -> tuple[bool, str]:
        """Entering OFFBOARD needs a live setpoint stream (PX4's offboard signal requirement): an offboard
        setpoint stamped within COM_OF_LOSS_T of ``t`` [s, stack clock], taken or still queued."""
        with self._arrivals_lock:
            queued = self._arrivals["offboard"]
        last = queued if queued is not None else self.offboard_t
        if last is None or t - last > float(self.params.COM_OF_LOSS_T):
            return False, ("Offboard denied: no setpoint stream (send SET_POSITION_TARGET_LOCAL_NED or "
                           "SET_ATTITUDE_TARGET first)")
        return True, ""

    def _take_arrivals(self) -> None:
        with self._arrivals_lock:
            gcs, off = self._arrivals["gcs"], self._arrivals["offboard"]
            self._arrivals["gcs"] = self._arrivals["offboard"] = None
        if gcs is not None:
            self.gcs_heartbeat_t = gcs
        if off is not None:
            self.offboard_t = off

    # --- periodic update ------------------------------------------------------------------------
    def update(self, t: float, x0: np.ndarray, v0: np.ndarray, estimator_ok: bool = True,
               saturated: bool = False, plant_ok: bool = True, home: np.ndarray | None = None,
               actuator_faults: tuple[ActuatorFault, str] = (ActuatorFault(0), "")) -> None:
        """Land detection, auto-disarm and the failsafes at the commander rate (50 Hz). ``home`` (3,)
        ENU [m]: the geofence's centre (None: no geofence); ``actuator_faults``: the HAL's (bits, text)."""
        self._take_arrivals()
        self.health.estimator_ok = bool(estimator_ok)
        self.health.plant_ok = bool(plant_ok)
        self._land_detector(t, x0, v0)
        bits, why = actuator_faults
        zones = self.fence.zones if self.fence is not None else None
        c = fs.Conditions(t=t, armed=self.armed, in_air=self.land == LandState.IN_AIR, nav=self.nav, x=x0,
                          home=home, fence=zones, gcs_heartbeat=self.gcs_heartbeat_t,
                          offboard_setpoint=self.offboard_t,
                          estimator_ok=estimator_ok, saturated=saturated, actuator_faults=bits,
                          actuator_text=why, plant_ok=plant_ok)
        for r in self.rules:
            ev = r.step(c, self.params)
            if ev is not None:
                self._apply(t, ev)
                c.armed, c.nav = self.armed, self.nav
        self.health.actuators_ok = not self.rule(fs.ActuatorFault).latched

    def report_plant_lost(self, t: float) -> None:
        """The plant stopped answering (the stack's sensor timeout): its failsafe at once (the stack
        stops with it, no further update runs)."""
        self.health.plant_ok = False
        c = fs.Conditions(t=t, armed=self.armed, in_air=self.land == LandState.IN_AIR, nav=self.nav,
                          x=np.zeros(3), plant_ok=False)
        ev = self.rule(fs.PlantLost).step(c, self.params)
        if ev is not None:
            self._apply(t, ev)

    def takeoff_ended(self, t: float, climb: float) -> bool:
        """The navigator's takeoff climb of ``climb`` [m] ended: True when it failed (still on the
        ground), the commander then lands (fs.TakeoffFailed)."""
        ev = self.takeoff_rule.check(self.land == LandState.IN_AIR, climb, self.params)
        if ev is None:
            return False
        self._apply(t, ev)
        return True

    def _apply(self, t: float, ev: fs.Event) -> None:
        """Announce a failsafe, then take the action it requests."""
        self.say(ev.text)
        a = ev.action
        if a == fs.Action.DISARM:
            self.disarm(t, force=True)
        elif a != fs.Action.NONE and self.armed:
            mode = _MODE[a]
            self.set_mode(t, mode)
            self._requested = mode

    def _land_detector(self, t: float, x0: np.ndarray, v0: np.ndarray) -> None:
        P = self.params
        low = x0[2] <= P.ground_z + P.LNDMC_ALT_MAX
        still = abs(v0[2]) < P.LNDMC_Z_VEL_MAX and np.linalg.norm(v0[:2]) < 0.3
        if self.land == LandState.ON_GROUND:
            if x0[2] > P.ground_z + 2.0 * P.LNDMC_ALT_MAX:
                self.land = LandState.IN_AIR
                self._landed_since = None
                self.say("Takeoff detected")
        elif low and still:
            self._landed_since = t if self._landed_since is None else self._landed_since
            if t - self._landed_since > 0.3:
                self.land = LandState.ON_GROUND
                self.say("Landing detected")
        else:
            self._landed_since = None
        if self.arming == ArmingState.ARMED and self.land == LandState.ON_GROUND:
            # auto-disarm after a landing (not right after arming: give the takeoff time)
            grace = t - self._changed_at > P.COM_DISARM_LAND
            if self.nav in (NavState.LAND, NavState.RTL) and grace:
                self.disarm(t)
