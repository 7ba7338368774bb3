"""The commander's failsafe rules (flightstack.commander.failsafe), one test each: the rule fires at its
parameter's threshold and not before, announces once, requests its action, and clears when its
condition clears (where PX4 clears it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightstack.commander import Commander, CommanderParams, LandState
from flightstack.msg.messages import ActuatorFault, Failsafe, NavState

Z_GROUND = 0.0965
UP = np.array([0.0, 0.0, 1.0])  # 1 m up: in the air
STILL = np.zeros(3)
HOME = np.zeros(3)


def flying(**params) -> Commander:
    """An armed commander in HOLD, the land detector saying IN_AIR, with these parameter values."""
    c = Commander(dataclasses.replace(CommanderParams(), **params))
    c.arm(0.0, {"ok": True})
    c.update(0.0, UP, STILL)
    c.set_mode(0.0, NavState.HOLD)
    assert c.land == LandState.IN_AIR
    c.text.clear()
    return c


def failsafe_texts(c: Commander) -> list[str]:
    return [m for m in c.text if m.startswith("Failsafe")]


@pytest.mark.parametrize(("act", "mode", "suffix"), [
    (0, NavState.HOLD, ""), (1, NavState.HOLD, ", holding position"), (2, NavState.RTL, ", returning"),
    (3, NavState.LAND, ", landing")])
def test_gcs_link_lost_after_com_dl_loss_t_takes_nav_dll_act_and_clears_on_a_heartbeat(act, mode, suffix):
    c = flying(COM_DL_LOSS_T=3.0, NAV_DLL_ACT=act)
    c.update(1.0, UP, STILL)
    assert not c.failsafe  # no ground station heard yet: nothing to lose
    c.gcs_heartbeat(2.0)  # arrives at 2 s (the stack's clock), taken at the next update
    c.update(2.0, UP, STILL)
    assert c.gcs_heartbeat_t == 2.0
    c.update(5.0, UP, STILL)  # exactly COM_DL_LOSS_T: not yet
    assert not c.failsafe & Failsafe.GCS_LINK_LOST and not c.text
    for k in range(50):
        c.update(5.02 + 0.02 * k, UP, STILL)
    assert c.failsafe & Failsafe.GCS_LINK_LOST
    assert failsafe_texts(c) == [f"Failsafe: GCS link lost for 3 s{suffix}"]
    assert c.nav == mode
    assert c.take_request() == (None if act == 0 else mode)
    c.gcs_heartbeat(6.9)
    c.update(7.0, UP, STILL)
    assert not c.failsafe and c.text[-1] == "GCS link regained"


def test_gcs_link_lost_on_the_ground_only_announces() -> None:
    c = Commander(dataclasses.replace(CommanderParams(), NAV_DLL_ACT=2))
    c.arm(0.0, {"ok": True})
    c.gcs_heartbeat(0.0)
    c.update(0.0, np.array([0.0, 0.0, Z_GROUND]), STILL)
    c.update(10.02, np.array([0.0, 0.0, Z_GROUND]), STILL)
    assert failsafe_texts(c) == ["Failsafe: GCS link lost for 10 s"] and c.take_request() is None


@pytest.mark.parametrize("act", [1, 2])
def test_a_link_loss_or_a_breach_during_a_landing_lets_it_land(act: int) -> None:
    """A landing (LAND, or the failsafe descent) goes on when a failsafe asks for less: a GCS link lost
    during a landing once switched it to HOLD, and the vehicle hovered. It is announced all the same."""
    c = flying(COM_DL_LOSS_T=3.0, NAV_DLL_ACT=act, GF_MAX_VER_DIST=3.0, GF_ACTION=act + 1)
    c.gcs_heartbeat(0.5)
    c.update(1.0, UP, STILL, home=HOME)
    c.set_mode(1.0, NavState.LAND)
    for k in range(40):
        c.update(1.02 + 0.1 * k, UP, STILL, home=HOME)
    c.update(5.1, UP + np.array([0.0, 0.0, 2.5]), STILL, home=HOME)  # above GF_MAX_VER_DIST
    assert c.failsafe & Failsafe.GCS_LINK_LOST and c.failsafe & Failsafe.GEOFENCE
    assert failsafe_texts(c) == ["Failsafe: GCS link lost for 3 s, landing continues",
                                 "Failsafe: geofence breached, landing continues (3.50 m above home > "
                                 "GF_MAX_VER_DIST 3 m)"]
    assert c.nav == NavState.LAND and c.take_request() is None
    # in HOLD the same loss holds (or returns): only a landing is let be
    h = flying(COM_DL_LOSS_T=3.0, NAV_DLL_ACT=act)
    h.gcs_heartbeat(0.5)
    h.update(1.0, UP, STILL)
    h.update(4.6, UP, STILL)
    assert h.nav == (NavState.HOLD if act == 1 else NavState.RTL)


@pytest.mark.parametrize(("act", "mode", "what"), [
    (-1, NavState.OFFBOARD, "no action"), (0, NavState.LAND, "landing"),
    (1, NavState.HOLD, "holding position"), (2, NavState.RTL, "returning")])
def test_offboard_lost_after_com_of_loss_t_takes_com_obl_act_and_clears_with_setpoints(act, mode, what):
    c = flying(COM_OF_LOSS_T=0.5, COM_OBL_ACT=act)
    c.offboard_setpoint_arrived(1.0)
    c.update(1.0, UP, STILL)
    c.set_mode(1.0, NavState.OFFBOARD)
    c.update(1.5, UP, STILL)  # exactly COM_OF_LOSS_T after the last setpoint
    assert not c.failsafe & Failsafe.OFFBOARD_LOST
    for k in range(50):
        c.update(1.52 + 0.02 * k, UP, STILL)
    assert c.failsafe & Failsafe.OFFBOARD_LOST
    assert failsafe_texts(c) == [f"Failsafe: offboard setpoints lost for 0.5 s, {what}"]
    assert c.nav == mode and c.take_request() == (None if act == -1 else mode)
    c.offboard_setpoint_arrived(2.9)
    c.update(3.0, UP, STILL)
    assert not c.failsafe


def test_offboard_loss_counts_only_in_offboard() -> None:
    c = flying()
    c.offboard_setpoint_arrived(1.0)
    c.update(1.0, UP, STILL)
    c.update(5.0, UP, STILL)  # the stream stopped long ago, but HOLD needs none
    assert not c.failsafe and not c.text


def test_estimator_fault_held_com_pos_fs_delay_lands_and_clears_when_healthy() -> None:
    c = flying(COM_POS_FS_DELAY=0.5)
    c.update(1.0, UP, STILL, estimator_ok=False)
    c.update(1.48, UP, STILL, estimator_ok=False)
    assert not c.failsafe and c.nav == NavState.HOLD
    c.update(1.5, UP, STILL, estimator_ok=False)  # held exactly COM_POS_FS_DELAY
    assert c.failsafe & Failsafe.ESTIMATOR
    assert c.nav == NavState.LAND and c.take_request() == NavState.LAND
    c.set_mode(1.6, NavState.HOLD)  # a ground station takes over: the same fault is not announced again
    for k in range(30):
        c.update(1.62 + 0.02 * k, UP, STILL, estimator_ok=False)
    assert failsafe_texts(c) == ["Failsafe: estimator fault, landing"] and c.nav == NavState.HOLD
    c.update(2.5, UP, STILL)
    assert not c.failsafe


@pytest.mark.parametrize("in_air", [True, False])
def test_a_new_actuator_fault_lands_in_the_air_or_disarms_on_the_ground(in_air: bool) -> None:
    c = flying() if in_air else Commander()
    if not in_air:
        c.arm(0.0, {"ok": True})
        c.update(0.0, np.array([0.0, 0.0, Z_GROUND]), STILL)
        c.text.clear()
    x = UP if in_air else np.array([0.0, 0.0, Z_GROUND])
    c.update(1.0, x, STILL, actuator_faults=(ActuatorFault(0), ""))
    assert not c.failsafe
    fault = (ActuatorFault.SERVO_TIMEOUT, "servo 12 no_response")
    for k in range(10):  # the HAL reports the fault at every poll: announced once
        c.update(1.02 + 0.02 * k, x, STILL, actuator_faults=fault)
    assert c.failsafe & Failsafe.ACTUATOR
    assert failsafe_texts(c) == ["Failsafe: actuator fault (servo 12 no_response)"]
    if in_air:
        assert c.nav == NavState.LAND and c.take_request() == NavState.LAND and c.armed
    else:
        assert not c.armed and "Disarmed" in c.text and c.take_request() is None
    c.update(1.3, x, STILL, actuator_faults=(ActuatorFault(0), ""))
    assert not c.failsafe  # the HAL no longer reports it ...
    assert not c.health.actuators_ok  # ... but a fault seen denies the next arming
    if not in_air:
        assert c.request_arm(1.4) == (False, "Arming denied: actuators healthy")


def test_saturation_held_beyond_sat_hold_t_lands_and_clears() -> None:
    c = flying(SAT_HOLD_T=1.0)
    c.update(1.0, UP, STILL, saturated=True)
    c.update(2.0, UP, STILL, saturated=True)  # exactly SAT_HOLD_T
    assert not c.failsafe
    c.update(1.5, UP, STILL, saturated=False)  # a break restarts the count
    for k in range(60):
        c.update(2.02 + 0.02 * k, UP, STILL, saturated=True)
    assert c.failsafe & Failsafe.ACTUATOR
    assert failsafe_texts(c) == ["Failsafe: actuators saturated, landing"]
    assert c.nav == NavState.LAND and c.take_request() == NavState.LAND
    c.update(3.5, UP, STILL, saturated=False)
    assert not c.failsafe


@pytest.mark.parametrize("axis", ["horizontal", "vertical"])
def test_geofence_breach_returns_once_and_is_kept_for_the_flight(axis: str) -> None:
    c = flying(GF_MAX_HOR_DIST=5.0, GF_MAX_VER_DIST=3.0)
    edge = np.array([3.0, 4.0, 1.0]) if axis == "horizontal" else np.array([0.0, 0.0, 3.0])
    out = edge + (np.array([0.0, 0.1, 0.0]) if axis == "horizontal" else np.array([0.0, 0.0, 0.1]))
    c.update(1.0, edge, STILL, home=HOME)  # on the fence: inside
    assert not c.failsafe
    for k in range(10):
        c.update(1.02 + 0.02 * k, out, STILL, home=HOME)
    assert c.failsafe & Failsafe.GEOFENCE
    why = "5.08 m from home > GF_MAX_HOR_DIST 5 m" if axis == "horizontal" else \
        "3.10 m above home > GF_MAX_VER_DIST 3 m"
    assert failsafe_texts(c) == [f"Failsafe: geofence breached, returning ({why})"]
    assert c.nav == NavState.RTL and c.take_request() == NavState.RTL
    c.update(2.0, UP, STILL, home=HOME)  # back inside: the breach stays on record for this flight
    assert c.failsafe & Failsafe.GEOFENCE
    c.disarm(3.0, force=True)
    c.arm(4.0, {"ok": True})  # a new flight
    assert not c.failsafe


def _zones(items):
    from flightstack.mission import MissionStore

    store = MissionStore()
    chk = store.fence.replace(items)
    assert chk.ok, chk.text
    return store.fence


def _square(cmd: int, half: float, lat0: float = 47.397742, lon0: float = 8.545594, seq0: int = 0):
    """A square fence polygon of side 2 half [m] about the PX4 SITL origin (global frame, 4 vertices)."""
    from flightstack.mission.items import MissionItem

    dlat, dlon = half / 111_195.0, half / (111_195.0 * np.cos(np.radians(lat0)))
    corners = [(-1, -1), (-1, 1), (1, 1), (1, -1)]
    return [MissionItem(seq0 + k, 0, cmd, 4.0, x=lat0 + a * dlat, y=lon0 + b * dlon)
            for k, (a, b) in enumerate(corners)]


@pytest.mark.parametrize(("code", "mode", "suffix"), [
    (0, NavState.HOLD, ""), (1, NavState.HOLD, ""), (2, NavState.HOLD, ", holding position"),
    (3, NavState.RTL, ", returning"), (4, NavState.HOLD, " (flight termination not offered)"),
    (5, NavState.LAND, ", landing")])
def test_leaving_an_inclusion_polygon_takes_gf_action(code: int, mode: NavState, suffix: str) -> None:
    """PX4's GF_ACTION codes: 0 none, 1 warning, 2 hold, 3 return, 4 terminate (not offered), 5 land."""
    c = flying(GF_ACTION=code)
    c.fence = _zones(_square(5001, 4.0))
    c.update(1.0, np.array([3.5, -3.5, 1.0]), STILL, home=HOME)  # inside the 8 m square
    assert not c.failsafe
    c.update(1.02, np.array([4.3, 0.0, 1.0]), STILL, home=HOME)
    c.update(1.04, np.array([4.5, 0.0, 1.0]), STILL, home=HOME)
    assert c.failsafe & Failsafe.GEOFENCE
    assert failsafe_texts(c) == [f"Failsafe: geofence breached{suffix} (outside every inclusion zone)"]
    assert c.nav == mode


