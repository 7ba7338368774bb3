"""The flight stack as a process: estimator -> pose controller + allocation -> vectoring x3 ->
actuator command, with the commander and the navigator, on the bus, in rate groups.

Every exchange with the plant is one SensorBundle in and one ActuatorCommand out. The bundle is
the 'sensors' event of the scheduler; at the bundle's time run, in this order: the estimator
(2 kHz), the vectoring group (2 kHz), the output (the command is published the moment the
vectoring group has run: docs/architecture.md, "The lockstep exchange"), then, while
the plant integrates, the pose group (500 Hz, every 4th: its target steers the vectoring periods
that follow), the commander (50 Hz), the logger and telemetry. In lockstep the stack's clock is the
bundle's simulated time; in real time it is the monotonic wall clock.

The stack flies on its estimator, never on truth: a bundle's ``truth`` block (when the plant sends
one) only feeds the report's estimation and tracking errors.
"""

from __future__ import annotations

import logging
import math
import resource
import threading
import time
from dataclasses import dataclass

import numpy as np

from flightstack.commander import Commander, CommanderParams, LandState, params_from_store
from flightstack.control.chain import ControlChain, Measurement
from flightstack.control.gains import Gains, load_gains
from flightstack.estimator import Estimator, fault_names
from flightstack.estimator.packed import SLOW_ENCODERS, SLOW_IMU
from flightstack.mavlink.vehicle import OffboardSetpoint, Result, Telemetry
from flightstack.mission import MissionStore
from flightstack.mission.feasibility import VehicleModel
from flightstack.model import PAPER_ERRORS, VehicleParams
from flightstack.msg import messages as msg
from flightstack.msg.topics import (
    ACTUATOR_COMMAND,
    SCHEDULER_STATUS,
    SENSORS,
)
from flightstack.navigator.manager import Navigator
from flightstack.paramtable import build_param_store, gains_from_store
from flightstack.runtime.fastpath import (
    FLY,
    MEASUREMENT_LAYOUT,
    STAGES,
    TA_ATT2,
    TA_N,
    TA_N_HOLD,
    TA_POS2,
    TA_PSI0_MAX,
    TA_TRACK_MAX,
    TRUTH_ACC_SIZE,
    W_REL_BUNDLE,
    StageRing,
    accumulate_truth,
    fast_step,
    measure,
)
from flightstack.runtime.telemetry import RATE_HZ as TELEMETRY_HZ
from flightstack.runtime.telemetry import TelemetryPublisher
from flightstack.scheduler import LockstepClock, MonotonicClock, Scheduler, Task, freeze_gc, spread_phases
from flightstack.scheduler.gil import GilProbe
from flightstack.scheduler.stats import LogHistogram

log = logging.getLogger("flightstack.runtime")

__all__ = ["StackConfig", "FlightStack", "BusActuators"]


@dataclass
class StackConfig:
    """hover: take off to this height [m] by itself and hold (None: wait disarmed for a ground
    station); ideal: the stack's parameters equal Table 1 (no Section 5.1.5 errors); paper_laws:
    no integral action; realtime: wall clock; sensor_timeout: wall seconds without a bundle before
    the plant counts as lost; arm_delay: simulated seconds of estimator convergence before the
    automatic arming of ``hover``."""

    vehicle: str = "default"
    hover: float | None = None
    ideal: bool = False
    paper_laws: bool = False
    realtime: bool = False
    sensor_timeout: float = 2.0
    startup_timeout: float = 60.0
    arm_delay: float = 1.0
    duration: float | None = None
    log_dir: str | None = "logs"
    bridge: bool = False  # serve a MAVLink bridge process on the bus (flightstack.runtime.vehicle_service)
    w_rel_source: str = "estimator"  # or "bundle": the ESC/servo velocity feedback
    spin: bool = False  # busy-wait for each sensor bundle (keeps the CPU out of idle)
    params: tuple[tuple[str, float], ...] = ()  # start-up parameter values (name, value), in order


