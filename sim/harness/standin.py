"""A KINEMATIC STAND-IN vehicle for protocol tests and ground-station development. NOT the flight stack.

:class:`KinematicStandIn` implements :class:`~flightstack.mavlink.vehicle.VehicleApi` with the stack's
real Commander, ParamStore and MissionStore, but its "physics" is a first-order lag of the pose towards
the setpoint (no dynamics, no controllers, no estimator). It exists so the MAVLink bridge, the gcs
library and real ground stations (pymavlink, MAVProxy, MAVSDK) can be tested end to end in one process,
quickly. Flight behaviour (tracking, saturation, landing dynamics) is tested by the SITL, not here.

Clock: ``clock()`` [s] (default: wall time since construction, so ground stations' wall-clock timeouts
hold); tests pass a manual clock to show that timers run on the vehicle's clock. :meth:`step` advances
the kinematics to ``now()``; :class:`StandInRunner` calls ``step`` and ``Bridge.poll`` at a fixed rate on
its own thread (the stand-in's "stack thread").

``python -m sim.harness.standin [--gcs-port 14550 --api-port 14540 ...]`` runs one for a ground
station to connect to.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from flightstack.commander import Commander, LandState, params_from_store
from flightstack.geometry import exp_so3, log_so3
from flightstack.mavlink.vehicle import OffboardSetpoint, Result, Telemetry
from flightstack.mission import MissionStore
from flightstack.msg.messages import ArmingState
from flightstack.navigator.manager import Navigator
from flightstack.params import ParamStore
from flightstack.paramtable import build_param_store

__all__ = ["KinematicStandIn", "StandInRunner", "main"]


class KinematicStandIn:
    """Kinematic stand-in implementing VehicleApi (see module doc). Frames: ENU / body RFU, SI units.

    The mode logic is the flight stack's own :class:`~flightstack.navigator.manager.Navigator`; only
    the "physics" (a first-order lag of the pose towards the setpoint) stands in for the vehicle.
    """

    def __init__(
        self,
        clock: Callable[[], float] | None = None,
        params: ParamStore | None = None,
        mission_store: MissionStore | None = None,
        tau: float = 0.2,
        ground_z: float = 0.0965,
    ) -> None:
        t0 = time.monotonic()
        self._clock = clock or (lambda: time.monotonic() - t0)
        self.params = build_param_store() if params is None else params
        self.mission_store = MissionStore(params=self.params) if mission_store is None else mission_store
        self.commander = Commander(params=params_from_store(self.params))
        self.nav = Navigator(self.commander, self.params, self.mission_store, ground_z)
        self.tau = float(tau)
        self.ground_z = float(ground_z)
        home = self.mission_store.geo.home_enu
        self.x = np.array([home[0], home[1], home[2] + ground_z])
        self.v = np.zeros(3)
        self.R0 = np.eye(3)
        self.w0 = np.zeros(3)
        self.t = self._clock()
        self._lock = self.nav.lock
        self.nav.observe(self.t, self.x, self.v, self.R0)
        self.nav.hold_here()
        self.x_d = self.x.copy()
        self.v_d = np.zeros(3)
        self.R_d = np.eye(3)
        self.w_d = np.zeros(3)
        self.preflight_ok = True

    # ---------------------------------------------------------------------------- VehicleApi
    def now(self) -> float:
        return float(self._clock())

    def _armed(self) -> bool:
        return self.commander.arming == ArmingState.ARMED

    def _sync(self) -> None:
        self.nav.observe(self.now(), self.x, self.v, self.R0)

    def arm(self, force: bool) -> Result:
        with self._lock:
            self._sync()
            self.commander.health.extra = {"preflight": self.preflight_ok}
            ok, why = self.commander.request_arm(self.nav.t, force)
            if ok:
                self.nav.hold_here()
            return ok, why

    def disarm(self, force: bool) -> Result:
        with self._lock:
            self._sync()
            ok, why = self.commander.request_disarm(self.nav.t, force)
            if ok:
                self.nav.disarmed()
            return ok, why

    def takeoff(self, alt_m: float) -> Result:
        with self._lock:
            self._sync()
            return self.nav.takeoff(alt_m)

    def land(self) -> Result:
        with self._lock:
            self._sync()
            return self.nav.land()

    def rtl(self) -> Result:
        with self._lock:
            self._sync()
            return self.nav.rtl()

    def hold(self) -> Result:
        with self._lock:
            self._sync()
            return self.nav.hold()

    def reposition(self, x_enu, speed: float, yaw_deg: float) -> Result:
        with self._lock:
            self._sync()
            return self.nav.reposition(x_enu, speed, yaw_deg)

    def set_offboard(self, enabled: bool) -> Result:
        with self._lock:
            self._sync()
            return self.nav.set_offboard(enabled)

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        self.nav.offboard_setpoint(sp)

    def offboard_setpoint_arrived(self) -> None:
        self.commander.offboard_setpoint_arrived(self.now())

    def gcs_heartbeat(self) -> None:
        self.commander.gcs_heartbeat(self.now())

    def mission_start(self, first_item: int = 0) -> Result:
        with self._lock:
            self._sync()
            return self.nav.mission_start(first_item)

    def set_mission_current(self, seq: int) -> Result:
        return self.mission_store.set_current(seq)

    def telemetry(self) -> Telemetry:
        with self._lock:
            c = self.commander
            text = list(c.text)
            c.text.clear()
            hover = math.sqrt(1.715 * 9.8 / (3 * 1.0122e-5))
            spin = np.full(3, hover if self._armed() else 0.0)
            return Telemetry(
                t=self.t,
                x=self.x.copy(),
                v=self.v.copy(),
                R0=self.R0.copy(),
                w0=self.w0.copy(),
                armed=self._armed(),
                nav_state=c.nav,
                landed=c.land == LandState.ON_GROUND,
                x_d=self.x_d.copy(),
                v_d=self.v_d.copy(),
                R0_d=self.R_d.copy(),
                w_d=self.w_d.copy(),
                ta_u=np.zeros((3, 3)),
                ta_spin=spin,
                ta_angles=np.zeros((3, 2)),
                battery_v=12.2,
                estimator_ok=True,
                failsafe=c.failsafe,
                mission_current=int(self.nav.mission_current),
                mission_state=self.nav.mission_status(),
                mission_reached=self.nav.drain_reached(),
                text=text,
            )

    # --------------------------------------------------------------------------------- physics
    def step(self, now: float | None = None) -> None:
        """Advance the kinematics to ``now`` (default: the clock), then the commander and navigator."""
        with self._lock:
            t = self.now() if now is None else float(now)
            dt = t - self.t
            if dt <= 0.0:
                return
            sp = self.nav.setpoint(t)
            x_sp, v_sp, R_sp = np.array(sp.x), np.array(sp.v), np.array(sp.R_d)
            self.x_d, self.v_d, self.R_d = x_sp.copy(), v_sp.copy(), R_sp.copy()
            ground = self.mission_store.geo.home_enu[2] + self.ground_z
            if self._armed():
                a = 1.0 - math.exp(-dt / self.tau)
                x_new = x_sp + (self.x - x_sp) * (1.0 - a)
                phi = log_so3(np.ascontiguousarray(self.R0.T @ R_sp))
                R_new = self.R0 @ exp_so3(phi * a)
                self.w0 = phi * a / dt
            else:
                x_new = self.x.copy()
                x_new[2] = max(ground, x_new[2] - 1.0 * dt)
                R_new = self.R0
                self.w0 = np.zeros(3)
            x_new[2] = max(x_new[2], ground)
            self.v = (x_new - self.x) / dt
            self.x, self.R0, self.t = x_new, R_new, t
            self.nav.observe(t, self.x, self.v, self.R0)
            self.commander.update(t, self.x, self.v)
            self.nav.update(t)


class StandInRunner:
    """The stand-in's "stack thread": ``vehicle.step()`` and ``bridge.poll()`` at ``rate`` Hz."""

    def __init__(self, vehicle: KinematicStandIn, bridge: object, rate: float = 100.0) -> None:
        self.vehicle = vehicle
        self.bridge = bridge
        self.period = 1.0 / rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="standin-stack", daemon=True)
        self.polls = 0

    def start(self) -> StandInRunner:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.vehicle.step()
            self.bridge.poll()
            self.polls += 1
            nxt += self.period
            d = nxt - time.monotonic()
            if d > 0:
                self._stop.wait(d)
            else:
                nxt = time.monotonic()


