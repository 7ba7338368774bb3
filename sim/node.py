"""The plant process: the simulated world on the bus (PX4 SITL's simulator side).

Lockstep (default): the plant owns the clock. Each vectoring period it publishes one
SensorBundle stamped with simulated time and exchange index k on ``sensors`` and waits for the
ActuatorCommand answering k on ``actuator_command``, applies it at once and integrates the next
period (PX4's lockstep). ``speed`` paces simulated time against the wall clock (None: as fast as
possible). Real time: the plant keeps to the wall clock: it publishes each period's sample at its
instant without waiting for an answer, blocks on the command's arrival with a deadline (the start of
the period's last plant step, then the next sample's instant), and integrates the elapsed plant steps
lazily, each with the latest command that had arrived before it started (``RealtimeDeadlines`` counts,
end to end, the samples whose answer was applied within one period).

A stack that stops answering for ``peer_timeout`` wall seconds is reported as lost and the
plant stops (lockstep) or keeps flying its last command with the motors braked (real time).

``bus`` carries the exchange: zenoh, or (``flightstack.bus.shm.ExchangeBus``) a shared-memory
mailbox for ``sensors`` and ``actuator_command`` that behaves as zenoh's subscription and poller.
"""

from __future__ import annotations

import hashlib
import logging
import math
import resource
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from flightstack.heap import freeze_gc
from flightstack.model import VehicleParams
from flightstack.msg import messages as msg
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS, SIM_INFO, TRUTH, TRUTH_RATE_HZ
from sim.delay import CommandDelay
from sim.dynamics import w_rel_from_state
from sim.plant import Plant, initial_state
from sim.sensors import SensorSuite
from sim.siminfo import sim_info
from sim.wind import wind_from_spec

log = logging.getLogger("sim.node")

__all__ = ["PlantNodeConfig", "PlantNode", "RealtimeDeadlines"]

RESEND_S = 0.25  # wall seconds before an unanswered lockstep exchange is sent again
FIRST_ANSWER_S = 10.0  # wall seconds for the answer to exchange 0 once the stack said it is ready
#: real time: the wait for an answer busy-waits this long before it blocks. None: a spin bought no
#: latency and cost CPU that the stack, its bridge and a ground station need more (docs/measured.md,
#: "The plant in real time")
REALTIME_SPIN_S = 0.0


@dataclass
class PlantNodeConfig:
    """How the plant process runs (see module doc).

    vectoring_hz: exchange rate; dt: plant step [s]; speed: simulated seconds per wall second in
    lockstep (None = unpaced); realtime: wall-clock mode; duration: simulated seconds (None: until
    stopped); peer_timeout: wall seconds without an answer before the stack counts as lost;
    startup_timeout: wall seconds to wait for a stack never heard from; spin0: initial TA spin
    (0: on the ground, motors stopped); spin: busy-wait for each lockstep answer instead of
    blocking (keeps this process' CPU out of idle; see flightstack.bus.Poller); command_delay:
    lockstep only, each answer reaches the actuators this much after its sample (sim.delay; None:
    at the sample, the answer held for the whole period); realtime_spin_s: real time, how long a
    wait for a command busy-waits before it blocks (``spin``: the whole wait); spawn: where the
    vehicle stands at the start, (east, north) [m] in the inertial frame (its CM above that point at
    Eq. (48)'s height).
    """

    seed: int = 0
    ideal: bool = False
    wind: str | None = "default"
    ground: bool = True
    actuators: str = "paper"
    vectoring_hz: float = 2000.0
    dt: float = 1e-4
    speed: float | None = 1.0
    realtime: bool = False
    duration: float | None = None
    publish_truth: bool = True
    peer_timeout: float = 2.0
    startup_timeout: float = 60.0
    spin0: float = 0.0
    spin: bool = False
    command_delay: CommandDelay | None = None
    realtime_spin_s: float = REALTIME_SPIN_S
    spawn: tuple[float, float] = (0.0, 0.0)
    timeline: str | None = None  # lockstep: record each exchange's timestamps into this .npy


class RealtimeDeadlines:
    """The 2 kHz deadlines as the plant sees them, end to end: the command answering sample k (taken at
    plant step k * steps) meets its deadline when it is applied from a plant step no later than one
    period after the sample, step (k + 1) * steps; a later command, or none, is a miss. Also the
    sample-to-applied latency of each answered sample (to the start of the step it acts from)."""

    def __init__(self, steps: int, dt: float) -> None:
        self.steps, self.dt = steps, dt
        self.samples = 0  # sample instants passed (published or not)
        self.skipped = 0  # samples not published: the plant itself was a period or more behind
        self.met = 0
        self.late = 0  # answered, but applied after the deadline
        self.answered_up_to = -1  # the last sample answered (commands come in order; a repeat counts once)
        self.applied_steps: list[int] = []  # per answered sample: applied step - sample step

    def sample(self, published: bool = True) -> None:
        self.samples += 1
        if not published:
            self.skipped += 1

    def answered(self, k: int, j: int) -> None:
        """The first command answering sample k, applied from plant step j."""
        if k <= self.answered_up_to:
            return
        self.answered_up_to = k
        d = j - k * self.steps
        self.applied_steps.append(d)
        if d <= self.steps:
            self.met += 1
        else:
            self.late += 1

    def report(self) -> dict:
        """Counts and the sample-to-applied percentiles [s]."""
        n = max(self.samples, 1)
        miss = self.samples - self.met
        lat = np.array(self.applied_steps, dtype=float) * self.dt
        return {"samples": self.samples, "met": self.met, "misses": miss, "miss_pct": 100.0 * miss / n,
                "late": self.late, "unanswered": max(self.samples - self.met - self.late, 0),
                "not_published": self.skipped,
                "sample_to_applied_p50_s": float(np.percentile(lat, 50)) if lat.size else None,
                "sample_to_applied_p99_s": float(np.percentile(lat, 99)) if lat.size else None,
                "sample_to_applied_max_s": float(lat.max()) if lat.size else None}


def _command_feed(bus):
    """(poll, wait, close) of the actuator commands for the real-time loop: ``poll()`` the oldest
    command or None at once, ``wait(timeout, spin_s)`` the oldest command, blocking up to ``timeout`` s
    for one (None when none came). Over the shared-memory mailbox: its ring, busy-waiting ``spin_s``
    before blocking on its semaphore; over a bus: a Mailbox fed by the bus' delivery thread."""
    if getattr(bus, "shm", None) is not None:
        p = bus.poller(ACTUATOR_COMMAND, depth=256)

        def wait(timeout: float, spin_s: float):
            cmd = p.poll()
            if cmd is None and timeout > 0.0 and p.wait(timeout, spin_s):
                cmd = p.poll()
            return cmd

        return p.poll, wait, p.close
    box = bus.mailbox(ACTUATOR_COMMAND, depth=256)

    def wait_box(timeout: float, spin_s: float):  # noqa: ARG001 - a condition variable does not spin
        return box.wait_for(None, timeout) if timeout > 0.0 else box.poll()

    return box.poll, wait_box, box.close


