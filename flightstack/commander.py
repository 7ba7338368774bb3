"""Commander: arming, flight modes, land detection and failsafes (PX4's commander module).

A pure state machine on the stack's clock: it is told the time, the estimate and the events
(arm/disarm requests, mode requests, link and estimator health) and it answers with the state
and the actions the navigator and the actuator layer must take. No clocks, no I/O.

States (declared with the messages, flightstack.msg.messages): arming DISARMED / ARMED; navigation
IDLE, TAKEOFF, HOLD (PX4's position hold / loiter), OFFBOARD, MISSION, LAND, RTL, EMERGENCY; and the
land detector's ON_GROUND / IN_AIR.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from flightstack.msg.messages import ArmingState, Failsafe, NavState

__all__ = ["LandState", "Commander", "CommanderParams", "ArmingDeniedError"]


class LandState(enum.IntEnum):
    ON_GROUND = 1
    IN_AIR = 2


class ArmingDeniedError(Exception):
    """Arming refused; the message names the failing check."""


@dataclass(frozen=True)
class CommanderParams:
    """Commander parameters (PX4 names where the meaning matches).

    COM_DISARM_LAND [s] auto-disarm after landing; LNDMC_Z_VEL_MAX [m/s] land-detector vertical speed;
    LNDMC_ALT_MAX [m] height above the ground estimate counted as landed; MIS_TAKEOFF_ALT [m];
    MPC_TKO_SPEED [m/s] takeoff climb rate; MPC_LAND_SPEED [m/s]; COM_OF_LOSS_T [s]; COM_DL_LOSS_T [s];
    SAT_HOLD_T [s] saturation held this long triggers a land; GF_MAX_HOR_DIST, GF_MAX_VER_DIST [m];
    COM_POS_FS_DELAY [s] an estimator fault must persist this long before its failsafe (PX4's delay of
    the position-loss failsafe): the estimator flags an impact beyond the IMU's range (refused
    samples) or a burst of gated fixes, and restarts itself from the next fixes within ~0.1 s; a
    vehicle that touched down hard or is recovering from saturation is not lost.
    """

    COM_DISARM_LAND: float = 2.0
    LNDMC_Z_VEL_MAX: float = 0.15
    LNDMC_ALT_MAX: float = 0.03
    MIS_TAKEOFF_ALT: float = 1.0
    MPC_TKO_SPEED: float = 0.5
    MPC_LAND_SPEED: float = 0.3
    COM_OF_LOSS_T: float = 1.0
    COM_DL_LOSS_T: float = 10.0
    SAT_HOLD_T: float = 2.0
    COM_POS_FS_DELAY: float = 1.0
    GF_MAX_HOR_DIST: float = 20.0
    GF_MAX_VER_DIST: float = 10.0
    ground_z: float = 0.0965  # body-0 CM height standing on the gear [m]


@dataclass
class Commander:
    """The commander state machine (see module doc)."""

    params: CommanderParams = field(default_factory=CommanderParams)
    arming: ArmingState = ArmingState.DISARMED
    nav: NavState = NavState.IDLE
    land: LandState = LandState.ON_GROUND
    failsafe: Failsafe = Failsafe(0)
    text: list[str] = field(default_factory=list)  # STATUSTEXT-like announcements, drained by the caller
    _landed_since: float | None = None
    _sat_since: float | None = None
    _est_bad_since: float | None = None
    _changed_at: float = 0.0

    # --- requests -------------------------------------------------------------------------
    def arm(self, t: float, checks: dict[str, bool], force: bool = False) -> None:
        """Arm if every pre-arm check passes (or ``force``); else raise ArmingDeniedError naming it."""
        if self.arming == ArmingState.ARMED:
            return
        for name, ok in checks.items():
            if not ok and not force:
                raise ArmingDeniedError(f"Arming denied: {name}")
        self.arming = ArmingState.ARMED
        self._changed_at = t
        self._landed_since = None
        self.say("Armed")

    def disarm(self, t: float, force: bool = False) -> None:
        """Disarm: allowed on the ground, or anywhere with ``force`` (PX4's 21196)."""
        if self.arming == ArmingState.DISARMED:
            return
        if self.land == LandState.IN_AIR and not force:
            raise ArmingDeniedError("Disarming denied: not landed")
        self.arming = ArmingState.DISARMED
        self.nav = NavState.IDLE
        self.say("Disarmed")

    def set_mode(self, t: float, nav: NavState) -> None:
        if nav != self.nav:
            self.nav = nav
            self._changed_at = t
            self.say(f"Mode {nav.name}")

    def takeoff(self, t: float) -> None:
        self.set_mode(t, NavState.TAKEOFF)

    def say(self, msg: str) -> None:
        self.text.append(msg)

    # --- periodic update -------------------------------------------------------------------
    def update(self, t: float, x0: np.ndarray, v0: np.ndarray, estimator_ok: bool = True,
               saturated: bool = False, plant_ok: bool = True) -> None:
        """Land detection, auto-disarm and failsafes at the commander rate (50 Hz)."""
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
        # failsafes
        if estimator_ok:
            self._est_bad_since = None
            self.failsafe &= ~Failsafe.ESTIMATOR
        else:
            self._est_bad_since = t if self._est_bad_since is None else self._est_bad_since
            held = t - self._est_bad_since >= P.COM_POS_FS_DELAY
            if held and not (self.failsafe & Failsafe.ESTIMATOR):
                self.failsafe |= Failsafe.ESTIMATOR
                if self.arming == ArmingState.ARMED and self.nav != NavState.LAND:
                    self.set_mode(t, NavState.LAND)
                    self.say("Failsafe: estimator fault, landing")
        if not plant_ok and not (self.failsafe & Failsafe.PLANT_LOST):
            self.failsafe |= Failsafe.PLANT_LOST
            self.say("Failsafe: actuator link lost")
        if saturated:
            self._sat_since = t if self._sat_since is None else self._sat_since
            if t - self._sat_since > P.SAT_HOLD_T and not (self.failsafe & Failsafe.ACTUATOR):
                self.failsafe |= Failsafe.ACTUATOR
                if self.arming == ArmingState.ARMED and self.land == LandState.IN_AIR:
                    self.set_mode(t, NavState.LAND)
                    self.say("Failsafe: actuators saturated, landing")
        else:
            self._sat_since = None
            self.failsafe &= ~Failsafe.ACTUATOR

    @property
    def armed(self) -> bool:
        return self.arming == ArmingState.ARMED
