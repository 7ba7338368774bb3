"""The supervision module: the commander (arming, modes, land detector, every failsafe) and the
navigator (the pose setpoint of the mode the commander set), with the mission store they share, at
the commander's rate; and the in-process VehicleApi (flightstack.mavlink.vehicle) the MAVLink bridge's
requests reach through ``runtime.vehicle_service``.

A user's command (arm, takeoff, a mode) is served on the stack's thread, at the commander's rate,
never on the bus' delivery thread: the vehicle service only enqueues it.
"""

from __future__ import annotations

import logging

import numpy as np

from flightstack.commander import Commander, LandState, params_from_store
from flightstack.mavlink.vehicle import OffboardSetpoint, Result, Telemetry
from flightstack.mission import MissionStore
from flightstack.mission.feasibility import VehicleModel
from flightstack.model import VehicleParams
from flightstack.msg import messages as msg
from flightstack.navigator.manager import Navigator

log = logging.getLogger("flightstack.runtime")

__all__ = ["Supervision"]


class Supervision:
    """Commander, navigator and mission store, and the VehicleApi over them (see module doc).

    ``estimation`` and ``control`` are the modules whose outputs it reads (the estimate; the
    saturation flag, the chain's state and the HAL's faults); ``now`` is the stack's clock."""

    #: what the commander task reads
    INPUTS = ("estimate", "measurement", "saturation", "hal_faults", "plant_lost", "user_commands")
    #: what it writes: the commander's states; the navigator's setpoint, evaluated at the pose rate
    OUTPUTS = ("armed", "nav_state", "land_state", "pose_setpoint")

    def __init__(self, params, vehicle_params: VehicleParams, estimation, control, now,
                 hover: float | None = None, arm_delay: float = 1.0) -> None:
        self.params = params  # VehicleApi: the store the MAVLink parameter protocol serves
        self.commander = Commander(params_from_store(params))
        self.mission_store = MissionStore(VehicleModel(params=vehicle_params), params=params)
        self.navigator = Navigator(self.commander, params, self.mission_store)
        self.estimation = estimation
        self.control = control
        self.now = now  # VehicleApi: the stack's clock [s] (simulated time in lockstep)
        self.hover = hover
        self.arm_delay = float(arm_delay)
        self.started_at: float | None = None  # the first sample's time (the automatic arming waits from it)
        self.plant_lost = False
        self.hold_from: float | None = None  # when the vehicle first held, armed (the report's hold)
        self.vehicle_service = None  # the bridge's requests, served at this module's rate
        self._auto_done = False
        self._bridge_text = 0

    def parameters_updated(self, gains_ok: bool) -> None:
        """The commander's parameters from the store; ``gains_ok``: the control module took its gains
        (else the arming check on the parameters fails)."""
        self.commander.health.params_ok = bool(gains_ok)
        if gains_ok:
            self.commander.params = params_from_store(self.params, self.commander.params)

    # --- the commander task ------------------------------------------------------------------
    def update(self, t: float) -> None:
        """The commander's rate (50 Hz): the failsafes and the land detector on the estimate, the
        navigator's mode, the bridge's queued requests, and the chain started or stopped with the
        arming."""
        c, nav, est, ctl = self.commander, self.navigator, self.estimation.est, self.control
        if est is None:
            return
        nav.observe(t, est.x0, est.v0, est.R0)
        was_armed = c.armed
        c.update(t, est.x0, est.v0, estimator_ok=self.estimation.ok(), saturated=ctl.chain.alloc_saturated,
                 plant_ok=not self.plant_lost, home=self.mission_store.geo.home_enu,
                 actuator_faults=ctl.hal_faults())
        nav.update(t)  # flies the mode a failsafe of the commander decided
        if self.vehicle_service is not None:
            self.vehicle_service.serve(t)  # the bridge process' requests run here, on the stack's thread
        if c.armed and not ctl.ready:
            ctl.start(est, self.estimation.meas)
            nav.set_actuators_ready(False)  # (armed by the commander itself too)
        elif c.armed and not nav.actuators_ready and not ctl.aligning:
            nav.set_actuators_ready(True)  # the gimbals aligned: the held trajectories start now
        if not c.armed:
            ctl.ready = False
            if was_armed:
                nav.hold_here()
            if (self.hover is not None and not self._auto_done
                    and t - self.started_at >= self.arm_delay):
                self._auto_done = True
                ok, why = self.arm(False)
                if ok:
                    ok, why = self.takeoff(self.hover)
                if not ok:
                    log.warning("automatic take-off refused: %s", why)
        if self.hold_from is None and c.armed and c.nav == msg.NavState.HOLD:
            self.hold_from = t

    @property
    def flying(self) -> bool:
        """Armed with the chain started: the control laws run (else zero torque)."""
        return self.commander.armed and self.control.ready

    @property
    def on_ground(self) -> bool:
        return self.commander.land == LandState.ON_GROUND

    def setpoint(self, t: float) -> msg.PoseSetpoint:
        """The navigator's pose setpoint at t (the pose group's input)."""
        return self.navigator.setpoint(t)

    def report_plant_lost(self) -> None:
        """The plant stopped answering: the commander's failsafe (it disarms)."""
        self.plant_lost = True
        self.commander.report_plant_lost(self.now())

    # --- VehicleApi (flightstack.mavlink.vehicle): what the MAVLink bridge calls -----------------------
    def arm(self, force: bool) -> Result:
        """The commander arms after its pre-arm checks on the health as of now."""
        c, nav = self.commander, self.navigator
        c.health.estimator_ok, c.health.plant_ok = self.estimation.ok(), not self.plant_lost
        was = c.armed
        with nav.lock:
            ok, why = c.request_arm(nav.t, force)
            if ok:
                nav.hold_here()
        if ok and not was:
            # until the control module has aligned the gimbals, trajectories wait
            nav.set_actuators_ready(False)
        return ok, why

    def disarm(self, force: bool) -> Result:
        with self.navigator.lock:
            ok, why = self.commander.request_disarm(self.navigator.t, force)
            if ok:
                self.navigator.disarmed()
        return ok, why

    def takeoff(self, alt_m: float) -> Result:
        return self.navigator.takeoff(alt_m)

    def land(self) -> Result:
        return self.navigator.land()

    def rtl(self) -> Result:
        return self.navigator.rtl()

    def hold(self) -> Result:
        return self.navigator.hold()

    def reposition(self, x_enu: np.ndarray, speed: float, yaw_deg: float) -> Result:
        return self.navigator.reposition(x_enu, speed, yaw_deg)

    def set_offboard(self, enabled: bool) -> Result:
        return self.navigator.set_offboard(enabled)

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        self.navigator.offboard_setpoint(sp)

    def offboard_setpoint_arrived(self) -> None:
        self.commander.offboard_setpoint_arrived(self.now())

    def gcs_heartbeat(self) -> None:
        self.commander.gcs_heartbeat(self.now())

    def mission_start(self, first_item: int = 0) -> Result:
        return self.navigator.mission_start(first_item)

    def set_mission_current(self, seq: int) -> Result:
        return self.mission_store.set_current(seq)

    def telemetry(self) -> Telemetry:
        est, c, nav = self.estimation.est, self.commander, self.navigator
        text = list(c.text[self._bridge_text:])
        self._bridge_text = len(c.text)
        if est is None:
            return Telemetry(t=self.now(), text=text)
        sp = nav.last
        zero = np.zeros(3)
        spin = self.estimation.meas.w_rel[:, 2] + np.einsum("nji,j->ni", est.R0i, est.w0)[:, 2]
        return Telemetry(
            t=self.now(), x=est.x0.copy(), v=est.v0.copy(), R0=est.R0.copy(), w0=est.w0.copy(),
            armed=c.armed, nav_state=c.nav, landed=c.land == LandState.ON_GROUND,
            x_d=(sp.x if sp is not None else est.x0).copy(), v_d=(sp.v if sp is not None else zero).copy(),
            R0_d=(sp.R_d if sp is not None else est.R0).copy(),
            w_d=(sp.w_d if sp is not None else zero).copy(),
            ta_u=self.control.u.copy(), ta_spin=spin, ta_angles=est.gimbal_angles[:, :2].copy(),
            estimator_ok=self.estimation.ok(), failsafe=c.failsafe, mission_current=int(nav.mission_current),
            mission_state=nav.mission_status(), mission_reached=nav.drain_reached(), text=text)
