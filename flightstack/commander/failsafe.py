"""Failsafes: every failsafe decision of the stack, one rule per condition (PX4's commander/failsafe).

Each rule is driven by its parameters, says one announcement when it fires and requests one action
of the commander (:class:`Action`: hold, return, land or disarm). The rules decide nothing else and do
no I/O: the commander feeds them what it knows this cycle (:class:`Conditions`, on the stack's clock)
and applies the action they request; the navigator then flies the mode the commander tells it.

======================  =========================  ======================================  ==========
rule                    condition                  parameters                              action
======================  =========================  ======================================  ==========
:class:`GcsLinkLost`    no GCS heartbeat           COM_DL_LOSS_T, NAV_DLL_ACT              NAV_DLL_ACT
:class:`OffboardLost`   no offboard setpoint in    COM_OF_LOSS_T, COM_OBL_ACT              COM_OBL_ACT
                        OFFBOARD
:class:`EstimatorFault` estimator faults held      COM_POS_FS_DELAY                        land
:class:`ActuatorFault`  a new HAL actuator fault   (none: any fault)                       land / disarm
:class:`SaturationHeld` allocation saturated held  SAT_HOLD_T                              land
:class:`Geofence`       outside the geofence       GF_MAX_HOR_DIST, GF_MAX_VER_DIST, the   GF_ACTION
                        (distance, height, zones)  fence plan's zones
:class:`PlantLost`      the plant stopped          (the stack's sensor timeout)            disarm
                        answering
:class:`TakeoffFailed`  a takeoff climb ended on   LNDMC_ALT_MAX                           land
                        the ground
======================  =========================  ======================================  ==========

The action codes of NAV_DLL_ACT, COM_OBL_ACT and GF_ACTION are PX4's (:data:`DLL_ACTIONS`,
:data:`OBL_ACTIONS`, :data:`GF_ACTIONS`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from flightstack.msg.messages import ActuatorFault as ActuatorFaultBits
from flightstack.msg.messages import Failsafe, NavState
from flightstack.params import INT32, REAL32, ParamDef

__all__ = [
    "PARAMS",
    "Action",
    "Conditions",
    "Event",
    "Rule",
    "GcsLinkLost",
    "OffboardLost",
    "EstimatorFault",
    "ActuatorFault",
    "SaturationHeld",
    "Geofence",
    "PlantLost",
    "TakeoffFailed",
    "DLL_ACTIONS",
    "OBL_ACTIONS",
    "GF_ACTIONS",
    "default_rules",
]


class Action(enum.IntEnum):
    """What a failsafe asks of the commander."""

    NONE = 0  # announce only
    HOLD = 1
    RTL = 2
    LAND = 3
    DISARM = 4


#: NAV_DLL_ACT's values (PX4's: 0 disabled, 1 hold, 2 return, 3 land; PX4's 5 terminate and 6 disarm
#: are not offered)
DLL_ACTIONS = {0: Action.NONE, 1: Action.HOLD, 2: Action.RTL, 3: Action.LAND}
#: COM_OBL_ACT's values (PX4's: -1 disabled, 0 land, 1 hold, 2 return; PX4's 3 terminate and
#: 4 lockdown are not offered)
OBL_ACTIONS = {-1: Action.NONE, 0: Action.LAND, 1: Action.HOLD, 2: Action.RTL}
#: GF_ACTION's values (PX4's: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land); flight
#: termination is not offered (PX4 too keeps it behind the CBRK_FLIGHTTERM circuit breaker): 4 warns
GF_ACTIONS = {0: Action.NONE, 1: Action.NONE, 2: Action.HOLD, 3: Action.RTL, 4: Action.NONE, 5: Action.LAND}

#: the failsafes' parameters (PX4's names and meanings)
PARAMS: list[ParamDef] = [
    ParamDef("COM_OF_LOSS_T", REAL32, 1.0, 0.1, 60.0, "s",
             "Offboard setpoints lost after this long (in OFFBOARD: the COM_OBL_ACT failsafe)",
             group="commander"),
    ParamDef("COM_DL_LOSS_T", REAL32, 10.0, 1.0, 300.0, "s",
             "GCS link lost after this long without a GCS heartbeat (the NAV_DLL_ACT failsafe)",
             group="commander"),
    ParamDef("SAT_HOLD_T", REAL32, 2.0, 0.1, 60.0, "s",
             "Allocation saturation held this long in flight: land", group="commander"),
    ParamDef("COM_POS_FS_DELAY", REAL32, 1.0, 0.0, 60.0, "s",
             "Estimator fault held this long: failsafe (armed: land)", group="commander"),
    ParamDef("GF_MAX_HOR_DIST", REAL32, 20.0, 0.0, 10000.0, "m",
             "Geofence radius from home (0: off); breached in flight: GF_ACTION", group="commander"),
    ParamDef("GF_MAX_VER_DIST", REAL32, 10.0, 0.0, 10000.0, "m",
             "Geofence height above home (0: off); breached in flight: GF_ACTION", group="commander"),
    # the two actions take PX4's codes; their defaults are a lab vehicle's (hold where it is, PX4:
    # NAV_DLL_ACT 0 disabled, COM_OBL_ACT 0 land)
    ParamDef("NAV_DLL_ACT", INT32, 1, 0, 3, "",
             "GCS link loss action (in flight, COM_DL_LOSS_T after the last GCS heartbeat): "
             "0 disabled (announce only), 1 hold position, 2 return, 3 land", group="failsafe"),
    ParamDef("COM_OBL_ACT", INT32, 1, -1, 2, "",
             "Offboard loss action (in OFFBOARD, COM_OF_LOSS_T after the last setpoint): "
             "-1 disabled (announce only), 0 land, 1 hold position, 2 return", group="failsafe"),
    # PX4's default is 2 (hold); 3 keeps the return this stack has always flown on a breach
    ParamDef("GF_ACTION", INT32, 3, 0, 5, "",
             "Geofence breach action (GF_MAX_HOR_DIST, GF_MAX_VER_DIST, the fence plan's zones, in flight): "
             "0 none, 1 warning, 2 hold position, 3 return, 4 terminate (not offered: a warning), 5 land",
             group="failsafe"),
]


@dataclass
class Conditions:
    """What the commander knows this cycle (stack clock, ENU, SI units).

    t [s]; armed; in_air (the land detector); nav (the navigation state); x (3,) the estimated
    position [m]; home (3,) [m] or None (no geofence); fence: the fence plan's zones
    (flightstack.mission.zones.FenceZones, None: none); gcs_heartbeat, offboard_setpoint [s]: when the
    commander stamped the latest arrival (None: never); estimator_ok; saturated (the allocation);
    actuator_faults and actuator_text: the HAL's faults now (flightstack.hal); plant_ok.
    """

    t: float
    armed: bool
    in_air: bool
    nav: NavState
    x: np.ndarray
    home: np.ndarray | None = None
    fence: object = None
    gcs_heartbeat: float | None = None
    offboard_setpoint: float | None = None
    estimator_ok: bool = True
    saturated: bool = False
    actuator_faults: ActuatorFaultBits = ActuatorFaultBits(0)
    actuator_text: str = ""
    plant_ok: bool = True


@dataclass(frozen=True)
class Event:
    """A rule's announcement and the action it requests."""

    text: str
    action: Action = Action.NONE


