"""Missions: items -> minimum-snap pose trajectories, frames, timing, feasibility, the store's staging."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack import frames
from flightstack.mission import (
    GeoFrame,
    MavCmd,
    MavFrame,
    MissionError,
    MissionItem,
    MissionLimits,
    MissionProgress,
    MissionResult,
    MissionStore,
    StartPose,
    VehicleModel,
    plan_mission,
    validate,
)
from flightstack.mission.plan import PEAK_SPEED
from flightstack.navigator import PoseTrajectory, figure_r_waypoints
from flightstack.paramtable import build_param_store

FIG_R = [
    (0, [0, 0, 0.0965], [0, 0, 0]),
    (10, [1, 1, 2], [-180, -64, 0]),
    (20, [2, 2, 2], [-270, -64, 0]),
    (30, [3, 1, 2], [-360, -64, 0]),
    (40, [2, 0, 2], [-450, -64, 0]),
    (50, [1, 1, 2], [-540, -64, 0]),
    (60, [0, 1, 2], [-540, -45, 0]),
]


def pose_item(seq: int, t: float, x_enu, h, frame: int = MavFrame.LOCAL_NED) -> MissionItem:
    """A WAYPOINT_USER_1 item from ENU [m] and h = [yaw, pitch, roll] [deg]."""
    return MissionItem(
        seq=seq,
        frame=frame,
        command=MavCmd.WAYPOINT_USER_1,
        param1=t,
        param2=h[2],
        param3=h[1],
        param4=h[0],
        x=x_enu[1],
        y=x_enu[0],
        z=-x_enu[2],
    )


def fig_r_items() -> list[MissionItem]:
    return [pose_item(k, t, x, h) for k, (t, x, h) in enumerate(FIG_R)]


def test_figure_r_items_give_appendix_a6_trajectory_and_are_feasible() -> None:
    chk = validate(fig_r_items(), VehicleModel())
    assert chk.ok, chk.text
    ref = PoseTrajectory.from_waypoints(figure_r_waypoints())
    t = np.linspace(0.0, 60.0, 601)
    a, b = chk.plan.trajectory.evaluate_many(t), ref.evaluate_many(t)
    assert np.abs(a.x - b.x).max() < 1e-9 and np.abs(a.h - b.h).max() < 1e-9
    rep = chk.report
    # hover is ~5.6 N per TA; the gimbal effort of A.6 is small
    assert 5.0 < rep.max_thrust < 7.0 and rep.max_gimbal_torque < 0.1 and rep.max_envelope_use < 0.1


def test_user1_yaw_turns_the_way_the_numbers_go_even_for_180_deg() -> None:
    geo, L = GeoFrame(), MissionLimits()
    start = StartPose(np.array([0, 0, 2.0]), np.eye(3))
    for yaw1 in (-180.0, 180.0):
        plan = plan_mission([pose_item(0, 5, [0, 0, 2], [yaw1, 0, 0])], geo, L, start)
        h = plan.trajectory.evaluate_many(np.linspace(0, 5, 51)).h[:, 0]
        assert h[-1] == pytest.approx(yaw1) and np.all(np.sign(np.diff(h)) * np.sign(yaw1) >= -1e-12)
    # NAV_WAYPOINT takes the shortest turn from the present yaw
    R_350 = frames.R0_from_h_deg(np.array([350.0, 0, 0]))
    it = MissionItem(0, MavFrame.LOCAL_NED, MavCmd.NAV_WAYPOINT, param4=10.0, x=0, y=0, z=-2.0)
    plan = plan_mission([it], geo, L, StartPose(np.array([0, 0, 2.0]), R_350))
    h0, h1 = plan.waypoints[0].h[0], plan.waypoints[-1].h[0]
    assert h1 - h0 == pytest.approx(20.0)


def test_frames_local_global_and_relative_alt_agree() -> None:
    geo = GeoFrame()
    x_enu = np.array([3.0, -2.0, 2.5])
    for fr in (
        MavFrame.LOCAL_NED,
        MavFrame.LOCAL_ENU,
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL,
    ):
        x, y, z = geo.enu_to_item(fr, x_enu)
        assert np.allclose(geo.item_to_enu(fr, x, y, z), x_enu, atol=1e-6)
    lat, lon, alt = geo.enu_to_item(MavFrame.GLOBAL_INT, np.zeros(3))
    assert (lat, lon, alt) == pytest.approx((47.397742, 8.545594, 488.0))
    # relative altitude counts from home
    geo.set_home_enu(np.array([0.0, 0.0, 1.0]))
    _, _, rel = geo.enu_to_item(MavFrame.GLOBAL_RELATIVE_ALT, np.array([0.0, 0.0, 3.0]))
    assert rel == pytest.approx(2.0, abs=1e-6)


def test_untimed_segments_respect_the_speed_limits() -> None:
    geo, L = GeoFrame(), MissionLimits(v_xy=0.5, v_up=0.25)
    items = [
        MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_TAKEOFF, param4=math.nan, z=2.0),
        MissionItem(1, MavFrame.LOCAL_NED, MavCmd.NAV_WAYPOINT, param4=90.0, x=0.0, y=4.0, z=-2.0),
        MissionItem(2, MavFrame.LOCAL_NED, MavCmd.NAV_LAND, param4=math.nan, x=math.nan, y=math.nan),
    ]
    plan = plan_mission(items, geo, L, StartPose.ground(geo))
    assert plan.final_action == "land" and plan.knot_seq == [-1, 0, 1, 2]
    sp = plan.trajectory.evaluate_many(np.linspace(plan.trajectory.t_start, plan.trajectory.t_end, 2000))
    assert np.abs(sp.v[:, 2]).max() <= 0.25 + 1e-6
    assert np.hypot(sp.v[:, 0], sp.v[:, 1]).max() <= 0.5 + 1e-6
    assert plan.waypoints[2].x == pytest.approx([4.0, 0.0, 2.0])
    assert plan.waypoints[2].h[0] == pytest.approx(90.0)


@pytest.mark.parametrize(
    "item, result",
    [
        (
            MissionItem(0, MavFrame.LOCAL_NED, MavCmd.WAYPOINT_USER_1, math.nan, 0, 0, 0, 0, 0, -2),
            "INVALID_PARAM1",
        ),
        (
            MissionItem(0, MavFrame.LOCAL_NED, MavCmd.WAYPOINT_USER_1, 5, 0, 0, math.nan, 0, 0, -2),
            "INVALID_PARAM4",
        ),
        (
            MissionItem(0, MavFrame.LOCAL_NED, MavCmd.NAV_WAYPOINT, 0, 0, 0, 0, math.nan, 0, -2),
            "INVALID_PARAM5_X",
        ),
        (
            MissionItem(0, MavFrame.GLOBAL_INT, MavCmd.NAV_WAYPOINT, 0, 0, 0, 0, 95.0, 8.5, 2),
            "INVALID_PARAM5_X",
        ),
        (MissionItem(0, 12, MavCmd.NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, -2), "UNSUPPORTED_FRAME"),
        (MissionItem(0, MavFrame.LOCAL_NED, 183, 0, 0, 0, 0, 0, 0, -2), "UNSUPPORTED"),
    ],
)
def test_malformed_items_get_specific_results(item: MissionItem, result: str) -> None:
    chk = validate([item], VehicleModel())
    assert not chk.ok and chk.result == MissionResult[result] and "item 0" in chk.text


def test_times_must_increase_and_a_t0_item_must_be_where_the_vehicle_is() -> None:
    items = fig_r_items()
    bad = [items[0], pose_item(1, 20, [2, 2, 2], [-270, -64, 0]), pose_item(2, 15, [1, 1, 2], [-180, -64, 0])]
    chk = validate(bad, VehicleModel())
    assert not chk.ok and chk.result == MissionResult.INVALID_PARAM1 and "item 2" in chk.text
    store = MissionStore(params=build_param_store())
    assert store.replace(items).ok
    with pytest.raises(MissionError, match="item 0: at t = 0 s but 1.90 m"):
        store.start(StartPose(np.array([0.0, 0.0, 2.0]), np.eye(3)), 100.0)
    plan = store.start(StartPose(np.array([0.01, 0.0, 0.0965]), np.eye(3)), 100.0)
    assert plan.trajectory.t_start == 100.0 and plan.trajectory.t_end == 160.0


def test_infeasible_missions_name_the_item_and_the_limit() -> None:
    start = StartPose(np.array([0, 0, 2.0]), np.eye(3))
    # 12 m up in 2 s: ~22 m/s^2 peaks need more thrust than the spin motor (0.3 N m / b_m) gives
    up = [pose_item(0, 0, [0, 0, 2], [0, 0, 0]), pose_item(1, 2, [0, 0, 14], [0, 0, 0])]
    chk = validate(up, VehicleModel(), MissionLimits(gf_ver=0.0), start=start)
    assert not chk.ok and chk.result == MissionResult.INVALID
    assert "item 1" in chk.text and "spin torque" in chk.text and chk.report.limit == "spin motor"
    # 8 m sideways in 2 s: the thrust axes must swing at ~5 rad/s, outside the XL430 envelope
    side = [pose_item(0, 0, [0, 0, 2], [0, 0, 0]), pose_item(1, 2, [8, 0, 2], [0, 0, 0])]
    chk = validate(side, VehicleModel(), start=start)
    assert not chk.ok and chk.report.limit == "XL430 envelope" and "TA 1" in chk.text
    # outside the geofence
    far = [pose_item(0, 30, [25, 0, 2], [0, 0, 0])]
    chk = validate(
        far, VehicleModel(), MissionLimits(gf_hor=20.0), start=StartPose(np.array([0, 0, 2.0]), np.eye(3))
    )
    assert not chk.ok and "GF_MAX_HOR_DIST" in chk.text and "item 0" in chk.text
    # the gimbal option refuses the lock (90 deg pitch puts leg 3's axis along its outer gimbal axis)
    lock = [pose_item(0, 20, [0, 0, 2], [0, -90, 0])]
    assert validate(lock, VehicleModel(), start=start).ok
    chk = validate(lock, VehicleModel(gimbal=True), start=start)
    assert not chk.ok and "gimbal lock" in chk.text and "TA 3" in chk.text
    # pitching 60 deg in 1.5 s is fine (thrust stays vertical, gimbals turn at ~1.6 rad/s) ...
    assert validate([pose_item(0, 1.5, [0, 0, 2], [0, -60, 0])], VehicleModel(), start=start).ok
    # ... in 0.4 s the torque differential needs more spin acceleration than the motor gives, and the
    # gimbals would turn faster than the XL430's no-load speed
    chk = validate([pose_item(0, 0.4, [0, 0, 2], [0, -60, 0])], VehicleModel(), start=start)
    assert not chk.ok and chk.report.limit == "spin motor" and "spin acceleration" in chk.text
    assert chk.report.max_gimbal_rate > VehicleModel().servo.no_load_speed


def test_store_keeps_the_old_mission_when_an_upload_is_refused() -> None:
    store = MissionStore(params=build_param_store())
    assert store.replace(fig_r_items()).ok
    old_items, old_id = store.items, store.plan_id
    bad = [pose_item(0, 0, [0, 0, 0.0965], [0, 0, 0]), pose_item(1, 1, [9, 0, 2], [0, 0, 0])]
    chk = store.replace(bad)
    assert not chk.ok and store.items == old_items and store.plan_id == old_id
    ok, text = store.validate(bad)  # unpacks as (ok, text)
    assert not ok and "item 1" in text
    store.clear()
    assert store.count == 0 and store.plan_id == 0


def test_progress_reports_each_item_once_in_order() -> None:
    chk = validate(fig_r_items(), VehicleModel())
    prog = MissionProgress(chk.plan, 0.25)
    reached = []
    for t in np.arange(0.0, 66.0, 0.1):
        reached += prog.update(t, chk.plan.trajectory.evaluate(t).x)
    assert reached == list(range(7)) and prog.done and prog.current == 6


def test_start_from_a_later_item_rebases_the_times() -> None:
    store = MissionStore(params=build_param_store())
    store.replace(fig_r_items())
    x2 = np.array([2.0, 2.0, 2.0])
    R2 = frames.R0_from_h_deg(np.array([-270.0, -64.0, 0.0]))
    plan = store.start(StartPose(x2, R2), 0.0, first_item=3)
    assert plan.knot_seq[1] == 3 and plan.waypoints[1].t == pytest.approx(10.0)
    # the vehicle (yaw -270 = 90) turns -90 deg to item 3's yaw -360 (= 0), as from item 2
    assert plan.waypoints[1].h[0] - plan.waypoints[0].h[0] == pytest.approx(-90.0)


def test_mis_tko_land_req_has_px4s_meanings() -> None:
    from flightstack.mission.items import MavCmd, MissionItem
    from flightstack.mission.store import takeoff_land_refusal

    def item(cmd: int) -> MissionItem:
        return MissionItem(seq=0, frame=1, command=cmd, x=0.0, y=0.0, z=-1.5)

    wp, tko, land = item(int(MavCmd.NAV_WAYPOINT)), item(int(MavCmd.NAV_TAKEOFF)), item(int(MavCmd.NAV_LAND))
    rtl = item(int(MavCmd.NAV_RETURN_TO_LAUNCH))
    cases = {"none": [wp], "takeoff": [tko, wp], "landing": [wp, land], "both": [tko, wp, land],
             "rtl": [wp, rtl]}
    # (req, landed) -> the cases that pass
    passes = {
        (0, True): {"none", "takeoff", "landing", "both", "rtl"},
        (1, True): {"takeoff", "both"},
        (2, True): {"landing", "both"},
        (3, True): {"both"},
        (4, True): {"none", "both", "rtl"},
        (5, True): {"none", "both", "rtl"},
        (5, False): {"landing", "both"},
    }
    for (req, landed), ok in passes.items():
        for name, items in cases.items():
            why = takeoff_land_refusal(items, req, landed)
            assert (why == "") == (name in ok), (req, landed, name, why)
            named = 4 if req == 5 and landed else 2 if req == 5 else req  # 5 reads as 4 or 2
            assert why == "" or f"MIS_TKO_LAND_REQ {named}" in why
    p = build_param_store()
    d = p.definition("MIS_TKO_LAND_REQ")
    assert (d.default, d.min, d.max, d.ptype) == (0, 0, 5, "INT32")


def _wp(seq: int, north: float, east: float, up: float, hold: float = 0.0, radius: float = 0.0,
        yaw: float = math.nan) -> MissionItem:
    """A plain NAV_WAYPOINT in local NED from north, east, up [m]; param1 hold [s], param2 acceptance
    radius [m], param4 yaw [deg] (NaN: MAVSDK's default)."""
    return MissionItem(seq, MavFrame.LOCAL_NED, MavCmd.NAV_WAYPOINT, param1=hold, param2=radius,
                       param4=yaw, x=north, y=east, z=-up)


def test_a_nan_yaw_follows_mpc_yaw_mode_with_px4s_meanings() -> None:
    geo = GeoFrame()
    start = StartPose(np.array([0.0, 0.0, 2.0]), np.eye(3))  # at home (2 m up), facing north (yaw 0)
    # north 2 m, then east 2 m, then back towards home (south-west)
    items = [_wp(0, 2.0, 0.0, 2.0), _wp(1, 2.0, 2.0, 2.0), _wp(2, 0.0, 1.0, 2.0)]

    def yaws(mode: int) -> list[float]:
        plan = plan_mission(items, geo, MissionLimits(yaw_mode=mode), start)
        return [float(w.h[0]) for w in plan.waypoints]

    # 0 (the default) and 3: each waypoint faces the way its leg goes (NED yaw: 0 north, 90 east), turning
    # the shortest way; the first leg starts at the yaw the vehicle has
    south_west = math.degrees(math.atan2(-1.0, -2.0))  # the third leg's bearing (-153.4 = 206.6 deg)
    for mode in (0, 3):
        assert yaws(mode) == pytest.approx([0.0, 0.0, 90.0, 360.0 + south_west])
    assert MissionLimits.from_params(build_param_store()).yaw_mode == 0
    # 1: towards home from each waypoint; 2: away from home
    to_home = [math.degrees(math.atan2(-e, -n)) for n, e in ((2, 0), (2, 2), (0, 1))]
    got = yaws(1)
    off = [(g - w + 180.0) % 360.0 - 180.0 for g, w in zip(got[1:], to_home, strict=True)]
    assert off == pytest.approx([0.0] * 3)
    got = yaws(2)
    assert [(g - w) % 360.0 for g, w in zip(got[1:], to_home, strict=True)] == pytest.approx([180.0] * 3)
    # 5: the heading is kept
    assert yaws(5) == pytest.approx([0.0] * 4)
    # 4: towards the waypoint, turning on the spot first (an extra stop knot where the leg starts)
    plan = plan_mission(items, geo, MissionLimits(yaw_mode=4), start)
    xs = [w.x for w in plan.waypoints]
    hs = [float(w.h[0]) for w in plan.waypoints]
    assert plan.knot_seq == [-1, 0, -1, 1, -1, 2]
    assert np.allclose(xs[2], xs[1]) and hs[2] == pytest.approx(90.0) and hs[3] == pytest.approx(90.0)
    # a given yaw wins over the mode
    plan = plan_mission([_wp(0, 2.0, 0.0, 2.0, yaw=45.0)], geo, MissionLimits(yaw_mode=0), start)
    assert plan.waypoints[-1].h[0] == pytest.approx(45.0)


def test_mpc_yaw_mode_0_turns_towards_the_waypoint_at_the_start_of_a_long_leg() -> None:
    """PX4 turns to the waypoint's bearing at the start of the leg, at MPC_YAWRAUTO_MAX, and flies the
    rest facing it: a 6 m leg east after one north turns 90 deg in PEAK_SPEED * 90 / 30 s (a knot where
    the turn ends, on the leg, where its rest-to-rest profile is), not over the whole leg."""
    geo = GeoFrame()
    start = StartPose(np.array([0.0, 0.0, 2.0]), np.eye(3))
    items = [_wp(0, 6.0, 0.0, 2.0), _wp(1, 6.0, 6.0, 2.0)]
    lim = MissionLimits(yaw_mode=0)
    plan = plan_mission(items, geo, lim, start)
    assert plan.knot_seq == [-1, 0, -1, 1]
    w0, wk, w1 = plan.waypoints[1], plan.waypoints[2], plan.waypoints[3]
    t_turn = PEAK_SPEED * 90.0 / lim.ang_rate
    assert wk.t - w0.t == pytest.approx(t_turn) and float(wk.h[0]) == pytest.approx(90.0)
    # on the leg (ENU: x east, y north), part of the way along it
    assert wk.x[1] == pytest.approx(6.0) and 0.0 < wk.x[0] < 6.0 and wk.x[2] == pytest.approx(2.0)

    def yaw_at(t: float) -> float:
        f = plan.trajectory.evaluate(t).R_d[:, 1]  # body 0's forward axis (RFU) in ENU
        return math.degrees(math.atan2(f[0], f[1]))  # NED yaw

    assert yaw_at(wk.t) == pytest.approx(90.0, abs=1.0)
    assert 10.0 < yaw_at(w0.t + 0.5 * t_turn) < 80.0
    for t in np.linspace(wk.t, w1.t, 7):
        assert yaw_at(float(t)) == pytest.approx(90.0, abs=3.0)  # facing the waypoint after the turn


def test_acceptance_radius_from_param2_else_nav_acc_rad_and_the_hold_time() -> None:
    """PX4: a waypoint's param2 > 0 is its acceptance radius, else NAV_ACC_RAD; param1 > 0 stops there
    for that long, 0 flies through (the minimum-snap trajectory keeps its speed at the knot)."""
    geo = GeoFrame()
    start = StartPose(np.array([0.0, 0.0, 2.0]), np.eye(3))
    items = [_wp(0, 2.0, 0.0, 2.0, hold=0.0, radius=3.0), _wp(1, 4.0, 0.0, 2.0, hold=2.0),
             _wp(2, 6.0, 0.0, 2.0)]
    L = MissionLimits(acc_rad=0.25)
    plan = plan_mission(items, geo, L, start)
    assert plan.knot_seq == [-1, 0, 1, -1, 2]
    assert plan.knot_acc_rad == [0.25, 3.0, 0.25, 0.25, 0.25]
    traj, w = plan.trajectory, plan.waypoints
    # item 0 (hold 0) is flown through: moving north at its knot
    assert traj.evaluate(w[1].t).v[1] > 0.1
    # item 1 (hold 2 s): at rest on arrival and for the 2 s after
    assert w[3].t - w[2].t == pytest.approx(2.0)
    for t in np.linspace(w[2].t, w[3].t, 9):
        sp = traj.evaluate(t)
        assert np.allclose(sp.x, [0.0, 4.0, 2.0], atol=1e-6) and np.linalg.norm(sp.v) < 1e-6
    # the progress uses each knot's radius: 2.9 m short of item 0 at its time is "reached" (3 m), 0.3 m
    # short of item 1 at its time is not (NAV_ACC_RAD 0.25 m), until the next knot's time comes
    prog = MissionProgress(plan, L.acc_rad)
    assert prog.update(w[1].t, np.array([0.0, 2.0 - 2.9, 2.0])) == [0]
    assert prog.update(w[2].t, np.array([0.0, 4.0 - 0.3, 2.0])) == []
    assert prog.update(w[2].t + 0.1, np.array([0.0, 4.0 - 0.2, 2.0])) == [1]


def test_a_gentle_mission_is_feasible_from_any_start_time() -> None:
    """The check samples the run on an even grid with every waypoint's time in it. Started at 0.7015 s,
    a grid point fell 1e-15 s beside the knot at 4.7015 s and np.gradient turned the spin's rounding
    into 2432 rad/s^2: MAVSDK's start_mission was denied as infeasible. Every start time must pass."""
    from flightstack.mission import MissionStore
    from flightstack.mission.plan import StartPose

    rows = [(0, 0.0, 0.0, 0.0965, 0.0), (1, 4.0, 0.0, 1.0, 0.0), (2, 8.0, 1.0, 1.0, -90.0)]
    store = MissionStore()
    assert store.replace([pose_item(k, t, (0.0, n, up), (yaw, 0.0, 0.0)) for k, t, n, up, yaw in rows]).ok
    start = StartPose(np.array([0.0, 0.0, 0.0965]), np.eye(3))
    for t0 in [0.7015] + [0.5 + 0.000137 * k for k in range(300)] + [123.4567, 1e4 + 0.7015]:
        store.start(start, t0, 0)  # raises MissionError when refused