def test_exclusion_zones_inside_an_inclusion_circle() -> None:
    """Inside the inclusion circle and outside the exclusion square and circle is inside the fence."""
    from flightstack.mission.items import MissionItem

    lat0, lon0 = 47.397742, 8.545594
    items = _square(5002, 1.0)  # exclusion 2 m square at the origin
    items.append(MissionItem(4, 0, 5003, 10.0, x=lat0, y=lon0))  # inclusion circle, 10 m
    items.append(MissionItem(5, 0, 5004, 1.0, x=lat0 + 5.0 / 111_195.0, y=lon0))  # exclusion, 5 m north
    fence = _zones(items)
    for x, why in [((3.0, 0.0), ""), ((0.5, 0.5), "inside exclusion polygon 0"),
                   ((0.0, 5.5), "inside exclusion circle 1"), ((0.0, 10.5), "outside every inclusion zone")]:
        assert fence.zones.breach(np.array([*x, 1.0])) == why, x
    c = flying()
    c.fence = fence
    c.update(1.0, np.array([3.0, 0.0, 1.0]), STILL, home=HOME)
    assert not c.failsafe
    c.update(1.02, np.array([0.0, 5.2, 1.0]), STILL, home=HOME)
    assert failsafe_texts(c) == ["Failsafe: geofence breached, returning (inside exclusion circle 1)"]


