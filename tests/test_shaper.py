"""The setpoint shaper (flightstack.navigator.shaper) and the navigator's use of it: limits held,
no overshoot, a feasible trajectory passed through, jumps blended, refused offboard setpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.commander import Commander, CommanderParams
from flightstack.control.gains import load_gains
from flightstack.frames import R0_from_h_deg, h_deg_from_R0
from flightstack.geometry import rotation_angle
from flightstack.mavlink.vehicle import OffboardSetpoint
from flightstack.mission import MissionStore
from flightstack.mission.feasibility import VehicleModel
from flightstack.navigator.manager import REFUSE_TEXT_PERIOD, Navigator
from flightstack.navigator.modes import hold_setpoint, transition
from flightstack.navigator.shaper import (
    SetpointShaper,
    derived_limits,
    limits_from_params,
    max_speed_from_distance,
)
from flightstack.paramtable import build_param_store

DT = 0.002  # the pose group's period


def _store():
    return build_param_store(load_gains(), CommanderParams())


def _run(sh, ref_at, T, t0=0.0):
    out = []
    for k in range(1, int(round(T / DT)) + 1):
        t = t0 + k * DT
        out.append(sh.step(t, ref_at(t)))
    return out


@pytest.mark.parametrize("dist,yaw", [(0.5, 30.0), (1.5, 90.0), (3.0, -90.0)])
def test_a_pose_step_is_shaped_within_every_limit_without_overshoot(dist: float, yaw: float) -> None:
    L = limits_from_params(_store())
    sh = SetpointShaper(L, 3.0)
    x0 = np.array([0.0, 0.0, 1.5])
    sh.reset(0.0, x0, np.eye(3))
    d = np.array([0.8, -0.6, 0.5]) * dist
    target, R_t = x0 + d, R0_from_h_deg(np.array([yaw, 20.0, -10.0]))
    out = _run(sh, lambda t: hold_setpoint(t, target, R_t), 12.0)
    x = np.array([o.x for o in out])
    v = np.array([o.v for o in out])
    a = np.array([o.a for o in out])
    w = np.array([o.w_d for o in out])
    dw = np.array([o.dw_d for o in out])
    tol = 1.0 + 1e-6
    assert np.hypot(v[:, 0], v[:, 1]).max() <= L.v_xy * tol
    assert v[:, 2].max() <= L.v_up * tol and -v[:, 2].min() <= L.v_dn * tol
    assert np.hypot(a[:, 0], a[:, 1]).max() <= L.a_xy * tol
    assert a[:, 2].max() <= L.a_up * tol and -a[:, 2].min() <= L.a_dn * tol
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / DT
    assert jerk.max() <= L.j * tol
    assert np.linalg.norm(w, axis=1).max() <= L.w * tol
    assert np.linalg.norm(dw, axis=1).max() <= L.dw * tol
    assert (np.linalg.norm(np.diff(dw, axis=0), axis=1) / DT).max() <= L.ddw * tol
    # no overshoot along the step, and at rest on the target at the end
    along = (x - x0) @ d / np.linalg.norm(d)
    assert along.max() <= np.linalg.norm(d) + 1e-3
    assert np.linalg.norm(x[-1] - target) < 1e-3 and math.degrees(rotation_angle(out[-1].R_d.T @ R_t)) < 0.05
    assert np.linalg.norm(v[-1]) < 1e-3 and np.linalg.norm(w[-1]) < 1e-3
    # ... and no faster than the limits allow either: the step takes about its distance over the speed cap
    reached = next(k for k, o in enumerate(out) if np.linalg.norm(o.x - target) < 0.01) * DT
    assert reached >= np.hypot(d[0], d[1]) / L.v_xy


def test_a_feasible_trajectory_passes_through_and_a_jump_while_followed_is_blended() -> None:
    L = limits_from_params(_store())
    sh = SetpointShaper(L, 3.0)
    x0, x1 = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 1.5])
    traj = transition(0.0, x0, np.eye(3), x1, 0.4, R1=R0_from_h_deg(np.array([45.0, 0.0, 0.0])))
    sh.reset(0.0, x0, np.eye(3))
    out = _run(sh, traj.evaluate, traj.t_end)
    err = max(np.linalg.norm(o.x - traj.evaluate(o.t).x) for o in out)
    att = max(rotation_angle(o.R_d.T @ traj.evaluate(o.t).R_d) for o in out)
    assert err < 1e-3 and math.degrees(att) < 0.05  # the reference itself
    # the reference jumps 2 m sideways and turns 60 deg while followed: continuous, within the limits
    jump = x1 + np.array([2.0, 0.0, 0.0])
    R_j = R0_from_h_deg(np.array([105.0, 0.0, 0.0]))
    more = _run(sh, lambda t: hold_setpoint(t, jump, R_j), 8.0, traj.t_end)
    seq = out + more
    v = np.array([o.v for o in seq])
    assert (np.linalg.norm(np.diff(v, axis=0), axis=1) / DT).max() <= max(L.a_xy, L.a_up) * 1.01
    assert np.linalg.norm(more[-1].x - jump) < 1e-3


def test_derived_envelope_and_effective_limits() -> None:
    store = _store()
    D = derived_limits(VehicleModel(), float(store["TRI_MIS_MARGIN"]))
    P = VehicleModel().params
    # thrust: 3 T margin / m - g upwards; the gimbals' speed budget bounds rates and jerk
    T = 0.8 * VehicleModel().thrust_max
    assert D.a_up == pytest.approx(3 * T / P.mass_total - P.g)
    assert 0.0 < D.w < VehicleModel().servo.no_load_speed and D.j > 0.0 and math.isinf(D.v_xy)
    nav = Navigator(Commander(), store, MissionStore(VehicleModel(), params=store))
    eff = nav.effective_limits()
    par = limits_from_params(store)
    for name in ("v_xy", "a_xy", "j", "w", "dw"):
        assert getattr(eff, name) == min(getattr(par, name), getattr(D, name))
    assert store.set("MPC_JERK_MAX", 100.0)[0]  # above the envelope: the envelope wins
    assert nav.shaper.limits.j == pytest.approx(D.j) and D.j < 100.0
    rep = nav.shaping_report()
    assert rep["parameter"]["j"] == 100.0 and rep["derived"]["v_xy"] is None


def test_max_speed_from_distance_is_a_stop_that_fits() -> None:
    """From v = max_speed_from_distance(j, a, d) the jerk-limited stop (jerk -j to -a, hold, jerk +j
    to 0) fits in d, and uses most of it (the bound is not vacuous)."""
    j, a = 4.0, 1.5
    for d in (1.0, 2.0, 5.0):
        v = max_speed_from_distance(j, a, d)
        assert v >= a * a / j  # reaches a: the three phases below
        t1 = a / j
        v1 = v - a * a / (2 * j)
        t2 = max(v1 - a * a / (2 * j), 0.0) / a
        s1 = v * t1 - j * t1**3 / 6
        s2 = v1 * t2 - a * t2**2 / 2
        v2 = v1 - a * t2
        s3 = v2 * t1 - a * t1**2 / 2 + j * t1**3 / 6
        assert v2 >= -1e-9 and s1 + s2 + s3 <= d * (1 + 1e-9)
        # PX4's bound is conservative (b = 4 a^2 / j: it leaves room for an acceleration still towards the
        # target when braking starts) but not vacuous
        assert s1 + s2 + s3 >= 0.4 * d


def test_offboard_setpoints_outside_the_geofence_or_the_attitude_set_are_refused_rate_limited() -> None:
    store = _store()
    c = Commander()
    nav = Navigator(c, store, MissionStore(VehicleModel(), params=store))
    nav.observe(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.eye(3))
    nan3 = np.full(3, np.nan)
    ok = OffboardSetpoint(t=0.0, x=np.array([1.0, 0.0, 1.5]), v=nan3, a=nan3)
    nav.offboard_setpoint(ok)
    far = OffboardSetpoint(t=0.0, x=np.array([30.0, 0.0, 1.5]), v=nan3, a=nan3)
    tilted = OffboardSetpoint(t=0.0, x=np.array([1.0, 0.0, 1.5]), v=nan3, a=nan3,
                              R_d=R0_from_h_deg(np.array([0.0, 0.0, 120.0])))
    t = 0.0
    for _k in range(100):  # 5 s of a 20 Hz stream of refused setpoints
        t += 0.05
        nav.observe(t, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.eye(3))
        nav.offboard_setpoint(far)
        nav.offboard_setpoint(tilted)
    assert nav.offboard is ok and nav.refused == 200
    geo = [s for s in c.text if "GF_MAX_HOR_DIST" in s]
    att = [s for s in c.text if "TRI_TILT_MAX" in s]
    n = int(5.0 // REFUSE_TEXT_PERIOD) + 1
    assert 1 <= len(geo) <= n and 1 <= len(att) <= n


def test_a_plain_waypoint_mission_started_on_the_ground_takes_off_in_place_first() -> None:
    """PX4's mission start: first item not a takeoff, vehicle on the ground -> a vertical climb where it
    stands, heading held, to max(first item's altitude, current + MIS_TAKEOFF_ALT), announced, then the
    items (the kinematic stand-in flies the real navigator's shaped setpoints)."""
    from flightstack.mission.items import MavFrame, MissionItem
    from sim.harness.standin import KinematicStandIn

    clock = {"t": 0.0}
    V = KinematicStandIn(clock=lambda: clock["t"])
    items = [MissionItem(seq=k, frame=int(MavFrame.LOCAL_NED), command=16, param4=float("nan"),
                         x=n, y=e, z=-up)
             for k, (n, e, up) in enumerate([(1.0, 0.0, 1.5), (1.0, 1.0, 2.0), (0.0, 1.0, 2.0)])]
    chk = V.mission_store.replace(items)
    assert chk.ok, chk.text
    ok, why = V.arm(False)
    assert ok, why
    ok, why = V.mission_start(0)
    assert ok, why
    alt = max(1.5, float(V.x[2]) + float(V.params["MIS_TAKEOFF_ALT"]))
    assert f"Takeoff to {alt:.1f} m above home" in V.commander.text
    x0 = V.x.copy()
    top = None
    for _ in range(3000):  # 60 s at 50 Hz
        clock["t"] += 0.02
        V.step()
        if top is None:
            # climbing in place until the top of the climb
            assert np.hypot(*(V.x[:2] - x0[:2])) < 0.02
            if V.nav.progress is not None:
                top = V.x.copy()
        if V.nav.mission_status() == 5:
            break
    assert top is not None and top[2] == pytest.approx(alt, abs=0.05)
    assert V.nav.mission_status() == 5  # flown to the end
    assert np.linalg.norm(V.x - np.array([1.0, 0.0, 2.0])) < 0.1  # ENU of the last item (N 0, E 1)


@pytest.mark.parametrize("ret, desc, delay", [(4.0, 1.0, 2.0), (3.0, 2.0, 0.0), (0.5, 0.5, -1.0)])
def test_rtl_follows_rtl_return_alt_rtl_descend_alt_and_rtl_land_delay(ret: float, desc: float,
                                                                       delay: float) -> None:
    """PX4's return: climb to RTL_RETURN_ALT above home when lower (else keep the altitude), fly to above
    home, descend to RTL_DESCEND_ALT (at most the return altitude), hover RTL_LAND_DELAY s (-1: until told
    otherwise), land (the kinematic stand-in flies the real navigator's shaped setpoints)."""
    from flightstack.msg.messages import NavState
    from sim.harness.standin import KinematicStandIn

    clock = {"t": 0.0}
    V = KinematicStandIn(clock=lambda: clock["t"])
    for name, value in (("RTL_RETURN_ALT", ret), ("RTL_DESCEND_ALT", desc), ("RTL_LAND_DELAY", delay)):
        assert V.params.set(name, value)[0]
    home = V.mission_store.geo.home_enu.copy()
    assert V.arm(False)[0] and V.takeoff(1.5)[0]

    def run(seconds: float) -> list[tuple[float, np.ndarray, NavState]]:
        out = []
        for _ in range(round(seconds / 0.02)):
            clock["t"] += 0.02
            V.step()
            out.append((clock["t"], V.x.copy(), V.commander.nav))
        return out

    run(12.0)
    ok, why = V.reposition(home + np.array([2.0, 1.0, 1.5]), -1.0, math.nan)  # 2 m E, 1 m N, 1.5 m up
    assert ok, why
    run(12.0)
    x_start = V.x.copy()
    assert V.rtl()[0]
    path = run(40.0)
    z_ret = max(x_start[2], home[2] + ret)
    z_desc = min(home[2] + desc, z_ret)
    xs = np.array([p[1] for p in path])
    modes = [p[2] for p in path]
    # never above the return altitude; the climb (if any) happens where the vehicle was
    assert xs[:, 2].max() <= z_ret + 0.02
    far = np.hypot(xs[:, 0] - home[0], xs[:, 1] - home[1]) > np.hypot(*(x_start[:2] - home[:2])) - 0.02
    if z_ret > x_start[2] + 0.05:
        k_top = int(np.argmax(xs[:, 2] >= z_ret - 0.02))
        assert far[: k_top + 1].all()  # the climb first, then the way home
    # above home at the return altitude, then down to the descend altitude and the hover there
    above = np.hypot(xs[:, 0] - home[0], xs[:, 1] - home[1]) < 0.02
    assert above.any() and abs(xs[np.argmax(above), 2] - z_ret) < 0.05
    hover = [t for (t, x, m), a in zip(path, above, strict=True)
             if a and abs(x[2] - z_desc) < 0.02 and m == NavState.RTL]
    if delay < 0.0:  # hovers above home until told otherwise
        assert modes[-1] == NavState.RTL and hover and hover[-1] >= path[-1][0] - 0.05
    else:
        assert NavState.LAND in modes and V.commander.land.name == "ON_GROUND" or not V.armed
        # within 2 cm of the descend point: the shaped approach's last 0.8-1.2 s, then the delay
        assert hover and delay <= hover[-1] - hover[0] <= delay + 1.5
        k_land = modes.index(NavState.LAND)
        assert abs(xs[k_land, 2] - z_desc) < 0.05


def test_a_missions_return_item_flies_rtl_modes_return_with_its_parameters() -> None:
    """MAV_CMD_NAV_RETURN_TO_LAUNCH in a mission: the items before it flown, then RTL mode's return
    (announced), climbing to RTL_RETURN_ALT first (it is above the last item), home, descend to
    RTL_DESCEND_ALT, land, disarm; no mission leg flies it at the item's altitude."""
    from flightstack.mission.items import MavCmd, MavFrame, MissionItem
    from flightstack.msg.messages import NavState
    from sim.harness.standin import KinematicStandIn

    clock = {"t": 0.0}
    V = KinematicStandIn(clock=lambda: clock["t"])
    for name, value in (("RTL_RETURN_ALT", 3.0), ("RTL_DESCEND_ALT", 1.0), ("RTL_LAND_DELAY", 1.0)):
        assert V.params.set(name, value)[0]
    home = V.mission_store.geo.home_enu.copy()
    items = [MissionItem(seq=0, frame=int(MavFrame.LOCAL_NED), command=int(MavCmd.NAV_WAYPOINT),
                         param4=float("nan"), x=2.0, y=1.0, z=-1.5),
             MissionItem(seq=1, frame=int(MavFrame.LOCAL_NED), command=int(MavCmd.NAV_RETURN_TO_LAUNCH))]
    chk = V.mission_store.replace(items)
    assert chk.ok, chk.text
    assert V.arm(False)[0] and V.mission_start(0)[0]
    path, texts = [], []
    for _ in range(round(90.0 / 0.02)):
        clock["t"] += 0.02
        V.step()
        path.append((V.x.copy(), V.commander.nav))
        tel = V.telemetry()
        texts += [str(x) for x in tel.text]
        if not tel.armed:
            break
    modes = [m for _, m in path]
    assert NavState.RTL in modes and "Mode RTL" in texts, texts
    k = modes.index(NavState.RTL)
    xs = np.array([x for x, _ in path])
    wp = home + np.array([1.0, 2.0, 1.5])  # ENU of N 2, E 1, 1.5 m up
    assert np.linalg.norm(xs[k] - wp) < 0.1  # the waypoint was flown first
    top = int(np.argmax(xs[k:, 2] >= home[2] + 3.0 - 0.02)) + k
    assert xs[top, 2] >= home[2] + 3.0 - 0.02  # the return altitude ...
    assert np.linalg.norm(xs[top, :2] - wp[:2]) < 0.05  # ... climbed where it was
    assert xs[k:, 2].max() <= home[2] + 3.0 + 0.02
    assert NavState.LAND in modes[k:] and not tel.armed  # landed and disarmed at home
    assert np.hypot(*(xs[-1, :2] - home[:2])) < 0.05


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_compiled_step_is_the_python_reference_bit_for_bit(seed: int) -> None:
    """shape_step against the shaper as first written in Python (tests/shaper_reference.py), over
    references that jump, move, rotate through large angles and repeat instants, with velocity-only
    axes, at the parameters' limits and at loose ones: every output and every peak equal, bit for bit
    (the flight logs and the recorded flows did not change with the port)."""
    from tests.shaper_reference import ReferenceShaper

    rng = np.random.default_rng(seed)
    for limits in (limits_from_params(_store()),
                   limits_from_params(_store()).min(derived_limits(VehicleModel(), 0.8))):
        new, ref = SetpointShaper(limits, 3.0), ReferenceShaper(limits, 3.0)
        x0 = rng.normal(size=3)
        R0 = R0_from_h_deg(rng.uniform(-180.0, 180.0, 3))
        new.reset(0.0, x0, R0)
        ref.reset(0.0, x0, R0)
        t = 0.0
        target, R_t = x0.copy(), R0.copy()
        for k in range(1500):
            t += DT if k % 97 else 0.0  # now and then the same instant again
            if k % 300 == 0:  # a jump of position and attitude while followed
                target = x0 + rng.normal(scale=2.0, size=3)
                R_t = R0_from_h_deg(rng.uniform(-180.0, 180.0, 3))
            sp = hold_setpoint(t, target, R_t)
            sp.v[:] = rng.normal(scale=0.3, size=3)
            sp.a[:] = rng.normal(scale=0.3, size=3)
            sp.j[:] = rng.normal(scale=0.3, size=3)
            sp.w_d[:] = rng.normal(scale=0.2, size=3)
            sp.dw_d[:] = rng.normal(scale=0.2, size=3)
            vel_only = rng.random(3) < 0.2 if k % 5 == 0 else None
            a, b = new.step(t, sp, vel_only), ref.step(t, sp, vel_only)
            for name in ("x", "v", "a", "j", "R_d", "w_d", "dw_d"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
            # A.6's angles of the shaped attitude, for the logs (computed in the compiled step)
            assert np.array_equal(a.h, h_deg_from_R0(a.R_d)), k
        assert new.peak == ref.peak