_SUFFIX = {Action.NONE: "", Action.HOLD: ", holding position", Action.RTL: ", returning",
           Action.LAND: ", landing"}
_LANDING = (NavState.LAND, NavState.EMERGENCY)


def _during_landing(act: Action, c: Conditions) -> tuple[Action, str]:
    """(the action, its announcement's suffix): a landing (LAND, or the failsafe descent) goes on when a
    failsafe asks for less (hold, return), as ArduCopter keeps landing on a GCS failsafe: a link loss
    during a landing once held the vehicle in the air instead."""
    if act in (Action.HOLD, Action.RTL) and c.nav in _LANDING:
        return Action.NONE, ", landing continues"
    return act, _SUFFIX[act]


class Rule:
    """One failsafe: ``step`` once per commander cycle; ``active`` while its condition holds (the
    Failsafe ``flag`` the commander reports)."""

    flag = Failsafe(0)

    def __init__(self) -> None:
        self.active = False

    def step(self, c: Conditions, P) -> Event | None:  # pragma: no cover - interface
        raise NotImplementedError


class GcsLinkLost(Rule):
    """No GCS heartbeat for COM_DL_LOSS_T (once one was heard: no ground station, nothing to lose).
    In flight the NAV_DLL_ACT action; clears (announced) when a heartbeat arrives again."""

    flag = Failsafe.GCS_LINK_LOST

    def step(self, c: Conditions, P) -> Event | None:
        if c.gcs_heartbeat is None:
            return None
        loss_t = float(P.COM_DL_LOSS_T)
        lost = c.t - c.gcs_heartbeat > loss_t
        if lost and not self.active:
            self.active = True
            act = DLL_ACTIONS[int(P.NAV_DLL_ACT)] if c.armed and c.in_air else Action.NONE
            act, suffix = _during_landing(act, c)
            return Event(f"Failsafe: GCS link lost for {loss_t:g} s{suffix}", act)
        if not lost and self.active:
            self.active = False
            return Event("GCS link regained")
        return None