def test_a_geofence_limit_of_zero_is_off() -> None:
    c = flying(GF_MAX_HOR_DIST=0.0, GF_MAX_VER_DIST=0.0)
    c.update(1.0, np.array([500.0, 0.0, 400.0]), STILL, home=HOME)
    assert not c.failsafe and c.nav == NavState.HOLD


def test_a_lost_plant_disarms() -> None:
    c = flying()
    c.update(1.0, UP, STILL, plant_ok=True)
    assert not c.failsafe
    c.report_plant_lost(1.5)
    c.report_plant_lost(1.6)
    assert c.failsafe & Failsafe.PLANT_LOST and not c.armed
    assert failsafe_texts(c) == ["Failsafe: actuator link lost"] and "Disarmed" in c.text
    assert c.request_arm(2.0) == (False, "Arming denied: plant connected")


def test_a_takeoff_that_ends_on_the_ground_lands() -> None:
    c = Commander()
    c.arm(0.0, {"ok": True})
    c.update(0.0, np.array([0.0, 0.0, Z_GROUND]), STILL)
    assert c.request_mode(0.0, NavState.TAKEOFF, alt_m=1.0)[0]
    assert not c.takeoff_ended(3.0, 2.0 * c.params.LNDMC_ALT_MAX)  # a climb that short cannot fail
    assert c.takeoff_ended(3.0, 1.0)
    assert c.text[-2:] == ["Takeoff failed: still on the ground, landing", "Mode LAND"]
    assert c.take_request() == NavState.LAND
    c2 = flying()
    assert not c2.takeoff_ended(3.0, 1.0) and c2.nav == NavState.HOLD  # in the air: done


