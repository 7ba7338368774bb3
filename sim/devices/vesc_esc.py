"""Simulated VESC ESCs on pseudo-terminals: the VESC UART protocol byte for byte, a BLDC motor with
FOC current control, rotor + propeller inertia and propeller drag.

Protocol (firmware ``comm/packet.c`` and ``comm/commands.c``), implemented here independently of
``flightstack.hal.vesc`` so the tests exercise two implementations: frames ``2, len, payload,
crc16 (big-endian), 3`` (``3, len16`` for long payloads), CRC-16/XMODEM from ``binascii.crc_hqx``,
the firmware's decoder behaviour (a byte that cannot start a valid frame is skipped). Commands:
COMM_FW_VERSION, COMM_GET_VALUES (the firmware 5.x field list up to the MOSFET temperatures),
COMM_GET_VALUES_SELECTIVE, COMM_SET_DUTY, COMM_SET_CURRENT, COMM_SET_CURRENT_BRAKE, COMM_SET_RPM,
COMM_ALIVE, COMM_REBOOT, COMM_FORWARD_CAN (to the other ESCs of the same port, which stand for
ESCs on the CAN bus; their replies come back over the UART as the firmware relays them).

Physics of one ESC and motor (SI units): K_t = K_e = 60 / (2 pi K_v); q-axis current follows its
set point with a 0.5 ms lag, limited by current_max and by the voltage the bridge can apply
(|R i + K_e omega| <= 0.95 v_in, the firmware's default maximum duty); J domega/dt = K_t i -
k_d omega |omega| - c sgn(omega), with J the TA's spin inertia (Table 1, 5.77e-5 kg m^2) and
k_d = b_m b_T (propeller drag torque, 0.086 N m at hover's 744 rad/s); brake current opposes
rotation and never reverses it; COMM_SET_RPM runs a PI speed loop on the current. Motor and MOSFET
temperatures are first order in I^2 R. Protection: v_in below ``min_vin`` -> FAULT_CODE_UNDER_VOLTAGE
and the motor released; an injected fault code does the same until ``clear_fault``. Timeout: no
command or COMM_ALIVE for ``timeout_s`` (firmware app setting timeout_msec, default 1000 ms) ->
the motor is released (or braked with ``timeout_brake_current``).

Plant coupling: with ``external = True`` the rotor speed is imposed (``drive``) and ``torque`` is
what the motor applies; otherwise the ESC integrates its own rotor.

Fault injection: ``silent`` (answers and obeys nothing), ``corrupt(n)`` (next n replies get a
flipped bit), ``inject_fault(code)``, ``set_v_in`` (brown-out), ``temp_fet`` / ``temp_motor``.
"""

from __future__ import annotations

import binascii
import math
import struct
import threading
from collections.abc import Callable, Sequence

from sim.devices.pty import DeviceThread, PtyEndpoint, ServedDevice

__all__ = ["SimVesc", "SimVescPort"]

_FW_VERSION, _GET_VALUES, _SET_DUTY, _SET_CURRENT, _SET_CURRENT_BRAKE, _SET_RPM = 0, 4, 5, 6, 7, 8
_REBOOT, _ALIVE, _FORWARD_CAN, _GET_VALUES_SELECTIVE = 29, 30, 34, 50
_FAULT_UNDER_VOLTAGE = 2


def _frame(payload: bytes) -> bytearray:
    n = len(payload)
    out = bytearray([2, n]) if n <= 255 else bytearray([3, n >> 8, n & 0xFF])
    out += payload
    crc = binascii.crc_hqx(payload, 0)
    out += bytes([crc >> 8, crc & 0xFF, 3])
    return out


def _try_decode(buf: bytearray) -> tuple[int, bytes | None]:
    """Firmware-style decode at offset 0: (consumed, payload) on success, (-1, None) invalid
    structure (skip a byte), (0, None) need more bytes."""
    if not buf:
        return 0, None
    if buf[0] == 2:
        start = 2
        if len(buf) < 2:
            return 0, None
        n = buf[1]
        if n < 1:
            return -1, None
    elif buf[0] == 3:
        start = 3
        if len(buf) < 3:
            return 0, None
        n = buf[1] << 8 | buf[2]
        if n < 255:
            return -1, None
    else:
        return -1, None
    if n > 4096:
        return -1, None
    if len(buf) < start + n + 3:
        return 0, None
    if buf[start + n + 2] != 3:
        return -1, None
    payload = bytes(buf[start:start + n])
    if binascii.crc_hqx(payload, 0) != (buf[start + n] << 8 | buf[start + n + 1]):
        return -1, None
    return start + n + 3, payload