class OffboardLost(Rule):
    """In OFFBOARD, no setpoint for COM_OF_LOSS_T: the COM_OBL_ACT action, once; clears when
    setpoints arrive again (leaving OFFBOARD does not clear it: the action switched the mode). OFFBOARD
    is entered only with a setpoint, so before the first one there is nothing to lose."""

    flag = Failsafe.OFFBOARD_LOST

    def step(self, c: Conditions, P) -> Event | None:
        if c.offboard_setpoint is None:
            return None
        loss_t = float(P.COM_OF_LOSS_T)
        stale = c.t - c.offboard_setpoint > loss_t
        if not stale:
            self.active = False
            return None
        if c.nav != NavState.OFFBOARD or self.active:
            return None
        self.active = True
        act = OBL_ACTIONS[int(P.COM_OBL_ACT)]
        what = {Action.NONE: "no action", Action.HOLD: "holding position", Action.RTL: "returning",
                Action.LAND: "landing"}[act]
        if act in (Action.LAND, Action.RTL) and not c.armed:
            what += " (not armed)"
            act = Action.NONE
        return Event(f"Failsafe: offboard setpoints lost for {loss_t:g} s, {what}", act)


class EstimatorFault(Rule):
    """The estimator's faults held COM_POS_FS_DELAY (PX4's delay of the position-loss failsafe): the
    estimator restarts itself from the next fixes within ~0.1 s after an impact beyond the IMU's range
    or a burst of gated fixes, and a vehicle that touched down hard is not lost. Armed: land. Clears
    when the estimator is healthy."""

    flag = Failsafe.ESTIMATOR

    def __init__(self) -> None:
        super().__init__()
        self._since: float | None = None

    def step(self, c: Conditions, P) -> Event | None:
        if c.estimator_ok:
            self._since = None
            self.active = False
            return None
        self._since = c.t if self._since is None else self._since
        if self.active or c.t - self._since < float(P.COM_POS_FS_DELAY):
            return None
        self.active = True
        if c.armed and c.nav != NavState.LAND:
            return Event("Failsafe: estimator fault, landing", Action.LAND)
        return None


class SaturationHeld(Rule):
    """The allocation saturated for longer than SAT_HOLD_T: in flight, land. Clears when it is not
    saturated."""

    flag = Failsafe.ACTUATOR

    def __init__(self) -> None:
        super().__init__()
        self._since: float | None = None

    def step(self, c: Conditions, P) -> Event | None:
        if not c.saturated:
            self._since = None
            self.active = False
            return None
        self._since = c.t if self._since is None else self._since
        if self.active or not c.t - self._since > float(P.SAT_HOLD_T):
            return None
        self.active = True
        if c.armed and c.in_air:
            return Event("Failsafe: actuators saturated, landing", Action.LAND)
        return None