def test_the_navigator_flies_the_mode_the_commander_decides() -> None:
    """The geofence rule decides the return; the navigator, told by the commander, flies it."""
    from flightstack.control.gains import load_gains
    from flightstack.mission import MissionStore
    from flightstack.mission.feasibility import VehicleModel
    from flightstack.navigator.manager import Navigator
    from flightstack.paramtable import build_param_store

    store = build_param_store(load_gains(), CommanderParams())
    c = Commander(dataclasses.replace(CommanderParams(), GF_MAX_HOR_DIST=2.0))
    nav = Navigator(c, store, MissionStore(VehicleModel(), params=store))
    home = nav.mission_store.geo.home_enu
    x = home + np.array([0.0, 0.0, 1.0])
    nav.observe(0.0, x, STILL, np.eye(3))
    c.arm(0.0, {"ok": True})
    nav.hold_here()
    c.update(0.0, x, STILL, home=home)
    nav.update(0.0)
    assert nav.traj is None
    x = home + np.array([2.5, 0.0, 1.0])
    nav.observe(0.02, x, STILL, np.eye(3))
    c.update(0.02, x, STILL, home=home)
    nav.update(0.02)
    assert c.nav == NavState.RTL and nav.after == "rtl" and nav.traj is not None
    assert np.allclose(nav.traj.evaluate(nav.traj.t_end).x[:2], home[:2])  # the return's leg home


