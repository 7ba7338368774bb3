"""Commander state machine: arming checks, land detection, auto-disarm, failsafes (each failsafe
rule on its own: tests/test_failsafe.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.commander import ArmingDeniedError, Commander, LandState
from flightstack.msg.messages import ArmingState, Failsafe, NavState

Z_GROUND = 0.0965


def test_arming_denial_names_the_failing_check_and_force_overrides() -> None:
    c = Commander()
    with pytest.raises(ArmingDeniedError, match="estimator healthy"):
        c.arm(0.0, {"plant connected": True, "estimator healthy": False})
    assert c.arming == ArmingState.DISARMED
    c.arm(0.0, {"estimator healthy": False}, force=True)
    assert c.armed and "Armed" in c.text


def test_takeoff_detected_then_landing_and_auto_disarm() -> None:
    c = Commander()
    c.arm(0.0, {"ok": True})
    assert c.request_mode(0.0, NavState.TAKEOFF, alt_m=1.0)[0]
    still = np.zeros(3)
    c.update(0.5, np.array([0.0, 0.0, Z_GROUND]), still)
    assert c.land == LandState.ON_GROUND and c.armed  # not disarmed right after arming
    c.update(1.0, np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.4]))
    assert c.land == LandState.IN_AIR
    with pytest.raises(ArmingDeniedError, match="not landed"):
        c.disarm(1.0)
    c.set_mode(2.0, NavState.LAND)
    t = 5.0
    for _ in range(100):  # settled on the gear: landed after 0.3 s, disarmed COM_DISARM_LAND later
        c.update(t, np.array([0.0, 0.0, Z_GROUND + 0.005]), still)
        t += 0.02
    assert c.land == LandState.ON_GROUND
    assert not c.armed and "Landing detected" in c.text and "Disarmed" in c.text


def test_estimator_fault_lands_and_saturation_held_too_long_lands() -> None:
    c = Commander()
    c.arm(0.0, {"ok": True})
    c.update(1.0, np.array([0.0, 0.0, 1.0]), np.zeros(3))
    c.set_mode(1.0, NavState.HOLD)
    # a fault that clears within COM_POS_FS_DELAY (the estimator restarted itself) is not a failsafe
    for k in range(40):
        c.update(1.1 + 0.02 * k, np.array([0.0, 0.0, 1.0]), np.zeros(3), estimator_ok=k >= 30)
    assert c.nav == NavState.HOLD and not c.failsafe & Failsafe.ESTIMATOR
    # held longer: land
    for k in range(60):
        c.update(2.0 + 0.02 * k, np.array([0.0, 0.0, 1.0]), np.zeros(3), estimator_ok=False)
    assert c.nav == NavState.LAND and c.failsafe & Failsafe.ESTIMATOR
    assert c.text.count("Failsafe: estimator fault, landing") == 1
    c2 = Commander()
    c2.arm(0.0, {"ok": True})
    c2.update(0.1, np.array([0.0, 0.0, 1.0]), np.zeros(3))
    c2.set_mode(0.1, NavState.HOLD)
    for k in range(200):  # 4 s of saturation at 50 Hz, SAT_HOLD_T = 2 s
        c2.update(0.2 + 0.02 * k, np.array([0.0, 0.0, 1.0]), np.zeros(3), saturated=True)
    assert c2.nav == NavState.LAND and c2.failsafe & Failsafe.ACTUATOR
    assert any("saturated" in s for s in c2.text)


def test_the_commanders_own_preflight_checks_name_the_first_that_fails() -> None:
    """Arming checks live in the commander: the health it was told, checked in a fixed order."""
    c = Commander()
    c.health.params_ok = False
    assert c.request_arm(0.0) == (False, "Arming denied: parameters valid")
    c.health.estimator_ok = False
    assert c.request_arm(0.0) == (False, "Arming denied: estimator healthy") and not c.armed
    c.health.extra = {"preflight": True}
    assert c.request_arm(0.0, force=True) == (True, "") and c.armed
    assert c.request_disarm(0.1) == (True, "") and not c.armed


@pytest.mark.parametrize("climbs", [True, False])
def test_takeoff_that_never_leaves_the_ground_lands_and_disarms(climbs: bool) -> None:
    """The navigator's takeoff climb ends: HOLD when the land detector saw the takeoff; a vehicle
    still on its gear (it could not climb) is not left holding a setpoint 1 m up: "Takeoff failed",
    LAND, then the auto-disarm."""
    from flightstack.commander import CommanderParams
    from flightstack.control.gains import load_gains
    from flightstack.mission import MissionStore
    from flightstack.mission.feasibility import VehicleModel
    from flightstack.navigator.manager import Navigator
    from flightstack.paramtable import build_param_store

    store = build_param_store(load_gains(), CommanderParams())
    c = Commander()
    nav = Navigator(c, store, MissionStore(VehicleModel(), params=store))
    x, still = np.array([0.0, 0.0, Z_GROUND]), np.zeros(3)
    nav.observe(0.0, x, still, np.eye(3))
    c.arm(0.0, {"ok": True})
    ok, why = nav.takeoff(1.0)
    assert ok, why
    t = 0.0
    while t < 12.0:
        sp = nav.setpoint(t)
        if climbs:
            x = np.array(sp.x)  # flies its setpoint
        nav.observe(t, x, still, np.eye(3))
        c.update(t, x, still)
        nav.update(t)
        t += 0.02
    if climbs:
        assert c.nav == NavState.HOLD and c.armed and "Takeoff detected" in c.text
        assert not any(m.startswith("Takeoff failed") for m in c.text)
    else:
        assert "Takeoff failed: still on the ground, landing" in c.text and "Mode LAND" in c.text
        assert not c.armed and "Disarmed" in c.text


def test_the_commander_decides_whether_offboard_may_start() -> None:
    """Entering OFFBOARD needs a live setpoint stream (PX4's offboard signal): the commander decides from
    the arrivals it stamps (a queued one counts), against COM_OF_LOSS_T; the MAVLink side only forwards
    the request."""
    c = Commander()
    loss_t = float(c.params.COM_OF_LOSS_T)
    ok, why = c.offboard_available(1.0)
    assert not ok and "no setpoint stream" in why  # nothing ever arrived
    c.offboard_setpoint_arrived(1.0)  # queued until the next update
    assert c.offboard_available(1.0 + 0.5 * loss_t) == (True, "")
    c.update(1.1, np.zeros(3), np.zeros(3))
    assert c.offboard_t == 1.0
    assert c.offboard_available(1.0 + loss_t)[0]
    ok, why = c.offboard_available(1.0 + loss_t + 0.01)  # the stream went quiet
    assert not ok and "no setpoint stream" in why


def test_a_takeoff_above_the_geofence_height_is_denied_by_the_commander() -> None:
    import dataclasses

    from flightstack.commander import CommanderParams

    c = Commander(dataclasses.replace(CommanderParams(), GF_MAX_VER_DIST=5.0))
    assert c.takeoff_allowed(5.0) == (True, "")
    ok, why = c.takeoff_allowed(5.5)
    assert not ok and why == "Takeoff denied: 5.5 m above home > GF_MAX_VER_DIST 5 m"
    off = Commander(dataclasses.replace(CommanderParams(), GF_MAX_VER_DIST=0.0))  # 0: no height limit
    assert off.takeoff_allowed(500.0)[0]


@pytest.mark.parametrize("t0", [0.0, 3.7, 120.25])
def test_a_mode_is_entered_only_when_the_commander_finds_its_requirements_met(t0: float) -> None:
    """request_mode: TAKEOFF, LAND, RTL and MISSION need an armed vehicle, a takeoff a finite positive
    altitude, OFFBOARD a live setpoint stream, a reposition a vehicle in the air; a refused request
    leaves the mode as it was, and HOLD on the ground while disarmed is IDLE."""
    c = Commander()
    for nav, text in ((NavState.TAKEOFF, "Takeoff denied: not armed"),
                      (NavState.LAND, "Land denied: not armed"),
                      (NavState.RTL, "Return denied: not armed"),
                      (NavState.MISSION, "Mission start denied: not armed")):
        facts = {"alt_m": 2.0} if nav == NavState.TAKEOFF else {}
        assert c.request_mode(t0, nav, **facts) == (False, text)
        assert c.nav == NavState.IDLE
    assert c.request_mode(t0, NavState.HOLD) == (True, "") and c.nav == NavState.IDLE
    ok, why = c.request_mode(t0, NavState.OFFBOARD)
    assert not ok and "no setpoint stream" in why and c.nav == NavState.IDLE
    c.arm(t0, checks={})
    for alt in (math.nan, -1.0, 0.0, None):
        ok, why = c.request_mode(t0, NavState.TAKEOFF, alt_m=alt)
        assert not ok and why.startswith("Takeoff denied: altitude") and c.nav == NavState.IDLE
    assert c.request_mode(t0, NavState.HOLD, reposition=True) == (False, "Reposition denied: not flying")
    assert c.request_mode(t0, NavState.TAKEOFF, alt_m=2.0) == (True, "") and c.nav == NavState.TAKEOFF
    assert "Mode TAKEOFF" in c.text
    c.offboard_setpoint_arrived(t0)
    assert c.request_mode(t0 + 0.1, NavState.OFFBOARD) == (True, "") and c.nav == NavState.OFFBOARD
    c.land = LandState.IN_AIR
    assert c.request_mode(t0 + 0.2, NavState.HOLD, reposition=True) == (True, "") and c.nav == NavState.HOLD
    assert c.request_mode(t0 + 0.3, NavState.RTL) == (True, "") and c.nav == NavState.RTL