class SimVesc:
    """One simulated ESC with its motor and propeller (module docstring)."""

    def __init__(self, controller_id: int = 0, *, kv: float = 900.0, pole_pairs: int = 7,
                 resistance: float = 0.05, inertia: float = 5.77e-5, drag: float = 0.0154 * 1.0122e-5,
                 friction: float = 0.002, v_in: float = 11.1, current_max: float = 60.0,
                 min_vin: float = 8.0, timeout_s: float = 1.0, timeout_brake_current: float = 0.0,
                 fw: tuple[int, int] = (6, 2), hw_name: str = "60") -> None:
        self.controller_id = int(controller_id)
        self.kv = float(kv)
        self.pole_pairs = int(pole_pairs)
        self.kt = 60.0 / (2.0 * math.pi * self.kv)
        self.resistance = float(resistance)
        self.inertia = float(inertia)
        self.drag = float(drag)
        self.friction = float(friction)
        self.v_in = float(v_in)
        self.current_max = float(current_max)
        self.min_vin = float(min_vin)
        self.timeout_s = float(timeout_s)
        self.timeout_brake_current = float(timeout_brake_current)
        self.fw = fw
        self.hw_name = hw_name
        self.uuid = bytes((self.controller_id * 17 + i) & 0xFF for i in range(12))
        self.silent = False
        self._corrupt = 0
        self._injected_fault = 0
        self.external = False
        self.commands = 0  # motor commands received (current, brake, rpm, duty)
        self._reset()

    def _reset(self) -> None:
        self.omega = 0.0  # rotor speed [rad/s]
        self.i_q = 0.0  # motor current [A]
        self.mode = "off"  # off | current | brake | rpm | duty | timeout
        self.target = 0.0
        self.last_command: float | None = None
        self.temp_fet = 25.0
        self.temp_motor = 25.0
        self.tach = 0.0
        self.tach_abs = 0.0
        self.amp_hours = 0.0
        self.amp_hours_charged = 0.0
        self.watt_hours = 0.0
        self.watt_hours_charged = 0.0
        self._pi = 0.0
        self._released = True
        self.timeouts = 0
        self.angle = 0.0

    # --- injection -------------------------------------------------------------------------------
    def corrupt(self, n: int = 1) -> None:
        self._corrupt = max(0, int(n))

    def inject_fault(self, code: int) -> None:
        self._injected_fault = int(code)

    def clear_fault(self) -> None:
        self._injected_fault = 0

    def set_v_in(self, volts: float) -> None:
        self.v_in = float(volts)

    @property
    def fault_code(self) -> int:
        if self._injected_fault:
            return self._injected_fault
        if self.v_in < self.min_vin:
            return _FAULT_UNDER_VOLTAGE
        return 0

    def drive(self, omega: float) -> float:
        """External motion (``external = True``, a plant integrates the rotor): impose the rotor
        speed [rad/s], return the motor torque [N m] the ESC produces."""
        self.omega = float(omega)
        return self.torque

    @property
    def torque(self) -> float:
        """Motor torque on the rotor [N m] (what a plant would apply to the TA)."""
        return self.kt * self.i_q

    @property
    def erpm(self) -> float:
        return self.omega * self.pole_pairs * 60.0 / (2.0 * math.pi)

    @property
    def duty(self) -> float:
        """Applied duty cycle (0 while the bridge is released)."""
        if self.v_in <= 0.0 or self._released:
            return 0.0
        return (self.resistance * self.i_q + self.kt * self.omega) / self.v_in

    # --- protocol ---------------------------------------------------------------------------------
    def handle(self, payload: bytes, clock: float) -> bytes | None:
        """Process one command payload; the reply payload, if the command has one."""
        cmd = payload[0]
        body = payload[1:]
        if cmd in (_SET_CURRENT, _SET_CURRENT_BRAKE, _SET_RPM, _SET_DUTY) and len(body) >= 4:
            (raw,) = struct.unpack_from(">i", body)
            self.last_command = clock
            self.commands += 1
            if cmd == _SET_CURRENT:
                # mc_interface_set_current: below cc_min_current (0.05 A) the motor is released
                amps = raw / 1000.0
                self.mode, self.target = ("current", amps) if abs(amps) >= 0.05 else ("off", 0.0)
            elif cmd == _SET_CURRENT_BRAKE:
                self.mode, self.target = "brake", abs(raw) / 1000.0
            elif cmd == _SET_RPM:
                if self.mode != "rpm":
                    self._pi = self.i_q
                self.mode, self.target = "rpm", float(raw)
            else:
                self.mode, self.target = "duty", raw / 100000.0
            return None
        if cmd == _ALIVE:
            self.last_command = clock
            return None
        if cmd == _GET_VALUES:
            return self._values(0xFFFFFFFF, selective=False)
        if cmd == _GET_VALUES_SELECTIVE and len(body) >= 4:
            (mask,) = struct.unpack_from(">I", body)
            return self._values(mask, selective=True)
        if cmd == _FW_VERSION:
            return (bytes([_FW_VERSION, self.fw[0], self.fw[1]]) + self.hw_name.encode() + b"\x00"
                    + self.uuid + bytes([0, 0, 0, 1]))
        if cmd == _REBOOT:
            self._reset()
            return None
        return None

    def _values(self, mask: int, selective: bool) -> bytes:
        out = bytearray([_GET_VALUES_SELECTIVE if selective else _GET_VALUES])
        if selective:
            out += struct.pack(">I", mask)

        def put(bit: int, fmt: str, *vals: float) -> None:
            # commands.c tests bit 14 with '&&': tachometer_abs goes out whenever mask != 0
            if mask & (1 << bit) or (bit == 14 and mask):
                out.extend(struct.pack(fmt, *[int(round(v)) for v in vals]))

        i_in = self.duty * self.i_q
        put(0, ">h", self.temp_fet * 10)
        put(1, ">h", self.temp_motor * 10)
        put(2, ">i", self.i_q * 100)
        put(3, ">i", i_in * 100)
        put(4, ">i", 0)
        put(5, ">i", self.i_q * 100)
        put(6, ">h", max(-1.0, min(1.0, self.duty)) * 1000)
        put(7, ">i", self.erpm)
        put(8, ">h", self.v_in * 10)
        put(9, ">i", self.amp_hours * 1e4)
        put(10, ">i", self.amp_hours_charged * 1e4)
        put(11, ">i", self.watt_hours * 1e4)
        put(12, ">i", self.watt_hours_charged * 1e4)
        put(13, ">i", self.tach)
        put(14, ">i", self.tach_abs)
        put(15, ">B", self.fault_code)
        put(16, ">i", (math.degrees(self.angle) % 360.0) * 1e6)
        put(17, ">B", self.controller_id)
        put(18, ">hhh", self.temp_fet * 10, self.temp_fet * 10, self.temp_fet * 10)
        return bytes(out)

    # --- physics ---------------------------------------------------------------------------------
    def step(self, dt: float, clock: float) -> None:
        """Advance by ``dt`` [s] in substeps of <= 0.1 ms; ``clock`` is the port's clock [s]."""
        if self.last_command is not None and self.mode not in ("off", "timeout") and \
                clock - self.last_command > self.timeout_s:
            self.timeouts += 1
            if self.timeout_brake_current > 0.0:
                self.mode, self.target = "brake", self.timeout_brake_current
            else:
                self.mode, self.target = "timeout", 0.0
        fault = self.fault_code
        n = max(1, math.ceil(dt / 1e-4))
        h = dt / n
        vmax = 0.95 * max(self.v_in, 0.0)
        for _ in range(n):
            w = self.omega
            if fault or self.mode in ("off", "timeout"):
                i_set, released = 0.0, True
            elif self.mode == "current":
                i_set, released = self.target, False
            elif self.mode == "brake":
                i_set = -math.copysign(min(self.target, self.current_max), w) if abs(w) > 1.0 else 0.0
                released = False
            elif self.mode == "rpm":
                w_set = self.target / self.pole_pairs * 2.0 * math.pi / 60.0
                e = w_set - w
                self._pi += h * 2.0 * e
                self._pi = max(-self.current_max, min(self.current_max, self._pi))
                i_set, released = self._pi + 0.2 * e, False
            else:  # duty
                i_set = (self.target * self.v_in - self.kt * w) / self.resistance
                released = False
            i_set = max(-self.current_max, min(self.current_max, i_set))
            if released:
                self.i_q = 0.0
            else:
                i_hi = (vmax - self.kt * w) / self.resistance
                i_lo = (-vmax - self.kt * w) / self.resistance
                i_set = max(i_lo, min(i_hi, i_set))
                self.i_q += (i_set - self.i_q) * min(1.0, h / 5e-4)
            self._released = released
            if not self.external:
                tau_m = self.kt * self.i_q
                tau = tau_m - self.drag * w * abs(w)
                if w != 0.0:
                    tau -= math.copysign(self.friction, w)
                elif abs(tau_m) <= self.friction:
                    tau = 0.0  # stiction
                else:
                    tau -= math.copysign(self.friction, tau_m)
                w_new = w + h * tau / self.inertia
                stops = self.mode == "brake" or abs(tau_m) <= self.friction
                if w != 0.0 and (w_new > 0) != (w > 0) and stops:
                    w_new = 0.0  # braking or friction stops the rotor; they never reverse it
                self.omega = w_new
            self.angle += self.omega * h
            revs = self.omega * h / (2.0 * math.pi)
            self.tach += revs * 6 * self.pole_pairs
            self.tach_abs += abs(revs) * 6 * self.pole_pairs
            p_motor = self.i_q * self.i_q * self.resistance
            self.temp_motor += h * (p_motor - (self.temp_motor - 25.0) / 3.0) / 30.0
            self.temp_fet += h * (self.i_q * self.i_q * 0.003 - (self.temp_fet - 25.0) / 5.0) / 10.0
            i_in = self.duty * self.i_q
            if i_in >= 0:
                self.amp_hours += i_in * h / 3600.0
                self.watt_hours += i_in * self.v_in * h / 3600.0
            else:
                self.amp_hours_charged -= i_in * h / 3600.0
                self.watt_hours_charged -= i_in * self.v_in * h / 3600.0