def main(argv: list[str] | None = None) -> int:
    """Run a kinematic stand-in with a MAVLink bridge until interrupted."""
    from flightstack.mavlink.bridge import Bridge, BridgeConfig

    ap = argparse.ArgumentParser(
        prog="python -m sim.harness.standin",
        description="Kinematic stand-in vehicle (NOT the flight stack) behind the "
        "MAVLink bridge, for ground-station development.",
    )
    ap.add_argument("--gcs-port", type=int, default=14550)
    ap.add_argument("--api-port", type=int, default=14540)
    ap.add_argument("--gcs-listen", type=int, default=18570)
    ap.add_argument("--api-listen", type=int, default=14580)
    ap.add_argument("--system-id", type=int, default=1)
    ap.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
    a = ap.parse_args(argv)
    v = KinematicStandIn()
    cfg = BridgeConfig(
        system_id=a.system_id,
        gcs_port=a.gcs_port,
        api_port=a.api_port,
        gcs_listen=a.gcs_listen,
        api_listen=a.api_listen,
    )
    br = Bridge(v, cfg).start()
    run = StandInRunner(v, br).start()
    print(
        f"kinematic stand-in: sending to udp {cfg.host}:{a.gcs_port} and :{a.api_port}, listening on "
        f"{br.ports}",
        flush=True,
    )
    try:
        t0 = time.monotonic()
        while a.duration <= 0 or time.monotonic() - t0 < a.duration:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    run.stop()
    br.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