class BusActuators:
    """The "sim" HAL's actuator side: the command goes to the plant process on the bus."""

    def __init__(self, bus) -> None:
        self.bus = bus

    def actuate(self, cmd: msg.ActuatorCommand) -> None:
        self.bus.publish(ACTUATOR_COMMAND, cmd)

    def close(self) -> None:
        pass


class FlightStack:
    """The flight-stack process' modules and their rate groups (see module doc)."""

    def __init__(self, bus, cfg: StackConfig, params_hat: VehicleParams | None = None,
                 gains: Gains | None = None, hal=None) -> None:
        self.bus = bus
        self.cfg = cfg
        # the actuator side of the HAL: ``actuate(cmd)`` for every ActuatorCommand (default: the
        # "sim" HAL, which publishes it for the plant process)
        self.hal = hal if hal is not None else BusActuators(bus)
        truth_table = VehicleParams()
        if params_hat is None:
            params_hat = truth_table if cfg.ideal else truth_table.with_errors(PAPER_ERRORS)
        self.vehicle_params = params_hat
        self.gains = gains or load_gains()
        self.chain = ControlChain(self.vehicle_params, self.gains, paper_laws=cfg.paper_laws)
        self.estimator = Estimator(self.vehicle_params)
        # the parameters ground stations see and set (gains, rates, failsafe timeouts, mission limits)
        self.param_store = build_param_store(self.gains, CommanderParams())
        self.commander = Commander(params_from_store(self.param_store))
        self.mission_store = MissionStore(VehicleModel(params=self.vehicle_params), params=self.param_store)
        self.navigator = Navigator(self.commander, self.param_store, self.mission_store)
        self.param_store.on_change(self._on_param_change)
        # start-up values (PX4's 'param set' before the modules start): applied before the logger opens,
        # so the log records them as the flight's start values
        for name, value in cfg.params:
            ok, why = self.param_store.set(name, value)
            if not ok:
                raise ValueError(f"--param {name}={value:g}: {why}")
        self.params = self.param_store  # VehicleApi: the store the MAVLink parameter protocol serves
        self.clock = MonotonicClock() if cfg.realtime else LockstepClock()
        f = self.gains.rates.vectoring_hz
        div = self.chain.pose_every
        # the slow groups on distinct samples where their rates allow (none shares a period with the
        # pose group or another slow group), the costly ones placed first
        d_cmd, d_tel, d_st, d_log = round(f / 50), round(f / 10), round(f), round(f / 250)
        _, ph_st, ph_tel, ph_cmd, ph_log = spread_phases([div, d_st, d_tel, d_cmd, d_log])
        d_pub = round(f / TELEMETRY_HZ)
        self.scheduler = Scheduler(self.clock, [
            # the estimator, the vectoring group and the output in one compiled call
            # (flightstack.runtime.fastpath); the command leaves the moment the vectoring group has
            # run, and the slower groups run after it, while the plant integrates (PX4: the
            # allocator's outputs go out at once)
            Task("vectoring", self._task_sample, f, trigger=SENSORS, priority=30),
            # the pose group (Eq. (37), allocation) from this sample sets the shaper's target for the
            # vectoring periods that follow (as PX4's rate loop takes the latest attitude setpoint)
            Task("pose", self._task_pose, f / div, trigger=SENSORS, divider=div, priority=15),
            Task("commander", self._task_commander, 50.0, trigger=SENSORS, divider=d_cmd, phase=ph_cmd,
                 priority=10),
            # (at the commander's rate, on a sample of its own where the dividers allow; publishing
            # changes nothing the flight depends on)
            Task("telemetry", self._task_telemetry, TELEMETRY_HZ, trigger=SENSORS, divider=d_pub,
                 phase=ph_tel % d_pub, priority=5),
            Task("status", self._task_status, 1.0, trigger=SENSORS, divider=d_st, phase=ph_st, priority=0),
            Task("logger", self._task_logger, 250.0, trigger=SENSORS, divider=d_log, phase=ph_log,
                 priority=1),
        ], on_error=self._task_error)
        self.publishers = TelemetryPublisher(bus)
        self.logger = None
        self.log_feed = None
        if cfg.log_dir:
            from flightstack.logger import actuator_limit_params, open_flight_logger
            from flightstack.logger.feed import StackLogFeed, store_params

            lim = self.chain.limits
            # every parameter of the store with its default, changes, missions, the plant's SimInfo
            values, defaults = store_params(self.param_store)
            limits = actuator_limit_params(lim.u_gimbal_max, lim.u_spin_min, lim.u_spin_max)
            self.logger = open_flight_logger(
                cfg.log_dir, params={**values, **limits}, param_defaults={**defaults, **limits},
                info={"sys_name": "holonomic-tricopter", "ver_sw": "0.1.0",
                      "clock": "realtime" if cfg.realtime else "lockstep"})
            self.log_feed = StackLogFeed(self.logger, params=self.param_store,
                                         mission_store=self.mission_store, navigator=self.navigator,
                                         bus=bus, hat=self.vehicle_params, now=self.clock.now)
        self._logged_text = 0
        self._bridge_text = 0
        # what the chain flies on, as views of the fast path's measurement workspace
        self._mws = np.zeros(MEASUREMENT_LAYOUT.size)
        self.meas = Measurement(**MEASUREMENT_LAYOUT.views(self._mws))
        self.meas.R0[:] = np.eye(3)
        self.meas.R0i[:] = np.eye(3)
        self.meas.ta_gain[:] = 1.0
        # the stage times of the 2 kHz call (estimator, vectoring, output), drained by the status task
        self.stage_hist = {name: LogHistogram() for name in STAGES}
        self.stage_ring = StageRing(self.stage_hist)
        self._mode_bundle = W_REL_BUNDLE if cfg.w_rel_source == "bundle" else 0
        self.u = np.zeros((3, 3))
        self.bundle: msg.SensorBundle | None = None
        self._est = None  # the estimate's snapshot of this sample, taken when first asked for
        self._have_estimate = False
        self.started_at: float | None = None
        self.plant_lost = False
        self.stop_event = threading.Event()
        self.errors: dict[str, int] = {}
        self._chain_ready = False
        self.exchanges = 0
        self.repeats = 0
        self.gc_config: dict | None = None  # run(): the garbage collector's settings for the loop
        self.gil_probe = None  # run(), in real time: how long other threads hold the GIL (scheduler.gil)
        self.skipped_bundles = 0  # real time, busy-waiting: samples older than a newer queued one
        self._last_cmd: msg.ActuatorCommand | None = None
        # report accumulators (truth only for metrics)
        # truth-only error sums (flightstack.runtime.fastpath.accumulate_truth)
        self._truth_acc = np.zeros(TRUTH_ACC_SIZE)
        self._hold_from: float | None = None
        self._auto_done = False
        self.vehicle_service = None
        if cfg.bridge:
            from flightstack.runtime.vehicle_service import VehicleService

            self.vehicle_service = VehicleService(bus, self)

    # --- one exchange ---------------------------------------------------------------------------
    def on_bundle(self, b: msg.SensorBundle) -> msg.ActuatorCommand:
        """Run the rate groups due at this sensor sample; the command answering it, which the
        output task has already handed to the HAL (``hal.actuate``). A repeated exchange (the plant
        re-sends one it got no answer to) gets the same command again, and nothing else runs."""
        if self._last_cmd is not None and b.step == self._last_cmd.step:
            self.repeats += 1
            self.hal.actuate(self._last_cmd)
            return self._last_cmd
        self.bundle = b
        t = b.t if not self.cfg.realtime else self.clock.now()
        if self.started_at is None:
            self.started_at = t
        self.scheduler.step(t, events=(SENSORS,))
        self.exchanges += 1
        self._accumulate(b)
        return self._last_cmd

    # --- tasks ------------------------------------------------------------------------------------
    def _task_sample(self, t: float) -> None:
        """The 2 kHz group: estimator, vectoring group, command (module doc; ``fast_step``)."""
        b = self.bundle
        E, ch = self.estimator, self.chain
        fly = self.commander.armed and self._chain_ready
        imu, enc = b.imu, b.encoders
        self._est = None
        self._have_estimate = True
        if b.mocap is None and not (fly and (ch.aligning or not ch.pose_started)):
            status = fast_step(E.workspace, *ch.workspace(), self._mws, b.t, imu.gyro, imu.accel, enc.R0i,
                               enc.angles, b.w_rel, (FLY if fly else 0) | self._mode_bundle, self.u,
                               self.stage_ring.rows)
            if status:
                E.finish_sample(status, b.t, imu.gyro, imu.accel, enc.R0i, enc.angles)
            compiled = not status & (SLOW_IMU | SLOW_ENCODERS)
            if not compiled:
                self._control(t, fly)
        else:
            compiled = False
            E.sample(b.t, imu.gyro, imu.accel, enc.R0i, enc.angles, b.mocap)
            self._control(t, fly)
        t0 = time.perf_counter()
        self._last_cmd = cmd = msg.ActuatorCommand(t=b.t, step=b.step, u=self.u.copy(),
                                                   armed=self.commander.armed)
        self.hal.actuate(cmd)
        if compiled:  # the output stage of the row fast_step wrote
            self.stage_ring.set_output(time.perf_counter() - t0)

    def _control(self, t: float, fly: bool) -> None:
        """The vectoring group through the chain's Python method (the same kernel): the first period
        after arming runs the pose group first, and the arming alignment leads the shaper."""
        b, E, ch = self.bundle, self.estimator, self.chain
        measure(E.workspace, self._mws, b.imu.gyro, b.imu.accel, b.w_rel, self._mode_bundle != 0)
        if not fly:
            self.u[:] = 0.0
            E.on_command(b.t, self.u)
            return
        if not ch.pose_started:  # the first tick after arming: no target yet
            ch.pose_group(self.meas, self._setpoint(t))
        out = ch.vectoring_group(self.meas)
        self.u[:] = out.u
        # the TA observer integrates the torque that acts until the next sample (with a compensated
        # command delay: the commands sent earlier)
        E.on_command(b.t, ch.u_acting)

    @property
    def est(self):
        """The estimator's state at the latest sample (a snapshot, taken when first asked for; None
        before the first sample)."""
        if self._est is None and self._have_estimate:
            self._est = self.estimator.snapshot()
        return self._est

    def _estimator_ok(self) -> bool:
        return self.est is not None and int(self.est.faults) == 0

    def _task_pose(self, t: float) -> None:
        if not (self.commander.armed and self._chain_ready):
            return
        self.chain.hold_integral = self.commander.land == LandState.ON_GROUND
        self.chain.pose_group(self.meas, self._setpoint(t))

    def _setpoint(self, t: float):
        return self.navigator.setpoint(t)

    def _task_commander(self, t: float) -> None:
        c, nav, est = self.commander, self.navigator, self.est
        if est is None:
            return
        nav.observe(t, est.x0, est.v0, est.R0)
        was_armed = c.armed
        c.update(t, est.x0, est.v0, estimator_ok=self._estimator_ok(), saturated=self.chain.alloc_saturated,
                 plant_ok=not self.plant_lost, home=self.mission_store.geo.home_enu,
                 actuator_faults=self._hal_faults())
        nav.update(t)  # flies the mode a failsafe of the commander decided
        if self.vehicle_service is not None:
            self.vehicle_service.serve(t)  # the bridge process' requests run here, on the stack's thread
        if c.armed and not self._chain_ready:
            self._start_chain(t)
        elif c.armed and not nav.actuators_ready and not self.chain.aligning:
            nav.set_actuators_ready(True)  # the gimbals aligned: the held trajectories start now
        if not c.armed:
            self._chain_ready = False
            if was_armed:
                nav.hold_here()
            if (self.cfg.hover is not None and not self._auto_done
                    and t - self.started_at >= self.cfg.arm_delay):
                self._auto_done = True
                ok, why = self.arm(False)
                if ok:
                    ok, why = self.takeoff(self.cfg.hover)
                if not ok:
                    log.warning("automatic take-off refused: %s", why)
        if self._hold_from is None and c.armed and c.nav == msg.NavState.HOLD:
            self._hold_from = t

    def _hal_faults(self) -> tuple[msg.ActuatorFault, str]:
        """The HAL's actuator faults now (``hal.faults() -> (ActuatorFault, text)``, the hardware HAL's
        servo and ESC drivers), for the commander's actuator-fault failsafe."""
        poll = getattr(self.hal, "faults", None)
        return poll() if poll is not None else (msg.ActuatorFault(0), "")

    def _start_chain(self, t: float) -> None:
        """Arming: start the chain from the measured TA pointing, its tilt rate and spin (no rate
        step), and lead the gimbals to the allocation's pointing inside the XL430 envelope before the
        spin-up (``GimbalAlignment``: unpowered while disarmed, the wind tips them over). The
        navigator holds its trajectories until then (``Navigator.actuators_ready``)."""
        est = self.est
        q = est.R0i[:, :, 2]
        w_rel = self.meas.w_rel
        spin = w_rel[:, 2] + np.einsum("nji,j->ni", est.R0i, est.w0)[:, 2]
        # the pointing's rate in body 0: d/dt (^0R_i e3) = ^0R_i (^i w_{i/0} x e3), i.e. the rate
        # ^0R_i [w_rel_1, w_rel_2, 0] perpendicular to q (Eq. (4)'s relative rate; the spin drops out)
        tilt = w_rel.copy()
        tilt[:, 2] = 0.0
        w_tilt = np.einsum("nij,nj->ni", est.R0i, tilt)
        gyro = self.meas.gyro
        g_e3 = self.vehicle_params.g * np.array([0.0, 0.0, 1.0])
        self.chain.reset(est.R0, q, np.maximum(spin, 0.0), gyro=gyro,
                         accel_inertial=est.R0 @ self.meas.accel - g_e3, w_tilt=w_tilt, align=True)
        self.navigator.set_actuators_ready(False)  # (armed by the commander itself too)
        self._chain_ready = True

    def _task_telemetry(self, t: float) -> None:
        # the 2 kHz call's stage times into the report's and the flight log's (task_timing) statistics
        # (the ring holds 256 samples: 40 pass between two drains)
        self.stage_ring.drain(self.logger.log_task_timing if self.logger is not None else None)
        self.publishers.publish(t, self.est, self.commander, self.navigator, self.chain)

    def _task_logger(self, t: float) -> None:
        L, est = self.logger, self.est
        if L is None or est is None:
            return
        if self.log_feed is not None:
            self.log_feed.poll(t)
        L.log_local_position(t, est.x0, est.v0, est.dv0, est.R0)
        L.log_attitude(t, est.R0, est.w0)
        tr = self.bundle.truth if self.bundle is not None else None
        if tr is not None:  # the plant's truth, logged for review only (never flown on)
            L.log_groundtruth(t, tr.R0)
        if self.commander.armed and self.navigator.last is not None:
            sp = self.navigator.last
            L.log_setpoint(t, sp.x, sp.v, sp.a, sp.R_d, sp.w_d)
            f0, n0 = self.chain.wrench
            L.log_wrench(t, f0, n0, est.R0)
            o = self.chain.output
            L.log_ta_states(t, o.q_d, o.psi, o.u, q=est.R0i[:, :, 2], u_raw=o.u_raw, w_rel=self.meas.w_rel,
                            saturated=o.saturated, faults=o.vectoring_fault)
        L.log_actuator_outputs(t, self.u)
        texts = self.commander.text
        while self._logged_text < len(texts):
            L.message("INFO", texts[self._logged_text], t)
            self._logged_text += 1

    def _task_status(self, t: float) -> None:
        self.bus.publish(SCHEDULER_STATUS, self.scheduler_status(t))

    def scheduler_status(self, t: float) -> msg.SchedulerStatus:
        tasks = [msg.TaskStatus(name=s.name, period_s=s.period_s, runs=s.runs, exec_p50_s=s.exec_p50_s,
                                exec_p99_s=s.exec_p99_s, exec_max_s=s.exec_max_s, jitter_p50_s=s.jitter_p50_s,
                                jitter_p99_s=s.jitter_p99_s, jitter_max_s=s.jitter_max_s,
                                deadline_misses=s.deadline_misses)
                 for s in self.scheduler.stats()]
        return msg.SchedulerStatus(t=t, clock=msg.ClockSource.REALTIME if self.cfg.realtime
                                   else msg.ClockSource.LOCKSTEP,
                                   sched_fifo=bool((self.scheduler.realtime_config or {}).get("sched_fifo")),
                                   tasks=tasks)

    def _task_error(self, name: str, exc: BaseException) -> None:
        n = self.errors.get(name, 0) + 1
        self.errors[name] = n
        if n <= 3:
            log.exception("task %s failed: %s", name, exc)
        if name in ("vectoring", "pose"):
            self.u[:] = 0.0  # failsafe: no torque from a failed law (the motors brake)

    # --- VehicleApi (flightstack.mavlink.vehicle): what the MAVLink bridge calls -----------------------
    def now(self) -> float:
        """The stack's clock [s] (simulated time in lockstep)."""
        return self.clock.now()

    def arm(self, force: bool) -> Result:
        """The commander arms after its pre-arm checks on the health as of now."""
        c, nav = self.commander, self.navigator
        c.health.estimator_ok, c.health.plant_ok = self._estimator_ok(), not self.plant_lost
        was = c.armed
        with nav.lock:
            ok, why = c.request_arm(nav.t, force)
            if ok:
                nav.hold_here()
        if ok and not was:
            # until the chain has aligned the gimbals (``_start_chain``), trajectories wait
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
        self.commander.offboard_setpoint_arrived(self.clock.now())

    def gcs_heartbeat(self) -> None:
        self.commander.gcs_heartbeat(self.clock.now())

    def mission_start(self, first_item: int = 0) -> Result:
        return self.navigator.mission_start(first_item)

    def set_mission_current(self, seq: int) -> Result:
        return self.mission_store.set_current(seq)

    def telemetry(self) -> Telemetry:
        est, c, nav = self.est, self.commander, self.navigator
        text = list(c.text[self._bridge_text:])
        self._bridge_text = len(c.text)
        if est is None:
            return Telemetry(t=self.now(), text=text)
        sp = nav.last
        zero = np.zeros(3)
        spin = self.meas.w_rel[:, 2] + np.einsum("nji,j->ni", est.R0i, est.w0)[:, 2]
        return Telemetry(
            t=self.now(), x=est.x0.copy(), v=est.v0.copy(), R0=est.R0.copy(), w0=est.w0.copy(),
            armed=c.armed, nav_state=c.nav, landed=c.land == LandState.ON_GROUND,
            x_d=(sp.x if sp is not None else est.x0).copy(), v_d=(sp.v if sp is not None else zero).copy(),
            R0_d=(sp.R_d if sp is not None else est.R0).copy(),
            w_d=(sp.w_d if sp is not None else zero).copy(),
            ta_u=self.u.copy(), ta_spin=spin, ta_angles=est.gimbal_angles[:, :2].copy(),
            estimator_ok=self._estimator_ok(), failsafe=c.failsafe, mission_current=int(nav.mission_current),
            mission_state=nav.mission_status(), mission_reached=nav.drain_reached(), text=text)

    def _on_param_change(self, name: str, old: float, value: float) -> None:
        """A parameter a ground station set takes effect at once (gains) or at the next start (rates)."""
        try:
            g = gains_from_store(self.param_store)
        except ValueError as exc:  # the store's validator should have refused it already
            log.error("parameters: %s", exc)
            self.commander.health.params_ok = False
            return
        self.commander.health.params_ok = True
        self.chain.set_gains(g)
        self.gains = self.chain.gains
        self.commander.params = params_from_store(self.param_store, self.commander.params)

    # --- process loop ---------------------------------------------------------------------------
    def run(self) -> dict:
        """Serve bundles until the duration, a stop request or a lost plant; the report.

        Each bundle is handled in the bus' delivery thread and answered at once (no hand-off on
        the hot path) while this thread watches for a silent plant; with ``spin`` this thread
        busy-waits for each bundle (flightstack.bus.Poller) and does both. Before the loop the heap
        built so far is frozen out of the garbage collector's walks (``freeze_gc``)."""
        self.gc_config = freeze_gc()
        self.gil_probe = GilProbe.start(self.scheduler) if self.cfg.realtime else None
        wall0 = time.perf_counter()
        done = threading.Event()
        state = {"last": None}
        lock = threading.Lock()
        f = self.gains.rates.vectoring_hz
        last_t = None if self.cfg.duration is None else self.cfg.duration - 1.0 / f

        def on_sensors(b: msg.SensorBundle) -> None:
            if done.is_set():
                return
            if self.cfg.realtime and self.scheduler.realtime_config is None:
                # the rate groups run in this (the receiving) thread: give it SCHED_FIFO and a CPU
                from flightstack.scheduler import configure_realtime

                # (not when spinning: a SCHED_FIFO thread that busy-waits starves the transport's threads)
                self.scheduler.realtime_config = configure_realtime(priority=None if self.cfg.spin else 50)
                log.info("real time: %s", self.scheduler.realtime_config)
            self.on_bundle(b)  # its output task has published the command
            state["last"] = time.perf_counter()
            if last_t is not None and b.t >= last_t - 1e-9:
                done.set()  # the plant's last exchange of its duration

        def watch() -> None:
            if self.stop_event.is_set():
                done.set()
                return
            last = state["last"]
            # before the first bundle the plant may still be starting: a longer wait
            silent = time.perf_counter() - (wall0 if last is None else last)
            limit = self.cfg.sensor_timeout if last is not None else self.cfg.startup_timeout
            if silent > limit:
                log.error("plant lost: no sensor bundle for %.1f s; failsafe (motors stopped)", limit)
                self.plant_lost = True
                self.commander.report_plant_lost(self.clock.now())  # its failsafe disarms
                self.u[:] = 0.0
                done.set()

        if self.cfg.spin:  # this thread busy-waits for each bundle and runs the rate groups
            with self.bus.poller(SENSORS, depth=64) as poller:
                while not done.is_set():
                    b = poller.spin_for(None, 0.1)
                    if b is not None and self.cfg.realtime and (newer := poller.latest()) is not None:
                        # behind the wall clock: fly on the freshest sample, skip the older ones
                        poller.skipped += 1
                        b = newer
                    with lock:
                        if b is not None:
                            on_sensors(b)
                        if b is None or self.stop_event.is_set():
                            watch()
                self.skipped_bundles = poller.skipped
        else:
            def locked(b: msg.SensorBundle) -> None:
                with lock:
                    on_sensors(b)

            sub = self.bus.subscribe(SENSORS, locked)
            try:
                while not done.wait(0.1):
                    with lock:
                        watch()
            finally:
                sub.close()
                done.set()
        with lock:
            return self.close(time.perf_counter() - wall0)

    def close(self, wall: float = 0.0) -> dict:
        """Stop the bridge's service, the HAL and the logger; the report (``run`` ends with it, and a process
        whose plant never became ready calls it instead of ``run``)."""
        if self.vehicle_service is not None:
            self.vehicle_service.close()
        self.hal.close()
        rep = self.report(wall)
        if self.log_feed is not None:
            self.log_feed.close()
        if self.logger is not None:
            self.logger.close()
            rep["log_file"] = str(getattr(self.logger, "path", "")) or None
        return rep

    # --- report -------------------------------------------------------------------------------------
    def _accumulate(self, b: msg.SensorBundle) -> None:
        tr = b.truth
        if tr is None or not self._have_estimate:
            return
        sp = self.navigator.last
        hold = self._hold_from is not None and sp is not None and self.commander.nav == msg.NavState.HOLD
        m = self.meas
        accumulate_truth(self._truth_acc, m.R0, m.x0, tr.R0, tr.x0, hold, sp.x if hold else m.x0,
                         sp.R_d if hold else m.R0)

    def report(self, wall: float) -> dict:
        stats = {s.name: {"rate_hz": 1.0 / s.period_s, "runs": s.runs, "exec_p50_s": s.exec_p50_s,
                          "exec_p99_s": s.exec_p99_s, "exec_max_s": s.exec_max_s,
                          "jitter_p50_s": s.jitter_p50_s, "jitter_p99_s": s.jitter_p99_s,
                          "deadline_misses": s.deadline_misses, "overruns": s.overruns}
                 for s in self.scheduler.stats()}
        # the stages of the 2 kHz call (the vectoring task), from its timestamps: the samples it ran
        # compiled (the estimator's start, poses and the arming run through Python)
        self.stage_ring.drain(self.logger.log_task_timing if self.logger is not None else None)
        stages = {}
        for name, h in self.stage_hist.items():
            p50, p99 = h.quantiles((0.5, 0.99))
            stages[name] = {"runs": h.n, "exec_p50_s": p50, "exec_p99_s": p99,
                            "exec_max_s": h.max if h.n else 0.0}
        acc = self._truth_acc
        n, n_hold = int(acc[TA_N]), int(acc[TA_N_HOLD])
        att_rms = math.degrees(math.sqrt(acc[TA_ATT2] / n)) if n else None
        return {
            "process": "stack",
            "exchanges": self.exchanges,
            "repeated_exchanges": self.repeats,
            "skipped_bundles": self.skipped_bundles,
            "wall_seconds": wall,
            "tasks": stats,
            "stages": stages,
            "task_errors": self.errors,
            "attitude_estimate_error_rms_deg": att_rms,
            "position_estimate_error_rms_m": math.sqrt(acc[TA_POS2] / n) if n else None,
            "position_error_max_m": float(acc[TA_TRACK_MAX]) if n_hold else None,
            "psi0_max_pct": 50.0 * float(acc[TA_PSI0_MAX]) if n_hold else None,
            "hold_seconds": n_hold / self.gains.rates.vectoring_hz,
            "armed": self.commander.armed,
            "nav_state": self.commander.nav.name,
            "plant_lost": self.plant_lost,
            "messages": list(self.commander.text),
            "bus": self.bus.stats.snapshot(),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "realtime": self.scheduler.realtime_config,
            "gc": self.gc_config,
            "gil": self.gil_probe.report() if self.gil_probe is not None else None,
            # the estimator's latched faults (by name) and counters: why a failsafe said "estimator fault"
            "estimator": {"latched_faults": fault_names(self.estimator.health().latched),
                          "counters": dict(self.estimator.counters)},
            # the setpoint shaper's limits (parameter, derived envelope, effective) and its peaks
            "shaping": self.navigator.shaping_report(),
            # the parameters that differ from their defaults (set at start-up or by a ground station)
            "params_changed": {n: v for n, v in self.param_store.items()
                               if v != self.param_store.definition(n).default},
        }
