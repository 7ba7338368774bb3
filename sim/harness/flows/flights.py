"""The flights of the PX4 user flows, each against the real two-process SITL with every default on, and
the targets each flow must hold.

A flight returns a :class:`Flight`: one :class:`Flow` per transition it flies (the window on the
stack's clock, the time to reach the target, the ULog metrics) and the list of targets it missed
(empty when it passed). The tests fly each flight once per seed; ``tricopter flows`` flies them over
seeds and repetitions and prints the table.

Targets, during every transition: the true attitude within 8 deg of the shaped desired one; under 2 %
of the TA axes saturated; no gimbal command beyond the XL430 line (the stack's view) and the plant's
``envelope_exceeded`` 0 over the whole run; no failsafe announced unless the flow is one. "Reached" is
within NAV_ACC_RAD (0.25 m) and 2 deg, held for 1 s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sim.harness.flows.flightlog import FlightLog
from sim.harness.flows.sitl import FlowSitl, run_client

ATT_ERR_MAX_DEG = 8.0
SATURATED_MAX = 0.02
ENVELOPE_USE_MAX = 1.0
ACC_RAD, ACC_DEG, HOLD = 0.25, 2.0, 1.0

# (north, east, down from the start [m], yaw [deg]): 0.5-3 m with yaw changes up to 90 deg; the first
# is the reported one (about 1 m away, 0.8 m higher, 30 deg)
MAVSDK_STEPS = [(1.0, -0.5, -0.8, 30.0), (-0.5, 0.0, 0.0, 30.0), (2.5, 1.5, 0.0, -60.0), (0.0, 0.0, 0.0, 0.0)]
# (north, east [m] from home, relative altitude [m]): 3-4 m legs at 0.5 m/s, longer than COM_DL_LOSS_T
LINK_LOSS_WPS = [(2.0, 0.0, 1.5), (2.0, 3.5, 2.0), (-1.0, 3.5, 1.5)]
# short legs (1.5 m at 0.5 m/s; the takeoff climbs to the first item's 1.5 m), then a goto 2.7 m away
MISSION_WPS = [(1.5, 0.0, 1.5), (1.5, 1.5, 2.0), (0.0, 1.5, 1.5)]
GOTO = (1.0, -1.0, 1.5)  # north, east [m] from home, altitude above home [m]
# the project's own full-pose offboard, as reported: NED [m], yaw and pitch [deg]
GCS_GOTO = ("1.0", "-0.5", "-1.8", "--yaw", "30", "--pitch", "20")


@dataclass
class Flow:
    """One transition: its window [s, stack clock], the time to reach its target [s] and its metrics."""

    name: str
    t_from: float
    t_to: float
    reached_s: float | None
    metrics: dict
    has_target: bool = True  # False: a hold with nothing to reach (the table shows "-")


@dataclass
class Flight:
    name: str
    seed: int
    flows: list[Flow] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    report: dict = field(default_factory=dict)
    folder: Path | None = None

    def need(self, ok: bool, what: str, *context: object) -> bool:
        """Record a missed target (what, with its context) unless ok."""
        if not ok:
            self.failures.append(what + ("" if not context else ": " + "; ".join(map(str, context)))[:2000])
        return ok

    def flow(self, log: FlightLog, name: str, t_from: float, t_to: float, reached_s: float | None,
             has_target: bool = True) -> Flow:
        """Measure a transition and check the targets that hold during every one."""
        m = log.metrics(t_from, t_to)
        f = Flow(name, t_from, t_to, reached_s, m, has_target)
        self.flows.append(f)
        self.need(m["att_err_max_deg"] < ATT_ERR_MAX_DEG, f"{name}: attitude error", m)
        self.need(m["saturated_fraction"] < SATURATED_MAX, f"{name}: saturated fraction", m)
        self.need(m["envelope_use_max"] <= ENVELOPE_USE_MAX, f"{name}: XL430 envelope", m)
        return f

    @property
    def messages(self) -> list[str]:
        return (self.report.get("stack") or {}).get("messages", [])

    def summary(self) -> dict:
        return {"flight": self.name, "seed": self.seed, "passed": not self.failures,
                "failures": self.failures,
                "real_time_factor": self.report.get("real_time_factor"),
                "envelope_exceeded": (self.report.get("plant") or {}).get("envelope_exceeded"),
                "flows": [{"flow": f.name, "reached_s": f.reached_s, "has_target": f.has_target, **f.metrics}
                          for f in self.flows]}


def _start(name: str, folder: Path, seed: int, params: dict | None = None) -> tuple[Flight, FlowSitl]:
    return Flight(name, seed, folder=folder), FlowSitl(folder / "sitl", seed, params=params)


def _finish(fl: Flight, sitl: FlowSitl) -> FlightLog | None:
    fl.report = sitl.stop()
    plant = fl.report.get("plant") or {}
    fl.need(plant.get("envelope_exceeded") == 0, "plant envelope_exceeded", plant.get("envelope_exceeded"))
    log = sitl.ulog()
    fl.need(log is not None, "no flight log")
    return FlightLog(log) if log is not None else None


def _client(fl: Flight, module: str, *args: str, timeout: float) -> dict | None:
    try:
        return run_client(module, *args, timeout=timeout)
    except Exception as exc:  # the client's own failure is a missed target with its output
        fl.need(False, f"client {module}", exc)
        return None


def _no_failsafe(fl: Flight) -> None:
    fl.need(not [m for m in fl.messages if "Failsafe" in m], "a failsafe was announced", fl.messages)


def offboard_steps(folder: Path, seed: int) -> Flight:
    """MAVSDK: takeoff to 1.5 m, offboard position steps (PositionNedYaw at 20 Hz), land."""
    fl, sitl = _start("mavsdk offboard steps", folder, seed)
    try:
        res = _client(fl, "mavsdk_offboard", str(sitl.api_port), json.dumps(MAVSDK_STEPS), timeout=600)
    finally:
        log = _finish(fl, sitl)
    if res is None or log is None:
        return fl
    fl.need(res["took_off"], "took off", fl.messages)
    fl.need(res["landed"], "landed and disarmed", fl.messages)
    _no_failsafe(fl)
    for st in res["steps"]:
        fl.need(st["reached_s"] is not None, "offboard step reached", st)
    t_to = log.after("Mode TAKEOFF")
    t_of = log.after("Mode OFFBOARD", t_to)
    t_end = log.next_mode(t_of)
    t_land = log.after("Mode LAND", t_to)
    t_landed = log.after("Landing detected", t_land)
    fl.flow(log, "takeoff", t_to, t_of, _reach(log, t_to, log.next_mode(t_to)))
    reached = [st["reached_s"] for st in res["steps"]]
    fl.flow(log, "offboard steps", t_of, t_end, max(reached) if None not in reached else None)
    fl.flow(log, "land", t_land, t_landed, t_landed - t_land)
    return fl


def link_loss(folder: Path, seed: int) -> Flight:
    """MAVSDK uploads plain waypoints, arms and starts the mission on the ground, then goes quiet after
    the first waypoint: COM_DL_LOSS_T later the vehicle holds (NAV_DLL_ACT 1) and keeps holding, with no
    second failsafe."""
    from sim.harness.flows.pymavlink_gcs import watch_until

    fl, sitl = _start("gcs link loss mid-mission", folder, seed)
    seen, texts = False, []
    try:
        res = _client(fl, "mavsdk_mission_quit", str(sitl.api_port), json.dumps(LINK_LOSS_WPS), "1",
                      timeout=420)
        if res is not None:
            seen, texts = watch_until(sitl.gcs_port, "GCS link lost", 6.0, 180.0)
    finally:
        log = _finish(fl, sitl)
    if res is None or log is None:
        return fl
    msgs = fl.messages
    fl.need(res["progress"], "mission progress before the loss", res, msgs)
    fl.need(seen, "link loss announced and 6 s flown after it", texts, msgs)
    # the commander announces each failsafe once (its messages); the listener sees the same STATUSTEXT
    fs = [m for m in msgs if "Failsafe" in m]
    if fl.need(len(fs) == 1 and "GCS link lost" in fs[0] and "holding position" in fs[0]
               and [m for m in texts if "Failsafe" in m] == fs,
               "exactly one failsafe, the link loss, holding", texts, msgs):
        k = texts.index(fs[0])
        fl.need("Mode HOLD" not in texts[:k] and texts[k + 1:] == ["Mode HOLD"],
                "the failsafe's HOLD mid-mission and nothing after it", texts)
    stack = fl.report.get("stack") or {}
    holding = bool(msgs) and msgs[-1] == "Mode HOLD" and stack.get("nav_state") == "HOLD"
    fl.need(holding and stack.get("armed"), "still holding, armed, at the end", msgs[-3:],
            stack.get("nav_state"))
    t0 = log.last("Mode HOLD")
    fl.flow(log, "link loss -> HOLD", t0, log.t_end, None, has_target=False)
    return fl


def mission_goto_rtl(folder: Path, seed: int) -> Flight:
    """MAVSDK, one flight: plain global waypoints started on the ground (PX4's takeoff first) to
    is_mission_finished(); goto_location (AMSL, NaN yaw) reached; return_to_launch() lands at home."""
    fl, sitl = _start("mavsdk mission, goto, rtl", folder, seed)
    try:
        res = _client(fl, "mavsdk_mission", str(sitl.api_port), json.dumps(MISSION_WPS), json.dumps(GOTO),
                      timeout=840)
    finally:
        log = _finish(fl, sitl)
    if res is None or log is None:
        return fl
    msgs = fl.messages
    fl.need(res["mission_finished"] and res["progress"] == [3, 3], "mission finished", res, msgs)
    fl.need("Takeoff to 1.5 m above home" in msgs, "PX4's takeoff announced", msgs)
    fl.need(res["goto_s"] is not None, "goto_location reached", res)
    fl.need(res["rtl_landed"] and res["rtl_home_m"] < 0.5, "RTL landed at home", res)
    _no_failsafe(fl)
    t_mis = log.after("Mode MISSION")
    t_hold = log.after("Mode HOLD", t_mis)  # the mission's end
    t_rtl = log.after("Mode RTL", t_hold)
    t_land = log.after("Landing detected", t_rtl)
    t_goto = log.first_motion(t_hold + 0.5, t_rtl)  # the hold's new target accepted
    fl.need(t_goto is not None, "the goto moved the setpoint")
    fl.flow(log, "mission from the ground", t_mis, t_hold, t_hold - t_mis)
    if t_goto is not None:
        t_reach = _reach(log, t_goto, t_rtl)
        fl.need(t_reach is not None, "goto reached (log)", t_goto, t_rtl)
        fl.flow(log, "goto_location", t_goto, t_rtl, t_reach)
    fl.flow(log, "RTL", t_rtl, t_land, t_land - t_rtl)
    return fl


def pymavlink_flight(folder: Path, seed: int) -> Flight:
    """pymavlink alone: takeoff, SET_POSITION_TARGET_LOCAL_NED steps at 20 Hz, DO_REPOSITION, offboard
    again and the stream stopped with the heartbeat on: exactly one failsafe, the offboard loss,
    COM_OF_LOSS_T after the last setpoint, its hold flown, nothing after."""
    from sim.harness.flows.pymavlink_gcs import PymavlinkGcs, fly

    fl, sitl = _start("pymavlink steps, reposition, offboard loss", folder, seed, {"MIS_TAKEOFF_ALT": 1.5})
    g, res = None, None
    try:
        g = PymavlinkGcs(sitl.gcs_port)
        res = fly(g)
    except Exception as exc:
        fl.need(False, "pymavlink flight", repr(exc))
    finally:
        if g is not None:
            g.conn.close()
        log = _finish(fl, sitl)
    if res is None or log is None:
        return fl
    fl.need(res["took_off"], "took off", fl.messages)
    for st in res["steps"]:
        fl.need(st["reached_s"] is not None, "setpoint step reached", st)
    fl.need(res["reposition_s"] is not None and res["reposition_mode"] == "LOITER", "DO_REPOSITION reached",
            res)
    fl.need(res["offboard_again"], "offboard again", res)
    after = res["after_stop"]
    fs = [t for t in after if "Failsafe" in t]
    if fl.need(len(fs) == 1 and "offboard setpoints lost" in fs[0] and "holding position" in fs[0],
               "exactly one failsafe, the offboard loss, holding", after):
        fl.need(after[after.index(fs[0]) + 1:] == ["Mode HOLD"], "nothing after the failsafe's HOLD", after)
    # COM_OF_LOSS_T = 1 s after the last setpoint (the vehicle clock read from ATTITUDE at 20 Hz: +-0.05 s,
    # and the next commander cycle)
    fl.need(res["loss_after_s"] is not None and 0.9 <= res["loss_after_s"] <= 1.3, "COM_OF_LOSS_T", res)
    fl.need(res["mode_end"] == "LOITER" and res["hold_drift_m"] < 0.25, "held after the loss", res)
    fl.need([m for m in fl.messages if "Failsafe" in m] == fs, "no other failsafe (the commander's)",
            fl.messages)
    t_of = log.after("Mode OFFBOARD")
    t_rp = log.after("Mode HOLD", t_of)
    t_of2 = log.after("Mode OFFBOARD", t_rp)
    t_loss = log.after("Mode HOLD", t_of2)
    reached = [st["reached_s"] for st in res["steps"]]
    fl.flow(log, "position target steps", t_of, t_rp, max(reached) if None not in reached else None)
    fl.flow(log, "DO_REPOSITION", t_rp, t_of2, res["reposition_s"])
    fl.flow(log, "offboard loss -> HOLD", t_loss, log.t_end, res["loss_after_s"])
    return fl


def gcs_full_pose(folder: Path, seed: int) -> Flight:
    """The project's ground station, one command per process as a user types them: ``tricopter-gcs
    arm``, ``takeoff 1.5``, ``goto 1.0 -0.5 -1.8 --yaw 30 --pitch 20`` (full pose through offboard; it
    returns once within 0.1 m and 3 deg, then switches to POSCTL) and ``land``; a second ground station
    on the API link watches (and keeps a heartbeat there between the commands)."""
    import subprocess
    import sys

    from sim.harness.flows.pymavlink_gcs import Watcher
    from sim.harness.flows.sitl import ROOT

    fl, sitl = _start("tricopter-gcs full-pose goto", folder, seed)
    w = None

    def gcs(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "gcs", "--connect", f"udpin:127.0.0.1:{sitl.gcs_port}",
                               "--timeout", "120", "--no-progress", *args], cwd=ROOT, capture_output=True,
                              text=True, timeout=timeout, stdin=subprocess.DEVNULL)

    out: dict = {}
    try:
        w = Watcher(sitl.api_port)
        w.until(lambda: w.vt > 3.0, 60.0, wall=240.0)  # telemetry flowing, the estimator settled
        for _ in range(30):
            r = gcs("arm")
            if r.returncode == 0:
                break
            w.until(lambda: False, 1.0)
        fl.need(r.returncode == 0, "tricopter-gcs arm", r.stdout[-500:], r.stderr[-1000:])
        r = gcs("takeoff", "1.5")
        fl.need(r.returncode == 0, "tricopter-gcs takeoff", r.stdout[-500:], r.stderr[-1000:])
        out["took_off"] = w.until(lambda: abs(w.rel_alt - 1.5) < 0.1, 60.0)
        w.until(lambda: False, 2.0)
        r = gcs("goto", *GCS_GOTO, "--max-time", "120", timeout=300.0)
        fl.need(r.returncode == 0, "tricopter-gcs goto within 0.1 m / 3 deg", r.stdout[-500:],
                r.stderr[-1000:])
        w.until(lambda: False, 2.0)
        r = gcs("land")
        fl.need(r.returncode == 0, "tricopter-gcs land", r.stdout[-500:], r.stderr[-1000:])
        out["landed"] = w.until(lambda: not w.armed, 90.0)
    except Exception as exc:
        fl.need(False, "tricopter-gcs flight", repr(exc))
    finally:
        if w is not None:
            w.close()
        log = _finish(fl, sitl)
    if log is None or not out:
        return fl
    fl.need(out.get("took_off", False), "took off to 1.5 m", fl.messages)
    fl.need(out.get("landed", False), "landed and disarmed", fl.messages)
    _no_failsafe(fl)
    # from the switch to OFFBOARD until the landing: the goto, then the hold at its pose (POSCTL)
    t_of = log.after("Mode OFFBOARD")
    t_land = log.after("Mode LAND", t_of)
    t_reach = log.reached_at(t_of, t_land, ACC_RAD, ACC_DEG, HOLD, t_target=log.next_mode(t_of) - 0.01)
    fl.need(t_reach is not None, "full pose reached and held 1 s (log)")
    fl.flow(log, "full-pose goto (tricopter-gcs)", t_of, t_land, None if t_reach is None else t_reach - t_of)
    return fl


def _reach(log: FlightLog, t_from: float, t_to: float) -> float | None:
    t = log.reached_at(t_from, t_to, ACC_RAD, ACC_DEG, HOLD)
    return None if t is None else t - t_from


FLIGHTS: dict[str, Callable[[Path, int], Flight]] = {
    "offboard": offboard_steps,
    "link-loss": link_loss,
    "mission": mission_goto_rtl,
    "pymavlink": pymavlink_flight,
    "gcs": gcs_full_pose,
}


def fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)
