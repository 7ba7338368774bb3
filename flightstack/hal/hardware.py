"""The "hardware" HAL's actuator side: the flight stack's commands to the six XL430 gimbal servos
and the three VESC spin-motor ESCs over their serial links (``flightstack.hal.dynamixel``,
``flightstack.hal.vesc``), from a dedicated I/O thread.

What ``actuate(cmd)`` does (on the stack's 2 kHz path; it only stores the command and wakes the I/O
thread, a few microseconds): the latest command wins. The I/O thread takes it and

* turns ^i u_i into gimbal-axis and spin torques with the present gimbal geometry of the stack's
  encoder-based estimate (``axis_torques``): n_i = ^0R_i ^i u_i, B_i = [a_outer, a_inner, q_i]
  (``flightstack.model.gimbal_basis``), tau_i = B_i^T n_i (the generalised forces of the outer,
  inner and spin coordinates, as the plant's ``gimbal`` actuators take them); the spin-motor
  torque is tau_i3 = ^i u_i3 (current tau / K_t). The servos' torque map (Goal PWM through the
  XL430's torque-speed line, ``TorqueMap``) must cancel the back-EMF, 0.23 N m per rad/s of axis
  rate: it gets the gimbal-axis rates B_i^-1 ^0R_i ^i w_{i/0} of the same estimate
  (``rate_source``; the servos' own velocity is a read old, and the gimbals nutate at 2x spin);
* follows ``cmd.armed``: on arming Torque Enable on the servos and ``arm()`` on the ESCs (a refusal
  is the ``ARMING`` fault), on disarming ESC stop (brake, release) and torque off;
* writes the ESCs first (three 10-byte COMM_SET_CURRENT frames, ~0.1 ms) and then the servos (one
  SYNC WRITE of Goal PWM, then every ``read_every``-th cycle a FAST SYNC READ of the feedback);
* collects both drivers' latched faults into ``ActuatorFault`` bits and a text (``faults()``) and
  publishes an ``ActuatorStatus`` on ``actuator_status`` when they change (and at 2 Hz).

Two pacing modes:

* ``"command"`` (lockstep bench, the default when the stack runs on the plant's clock): exactly one
  I/O cycle per command received, so the devices can pair each serial write with the exchange it
  answers (``sim.devices.bridge``). ``servo_every`` n writes the servos only on exchanges with
  step % n == 0 (a slower servo loop, emulated in lockstep). When no command comes for
  ``keepalive_s`` the ESCs get COMM_ALIVE (their command watchdog runs on the wall clock); after
  ``hold_max_s`` without a command the HAL stops the motors (``COMMAND_TIMEOUT``).
* ``"periodic"`` (real time, real hardware): the thread cycles at up to ``rate_hz`` with the latest
  command; a command older than ``stale_s`` is treated as disarmed (motors stopped,
  ``COMMAND_TIMEOUT``). With ``servo_loop`` (the default) the servo bus is not cycled by this
  thread: from the first command on, ``flightstack.hal.xl430_loop`` writes Goal PWM at
  ``rate_hz`` and reads every ``read_every``-th period from a compiled loop that holds no GIL, and
  this thread hands it each command's torques and takes its readings and faults (the ESCs stay on
  this thread).

Fault times (from the cause to ``faults()``; the commander polls at 50 Hz, so add <= 20 ms of
stack time to act): a silent servo ``miss_limit`` (2) reads, i.e. 2 ``read_every`` cycles (1-2 ms
at 2 kHz writes, read_every 2; docs/measured.md, "The hardware HAL", has the measured times) plus the
failing reads' receive timeouts (2 x ``latency_ms`` each, wall time); from then on the others are
read every ``fault_read_every`` cycles; a servo hardware error, overheat or torque-off at the next
read (<= ``read_every`` cycles); brown-out 2 reads; an ESC fault code at the next telemetry reply
(``telemetry_period_s``, 5 ms); a lost ESC link after ``link_timeout_s`` (0.1 s) of wall time.

Thread safety: the drivers are touched only by the I/O thread (after ``start``); ``faults`` and
``report`` read snapshots under a lock. ``close`` stops the thread, then stops the motors (ESC
brake then release, servo torque off) and closes the ports.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flightstack.hal.dynamixel import DEFAULT_IDS, DynamixelError, XL430Driver
from flightstack.hal.vesc import SpinMotor, VescError, VescEscDriver
from flightstack.hal.xl430_loop import XL430Loop
from flightstack.model import (
    VehicleParams,
    gimbal_angles,
    gimbal_axis_rates,
    gimbal_axis_torques,
)
from flightstack.msg import messages as msg

log = logging.getLogger("flightstack.hal.hardware")

__all__ = ["HardwareActuators", "HardwareError", "axis_torques", "gimbal_rates", "SERVO_FAULT_BITS",
           "ESC_FAULT_BITS"]

F = msg.ActuatorFault
#: Driver fault kinds -> ActuatorFault bits.
SERVO_FAULT_BITS: dict[str, msg.ActuatorFault] = {
    "no_response": F.SERVO_TIMEOUT, "bus_watchdog": F.SERVO_TIMEOUT,
    "hardware_error": F.SERVO_HARDWARE, "torque_off": F.SERVO_HARDWARE,
    "overheat": F.SERVO_OVERHEAT, "brownout": F.SERVO_VOLTAGE, "overvoltage": F.SERVO_VOLTAGE,
    "bus_error": F.SERIAL_ERROR,
}
ESC_FAULT_BITS: dict[str, msg.ActuatorFault] = {
    "link_lost": F.ESC_LINK, "command_timeout": F.ESC_LINK, "esc_fault": F.ESC_FAULT,
    "undervoltage": F.ESC_FAULT, "bus_error": F.SERIAL_ERROR,
}


class HardwareError(RuntimeError):
    """The hardware HAL could not start (a port, a servo or an ESC missing or wrong)."""


def axis_torques(u: np.ndarray, R0i: np.ndarray, legs: np.ndarray) -> np.ndarray:
    """Gimbal-axis torques (3, 3) [N m], row i = [outer, inner, spin] of TA i, for the command ``u``
    (3, 3) (row i = ^i u_i [N m], TA frame i) at the TA attitudes ``R0i`` (3, 3, 3) (^0 R_i) with the
    legs ``legs`` (3, 3) (row i = ^0 r_i [m]): tau_i = B_i^T ^0R_i ^i u_i (module docstring)."""
    return gimbal_axis_torques(_c(legs), _c(R0i), _c(u))


def gimbal_rates(R0i: np.ndarray, w_rel: np.ndarray, legs: np.ndarray) -> np.ndarray:
    """Rates (3, 3) [rad/s], row i = [outer, inner, spin] of TA i, from ^i w_{i/0} ``w_rel`` (3, 3)
    (TA frame i): B_i^-1 ^0R_i ^i w_{i/0}; near the gimbal lock (|a_outer x q| < 0.05) the
    determinant is held at 0.05 (the rates stay finite; they only feed the torque map)."""
    return gimbal_axis_rates(_c(legs), _c(R0i), _c(w_rel))


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


@dataclass
class _Pending:
    """One command with the geometry snapshot it is to be applied with."""

    cmd: msg.ActuatorCommand
    R0i: np.ndarray | None  # ^0 R_i estimate (3, 3, 3)
    w_rel: np.ndarray | None  # ^i w_{i/0} estimate (3, 3) [rad/s]
    bundle: msg.SensorBundle | None  # for the read-back comparison (truth: metrics only)
    t_actuate: float  # time.monotonic() of actuate() [s]


class _Stats:
    """Sample rings (the latest ``cap`` values of each quantity) for percentiles."""

    def __init__(self, cap: int = 20000) -> None:
        self.cap = cap
        self.data: dict[str, list[float]] = {}
        self._n: dict[str, int] = {}

    def add(self, name: str, value: float) -> None:
        lst = self.data.setdefault(name, [])
        n = self._n.get(name, 0)
        if n < self.cap:
            lst.append(value)
        else:
            lst[n % self.cap] = value
        self._n[name] = n + 1

    def summary(self, name: str, scale: float = 1.0) -> dict | None:
        lst = self.data.get(name)
        if not lst:
            return None
        a = np.asarray(lst) * scale
        return {"n": len(lst), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                "max": float(a.max()), "mean": float(a.mean())}


class HardwareActuators:
    """The hardware HAL's actuator side (module docstring): ``actuate(cmd)``, ``faults()``,
    ``close()``, ``report()``.

    servo_port     the XL430 bus (a U2D2, a native UART, or a simulated bus' pty)
    esc_ports      one port per ESC, or one port with ``esc_can_ids`` (VESC CAN forwarding)
    esc_can_ids    per ESC: None for the ESC on the port itself, else its CAN controller id
    servo_baud     servo bus speed [bit/s] (the servos must already be at it)
    esc_baud       ESC UART speed [bit/s]
    servo_ids      gimbal-axis order: TA1 outer, TA1 inner, TA2 outer, ...
    servo_signs, servo_zero_counts, esc_directions   mounting (``XL430Driver``, ``VescEscDriver``)
    read_every     servo feedback every n-th servo cycle (2: 1 kHz feedback at 2 kHz writes)
    servo_every    write the servos on exchanges with step % n == 0 only (command mode)
    mode           "command" (one cycle per command) or "periodic" (``rate_hz``, latest command)
    rate_hz        periodic mode: the I/O cycle rate cap [Hz]; a new command starts a cycle at once
    latency_ms     servo receive timeout beyond the wire time [ms] (``XL430Driver.latency_ms``) of
                   the cycle (set-up runs with at least 200 ms)
    legs           (3, 3) ^0 r_i [m] (default: the stack's parameters, or Table 1's)
    stack          the FlightStack (its ``est`` gives the geometry; ``attach`` sets it later)
    bus            where ``ActuatorStatus`` is published (default: the stack's bus)
    rate_source    the gimbal-axis rates of the torque map's back-EMF term: "estimate" (the stack's
                   B^-1 ^0R_i ^i w_{i/0}), "servo" (the servos' last Present Velocity, one read
                   old) or "none" (no compensation: the motors' back-EMF damps the gimbals)
    fault_read_every  read_every once a servo stopped answering (each read then waits out its
                   missing status, ``latency_ms``: reading every cycle would slow the writes)
    rt_priority    periodic mode: SCHED_FIFO priority of the I/O thread where permitted (None: leave)
    switch_interval_s  the interpreter's GIL switch interval while the HAL runs (None: leave it):
                   the I/O thread waits for the GIL at most this long after its port wakes it
    servo_loop     periodic mode: the servo cycle in ``XL430Loop`` (module docstring); False: this
                   thread cycles the servos itself
    servo_kw, esc_kw   more keyword arguments for the drivers
    """

    def __init__(self, servo_port: str, esc_ports: Sequence[str], *,
                 esc_can_ids: Sequence[int | None] | None = None, servo_baud: int = 4_500_000,
                 esc_baud: int = 921_600, servo_ids: Sequence[int] = DEFAULT_IDS,
                 servo_signs: Sequence[int] | None = None, servo_zero_counts: Sequence[int] | None = None,
                 esc_directions: Sequence[int] | None = None, read_every: int = 2, servo_every: int = 1,
                 mode: str = "command", rate_hz: float = 2000.0, latency_ms: float = 5.0,
                 keepalive_s: float = 0.01, hold_max_s: float = 2.0, stale_s: float = 0.05,
                 legs: np.ndarray | None = None, stack=None, bus=None,
                 switch_interval_s: float | None = 0.0005, motor: SpinMotor | None = None,
                 rate_source: str = "estimate", fault_read_every: int = 50, rt_priority: int | None = 51,
                 servo_loop: bool = True, servo_kw: dict | None = None, esc_kw: dict | None = None) -> None:
        if rate_source not in ("estimate", "servo", "none"):
            raise ValueError(f"rate_source: expected 'estimate', 'servo' or 'none', got {rate_source!r}")
        self.rate_source = rate_source
        self.fault_read_every = max(1, int(fault_read_every))
        self.rt_priority = rt_priority
        self.servo_loop = bool(servo_loop) and mode == "periodic"
        self._loop: XL430Loop | None = None
        self.rt_config: dict | None = None
        if mode not in ("command", "periodic"):
            raise ValueError(f"mode: expected 'command' or 'periodic', got {mode!r}")
        if len(servo_ids) != 6:
            raise ValueError("servo_ids: expected six servos (two gimbal axes per TA)")
        self.mode = mode
        if not rate_hz > 0.0:
            raise ValueError("rate_hz: the periodic I/O cycle needs a positive rate cap [Hz]")
        self.rate_hz = float(rate_hz)
        self.read_every = max(1, int(read_every))
        self.servo_every = max(1, int(servo_every))
        self.keepalive_s = float(keepalive_s)
        self.hold_max_s = float(hold_max_s)
        self.stale_s = float(stale_s)
        self.switch_interval_s = switch_interval_s
        self._legs = None if legs is None else np.asarray(legs, dtype=float).reshape(3, 3)
        self._legs_given = legs is not None
        self.stack = None
        self.bus = bus
        self.latency_ms = float(latency_ms)
        self.servo = XL430Driver(servo_port, servo_ids, baudrate=servo_baud, signs=servo_signs,
                                 zero_counts=servo_zero_counts, read_every=self.read_every,
                                 latency_ms=max(self.latency_ms, 200.0), **(servo_kw or {}))
        self.esc = VescEscDriver(esc_ports, can_ids=esc_can_ids, baudrate=esc_baud, motor=motor,
                                 directions=esc_directions, **(esc_kw or {}))
        if self.esc.n != 3:
            raise ValueError(f"expected three ESCs, got {self.esc.n}")
        self._cv = threading.Condition()
        self._pending: _Pending | None = None
        self._latest: _Pending | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._armed = False
        self._started = False
        self._lock = threading.Lock()  # guards the fault snapshot and the report data
        self._fault_bits = msg.ActuatorFault(0)
        self._fault_text = ""
        self._fault_log: list[dict] = []
        self._seen: set[tuple[str, int, str]] = set()
        self._own_faults: dict[str, tuple[msg.ActuatorFault, str]] = {}
        self._status_at = -math.inf
        self._status_bits = msg.ActuatorFault(0)
        self._old_switch: float | None = None
        self.error: BaseException | None = None
        self.stats = _Stats()
        self.counts = {"commands": 0, "overwritten": 0, "cycles": 0, "servo_cycles": 0, "servo_reads": 0,
                       "esc_cycles": 0, "keepalives": 0, "pwm_saturated": 0, "pwm_samples": 0,
                       "readbacks": 0, "missed_slots": 0}
        self._err_max = {"servo_angle_rad": 0.0, "servo_rate_rad_s": 0.0, "servo_torque_nm": 0.0,
                         "esc_speed_rad_s": 0.0}
        self._err_sq = dict.fromkeys(self._err_max, 0.0)
        self._err_n = dict.fromkeys(self._err_max, 0)
        self._last_readback: dict | None = None
        self._t_first: float | None = None
        self._t_last: float | None = None
        self.info: dict = {}
        if stack is not None:
            self.attach(stack)

    # --- life ------------------------------------------------------------------------------------
    def attach(self, stack) -> HardwareActuators:
        """Use ``stack`` (a FlightStack) for the geometry estimate, the legs and the status bus."""
        self.stack = stack
        if not self._legs_given:
            self._legs = np.asarray(stack.vehicle_params.r, dtype=float).reshape(3, 3)
        if self.bus is None:
            self.bus = getattr(stack, "bus", None)
        return self

    @property
    def legs(self) -> np.ndarray:
        if self._legs is None:
            self._legs = np.asarray(VehicleParams().r, dtype=float).reshape(3, 3)
        return self._legs

    def start(self) -> HardwareActuators:
        """Open both links, identify and configure the servos (torque off), identify the ESCs and
        start the I/O thread; raises HardwareError naming what failed (the ports are closed)."""
        try:
            self.servo.open()
            info = self.servo.identify()
            self.servo.configure()
            self.servo.port.latency_ms = self.latency_ms  # set-up ran with >= 200 ms (a busy device)
            self.info["servos"] = {sid: {"model": i.model_number, "firmware": i.firmware_version}
                                   for sid, i in info.items()}
        except (DynamixelError, OSError) as exc:
            self.servo.close()
            raise HardwareError(f"servo bus {self.servo.port_name}: {exc}") from exc
        try:
            self.esc.open()
            fw = self.esc.identify()
            self.info["escs"] = [{"fw": f"{v.major}.{v.minor}", "hw": v.hw_name} for v in fw]
        except (VescError, OSError) as exc:
            self.esc.close()
            self.servo.close()
            raise HardwareError(f"ESC link(s) {self.esc.port_paths}: {exc}") from exc
        eye = np.stack([np.eye(3)] * 3)  # compile/load the kernels before the first command
        axis_torques(np.zeros((3, 3)), eye, self.legs)
        gimbal_rates(eye, np.zeros((3, 3)), self.legs)
        if self.switch_interval_s is not None:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval_s)
        self._started = True
        self._stop.clear()
        if self.servo_loop:  # started by the first command, as command mode's first cycle
            self._loop = XL430Loop(self.servo, self.rate_hz)
        self._thread = threading.Thread(target=self._run, name="hal-io", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the I/O thread, stop the motors (ESC brake then release, servo torque off), close."""
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        if self._started:
            for name, fn in (("ESC disarm", self.esc.disarm), ("servo torque off", self.servo.disable)):
                try:
                    fn()
                except Exception as exc:  # noqa: BLE001 - closing must go on
                    log.warning("%s on close: %s", name, exc)
            time.sleep(0.03)  # the ESC driver's watchdog thread repeats the stop sequence meanwhile
        self._armed = False
        self._started = False
        self.esc.close()  # sends a release (current 0) to every ESC
        self.servo.close()  # broadcast Goal PWM 0 and torque off again
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None

    # --- the stack's side --------------------------------------------------------------------------
    def actuate(self, cmd: msg.ActuatorCommand) -> None:
        """Hand ``cmd`` to the I/O thread (latest wins; never blocks on I/O)."""
        st = self.stack  # (a FlightStack: its estimate and the sample the command answers)
        est = st.est if st is not None else None
        p = _Pending(cmd, None if est is None else est.R0i, None if est is None else est.w_rel,
                     st.bundle if st is not None else None, time.monotonic())
        with self._cv:
            if self._pending is not None:
                self.counts["overwritten"] += 1
            self._pending = p
            self.counts["commands"] += 1
            self._cv.notify()

    def faults(self) -> tuple[msg.ActuatorFault, str]:
        """(ActuatorFault bits, text) of the faults latched so far by either driver or the HAL."""
        with self._lock:
            return self._fault_bits, self._fault_text

    # --- the I/O thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            if self.mode == "command":
                self._run_command()
            else:
                if self.rt_priority is not None:
                    # the stack's rate groups run SCHED_FIFO 50 in real time: this thread, which
                    # mostly waits on its ports, goes just above so that a reply is taken at once
                    from flightstack.scheduler.realtime import configure_realtime

                    self.rt_config = configure_realtime(priority=self.rt_priority)
                    log.info("HAL I/O thread: %s", self.rt_config)
                self._run_periodic()
        except BaseException as exc:  # noqa: BLE001 - keep the cause; the motors are stopped in close
            self.error = exc
            log.exception("HAL I/O thread failed")
            self._own_fault("io_thread", F.SERIAL_ERROR, f"I/O thread: {type(exc).__name__}: {exc}")
            try:
                self.esc.disarm()
                self.servo.disable()
            except Exception:  # noqa: BLE001
                pass

    def _take(self, timeout: float) -> _Pending | None:
        with self._cv:
            if self._pending is None and not self._stop.is_set():
                self._cv.wait(timeout)
            p, self._pending = self._pending, None
            return p

    def _run_command(self) -> None:
        idle_since = time.monotonic()
        while not self._stop.is_set():
            p = self._take(self.keepalive_s)
            if self._stop.is_set():
                return
            now = time.monotonic()
            if p is None:
                if self._armed and now - idle_since > self.hold_max_s:
                    self._own_fault("command_timeout", F.COMMAND_TIMEOUT,
                                    f"no command for {now - idle_since:.2f} s: motors stopped")
                    self._set_armed(False, None)
                elif self._armed:
                    self.esc.hold()
                    self.counts["keepalives"] += 1
                self._collect_faults(None)
                continue
            idle_since = now
            self._cycle(p, servo_due=p.cmd.step % self.servo_every == 0)

    def _run_periodic(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            p = self._take(max(0.0, nxt - time.monotonic()))  # a new command starts a cycle at once
            if self._stop.is_set():
                return
            fresh = p is not None
            if fresh:
                self._latest = p
            p = self._latest
            now = time.monotonic()
            if now - nxt >= period:  # slots this thread overran
                self.counts["missed_slots"] += int((now - nxt) // period)
            nxt = max(nxt + period, now)
            if p is None:
                self._collect_faults(None)
                continue
            if p.cmd.armed and now - p.t_actuate > self.stale_s:
                self._own_fault("command_timeout", F.COMMAND_TIMEOUT,
                                f"no command for {now - p.t_actuate:.3f} s: motors stopped")
                p = _Pending(msg.ActuatorCommand(t=p.cmd.t, step=p.cmd.step, u=np.zeros((3, 3)), armed=False),
                             p.R0i, p.w_rel, None, p.t_actuate)
            self._cycle(p, servo_due=True, fresh=fresh)

    def _set_armed(self, armed: bool, p: _Pending | None) -> None:
        if armed and not self._armed:
            self._armed = True
            try:
                with self._servo_bus():
                    self.servo.enable()
            except DynamixelError as exc:
                self._own_fault("servo_enable", F.ARMING, f"torque enable failed: {exc}")
            if not self.esc.arm():
                self._own_fault("esc_arm", F.ARMING, f"ESC arm refused: {self.esc.arm_refusal}")
            log.info("armed: servo torque on, ESCs armed")
        elif not armed and self._armed:
            self._armed = False
            self.esc.disarm()
            with self._servo_bus():
                self.servo.disable()
            log.info("disarmed: ESCs stopped, servo torque off")

    def _servo_bus(self):
        """The servo bus for a set-up call: the compiled loop paused around it, if it runs."""
        return self._loop.paused() if self._loop is not None else contextlib.nullcontext()

    def _cycle(self, p: _Pending, servo_due: bool, fresh: bool = True) -> None:
        """One I/O cycle with command ``p``; ``fresh``: its first (latencies are counted then)."""
        cmd = p.cmd
        t0 = time.monotonic()
        if fresh:
            self.stats.add("pickup_s", t0 - p.t_actuate)
        self._set_armed(bool(cmd.armed), p)
        u = np.asarray(cmd.u, dtype=float)
        if not (cmd.armed and np.all(np.isfinite(u))):
            u = np.zeros((3, 3))
        if p.R0i is not None:
            tau = axis_torques(u, p.R0i, self.legs)
            rates = gimbal_rates(p.R0i, p.w_rel, self.legs) if p.w_rel is not None else None
        else:  # no estimate yet (cannot happen armed): upright geometry
            tau = np.zeros((3, 3))
            tau[:, 2] = u[:, 2]
            rates = None
        t1 = time.monotonic()
        self.esc.cycle(tau[:, 2])
        t2 = time.monotonic()
        self.stats.add("esc_cycle_s", t2 - t1)
        if fresh:
            self.stats.add("esc_write_latency_s", t2 - p.t_actuate)
        servo_cycles = None  # counted with the cycle itself, below (a report sees whole cycles)
        if servo_due:
            reads = self.servo.stats["reads"]
            if self.rate_source == "estimate" and rates is not None:
                omega = rates[:, :2]
            elif self.rate_source == "none":
                omega = np.zeros((3, 2))
            else:
                omega = None  # the servos' own last Present Velocity
            if self._loop is not None:  # the loop writes it at its next slot
                self._loop.command(tau[:, :2], omega)
                if not self._loop.running:
                    self._loop.start()
                self._loop.poll()
                t3 = time.monotonic()
                servo_cycles = self.servo.stats["loop_writes"]
            else:
                self.servo.cycle(tau[:, :2], omega)
                t3 = time.monotonic()
                self.stats.add("servo_cycle_s", t3 - t2)
                if fresh:  # the SYNC WRITE leaves at the cycle's start (~0.05 ms to build and write)
                    self.stats.add("servo_write_latency_s", t2 - p.t_actuate)
                servo_cycles = self.counts["servo_cycles"] + 1
            if self.servo.enabled:
                pw = self.servo.readings.pwm_command
                self.counts["pwm_saturated"] += int(np.count_nonzero(np.abs(pw) >= self.servo.pwm_limit))
                self.counts["pwm_samples"] += pw.size
            if self.servo.stats["reads"] > reads:
                self.counts["servo_reads"] += 1 if self._loop is None else self.servo.stats["reads"] - reads
                self._readback(p)
        with self._lock:  # the cycle's counts change together: ``report`` never sees half a cycle
            self.counts["esc_cycles"] += 1
            if servo_cycles is not None:
                self.counts["servo_cycles"] = servo_cycles
            self.counts["cycles"] += 1
        now = time.monotonic()
        self._t_first = now if self._t_first is None else self._t_first
        self._t_last = now
        self._collect_faults(cmd)

    # --- faults --------------------------------------------------------------------------------------
    def _own_fault(self, key: str, bit: msg.ActuatorFault, text: str) -> None:
        with self._lock:
            if key not in self._own_faults:
                self._own_faults[key] = (bit, text)
                self._fault_log.append({"source": "hal", "kind": key, "detail": text, "bit": bit.name,
                                        "t_sim": None, "wall": time.monotonic()})
        self._collect_faults(None)

    def _collect_faults(self, cmd: msg.ActuatorCommand | None) -> None:
        if self._loop is not None:
            self._loop.poll()  # the loop's latches into the driver's faults
        sf = self.servo.faults()
        ef = self.esc.faults()
        bits = msg.ActuatorFault(0)
        texts: list[str] = []
        new: list[dict] = []
        for f in sf:
            if f.kind == "no_response" and self.servo.read_every < self.fault_read_every:
                # every read now waits out the missing status (latency_ms): read the others less
                # often so that the writes keep their rate (the failsafe is already engaged)
                self.servo.read_every = self.fault_read_every
            bits |= SERVO_FAULT_BITS.get(f.kind, F.SERVO_HARDWARE)
            texts.append(f"servo {f.servo_id} {f.kind}")
            key = ("servo", f.servo_id, f.kind)
            if key not in self._seen:
                self._seen.add(key)
                new.append({"source": "servo", "id": f.servo_id, "kind": f.kind, "detail": f.detail,
                            "t_sim": None if cmd is None else cmd.t, "wall": f.time, "read": f.cycle})
        for f in ef:
            bits |= ESC_FAULT_BITS.get(f.kind, F.ESC_FAULT)
            texts.append(f"ESC {f.esc + 1} {f.kind}")
            key = ("esc", f.esc, f.kind)
            if key not in self._seen:
                self._seen.add(key)
                new.append({"source": "esc", "id": f.esc + 1, "kind": f.kind, "detail": f.detail,
                            "t_sim": None if cmd is None else cmd.t, "wall": f.time})
        with self._lock:
            for bit, text in self._own_faults.values():
                bits |= bit
                texts.append(text)
            for rec in new:
                rec["bit"] = (SERVO_FAULT_BITS if rec["source"] == "servo" else ESC_FAULT_BITS).get(
                    rec["kind"], F(0)).name
                self._fault_log.append(rec)
                log.error("actuator fault: %s %s %s (%s)", rec["source"], rec.get("id"), rec["kind"],
                          rec["detail"])
            self._fault_bits = bits
            self._fault_text = "; ".join(texts)
        now = time.monotonic()
        if bits != self._status_bits or now - self._status_at > 0.5:
            self._status_bits = bits
            self._status_at = now
            self._publish_status(cmd, bits)

    def _publish_status(self, cmd: msg.ActuatorCommand | None, bits: msg.ActuatorFault) -> None:
        if self.bus is None:
            return
        from flightstack.msg.topics import ACTUATOR_STATUS

        try:
            self.bus.publish(ACTUATOR_STATUS, msg.ActuatorStatus(
                t=0.0 if cmd is None else cmd.t, step=0 if cmd is None else cmd.step,
                saturated=np.zeros((3, 3), bool), saturation_counts=np.zeros((3, 3), np.uint32),
                envelope_exceeded=np.zeros((3, 2), bool), envelope_counts=np.zeros((3, 2), np.uint32),
                faults=bits))
        except Exception as exc:  # noqa: BLE001 - telemetry must not stop the actuators
            log.warning("actuator_status not published: %s", exc)

    # --- read-back against the plant (metrics only) ----------------------------------------------------
    def _readback(self, p: _Pending) -> None:
        """Compare the servos' and ESCs' feedback with the plant's truth of the command's bundle."""
        b = p.bundle
        r = self.servo.readings
        e = self.esc.readings
        snap = {"servo_angle_rad": r.angle.tolist(), "servo_rate_rad_s": r.rate.tolist(),
                "servo_load_pct": r.load.tolist(), "servo_voltage_v": r.voltage.tolist(),
                "servo_temperature_c": r.temperature.tolist(), "servo_pwm": r.pwm.tolist(),
                "servo_torque_on": r.torque_on.tolist(), "esc_speed_rad_s": e.speed.tolist(),
                "esc_erpm": e.erpm.tolist(), "esc_current_a": e.current_motor.tolist(), "t_sim": p.cmd.t}
        tr = None if b is None else b.truth
        if tr is not None:
            R0i = np.einsum("ji,njk->nik", tr.R0, tr.R)
            legs = self.legs
            ang = np.array([gimbal_angles(legs[i], np.ascontiguousarray(R0i[i])) for i in range(3)])
            rates = gimbal_rates(R0i, b.w_rel, legs)
            tau = axis_torques(np.asarray(tr.u_applied), R0i, legs)
            m = self.servo.torque_map
            load_tau = r.load.reshape(3, 2) / 100.0 * m.stall_torque * np.where(
                np.isfinite(r.voltage), r.voltage, m.v_nominal).reshape(3, 2) / m.v_nominal
            fresh = r.fresh.reshape(3, 2)
            err = {"servo_angle_rad": np.abs(_wrap(r.angle.reshape(3, 2) - ang[:, :2]))[fresh],
                   "servo_rate_rad_s": np.abs(r.rate.reshape(3, 2) - rates[:, :2])[fresh],
                   "servo_torque_nm": np.abs(load_tau - tau[:, :2])[fresh & r.torque_on.reshape(3, 2)]}
            if np.all(np.isfinite(e.stamp)):
                err["esc_speed_rad_s"] = np.abs(e.speed - rates[:, 2])
            snap.update({"plant_gimbal_angle_rad": ang[:, :2].ravel().tolist(),
                         "plant_gimbal_rate_rad_s": rates[:, :2].ravel().tolist(),
                         "plant_axis_torque_nm": tau[:, :2].ravel().tolist(),
                         "plant_spin_rad_s": rates[:, 2].tolist()})
            with self._lock:
                for k, v in err.items():
                    if v.size:
                        self._err_max[k] = max(self._err_max[k], float(v.max()))
                        self._err_sq[k] += float(np.sum(v * v))
                        self._err_n[k] += int(v.size)
                self.counts["readbacks"] += 1
        with self._lock:
            self._last_readback = snap

    # --- report ------------------------------------------------------------------------------------------
    def report(self) -> dict:
        """Rates, latencies, saturation, read-back errors and faults of the run (JSON-able)."""
        with self._lock:
            span = (self._t_last - self._t_first) if self._t_first is not None else 0.0
            c = dict(self.counts)
            rb = {k: {"max": self._err_max[k],
                      "rms": math.sqrt(self._err_sq[k] / self._err_n[k]) if self._err_n[k] else None,
                      "n": self._err_n[k]} for k in self._err_max}
            out = {
                "mode": self.mode, "read_every": self.read_every, "servo_every": self.servo_every,
                "servo_baud": self.servo.baudrate, "esc_baud": self.esc.baudrate, "info": self.info,
                "counts": c, "wall_span_s": span,
                "servo_write_hz": c["servo_cycles"] / span if span > 0 else None,
                "servo_read_hz": c["servo_reads"] / span if span > 0 else None,
                "io_cycle_hz": c["cycles"] / span if span > 0 else None,
                "pwm_saturation_fraction": (c["pwm_saturated"] / c["pwm_samples"]) if c["pwm_samples"]
                else None,
                "latency_ms": {k: self.stats.summary(k, 1e3) for k in
                               ("pickup_s", "esc_write_latency_s", "servo_write_latency_s", "servo_cycle_s",
                                "esc_cycle_s")},
                "readback_error": rb, "last_readback": self._last_readback,
                "faults": [dict(f) for f in self._fault_log], "fault_bits": int(self._fault_bits),
                "fault_text": self._fault_text,
                "servo_stats": dict(self.servo.stats), "esc_stats": dict(self.esc.stats),
                "error": None if self.error is None else repr(self.error), "rt_config": self.rt_config,
            }
        return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi
