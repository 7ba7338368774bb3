"""The flight stack as a process: estimator -> pose controller + allocation -> vectoring x3 ->
actuator command, with the commander and the navigator, on the bus, in rate groups.

This module is the composition root. It builds the modules, each a rate-group task with declared
inputs and outputs (checked at start-up, ``scheduler.check_dataflow``; docs/architecture.md lists
them), runs the loop and writes the report:

- estimation (flightstack.runtime.estimation): the estimator and the chain's measurement;
- control (flightstack.runtime.controller): the control chain, its gains and the output to the HAL;
- the 2 kHz task (flightstack.runtime.sample): both modules' kernels in one compiled call;
- supervision (flightstack.runtime.supervision): commander, navigator, mission store, and the
  in-process VehicleApi the bridge's requests reach;
- telemetry (flightstack.runtime.telemetry): the estimate and status publishers and the logger feed.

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

from flightstack.commander import CommanderParams
from flightstack.control.gains import Gains, load_gains
from flightstack.model import PAPER_ERRORS, VehicleParams
from flightstack.msg import messages as msg
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS
from flightstack.paramtable import build_param_store
from flightstack.runtime.controller import ControlModule
from flightstack.runtime.estimation import EstimationModule
from flightstack.runtime.fastpath import (
    TA_ATT2,
    TA_N,
    TA_N_HOLD,
    TA_POS2,
    TA_PSI0_MAX,
    TA_TRACK_MAX,
    TRUTH_ACC_SIZE,
    accumulate_truth,
)
from flightstack.runtime.sample import SampleTask
from flightstack.runtime.supervision import Supervision
from flightstack.runtime.telemetry import RATE_HZ as TELEMETRY_HZ
from flightstack.runtime.telemetry import TelemetryModule
from flightstack.scheduler import (
    LockstepClock,
    MonotonicClock,
    Scheduler,
    Task,
    check_dataflow,
    freeze_gc,
    spread_phases,
)
from flightstack.scheduler.gil import GilProbe

log = logging.getLogger("flightstack.runtime")

__all__ = ["StackConfig", "FlightStack", "BusActuators", "dataflow_table"]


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
    timeline: str | None = None  # record the exchange's timestamps into this .npy (runtime.timeline)


class BusActuators:
    """The "sim" HAL's actuator side: the command goes to the plant process on the bus."""

    def __init__(self, bus) -> None:
        self.bus = bus

    def actuate(self, cmd: msg.ActuatorCommand) -> None:
        self.bus.publish(ACTUATOR_COMMAND, cmd)

    def close(self) -> None:
        pass


class FlightStack:
    """The flight-stack process' composition root: it builds the modules, wires their declared data
    flow into rate groups (see module doc), runs the loop and writes the report."""

    #: what reaches the rate groups from outside them: the plant's or the HAL's sample, the HAL's
    #: actuator faults, the stack's sensor timeout, the bridge's queued requests
    EXTERNAL = ("sensors", "hal_faults", "plant_lost", "user_commands")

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
        self.clock = MonotonicClock() if cfg.realtime else LockstepClock()
        # --- the modules
        self.control = ControlModule(self.vehicle_params, gains or load_gains(), self.hal,
                                     paper_laws=cfg.paper_laws)
        self.estimation = EstimationModule(self.vehicle_params, cfg.w_rel_source)
        # the parameters ground stations see and set (gains, rates, failsafe timeouts, mission limits)
        self.param_store = build_param_store(self.control.gains, CommanderParams())
        self.supervision = Supervision(self.param_store, self.vehicle_params, self.estimation, self.control,
                                       self.clock.now, hover=cfg.hover, arm_delay=cfg.arm_delay)
        self.sample = SampleTask(self.estimation, self.control, self.supervision)
        self.param_store.on_change(self._on_param_change)
        # start-up values (PX4's 'param set' before the modules start): applied before the logger opens,
        # so the log records them as the flight's start values
        for name, value in cfg.params:
            ok, why = self.param_store.set(name, value)
            if not ok:
                raise ValueError(f"--param {name}={value:g}: {why}")
        logger, log_feed = self._open_logger() if cfg.log_dir else (None, None)
        self.telemetry = TelemetryModule(bus, self.sample, self.supervision, logger, log_feed,
                                         status=self.scheduler_status)
        self.scheduler = Scheduler(self.clock, self._tasks(), on_error=self._task_error)
        if cfg.timeline:
            from flightstack.runtime.timeline import StackStamps

            self.sample.stamps = StackStamps(cfg.timeline)
        self.dataflow = check_dataflow(self.scheduler_tasks, self.EXTERNAL)
        self.exchanges = 0
        self.repeats = 0
        self.stop_event = threading.Event()
        self.errors: dict[str, int] = {}
        self.gc_config: dict | None = None  # run(): the garbage collector's settings for the loop
        self.gil_probe = None  # run(), in real time: how long other threads hold the GIL (scheduler.gil)
        self.skipped_bundles = 0  # real time, busy-waiting: samples older than a newer queued one
        # truth-only error sums for the report (flightstack.runtime.fastpath.accumulate_truth)
        self._truth_acc = np.zeros(TRUTH_ACC_SIZE)
        self.vehicle_service = None
        if cfg.bridge:
            from flightstack.runtime.vehicle_service import VehicleService

            self.vehicle_service = VehicleService(
                bus, self.supervision, log_dir=cfg.log_dir,
                current_log=lambda: getattr(self.telemetry.logger, "path", None))
            self.supervision.vehicle_service = self.vehicle_service

    def _tasks(self) -> list[Task]:
        """The rate groups: each module's task with its declared inputs and outputs."""
        f = self.control.gains.rates.vectoring_hz
        div = self.control.chain.pose_every
        # the slow groups on distinct samples where their rates allow (none shares a period with the
        # pose group or another slow group), the costly ones placed first
        d_cmd, d_tel, d_st, d_log = round(f / 50), round(f / 10), round(f), round(f / 250)
        _, ph_st, ph_tel, ph_cmd, ph_log = spread_phases([div, d_st, d_tel, d_cmd, d_log])
        d_pub = round(f / TELEMETRY_HZ)
        S, C, V, T = self.sample, ControlModule, Supervision, TelemetryModule
        self.scheduler_tasks = [
            # the estimator, the vectoring group and the output in one compiled call
            # (flightstack.runtime.sample); the command leaves the moment the vectoring group has
            # run, and the slower groups run after it, while the plant integrates (PX4: the
            # allocator's outputs go out at once)
            Task("vectoring", S.run, f, trigger=SENSORS, priority=30, inputs=S.INPUTS, outputs=S.OUTPUTS),
            # the pose group (Eq. (37), allocation) from this sample sets the shaper's target for the
            # vectoring periods that follow (as PX4's rate loop takes the latest attitude setpoint)
            Task("pose", self._task_pose, f / div, trigger=SENSORS, divider=div, priority=15,
                 inputs=C.POSE_INPUTS, outputs=C.POSE_OUTPUTS),
            Task("commander", self.supervision.update, 50.0, trigger=SENSORS, divider=d_cmd, phase=ph_cmd,
                 priority=10, inputs=V.INPUTS, outputs=V.OUTPUTS),
            # (at the commander's rate, on a sample of its own where the dividers allow; publishing
            # changes nothing the flight depends on)
            Task("telemetry", self.telemetry.publish, TELEMETRY_HZ, trigger=SENSORS, divider=d_pub,
                 phase=ph_tel % d_pub, priority=5, inputs=T.INPUTS, outputs=T.OUTPUTS["telemetry"]),
            Task("status", self.telemetry.publish_status, 1.0, trigger=SENSORS, divider=d_st, phase=ph_st,
                 priority=0, outputs=T.OUTPUTS["status"]),
            Task("logger", self.telemetry.log, 250.0, trigger=SENSORS, divider=d_log, phase=ph_log,
                 priority=1, inputs=T.INPUTS, outputs=T.OUTPUTS["logger"]),
        ]
        return self.scheduler_tasks

    def _open_logger(self):
        """The flight log (flightstack.logger) with every parameter of the store and its default,
        the actuator limits, and the feed of parameter changes, missions and the plant's SimInfo."""
        from flightstack.logger import actuator_limit_params, open_flight_logger
        from flightstack.logger.feed import StackLogFeed, store_params

        lim = self.control.chain.limits
        values, defaults = store_params(self.param_store)
        limits = actuator_limit_params(lim.u_gimbal_max, lim.u_spin_min, lim.u_spin_max)
        logger = open_flight_logger(
            self.cfg.log_dir, params={**values, **limits}, param_defaults={**defaults, **limits},
            info={"sys_name": "holonomic-tricopter", "ver_sw": "0.1.0",
                  "clock": "realtime" if self.cfg.realtime else "lockstep"})
        feed = StackLogFeed(logger, params=self.param_store, mission_store=self.mission_store,
                            navigator=self.navigator, bus=self.bus, hat=self.vehicle_params,
                            now=self.clock.now)
        return logger, feed

    # --- the modules' parts, by their PX4 names ------------------------------------------------------
    @property
    def chain(self):
        return self.control.chain

    @property
    def estimator(self):
        return self.estimation.estimator

    @property
    def meas(self):
        return self.estimation.meas

    @property
    def est(self):
        """The estimate of the latest sample (None before the first)."""
        return self.estimation.est

    @property
    def bundle(self) -> msg.SensorBundle | None:
        """The sensor sample being served (the HAL's read-back compares against its truth)."""
        return self.sample.bundle

    @property
    def commander(self):
        return self.supervision.commander

    @property
    def navigator(self):
        return self.supervision.navigator

    @property
    def mission_store(self):
        return self.supervision.mission_store

    @property
    def gains(self) -> Gains:
        return self.control.gains

    @property
    def logger(self):
        return self.telemetry.logger

    @property
    def plant_lost(self) -> bool:
        return self.supervision.plant_lost

    @plant_lost.setter
    def plant_lost(self, lost: bool) -> None:
        self.supervision.plant_lost = bool(lost)

    # --- one exchange ---------------------------------------------------------------------------
    def on_bundle(self, b: msg.SensorBundle) -> msg.ActuatorCommand:
        """Run the rate groups due at this sensor sample; the command answering it, which the
        output has already handed to the HAL (``hal.actuate``). A repeated exchange (the plant
        re-sends one it got no answer to) gets the same command again, and nothing else runs."""
        last = self.control.last_cmd
        if last is not None and b.step == last.step:
            self.repeats += 1
            self.hal.actuate(last)
            return last
        self.sample.bundle = b
        t = b.t if not self.cfg.realtime else self.clock.now()
        if self.supervision.started_at is None:
            self.supervision.started_at = t
        self.scheduler.step(t, events=(SENSORS,))
        self.exchanges += 1
        self._accumulate(b)
        return self.control.last_cmd

    def _task_pose(self, t: float) -> None:
        s = self.supervision
        if s.flying:
            self.control.pose(self.estimation.meas, s.setpoint(t), s.on_ground)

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
            self.control.stop_torque()  # failsafe: no torque from a failed law (the motors brake)

    def _on_param_change(self, name: str, old: float, value: float) -> None:
        """A parameter a ground station set takes effect at once (gains) or at the next start (rates):
        each module's ``parameters_updated``."""
        ok, why = self.control.parameters_updated(self.param_store)
        if not ok:
            log.error("parameters: %s", why)
        self.supervision.parameters_updated(ok)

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

        stamps = self.sample.stamps

        def on_sensors(b: msg.SensorBundle) -> None:
            if stamps is not None:
                stamps.handler = time.perf_counter()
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
                self.supervision.report_plant_lost()  # the commander's failsafe disarms
                self.control.stop_torque()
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
        if self.sample.stamps is not None:
            self.sample.stamps.save()
        rep = self.report(wall)
        logger = self.logger
        self.telemetry.close()
        if logger is not None:
            rep["log_file"] = str(getattr(logger, "path", "")) or None
        return rep

    # --- report -------------------------------------------------------------------------------------
    def _accumulate(self, b: msg.SensorBundle) -> None:
        tr = b.truth
        if tr is None or not self.estimation.have_estimate:
            return
        sp = self.navigator.last
        hold = (self.supervision.hold_from is not None and sp is not None
                and self.commander.nav == msg.NavState.HOLD)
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
        self.sample.drain(self.logger.log_task_timing_many if self.logger is not None else None)
        stages = self.sample.stages_report()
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
            "estimator": self.estimation.report(),
            # the setpoint shaper's limits (parameter, derived envelope, effective) and its peaks
            "shaping": self.navigator.shaping_report(),
            # the parameters that differ from their defaults (set at start-up or by a ground station)
            "params_changed": {n: v for n, v in self.param_store.items()
                               if v != self.param_store.definition(n).default},
        }


def dataflow_table() -> str:
    """docs/architecture.md's table of the rate groups, their rates and their declared inputs and
    outputs, from a stack built on an in-process bus."""
    from flightstack.bus import InProcessBus

    stack = FlightStack(InProcessBus(), StackConfig(log_dir=None))
    rows = ["| task | rate [Hz] | reads | writes |", "| --- | --- | --- | --- |"]
    for task in stack.scheduler_tasks:
        rows.append(f"| {task.name} | {task.rate_hz:g} | {', '.join(task.inputs) or '-'} | "
                    f"{', '.join(task.outputs)} |")
    rows.append("")
    rows.append("From outside the rate groups: " + ", ".join(FlightStack.EXTERNAL) + ".")
    return "\n".join(rows)

