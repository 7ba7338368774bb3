"""The hardware-in-the-loop bench's world side: the simulated servos and ESCs between the flight
stack's serial drivers and the plant.

The plant publishes a SensorBundle k on ``sensors`` and waits for the ActuatorCommand answering k
on ``actuator_command``. With the stack on its hardware HAL (``tricopter stack --hal hardware``) the
stack does not answer on the bus: it writes Goal PWM to the XL430 bus and currents to the VESCs.
This bridge, subscribed to the same bundles, closes the loop:

1. **Motion in.** The devices run with ``external = True``: for bundle k each servo is driven to
   its gimbal angle and rate and each ESC's rotor to its spin rate, from the plant's true state
   (``bundle.truth``: ^0R_i = ^IR_0^T ^IR_i, gimbal angles by ``flightstack.model.gimbal_angles``;
   rates [outer, inner, spin] = B_i^-1 ^0R_i ^i w_{i/0} with the bundle's ``w_rel``). The stack's
   SYNC READ and COMM_GET_VALUES therefore read back the plant's motion.
2. **Pairing (lockstep).** The answer to k waits until the devices have received the stack's
   serial writes that followed bundle k: a SYNC WRITE on the servo bus (on exchanges with
   k % ``servo_every`` == 0) and a motor command at every answering ESC, counted since the answer
   to k-1. The stack writes only after it has seen bundle k, and the plant sends k+1 only after
   this answer, so the first writes counted after answering k-1 are those for k, whichever of the
   bundle and the writes reaches this process first. The wait is bounded (``lockstep_timeout_s``;
   on expiry the answer uses the latest commands and counts as ``late``). Before the stack's
   first write nothing is answered (the plant re-sends its bundle every 0.25 s), so the plant
   does not run ahead while the stack starts.
3. **Torque out.** The devices are advanced by one exchange period (their bus clock is the
   plant's time: bus watchdog, protections, temperatures, the ESC's current loop). A PWM-mode
   XL430 is a voltage source: its torque tau_stall (d - omega / omega_0) falls by 0.23 N m per
   rad/s of axis rate, a back-EMF damping so stiff against the TA's ~5e-5 kg m^2 that holding the
   torque of the period's first instant over 0.5 ms is numerically unstable (c h / J ~ 2.3). So
   each servo hands over its drive tau_stall(V) d (d its applied duty: 0 after a watchdog stop;
   with torque off, +c rate, which cancels the damping to first order) and the plant's ``servo``
   actuators (``tricopter sim --actuators servo``) apply tau_stall d - c rate at every stage.
   The ESC's motor torque (FOC current control, 0.5 ms current lag: a current source) is
   averaged over the period (trapezoid). Axis values tau_i = [outer, inner, spin] are turned
   into the TA-frame torque the plant decomposes again, ^i u_i = ^0R_i^T B_i^-T tau_i: the plant
   recovers tau_i exactly from its own state at t_k and holds them in the gimbal frame.

Timing: in simulated time the command the stack computed for bundle k is applied over [t_k,
t_k+1], as in the SITL: the serial links add no simulated delay (the ESC's current lag is the
motor's physics). In wall time one exchange costs the stack's cycle, the serial writes and this
bridge's work; the plant runs slower than real time (the report says how much).

``realtime`` (``--realtime`` on all three processes): the devices run on their own wall clock;
each bundle drives the motion and is answered at once with the drives the devices apply now.

Fault injection at simulated times (``--inject``): ``silent:ID`` (a servo stops answering),
``overheat:ID[:C]``, ``brownout:ID[:V]``, ``hwerror:ID[:BITS]``, ``esc-silent:N``, ``esc-fault:N[:CODE]``,
``esc-undervoltage:N[:V]`` (N = 1, 2, 3), each ``@T`` [s].
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from flightstack import xl430_table as xt
from flightstack.model import XL430, VehicleParams, gimbal_angles, gimbal_axis_rates, gimbal_ta_torques
from flightstack.msg import messages as msg
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS
from sim.devices import DevicesHandle
from sim.devices.xl430_bus import _envelope

log = logging.getLogger("sim.devices.bridge")

_DAMPING = XL430().stall_torque / XL430().no_load_speed  # the plant's back-EMF slope [N m s/rad]

__all__ = ["BridgeConfig", "DevicesBridge", "Injection", "parse_injection"]

INJECTION_KINDS = ("silent", "overheat", "brownout", "hwerror", "esc-silent", "esc-fault",
                   "esc-undervoltage")


@dataclass
class Injection:
    """A fault to inject at simulated time ``t`` [s]: ``kind`` (INJECTION_KINDS), ``target`` (servo
    ID, or ESC number 1..3), ``value`` (temperature [degC], voltage [V], bits or fault code)."""

    kind: str
    target: int
    t: float
    value: float | None = None
    done_t: float | None = None
    done_wall: float | None = None


def parse_injection(text: str) -> Injection:
    """``KIND:TARGET[:VALUE]@T``, e.g. ``silent:12@4.0`` or ``overheat:21:71@3``."""
    try:
        head, at = text.split("@")
        parts = head.split(":")
        kind, target = parts[0], int(parts[1])
        value = float(parts[2]) if len(parts) > 2 else None
        inj = Injection(kind, target, float(at), value)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"--inject {text!r}: expected KIND:TARGET[:VALUE]@T") from exc
    if kind not in INJECTION_KINDS:
        raise ValueError(f"--inject {text!r}: kind must be one of {INJECTION_KINDS}")
    return inj


@dataclass
class BridgeConfig:
    """vectoring_hz: the exchange rate [Hz]; realtime: see module doc; lockstep_timeout_s: the
    bounded wait for the stack's writes [wall s] (above the HAL's longest cycle: a read with a
    silent servo waits out two receive timeouts); start_timeout_s: how long one bundle waits for the
    very first write before it is left to the plant's re-send [wall s]; servo_every: servo writes
    expected on exchanges with k % servo_every == 0 (the HAL's ``servo_every``); duration:
    simulated seconds after which the bridge finishes (None: until stopped); linger_s: wall
    seconds it keeps serving after the last bundle (the stack's motor stop arrives then);
    idle_exit_s: finish when no bundle came for this long after the first (None: never);
    delay_exchanges: answer with the devices' drives of that many exchanges ago (a lockstep
    stand-in for the real-time pipeline's command-to-torque latency, 0.5 ms per exchange)."""

    vectoring_hz: float = 2000.0
    realtime: bool = False
    lockstep_timeout_s: float = 0.5
    start_timeout_s: float = 0.2
    servo_every: int = 1
    duration: float | None = None
    linger_s: float = 3.0
    idle_exit_s: float | None = 10.0
    delay_exchanges: int = 0
    injections: list[Injection] = field(default_factory=list)


class DevicesBridge:
    """Serve the bundles of ``bus`` with the devices of ``handle`` (module doc)."""

    def __init__(self, bus, handle: DevicesHandle, cfg: BridgeConfig,
                 params: VehicleParams | None = None) -> None:
        if handle.bus is None or len(handle.bus.servos) != 6 or len(handle.escs) != 3:
            raise ValueError("the bridge needs six servos and three ESCs")
        self.bus = bus
        self.h = handle
        self.cfg = cfg
        self.legs = np.ascontiguousarray((params or VehicleParams()).r, dtype=float).reshape(3, 3)
        self.period = 1.0 / cfg.vectoring_hz
        self.servos = handle.bus.servos  # gimbal-axis order: TA1 outer, TA1 inner, ...
        self.escs = handle.escs
        for s in self.servos:
            s.external = True
        for e in self.escs:
            e.external = True
        self._cv = threading.Condition()
        handle.bus.on_sync_write = self._notify
        for link in handle.esc_links:
            link.on_command = self._notify
        self._seen_servo = 0
        self._delayed: list[np.ndarray] = []
        self._seen_esc = [0, 0, 0]
        self._answered: msg.ActuatorCommand | None = None
        self._started = False
        self._lock = threading.Lock()
        self.stop_event = threading.Event()
        self.done = threading.Event()
        self.last_bundle_wall: float | None = None
        self.last_t = 0.0
        self.counts = {"bundles": 0, "answers": 0, "republished": 0, "late": 0, "unanswered": 0,
                       "no_truth": 0}
        self._wait_s: list[float] = []
        self._work_s: list[float] = []
        self._sub = None
        # load (or compile) the kernels now: a first-bundle compile would stall the device threads
        # (and the stack would see its ESC links and servos fall silent)
        eye = np.ascontiguousarray(np.stack([np.eye(3)] * 3))
        gimbal_axis_rates(self.legs, eye, np.zeros((3, 3)))
        gimbal_ta_torques(self.legs, eye, np.zeros((3, 3)))
        gimbal_angles(self.legs[0], np.eye(3))

    def _notify(self) -> None:
        with self._cv:
            self._cv.notify_all()

    # --- the plant's motion -------------------------------------------------------------------
    def _motion(self, b: msg.SensorBundle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R0i (3, 3, 3), gimbal angles (3, 3), rates (3, 3) [outer, inner, spin]) of bundle b."""
        tr = b.truth
        R0i = np.ascontiguousarray(np.einsum("ji,njk->nik", tr.R0, tr.R))
        ang = np.empty((3, 3))
        for i in range(3):
            ang[i] = gimbal_angles(self.legs[i], np.ascontiguousarray(R0i[i]))
        rates = gimbal_axis_rates(self.legs, R0i, np.ascontiguousarray(b.w_rel, dtype=float))
        return R0i, ang, rates

    def _impose(self, ang: np.ndarray, rates: np.ndarray) -> None:
        with self.h.bus.lock:
            for k, s in enumerate(self.servos):
                s.drive(float(ang[k // 2, k % 2]), float(rates[k // 2, k % 2]))
        for i, e in enumerate(self.escs):
            link = self._link_of(i)
            with link.lock:
                e.drive(float(rates[i, 2]))

    def _link_of(self, i: int):
        e = self.escs[i]
        for link in self.h.esc_links:
            if e in link.escs:
                return link
        raise KeyError(i)

    def _drive(self, k: int, rate: float) -> float:
        """Servo k's drive tau_stall(V) d [N m] for the plant's ``servo`` actuators (module doc)."""
        s = self.servos[k]
        if not s.get("torque_enable"):
            return _DAMPING * rate  # phases open: cancel the plant's back-EMF damping (to first order)
        return _envelope(s.supply_voltage)[0] * s.applied_pwm / xt.PWM_FULL_SCALE

    def _torques(self, R0i: np.ndarray, rates: np.ndarray, spin0: list[float] | None = None) -> np.ndarray:
        """^i u_i (3, 3) from the devices' present drives (module doc, step 3); ``spin0``: the motor
        torques at the period's start (the spin torque is then their average with the present).
        With ``delay_exchanges`` the drives of that many exchanges ago are applied."""
        spin = [e.torque if spin0 is None else 0.5 * (e.torque + spin0[i]) for i, e in enumerate(self.escs)]
        tau = np.array([[self._drive(2 * i, rates[i, 0]), self._drive(2 * i + 1, rates[i, 1]), spin[i]]
                        for i in range(3)])
        if self.cfg.delay_exchanges > 0:
            self._delayed.append(tau)
            tau = self._delayed.pop(0) if len(self._delayed) > self.cfg.delay_exchanges else np.zeros((3, 3))
        return gimbal_ta_torques(self.legs, R0i, tau)  # ^0R_i^T B_i^-T tau_i

    def _counts(self) -> tuple[int, list[int]]:
        return self.h.bus.stats["sync_writes"], [e.commands for e in self.escs]

    def _written(self, servo_due: bool) -> bool:
        sw, ec = self._counts()
        if servo_due and sw <= self._seen_servo:
            return False
        return all(c > s or e.silent or self._link_of(i).escs[0].silent
                   for i, (e, c, s) in enumerate(zip(self.escs, ec, self._seen_esc, strict=True)))

    # --- injections -----------------------------------------------------------------------------
    def _inject(self, t: float) -> None:
        for inj in self.cfg.injections:
            if inj.done_t is not None or t < inj.t - 1e-12:
                continue
            inj.done_t, inj.done_wall = t, time.monotonic()
            log.warning("injecting %s on %s at t = %.4f s", inj.kind, inj.target, t)
            if inj.kind.startswith("esc-"):
                e = self.escs[inj.target - 1]
                link = self._link_of(inj.target - 1)
                with link.lock:
                    if inj.kind == "esc-silent":
                        e.silent = True
                    elif inj.kind == "esc-fault":
                        e.inject_fault(int(inj.value or 4))
                    else:
                        e.set_v_in(inj.value if inj.value is not None else 7.0)
                continue
            s = self.h.bus.servo(inj.target)
            with self.h.bus.lock:
                if inj.kind == "silent":
                    s.silent = True
                elif inj.kind == "overheat":
                    s.set_temperature(inj.value if inj.value is not None else 71.0)
                elif inj.kind == "brownout":
                    s.set_supply_voltage(inj.value if inj.value is not None else 8.0)
                else:
                    s.inject_hardware_error(int(inj.value or xt.HWERR_OVERLOAD))

    # --- one exchange ------------------------------------------------------------------------------
    def on_bundle(self, b: msg.SensorBundle) -> None:
        """Answer bundle b (module doc); called in the bus' delivery thread."""
        with self._lock:
            now = time.monotonic()
            self.last_bundle_wall = now
            self.last_t = b.t
            self.counts["bundles"] += 1
            prev = self._answered
            if prev is not None and b.step == prev.step:
                self.bus.publish(ACTUATOR_COMMAND, prev)  # the plant re-sent: our answer got lost
                self.counts["republished"] += 1
                return
            if prev is not None and b.step < prev.step:
                return
            if b.truth is None:
                self.counts["no_truth"] += 1
                if self.counts["no_truth"] == 1:
                    log.error("bundles carry no truth: run the plant without --no-truth")
                return
            self._inject(b.t)
            R0i, ang, rates = self._motion(b)
            self._impose(ang, rates)
            if self.cfg.realtime:
                u = self._torques(R0i, rates)
            else:
                servo_due = b.step % max(1, self.cfg.servo_every) == 0
                timeout = self.cfg.lockstep_timeout_s if self._started else self.cfg.start_timeout_s
                t0 = time.monotonic()
                with self._cv:
                    ok = self._cv.wait_for(lambda: self._written(servo_due), timeout)
                if not ok and not self._started:
                    self.counts["unanswered"] += 1
                    return
                t1 = time.monotonic()
                self._started = True
                if not ok:
                    self.counts["late"] += 1
                self._wait_s.append(t1 - t0)
                self.h.bus.advance(self.period)
                spin0 = [e.torque for e in self.escs]
                for link in self.h.esc_links:
                    link.advance(self.period)
                u = self._torques(R0i, rates, spin0)
                self._work_s.append(time.monotonic() - t1)
            cmd = msg.ActuatorCommand(t=b.t, step=b.step, u=u, armed=True)
            self._seen_servo, self._seen_esc = self._counts()
            self._answered = cmd
            self.bus.publish(ACTUATOR_COMMAND, cmd)
            self.counts["answers"] += 1
            d = self.cfg.duration
            if d is not None and b.t >= d - self.period - 1e-9:
                self.done.set()

    # --- process loop ------------------------------------------------------------------------------
    def run(self) -> dict:
        """Serve until stopped, the duration (then ``linger_s``) or ``idle_exit_s``; the report."""
        wall0 = time.perf_counter()
        self._sub = self.bus.subscribe(SENSORS, self.on_bundle)
        try:
            while not self.stop_event.wait(0.05):
                if self.h.errors():
                    log.error("device thread failed: %r", self.h.errors()[0])
                    break
                if self.done.is_set():
                    self.stop_event.wait(self.cfg.linger_s)
                    break
                last = self.last_bundle_wall
                idle = self.cfg.idle_exit_s
                if idle is not None and last is not None and time.monotonic() - last > idle:
                    self.stop_event.wait(self.cfg.linger_s)
                    break
        finally:
            self._sub.close()
        return self.report(time.perf_counter() - wall0)

    def report(self, wall: float) -> dict:
        def pct(xs: list[float]) -> dict | None:
            if not xs:
                return None
            a = np.asarray(xs) * 1e3
            return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                    "max": float(a.max())}

        # let the stack's last commands (its motor stop on close) act, then say what the devices do
        if not self.cfg.realtime:
            self.h.bus.advance(0.01)
            for link in self.h.esc_links:
                link.advance(0.01)
        servos = {s.servo_id: {"torque_enable": s.get("torque_enable"), "goal_pwm": s.get("goal_pwm"),
                               "applied_pwm": s.applied_pwm, "output_torque_nm": s.output_torque,
                               "silent": s.silent, "bus_watchdog": s.get("bus_watchdog"),
                               "temperature_c": s.temp_c, "rx_packets": s.rx_packets}
                  for s in self.servos}
        escs = [{"mode": e.mode, "target": e.target, "current_a": e.i_q, "torque_nm": e.torque,
                 "omega_rad_s": e.omega, "commands": e.commands, "timeouts": e.timeouts,
                 "fault_code": e.fault_code, "silent": e.silent} for e in self.escs]
        return {
            "process": "devices", "wall_seconds": wall, "sim_seconds": self.last_t,
            "realtime": self.cfg.realtime, "counts": dict(self.counts),
            "bundle_to_writes_ms": pct(self._wait_s), "device_step_ms": pct(self._work_s),
            "bus": dict(self.h.bus.stats), "servos": servos, "escs": escs,
            "injections": [{"kind": i.kind, "target": i.target, "t": i.t, "done_t": i.done_t,
                            "done_wall": i.done_wall} for i in self.cfg.injections],
            "period_s": self.period, "errors": [repr(e) for e in self.h.errors()],
            "exchange_rate_hz": self.counts["answers"] / wall if wall > 0 else None,
            "real_time_factor": self.last_t / wall if wall > 0 else None,
        }