class PlantNode:
    """The plant on a bus: publishes sensors, applies actuator commands."""

    def __init__(self, bus, cfg: PlantNodeConfig, params: VehicleParams | None = None,
                 wind: object = "config") -> None:
        """``wind``: the wind model to fly in ("config": the one ``cfg.wind`` names; one model shared
        by several plants is one wind field, sim.world)."""
        self.bus = bus
        self.cfg = cfg
        self.params = params or VehicleParams()
        self.steps = round(1.0 / (cfg.vectoring_hz * cfg.dt))
        if abs(self.steps * cfg.dt * cfg.vectoring_hz - 1.0) > 1e-9:
            raise ValueError(f"dt {cfg.dt} s does not divide the vectoring period")
        if isinstance(wind, str) and wind == "config":
            wind = None if cfg.ideal and cfg.wind == "default" else wind_from_spec(cfg.wind)
        self.sensors = SensorSuite(seed=cfg.seed, params=self.params, ideal=cfg.ideal)
        state = initial_state(spin=cfg.spin0)
        state.x0[0:2] = cfg.spawn
        self.plant = Plant(self.params, state, dt=cfg.dt, ground=cfg.ground,
                           wind=wind, actuators=cfg.actuators, sensors=self.sensors)
        self.k = 0
        # seed, truth and wind for the stack's flight log only (its logger alone subscribes), at exchange
        # 0 and about once per simulated second after it
        self.sim_info = sim_info(cfg.seed, cfg.ideal, self.params, wind, actuators=cfg.actuators,
                                 ground=cfg.ground, source="plant process")
        self._info_every = max(1, round(cfg.vectoring_hz))
        # the true state for ground tools (the 3D view) on its own telemetry topic: dropped under
        # congestion, never in the way of the exchange; on its own phase, not sim_info's
        self._truth_every = max(1, round(cfg.vectoring_hz / TRUTH_RATE_HZ))
        self.latency_ns: list[int] = []
        # the plant's side of the exchange's timeline (sim.harness.timeline), when asked for: per
        # exchange its index, the bundle's publication, the answer's arrival, its application [s]
        self.stamps: list[tuple[float, float, float, float]] | None = [] if cfg.timeline else None
        self._t_applied = 0.0
        self.stack_lost = False
        # set once the stack's starting heartbeat said READY (flightstack.bus.startup): from then
        # on the dead-peer timeout holds from the first exchange
        self.peer_ready = False
        self.first_exchange_unix_s: float | None = None  # when exchange 0 went out (wall clock)
        self.gc_config: dict | None = None  # run(): the garbage collector's settings for the loop
        self.stop_event = threading.Event()
        self._u = np.zeros((3, 3))
        self.commands = 0
        self._commands_sha = hashlib.sha256()  # every applied command, in order (see _apply)
        self.resent = 0
        self.unanswered = 0  # exchanges the command delay model left unanswered
        self._draw_delay = None if cfg.command_delay is None else cfg.command_delay.sampler(cfg.seed, cfg.dt)
        self._in_flight: deque[tuple[int, msg.ActuatorCommand]] = deque()  # (plant step of arrival, command)
        self.deadlines = RealtimeDeadlines(self.steps, cfg.dt)  # real time, end to end, as the plant sees it
        self.cpu_seconds: float | None = None  # real time: this process' CPU time in the loop
        self.publish_late_ns: list[int] = []  # real time: each publication after its sample's instant

    # --- messages ----------------------------------------------------------------------------
    def bundle(self) -> msg.SensorBundle:
        """The SensorBundle of the plant's current sensor sample (exchange index self.k)."""
        s = self.plant.sample
        y = self.plant.y
        t = self.plant.t
        if self.k % self._info_every == 0:
            self.sim_info.t = t
            self.bus.publish(SIM_INFO, self.sim_info)
        w_rel = np.empty((3, 3))
        w_rel_from_state(y, w_rel)
        mocap = None
        if s.mocap is not None:
            mocap = msg.PoseMeasurement(t=t, x=s.mocap[0], R=s.mocap[1])
        truth = None
        if self.cfg.publish_truth:
            truth = msg.TruthState(t=t, x0=y[0:3], v0=y[3:6], R0=y[6:15].reshape(3, 3), w0=y[15:18],
                                   R=y[18:45].reshape(3, 3, 3), w=y[45:54].reshape(3, 3),
                                   u_applied=self.plant.u_applied)
            if self.k % self._truth_every == self._truth_every // 2:
                self.bus.publish(TRUTH, truth)
        return msg.SensorBundle(
            t=t, step=self.k,
            imu=msg.ImuSample(t=t, gyro=s.gyro, accel=s.accel),
            encoders=msg.EncoderSample(t=t, R0i=s.encoders, angles=s.encoder_angles),
            w_rel=w_rel, mocap=mocap, R0_est=s.R0_est, truth=truth,
        )

    def _apply(self, cmd: msg.ActuatorCommand) -> None:
        u = np.asarray(cmd.u, dtype=float)
        if cmd.armed and np.all(np.isfinite(u)):
            self._u[:] = u
        else:
            self._u[:] = 0.0  # disarmed (or a broken command): no torque, motors brake by drag
        self.commands += 1
        # the flight's fingerprint: a refactoring of the stack that flies bit for bit the same keeps it
        self._commands_sha.update(self._u.tobytes())

    def period(self, cmd: msg.ActuatorCommand) -> None:
        """Integrate one exchange period answered by ``cmd`` and advance the exchange index.

        Without a command delay: cmd is applied and held for the whole period. With one: cmd reaches
        the actuators the drawn delay after the sample (0.1 ms resolution: the period's steps are split
        at each arrival; a delay beyond the period lands in a later one), or never (unanswered)."""
        if self._draw_delay is None:
            self._apply(cmd)
            if self.stamps is not None:
                self._t_applied = time.perf_counter()
            self.plant.step(self._u, steps=self.steps)
        else:
            self._period_delayed(cmd)
        self.k += 1

    def _period_delayed(self, cmd: msg.ActuatorCommand) -> None:
        plant, q = self.plant, self._in_flight
        n, end = plant.n, plant.n + self.steps
        d = self._draw_delay()
        if d is None:
            self.unanswered += 1
        else:  # in the order sent: never before the command sent earlier
            q.append((max(n + d, q[-1][0]) if q else n + d, cmd))
        while n < end:
            while q and q[0][0] <= n:
                self._apply(q.popleft()[1])
            nxt = min(end, q[0][0]) if q else end
            plant.step(self._u, steps=nxt - n)
            n = nxt

    # --- loops -----------------------------------------------------------------------------------
    def run(self) -> dict:
        """Run until the duration, a stop request or a lost stack; return the report."""
        cfg = self.cfg
        if hasattr(self.bus, "wait_subscribed"):
            if not self.bus.wait_subscribed(SENSORS, timeout=cfg.startup_timeout):
                log.error("no flight stack subscribed to %r within %.0f s", SENSORS, cfg.startup_timeout)
                self.stack_lost = True
                return self.report(0.0)
        self.gc_config = freeze_gc()  # the heap built so far out of the collector's walks
        wall0 = time.perf_counter()
        if cfg.realtime:
            self._run_realtime(wall0)
        else:
            self._run_lockstep(wall0)
        if self.stamps is not None:
            np.save(cfg.timeline, np.array(self.stamps, dtype=float).reshape(-1, 4))
        return self.report(time.perf_counter() - wall0)

    def _done(self) -> bool:
        d = self.cfg.duration
        return self.stop_event.is_set() or (d is not None and self.plant.t >= d - 1e-12)

    def _run_lockstep(self, wall0: float) -> None:
        """Lockstep. ``spin`` off: driven from the command callback: receiving the answer to exchange
        k applies it, integrates the period and publishes exchange k+1 in the bus' delivery thread
        (no thread hand-off on the hot path) while this thread watches for a silent stack.
        ``spin`` on: this thread busy-waits for each answer (Poller.spin_for) and does both."""
        lock = threading.Lock()
        done = threading.Event()
        state = {"bundle": None, "t_pub": 0, "last": time.perf_counter()}
        period = 1.0 / self.cfg.vectoring_hz
        speed = self.cfg.speed

        def publish_next() -> None:
            if self._done():
                done.set()
                return
            state["bundle"] = b = self.bundle()
            state["t_pub"] = time.perf_counter_ns()
            if self.first_exchange_unix_s is None:
                self.first_exchange_unix_s = time.time()
            self.bus.publish(SENSORS, b)

        def exchange(cmd: msg.ActuatorCommand) -> None:
            if done.is_set() or cmd.step != self.k:
                return  # a late or repeated answer
            self.latency_ns.append(time.perf_counter_ns() - state["t_pub"])
            state["last"] = arrived = time.perf_counter()
            self.period(cmd)
            if self.stamps is not None:
                self.stamps.append((float(cmd.step), state["t_pub"] * 1e-9, arrived, self._t_applied))
            if speed is not None:
                ahead = (self.k * period) / speed - (time.perf_counter() - wall0)
                if ahead > 0.002:
                    time.sleep(ahead - 0.001)
            publish_next()

        def watch() -> None:
            silent = time.perf_counter() - state["last"]
            # exchange 0: the stack is ready (the start-up handshake) but its answer may still wait for
            # zenoh's routes to the new subscriptions (in the HIL bench, through the devices process
            # too): a longer first wait; without the handshake, the stack's start-up as well
            if self.k > 0:
                limit = self.cfg.peer_timeout
            else:
                limit = FIRST_ANSWER_S if self.peer_ready else self.cfg.startup_timeout
            if self.stop_event.is_set():
                done.set()
            elif silent > limit:
                log.error("flight stack lost: no command for exchange %d within %.1f s", self.k, limit)
                self.stack_lost = True
                done.set()
            elif silent > RESEND_S and state["bundle"] is not None:
                # a lost exchange (e.g. the first, before the subscriptions met): send it again; the
                # stack answers a repeated step with the same command without running anything
                self.resent += 1
                self.bus.publish(SENSORS, state["bundle"])

        if self.cfg.spin:
            with self.bus.poller(ACTUATOR_COMMAND, depth=64) as poller:
                publish_next()
                while not done.is_set():
                    cmd = poller.spin_for(lambda c: c.step == self.k, RESEND_S)
                    if cmd is not None:
                        exchange(cmd)
                    else:
                        watch()
                    if self.stop_event.is_set():
                        done.set()
            return

        def on_command(cmd: msg.ActuatorCommand) -> None:
            with lock:
                exchange(cmd)

        sub = self.bus.subscribe(ACTUATOR_COMMAND, on_command)
        try:
            with lock:
                publish_next()
            while not done.wait(RESEND_S):
                with lock:
                    watch()
        finally:
            sub.close()

    def _advance_to(self, j: int) -> None:
        """Integrate the plant steps before step j, holding the command applied last."""
        d = j - self.plant.n
        if d > 0:
            self.plant.step(self._u, steps=d)

    def arrived(self, cmd: msg.ActuatorCommand, j: int) -> int:
        """Real time: ``cmd`` was seen when plant step j was the next to start. The steps before j are
        integrated with the command that held before it, and cmd acts from step j on (from the first
        step not yet integrated, if j is one already integrated). Returns the step it acts from."""
        j = max(j, self.plant.n)
        self._advance_to(j)
        self._apply(cmd)
        self.deadlines.answered(cmd.step, j)
        return j

    def _run_realtime(self, wall0: float) -> None:
        """Real time: plant step j starts at wall0 + j dt and sample k is taken at step k * steps and
        published at its instant. The plant blocks on the answer's arrival with a deadline at the start
        of the period's last step, integrates the steps before the one it acts from with the command
        before it, then the rest of the period (nothing can act on it any more), builds the next sample,
        and waits for its instant taking what arrives meanwhile (from the next sample's step on). A
        command seen at wall time t acts from the first step starting at or after t. A sample whose
        instant passed a period ago or more is not published (the plant itself fell behind: a miss)."""
        cfg = self.cfg
        dt, steps = cfg.dt, self.steps
        period = steps * dt
        # only the wait for the answer to the latest sample busy-waits (its wake-up is on the loop's
        # path); the wait for the next sample's instant blocks at once
        spin = 1.0 if cfg.spin else cfg.realtime_spin_s
        poll, wait, close = _command_feed(self.bus)
        dl = self.deadlines
        pc = time.perf_counter
        sent: dict[int, float] = {}  # exchange -> wall time of its publication
        last = {"cmd": pc()}
        cpu0 = time.process_time()

        def take(cmd, limit: int) -> None:
            while cmd is not None:
                now = pc()
                t_sent = sent.pop(cmd.step, None)
                if t_sent is not None:
                    self.latency_ns.append(int((now - t_sent) * 1e9))
                self.arrived(cmd, min(math.ceil((now - wall0) / dt - 1e-9), limit))
                last["cmd"] = now
                cmd = poll()

        self.first_exchange_unix_s = time.time()
        try:
            self.deadlines.sample()
            sent[0] = pc()
            self.bus.publish(SENSORS, self.bundle())
            while True:
                n_next = (self.k + 1) * steps
                t_last, t_pub = wall0 + (n_next - 1) * dt, wall0 + n_next * dt
                while dl.answered_up_to < self.k and (now := pc()) < t_last:
                    take(wait(t_last - now, spin), n_next)
                take(poll(), n_next)
                # the rest of the period at once: no command can act on it any more, since either the
                # answer to the latest sample came (commands come in order, and the next one answers a
                # sample not yet sent) or the period's last step has begun
                self._advance_to(n_next)
                self.k += 1
                done = self._done()
                if pc() - last["cmd"] > cfg.peer_timeout and not self.stack_lost:
                    log.error("flight stack lost: no command for %.1f s; motors braked", cfg.peer_timeout)
                    self.stack_lost = True
                    self._u[:] = 0.0
                b = None if done else self.bundle()
                while (now := pc()) < t_pub:  # what arrives now acts from the next sample's step
                    take(wait(t_pub - now, 0.0), n_next)
                if done:
                    break
                fresh = pc() - t_pub < period
                self.deadlines.sample(published=fresh)
                if fresh:
                    sent[self.k] = now = pc()
                    self.publish_late_ns.append(int((now - t_pub) * 1e9))
                    self.bus.publish(SENSORS, b)
                if len(sent) > 64:
                    for old in sorted(sent)[:-64]:
                        del sent[old]
        finally:
            close()
            self.cpu_seconds = time.process_time() - cpu0

    def report(self, wall: float) -> dict:
        lat = np.array(self.latency_ns, dtype=float) * 1e-9
        return {
            "process": "plant",
            "sim_seconds": self.plant.t,
            "wall_seconds": wall,
            "real_time_factor": self.plant.t / wall if wall > 0 else 0.0,
            "exchanges": self.k,
            "commands": self.commands,
            "resent": self.resent,
            "exchange_latency_p50_s": float(np.percentile(lat, 50)) if lat.size else None,
            "exchange_latency_p99_s": float(np.percentile(lat, 99)) if lat.size else None,
            "exchange_latency_max_s": float(lat.max()) if lat.size else None,
            "stack_lost": self.stack_lost,
            "first_exchange_unix_s": self.first_exchange_unix_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "final_position_m": self.plant.y[0:3].tolist(),
            "commands_sha256": self._commands_sha.hexdigest(),
            "final_state_sha256": hashlib.sha256(np.ascontiguousarray(self.plant.y).tobytes()).hexdigest(),
            "saturated": self.plant.saturated,
            "envelope_exceeded": self.plant.envelope_exceeded,
            "gc": self.gc_config,
            # real time: the 2 kHz deadlines end to end, and this process' share of a core in the loop
            "deadlines": self.deadlines.report() if self.cfg.realtime else None,
            "publish_late_p50_s": _pct(self.publish_late_ns, 50),
            "publish_late_p99_s": _pct(self.publish_late_ns, 99),
            "cpu_share_pct": (100.0 * self.cpu_seconds / wall if self.cpu_seconds is not None and wall > 0
                              else None),
        }


def _pct(ns: list[int], q: float) -> float | None:
    return float(np.percentile(np.array(ns, dtype=float), q)) * 1e-9 if ns else None


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT / SIGTERM set ``stop`` (a clean stop at the next exchange)."""

    def handler(signum, frame) -> None:  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