class SimVescPort(ServedDevice):
    """One pty serving ``escs``: the first is on the UART, the others are reached by
    COMM_FORWARD_CAN with their controller ids. ``realtime``: physics follow the wall clock;
    False: only ``advance(dt)``."""

    tick_s = 0.001
    thread_name = "vesc"

    def __init__(self, escs: Sequence[SimVesc], *, realtime: bool = True) -> None:
        if not escs:
            raise ValueError("SimVescPort needs at least one ESC")
        self.escs = list(escs)
        self.realtime = bool(realtime)
        self.lock = threading.RLock()
        self.endpoint = PtyEndpoint()
        self.path = self.endpoint.path
        self._buf = bytearray()
        self._last_rx = 0.0
        self._clock = 0.0
        self._last_wall: float | None = None
        self.stats = {"rx_bytes": 0, "frames": 0, "bad_bytes": 0, "replies": 0}
        #: called (serving thread, ``lock`` held) after a motor command reached one of the ESCs
        self.on_command: Callable[[], None] | None = None
        self._thread: DeviceThread | None = None





    def advance(self, dt: float) -> None:
        with self.lock:
            self._clock += dt
            for e in self.escs:
                e.step(dt, self._clock)

    def inject_garbage(self, data: bytes) -> None:
        with self.lock:
            self.endpoint.write(bytes(data))

    def _on_tick(self, now: float) -> None:
        if self._buf and now - self._last_rx > 0.01:
            with self.lock:  # a partial frame nobody completes (a corrupted length): resync
                del self._buf[:1]
                self.stats["bad_bytes"] += 1
                self._decode()
        self._advance_wall(now)

    def _on_bytes(self, data: bytes, now: float) -> None:
        with self.lock:
            self.stats["rx_bytes"] += len(data)
            self._last_rx = now
            self._buf.extend(data)
            self._decode()

    def _decode(self) -> None:
        while True:
            used, payload = _try_decode(self._buf)
            if used == 0:
                break
            if used < 0:
                del self._buf[:1]
                self.stats["bad_bytes"] += 1
                continue
            del self._buf[:used]
            self.stats["frames"] += 1
            self._dispatch(payload)

    def _dispatch(self, payload: bytes) -> None:
        local = self.escs[0]
        if local.silent:
            return  # the port's ESC is deaf: nothing is forwarded either
        target = local
        if payload[0] == _FORWARD_CAN and len(payload) >= 3:
            cid = payload[1]
            target = next((e for e in self.escs[1:] if e.controller_id == cid), None)
            payload = payload[2:]
            if target is None or target.silent:
                return
        before = target.commands
        reply = target.handle(payload, self._clock)
        if target.commands != before and self.on_command is not None:
            self.on_command()
        if reply is not None:
            frame = _frame(reply)
            if target._corrupt > 0:
                target._corrupt -= 1
                frame[len(frame) // 2] ^= 0x01
            self.stats["replies"] += 1
            self.endpoint.write(bytes(frame))