class ActuatorFault(Rule):
    """A new fault of the HAL's actuator drivers (servo or ESC; any fault, at the commander rate):
    in flight land (unless landing already), armed on the ground disarm. Active while the HAL reports
    a fault; the faults seen are kept (``latched``: the "actuators healthy" arming check)."""

    flag = Failsafe.ACTUATOR

    def __init__(self) -> None:
        super().__init__()
        self.latched = ActuatorFaultBits(0)

    def step(self, c: Conditions, P) -> Event | None:
        bits = ActuatorFaultBits(c.actuator_faults)
        self.active = bool(bits)
        new = bits & ~self.latched
        self.latched |= bits
        if not new:
            return None
        if c.armed and c.in_air:
            act = Action.LAND if c.nav != NavState.LAND else Action.NONE
        else:
            act = Action.DISARM if c.armed else Action.NONE
        return Event(f"Failsafe: actuator fault ({c.actuator_text})", act)


class Geofence(Rule):
    """In flight beyond GF_MAX_HOR_DIST from home or GF_MAX_VER_DIST above it (0: that limit off), or
    outside the fence plan's zones (inside an exclusion zone, or outside every inclusion zone when
    there is one: PX4's rule): the GF_ACTION action, once. The breach is kept for the flight (cleared at
    the next arming), so a report shows it."""

    flag = Failsafe.GEOFENCE

    def step(self, c: Conditions, P) -> Event | None:
        if not c.armed or c.home is None or not c.in_air or self.active:
            return None
        d = np.asarray(c.x, dtype=float) - np.asarray(c.home, dtype=float)
        hor, ver = float(P.GF_MAX_HOR_DIST), float(P.GF_MAX_VER_DIST)
        if hor > 0.0 and math.hypot(d[0], d[1]) > hor:
            why = f"{math.hypot(d[0], d[1]):.2f} m from home > GF_MAX_HOR_DIST {hor:g} m"
        elif ver > 0.0 and d[2] > ver:
            why = f"{d[2]:.2f} m above home > GF_MAX_VER_DIST {ver:g} m"
        else:
            why = c.fence.breach(c.x) if c.fence is not None else ""
        if not why:
            return None
        self.active = True
        code = int(P.GF_ACTION)
        act, suffix = _during_landing(GF_ACTIONS.get(code, Action.NONE), c)
        extra = " (flight termination not offered)" if code == 4 else ""
        return Event(f"Failsafe: geofence breached{suffix}{extra} ({why})", act)


class PlantLost(Rule):
    """The plant (the actuators' far end) stopped answering: disarm, the motors stop. The stack stops
    with it, so it never clears."""

    flag = Failsafe.PLANT_LOST

    def step(self, c: Conditions, P) -> Event | None:
        if c.plant_ok or self.active:
            return None
        self.active = True
        return Event("Failsafe: actuator link lost", Action.DISARM if c.armed else Action.NONE)


class TakeoffFailed:
    """A takeoff climb (TAKEOFF, or a mission's own takeoff) ended and the land detector never saw
    the vehicle leave the ground: it cannot reach the setpoint in the air, so land (then the
    auto-disarm). A climb of at most 2 LNDMC_ALT_MAX cannot fail. Asked by the commander when the
    navigator reports the climb's end."""

    def check(self, in_air: bool, climb: float, P) -> Event | None:
        if in_air or climb <= 2.0 * float(P.LNDMC_ALT_MAX):
            return None
        return Event("Takeoff failed: still on the ground, landing", Action.LAND)


def default_rules() -> list[Rule]:
    """The periodic rules in the order the commander steps them (one announcement each per cycle)."""
    return [EstimatorFault(), PlantLost(), SaturationHeld(), ActuatorFault(), Geofence(), OffboardLost(),
            GcsLinkLost()]