def test_a_fence_breach_returns_to_the_nearest_rally_point() -> None:
    """The fence plan wired by the navigator decides the breach; the return flies to the nearest of the
    rally plan's points (PX4's RTL_TYPE 0 with rally points), then descends and lands there."""
    from flightstack.control.gains import load_gains
    from flightstack.mission import MissionStore
    from flightstack.mission.feasibility import VehicleModel
    from flightstack.mission.items import MissionItem
    from flightstack.navigator.manager import Navigator
    from flightstack.paramtable import build_param_store

    store = build_param_store(load_gains(), CommanderParams())
    c = Commander()
    ms = MissionStore(VehicleModel(), params=store)
    nav = Navigator(c, store, ms)
    assert c.fence is ms.fence  # the commander reads the fence plan the bridge fills
    assert ms.fence.replace(_square(5001, 3.0)).ok
    geo = ms.geo
    rally = [(4.0, -1.0), (-6.0, 6.0)]  # ENU east, north [m]
    items = []
    for k, (e, n) in enumerate(rally):
        lat, lon, _ = geo.geodetic_from_enu(np.array([e, n, 0.0]))
        items.append(MissionItem(k, 6, 5100, x=lat, y=lon, z=0.0))
    assert ms.rally.replace(items).ok and len(ms.rally.points) == 2
    home = geo.home_enu
    x = home + np.array([0.0, 0.0, 1.0])
    nav.observe(0.0, x, STILL, np.eye(3))
    c.arm(0.0, {"ok": True})
    nav.hold_here()
    c.update(0.0, x, STILL, home=home)
    nav.update(0.0)
    x = home + np.array([3.2, 0.0, 1.0])  # out of the 6 m square, nearest to rally point 0
    nav.observe(0.02, x, STILL, np.eye(3))
    c.update(0.02, x, STILL, home=home)
    nav.update(0.02)
    assert c.nav == NavState.RTL and "Returning to rally point 0" in c.text
    legs = [nav.traj.evaluate(nav.traj.t_end).x] + [leg for leg, _ in nav._rtl_legs]
    assert np.allclose(legs[0][:2], rally[0], atol=1e-6)
    assert np.allclose(nav.rtl_target[:2], rally[0], atol=1e-6)
    ms.rally.clear()
    assert nav.return_point(x)[1] == "home"


def test_a_mission_item_outside_the_fence_plan_is_refused_and_the_stored_mission_kept() -> None:
    """PX4's feasibility check against the geofence: each item's position inside the zones."""
    from flightstack.mission import MissionStore
    from flightstack.mission.items import MissionItem

    ms = MissionStore()
    ok = [MissionItem(0, 1, 16, x=1.0, y=1.0, z=-1.0), MissionItem(1, 1, 16, x=2.0, y=1.0, z=-1.0)]
    assert ms.replace(ok).ok
    assert ms.fence.replace(_square(5001, 3.0)).ok  # 6 m square about home
    far = [MissionItem(0, 1, 16, x=1.0, y=1.0, z=-1.0), MissionItem(1, 1, 16, x=4.0, y=0.0, z=-1.0)]
    chk = ms.replace(far)
    assert not chk.ok and chk.text == "item 1: outside the geofence (outside every inclusion zone)"
    assert ms.items == tuple(ok)
