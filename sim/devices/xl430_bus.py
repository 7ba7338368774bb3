"""A simulated Dynamixel bus of XL430-W250-T servos on a pseudo-terminal, Protocol 2.0 byte for byte.

Each servo holds the control table of ``flightstack.xl430_table`` (a datasheet schema, like
``flightstack.model``; the tests also check the framing against the e-manual's example packets)
and answers PING, READ, WRITE, SYNC READ, FAST SYNC READ, SYNC WRITE, REBOOT and FACTORY RESET
with status packets whose CRC and byte stuffing come from dynamixel_sdk's own
Protocol2PacketHandler (updateCRC, addStuffing, removeStuffing). Unknown instructions get an
Instruction Error status.

Physics of one servo (only PWM mode drives the motor; other modes produce no output):

* DC motor + 257.4:1 gearbox referred to the output: tau_m = tau_stall(V) (d - omega / omega_0(V)),
  d = applied PWM / 885, tau_stall and omega_0 interpolated in the datasheet's three points (9.0,
  11.1, 12.0 V; ``flightstack.model.XL430``), scaled in proportion to V below 9 V. Torque off: open
  phases, no torque. Winding current I = (V / R) (d - omega / omega_0), R = 11.1 V / 1.3 A.
* Output inertia ``inertia`` (default 3e-3 kg m^2: an assumed ~5e-8 kg m^2 rotor times the gear
  ratio squared; ROBOTIS does not publish it), Coulomb friction 0.02 N m with stiction, viscous
  1e-3 N m s, an external load torque ``load_torque``; or, with ``external = True``, the motion is
  imposed (``drive``) by a plant and the servo only reports it and produces ``output_torque``.
* Temperature: first order, C = 15 J/K, R_th = 8 K/W to 25 degC ambient, heated by I^2 R.
* Protection as the e-manual describes: Input Voltage (outside Min/Max Voltage Limit), Overheating
  (Present Temperature >= Temperature Limit), Overload (here: |tau_m| > 90 % of stall at < 10 % of
  no-load speed for 2 s; ROBOTIS does not document its criterion); bits in Shutdown(63) latch,
  turn torque off and only REBOOT clears them. Bus Watchdog(98): no packet for its time with
  torque on stops the motor, reads -1 and makes the goal values read-only until written 0.
  Changing Operating Mode(11) resets Goal PWM to PWM Limit (e-manual note under Operating Mode).

Fault injection: ``silent`` (receives and answers nothing, so its bus watchdog trips),
``corrupt(n)`` (the next n status packets get a flipped bit after the CRC; 0 stops), model number
and firmware at construction or ``set_model_number``, ``set_temperature``, ``set_supply_voltage``
(brown-out), ``inject_hardware_error(bits)``; on the bus ``inject_garbage(bytes)``. Injection is
a plain attribute change, safe between packets (the serving thread holds ``bus.lock`` while it
handles one).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable, Sequence

from dynamixel_sdk import Protocol2PacketHandler

from flightstack import xl430_table as xt
from flightstack.model import XL430
from sim.devices.pty import DeviceThread, PtyEndpoint, ServedDevice

__all__ = ["SimXL430", "SimXL430Bus", "DEFAULT_IDS"]

DEFAULT_IDS = (11, 12, 21, 22, 31, 32)

_PH = Protocol2PacketHandler()  # the SDK's CRC and byte stuffing
_BROADCAST = 0xFE
_INST_PING, _INST_READ, _INST_WRITE = 0x01, 0x02, 0x03
_INST_FACTORY_RESET, _INST_REBOOT, _INST_STATUS = 0x06, 0x08, 0x55
_INST_SYNC_READ, _INST_SYNC_WRITE, _INST_FAST_SYNC_READ = 0x82, 0x83, 0x8A
_ERR_RESULT_FAIL, _ERR_INSTRUCTION, _ERR_CRC = 0x01, 0x02, 0x03
_ERR_RANGE, _ERR_LENGTH, _ERR_LIMIT, _ERR_ACCESS = 0x04, 0x05, 0x06, 0x07

_BY_ADDR: dict[int, xt.Item] = {it.address: it for it in xt.TABLE}
_OWNER: list[xt.Item | None] = [None] * xt.TABLE_SIZE
for _it in xt.TABLE:
    for _a in range(_it.address, _it.address + _it.size):
        _OWNER[_a] = _it
_CODEC: dict[str, tuple[int, struct.Struct]] = {
    it.name: (it.address, struct.Struct("<" + ({1: "b", 2: "h", 4: "i"} if it.signed else
                                               {1: "B", 2: "H", 4: "I"})[it.size]))
    for it in xt.TABLE
}
_IND_DATA_1 = xt.item("indirect_data_1").address  # 224: Indirect Data 1..28
_IND_DATA_29 = xt.item("indirect_data_29").address  # 634: Indirect Data 29..56
_IND_ADDR_1 = xt.item("indirect_address_1").address  # 168: Indirect Address 1..28
_IND_ADDR_29 = xt.item("indirect_address_29").address  # 578: Indirect Address 29..56
_GOALS = {"goal_pwm", "goal_velocity", "goal_position"}
_VALID_MODES = set(xt.OPERATING_MODE.values())
_ENVELOPE = XL430._TABLE  # {V: (stall torque N m, no-load rev/min)}
_R_WINDING = 11.1 / 1.3  # [ohm]: stall current 1.3 A at 11.1 V (datasheet)
_RAD_PER_COUNT = 2.0 * math.pi / xt.PULSES_PER_REV
_VEL_UNIT = xt.VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0
#: Present PWM, Load, Velocity, Position, Velocity Trajectory, Position Trajectory, Input
#: Voltage, Temperature: contiguous from 124 to 146 (checked below against the table)
_PRESENT = struct.Struct("<hhiiiiHB")
_PRESENT_AT = xt.item("present_pwm").address
_TICK = struct.Struct("<HBB")  # Realtime Tick(120), Moving(122), Moving Status(123)
_TICK_AT = xt.item("realtime_tick").address
_HW_ERROR_AT = xt.item("hardware_error_status").address
assert [xt.item(n).address - _PRESENT_AT for n in (
    "present_pwm", "present_load", "present_velocity", "present_position", "velocity_trajectory",
    "position_trajectory", "present_input_voltage", "present_temperature")] == [0, 2, 4, 8, 12, 16, 20, 22]
assert [xt.item(n).address - _TICK_AT for n in ("realtime_tick", "moving", "moving_status")] == [0, 2, 3]


def _envelope(v: float) -> tuple[float, float]:
    """(stall torque [N m], no-load speed [rad/s]) at supply ``v`` [V]."""
    volts = sorted(_ENVELOPE)
    rpm = 2.0 * math.pi / 60.0
    if v <= volts[0]:
        ts, n0 = _ENVELOPE[volts[0]]
        s = max(v, 0.0) / volts[0]
        return ts * s, n0 * rpm * s
    if v >= volts[-1]:
        ts, n0 = _ENVELOPE[volts[-1]]
        return ts, n0 * rpm
    for lo, hi in zip(volts, volts[1:], strict=False):
        if lo <= v <= hi:
            f = (v - lo) / (hi - lo)
            ts = _ENVELOPE[lo][0] + f * (_ENVELOPE[hi][0] - _ENVELOPE[lo][0])
            n0 = _ENVELOPE[lo][1] + f * (_ENVELOPE[hi][1] - _ENVELOPE[lo][1])
            return ts, n0 * rpm
    raise AssertionError("unreachable")


class SimXL430:
    """One simulated XL430-W250-T (module docstring). Angles [rad], rates [rad/s], torques [N m]
    at the output shaft, CCW positive."""

    def __init__(self, servo_id: int, *, model_number: int = xt.MODEL_NUMBER_XL430_W250,
                 firmware_version: int = 46, supply_voltage: float = 11.1, inertia: float = 3e-3,
                 coulomb: float = 0.02, viscous: float = 1e-3, ambient_c: float = 25.0,
                 position: float = 0.0) -> None:
        self.table = bytearray(xt.TABLE_SIZE)
        self._model_number = int(model_number)
        self._firmware = int(firmware_version)
        self._factory(keep_id=None)
        self.set("id", servo_id)
        self.supply_voltage = float(supply_voltage)
        self.inertia = float(inertia)
        self.coulomb = float(coulomb)
        self.viscous = float(viscous)
        self.ambient_c = float(ambient_c)
        self.theta = float(position)
        self.omega = 0.0
        self.temp_c = float(ambient_c)
        self.tau_motor = 0.0
        self.current = 0.0
        self.load_torque = 0.0
        self.external = False
        self.applied_pwm = 0
        self.silent = False
        self._corrupt = 0
        self._latched = 0  # hardware error bits latched by Shutdown(63)
        self._injected = 0
        self._overload_s = 0.0
        self._last_rx = None  # clock of the last packet this servo received
        self._ind_cache: dict[int, tuple[bytes, tuple[int, ...]]] = {}
        self._boot = 0.0
        self.rx_packets = 0
        self.tx_packets = 0

    # --- table access -----------------------------------------------------------------------------
    def get(self, name: str) -> int:
        """The control-table item ``name`` as an integer."""
        a, st = _CODEC[name]
        return st.unpack_from(self.table, a)[0]

    def set(self, name: str, value: int) -> None:
        """Store ``value`` in item ``name`` (no access or range check: the device's own write)."""
        a, st = _CODEC[name]
        st.pack_into(self.table, a, int(value))

    @property
    def servo_id(self) -> int:
        return self.table[xt.item("id").address]

    def _factory(self, keep_id: int | None) -> None:
        for it in xt.TABLE:
            if it.initial is not None:
                self.table[it.address:it.address + it.size] = it.encode(it.initial)
        self.set("model_number", self._model_number)
        self.set("firmware_version", self._firmware)
        self.set("goal_pwm", 0)
        if keep_id is not None:
            self.set("id", keep_id)

    def _reset_ram(self) -> None:
        for it in xt.TABLE:
            if not it.eeprom:
                init = 0 if it.initial is None else it.initial
                self.table[it.address:it.address + it.size] = it.encode(init)
        self._latched = 0
        self._injected = 0
        self._overload_s = 0.0

    # --- fault injection ------------------------------------------------------------------------------
    def corrupt(self, n: int = 1) -> None:
        """Flip a bit in each of the next ``n`` status packets (after the CRC); 0 stops."""
        self._corrupt = max(0, int(n))

    def set_model_number(self, model: int) -> None:
        self._model_number = int(model)
        self.set("model_number", model)

    def set_temperature(self, celsius: float) -> None:
        self.temp_c = float(celsius)

    def set_supply_voltage(self, volts: float) -> None:
        self.supply_voltage = float(volts)

    def inject_hardware_error(self, bits: int) -> None:
        """Raise Hardware Error Status(70) bits (latched, shutting down if in Shutdown(63))."""
        self._injected |= int(bits)

    def drive(self, theta: float, omega: float) -> float:
        """External motion (``external = True``): impose the angle and rate, return the motor's
        output torque [N m] at them."""
        self.theta, self.omega = float(theta), float(omega)
        return self.output_torque

    @property
    def output_torque(self) -> float:
        """Motor torque at the output shaft [N m] (before friction)."""
        return self.tau_motor

    # --- behaviour --------------------------------------------------------------------------------
    def hardware_error(self) -> int:
        return self._latched | self._live_errors()

    def _live_errors(self) -> int:
        bits = self._injected
        v10 = self.supply_voltage * 10.0
        if not self.get("min_voltage_limit") <= v10 <= self.get("max_voltage_limit"):
            bits |= xt.HWERR_INPUT_VOLTAGE
        if self.temp_c >= self.get("temperature_limit"):
            bits |= xt.HWERR_OVERHEATING
        if self._overload_s >= 2.0:
            bits |= xt.HWERR_OVERLOAD
        return bits

    def _protect(self) -> None:
        live = self._live_errors()
        shutdown = self.get("shutdown")
        self._latched |= live & shutdown
        if self._latched:
            self.set("torque_enable", 0)

    def feed(self, clock: float) -> None:
        """A packet for this servo arrived (the bus watchdog's notion of communication)."""
        self._last_rx = clock
        self.rx_packets += 1

    def step(self, dt: float, clock: float) -> None:
        """Advance the servo by ``dt`` [s] (substeps of <= 0.25 ms); ``clock`` is the bus clock."""
        torque_on = bool(self.get("torque_enable"))
        wd = self.get("bus_watchdog")
        if torque_on and wd > 0 and self._last_rx is not None:
            if clock - self._last_rx > wd * xt.BUS_WATCHDOG_UNIT_MS * 1e-3:
                self.set("bus_watchdog", -1)
                wd = -1
        self._protect()
        torque_on = bool(self.get("torque_enable"))
        mode = self.get("operating_mode")
        pwm = 0
        if torque_on and wd != -1 and mode == xt.OPERATING_MODE["pwm"]:
            lim = self.get("pwm_limit")
            pwm = max(-lim, min(lim, self.get("goal_pwm")))
        self.applied_pwm = pwm
        d = pwm / xt.PWM_FULL_SCALE
        v = self.supply_voltage
        ts, w0 = _envelope(v)
        n = max(1, math.ceil(dt / 2.5e-4))
        h = dt / n
        for _ in range(n):
            if torque_on and w0 > 0.0:
                self.tau_motor = ts * (d - self.omega / w0)
                self.current = (v / _R_WINDING) * (d - self.omega / w0)
            else:
                self.tau_motor = 0.0
                self.current = 0.0
            if not self.external:
                drive = self.tau_motor - self.load_torque - self.viscous * self.omega
                if self.omega == 0.0 and abs(drive) <= self.coulomb:
                    pass  # stiction holds
                else:
                    fric = self.coulomb * (1.0 if self.omega > 0 else -1.0 if self.omega < 0 else
                                           (1.0 if drive > 0 else -1.0))
                    w_new = self.omega + h * (drive - fric) / self.inertia
                    if self.omega != 0.0 and (w_new > 0) != (self.omega > 0):
                        w_new = 0.0  # friction stops it, no reversal within a step
                    self.omega = w_new
                    self.theta += self.omega * h
            p = self.current * self.current * _R_WINDING
            self.temp_c += h * (p - (self.temp_c - self.ambient_c) / 8.0) / 15.0
        stalled = ts > 0 and abs(self.tau_motor) > 0.9 * ts and abs(self.omega) < 0.1 * w0
        self._overload_s = self._overload_s + dt if stalled else 0.0
        self._protect()

    def refresh(self, clock: float) -> None:
        """Write the present values into the table (before a read)."""
        ts, _ = _envelope(self.supply_voltage)
        pos = int(round(self.theta / _RAD_PER_COUNT)) + self.get("homing_offset")
        pos = max(-(2**31), min(2**31 - 1, pos))
        vel = int(round(self.omega / _VEL_UNIT))
        load = 0 if ts <= 0 else int(round(1000.0 * self.tau_motor / ts))
        t = self.table
        # Present PWM(124) .. Present Temperature(146) in one contiguous write
        _PRESENT.pack_into(t, _PRESENT_AT, self.applied_pwm, max(-1000, min(1000, load)),
                           max(-(2**31), min(2**31 - 1, vel)), pos, vel, pos,
                           max(0, min(65535, int(round(self.supply_voltage * 10.0)))),
                           max(0, min(255, int(round(self.temp_c)))))
        t[_HW_ERROR_AT] = self.hardware_error() & 0xFF
        _TICK.pack_into(t, _TICK_AT, int((clock - self._boot) * 1000.0) % 32768,
                        int(abs(vel) > self.get("moving_threshold")), 0)

    def _indirect(self, abase: int) -> tuple[int, ...]:
        """The 28 targets of an Indirect Address block (cached until the block changes)."""
        key = bytes(self.table[abase:abase + 56])
        hit = self._ind_cache.get(abase)
        if hit is not None and hit[0] == key:
            return hit[1]
        targets = tuple(key[2 * j] | key[2 * j + 1] << 8 for j in range(28))
        self._ind_cache[abase] = (key, targets)
        return targets

    def read(self, address: int, length: int, clock: float) -> tuple[int, bytes]:
        """(error, data) of a READ of ``length`` bytes at ``address``."""
        if length < 1 or address < 0 or address + length > xt.TABLE_SIZE:
            return _ERR_ACCESS, b""
        self.refresh(clock)
        t = self.table
        out = bytearray(t[address:address + length])
        for base, abase in ((_IND_DATA_1, _IND_ADDR_1), (_IND_DATA_29, _IND_ADDR_29)):
            lo, hi = max(address, base), min(address + length, base + 28)
            if lo >= hi:
                continue
            targets = self._indirect(abase)
            for a in range(lo, hi):  # Indirect Data k reads the byte Indirect Address k names
                target = targets[a - base]
                out[a - address] = t[target] if 0 <= target < xt.TABLE_SIZE else 0
        return 0, bytes(out)

    def write(self, address: int, data: bytes, clock: float) -> int:
        """Apply a WRITE; returns the status error number (0 = done)."""
        end = address + len(data)
        if not data or address < 0 or end > xt.TABLE_SIZE:
            return _ERR_ACCESS
        ind = xt.item("indirect_data_1").address
        ind29 = xt.item("indirect_data_29").address
        if ind <= address < ind + 28 or ind29 <= address < ind29 + 28:  # indirect data: per byte
            torque_on = bool(self.get("torque_enable"))
            targets = []
            for i in range(len(data)):
                a = address + i
                if not (ind <= a < ind + 28 or ind29 <= a < ind29 + 28):
                    return _ERR_ACCESS
                ia = _IND_ADDR_1 + 2 * (a - ind) if a < ind + 28 else _IND_ADDR_29 + 2 * (a - ind29)
                target = self.table[ia] | self.table[ia + 1] << 8
                owner = _OWNER[target] if 0 <= target < xt.TABLE_SIZE else None
                if owner is None or not owner.writable or (owner.eeprom and torque_on):
                    return _ERR_ACCESS
                targets.append(target)
            for target, b in zip(targets, data, strict=True):  # raw bytes, no range check
                self.table[target] = b
            return 0
        # whole items only, starting at an item
        items: list[xt.Item] = []
        a = address
        while a < end:
            it = _OWNER[a]
            if it is None:
                return _ERR_ACCESS
            if it.address != a or a + it.size > end:
                return _ERR_LENGTH
            items.append(it)
            a += it.size
        torque_on = bool(self.get("torque_enable"))
        staged: list[tuple[xt.Item, int]] = []
        for it in items:
            value = it.decode(data[it.address - address:it.address - address + it.size])
            if not it.writable:
                return _ERR_ACCESS
            if it.eeprom and torque_on:
                return _ERR_ACCESS
            if it.name in _GOALS and self.get("bus_watchdog") == -1:
                return _ERR_RANGE
            if it.name == "bus_watchdog" and value == -1:
                return _ERR_RANGE
            if it.lo is not None and it.hi is not None and not it.lo <= value <= it.hi:
                return _ERR_RANGE
            if it.name == "operating_mode" and value not in _VALID_MODES:
                return _ERR_RANGE
            if it.name == "goal_pwm" and abs(value) > self.get("pwm_limit"):
                return _ERR_LIMIT
            if it.name == "torque_enable" and value == 1 and self._latched:
                return _ERR_RESULT_FAIL
            staged.append((it, value))
        for it, value in staged:
            before = self.get(it.name)
            self.set(it.name, value)
            if it.name == "operating_mode" and value != before:
                self.set("goal_pwm", self.get("pwm_limit"))  # e-manual: Goal PWM reset to PWM Limit
        return 0


class SimXL430Bus(ServedDevice):
    """Servos sharing one pty (module docstring).

    ids           servo IDs
    realtime      physics and the watchdog follow the wall clock; False: only ``advance(dt)``
    model_number  per-ID overrides {id: model} (e.g. a wrong servo on the bus)
    **servo_kw    passed to every ``SimXL430``
    """

    tick_s = 0.002
    thread_name = "xl430-bus"

    def __init__(self, ids: Sequence[int] = DEFAULT_IDS, *, realtime: bool = True,
                 model_number: dict[int, int] | None = None, **servo_kw: float) -> None:
        models = model_number or {}
        self.servos = [SimXL430(i, model_number=models.get(i, xt.MODEL_NUMBER_XL430_W250), **servo_kw)
                       for i in ids]
        self.realtime = bool(realtime)
        self.lock = threading.RLock()
        self.endpoint = PtyEndpoint()
        self.path = self.endpoint.path
        self._buf = bytearray()
        self._buf_since = 0.0
        self._clock = 0.0
        self._last_wall: float | None = None
        self.stats = {"rx_bytes": 0, "packets": 0, "crc_errors": 0, "discarded_bytes": 0,
                      "status_packets": 0, "sync_writes": 0}
        #: called (serving thread, ``lock`` held) after every SYNC WRITE: a lockstep bridge pairs
        #: the driver's writes with the exchanges they answer (``sim.devices.bridge``)
        self.on_sync_write: Callable[[], None] | None = None
        self._thread: DeviceThread | None = None

    # --- life -----------------------------------------------------------------------------------------



    def servo(self, servo_id: int) -> SimXL430:
        for s in self.servos:
            if s.servo_id == servo_id:
                return s
        raise KeyError(f"no simulated servo with ID {servo_id}")

    def advance(self, dt: float) -> None:
        """Step every servo by ``dt`` [s] (the clock of a lockstep plant; any mode)."""
        with self.lock:
            self._clock += dt
            for s in self.servos:
                s.step(dt, self._clock)

    def inject_garbage(self, data: bytes) -> None:
        """Write raw bytes to the driver (line noise)."""
        with self.lock:
            self.endpoint.write(bytes(data))

    # --- serving -------------------------------------------------------------------------------------
    def _on_tick(self, now: float) -> None:
        self._advance_wall(now)

    def _on_bytes(self, data: bytes, now: float) -> None:
        with self.lock:
            self.stats["rx_bytes"] += len(data)
            if not self._buf:
                self._buf_since = now
            self._buf.extend(data)
            self._parse(now)

    def _parse(self, now: float) -> None:
        buf = self._buf
        while True:
            i = buf.find(b"\xff\xff\xfd")
            while i >= 0 and i + 3 < len(buf) and buf[i + 3] == 0xFD:  # stuffed, not a header
                i = buf.find(b"\xff\xff\xfd", i + 1)
            if i < 0:
                keep = 2 if buf.endswith(b"\xff\xff") else 1 if buf.endswith(b"\xff") else 0
                self.stats["discarded_bytes"] += len(buf) - keep
                del buf[:len(buf) - keep]
                return
            if i > 0:
                self.stats["discarded_bytes"] += i
                del buf[:i]
            if len(buf) < 7:
                return
            total = 7 + (buf[5] | buf[6] << 8)
            if buf[3] != 0x00 or total < 10:
                del buf[:1]
                continue
            if len(buf) < total:
                if now - self._buf_since > 0.05:  # a stale partial packet: resynchronise
                    del buf[:1]
                    continue
                return
            pkt = list(buf[:total])
            del buf[:total]
            self._buf_since = now
            crc = pkt[-2] | pkt[-1] << 8
            if _PH.updateCRC(0, pkt, total - 2) != crc:
                self.stats["crc_errors"] += 1
                self._crc_error(pkt[4])
                continue
            pkt = _PH.removeStuffing(pkt)
            length = pkt[5] | pkt[6] << 8
            self.stats["packets"] += 1
            self._dispatch(pkt[4], pkt[7], bytes(pkt[8:8 + length - 3]))

    def _listening(self, sid: int) -> SimXL430 | None:
        for s in self.servos:
            if s.servo_id == sid and not s.silent:
                return s
        return None

    def _crc_error(self, sid: int) -> None:
        s = self._listening(sid)
        if s is not None and sid != _BROADCAST and s.get("status_return_level") >= 2:
            self._reply(s, _ERR_CRC, b"")

    def _dispatch(self, sid: int, inst: int, params: bytes) -> None:
        clk = self._clock
        listeners = [s for s in self.servos if not s.silent]
        if sid == _BROADCAST:
            targets = listeners
        else:
            s = self._listening(sid)
            targets = [s] if s is not None else []
        for s in targets:
            s.feed(clk)
        if inst == _INST_PING:
            for s in sorted(targets, key=lambda x: x.servo_id):
                self._reply(s, 0, bytes([s.get("model_number") & 0xFF, s.get("model_number") >> 8,
                                         s.get("firmware_version")]))
        elif inst == _INST_READ:
            if sid == _BROADCAST or not targets or len(params) != 4:
                if targets and sid != _BROADCAST:
                    self._reply(targets[0], _ERR_LENGTH, b"")
                return
            s = targets[0]
            err, data = s.read(params[0] | params[1] << 8, params[2] | params[3] << 8, clk)
            if s.get("status_return_level") >= 1:
                self._reply(s, err, data)
        elif inst == _INST_WRITE:
            if len(params) < 3:
                for s in targets if sid != _BROADCAST else []:
                    self._reply(s, _ERR_LENGTH, b"")
                return
            addr = params[0] | params[1] << 8
            for s in targets:
                err = s.write(addr, params[2:], clk)
                if sid != _BROADCAST and s.get("status_return_level") >= 2:
                    self._reply(s, err, b"")
        elif inst in (_INST_SYNC_READ, _INST_FAST_SYNC_READ):
            if sid != _BROADCAST or len(params) < 5:
                return
            addr, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            order = [self._listening(i) for i in params[4:]]
            if inst == _INST_SYNC_READ:
                for s in order:
                    if s is not None and s.get("status_return_level") >= 1:
                        err, data = s.read(addr, length, clk)
                        self._reply(s, err, data if not err else b"")
            else:
                self._fast_reply(order, addr, length, clk, expected=len(params) - 4)
        elif inst == _INST_SYNC_WRITE:
            if sid != _BROADCAST or len(params) < 4:
                return
            addr, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            body = params[4:]
            step = 1 + length
            for o in range(0, len(body) - step + 1, step):
                s = self._listening(body[o])
                if s is not None:
                    s.write(addr, body[o + 1:o + step], clk)
            self.stats["sync_writes"] += 1
            if self.on_sync_write is not None:
                self.on_sync_write()
        elif inst == _INST_REBOOT:
            for s in targets if sid != _BROADCAST else []:
                self._reply(s, 0, b"")
                s._reset_ram()
        elif inst == _INST_FACTORY_RESET:
            for s in targets if sid != _BROADCAST else []:
                if s.get("torque_enable"):
                    self._reply(s, _ERR_ACCESS, b"")
                    continue
                option = params[0] if params else 0xFF
                self._reply(s, 0, b"")
                s._factory(keep_id=s.servo_id if option in (0x01, 0x02) else None)
        else:
            for s in targets if sid != _BROADCAST else []:
                self._reply(s, _ERR_INSTRUCTION, b"")

    def _error_byte(self, s: SimXL430, err: int) -> int:
        return err | (xt.STATUS_ALERT if s.hardware_error() else 0)

    def _reply(self, s: SimXL430, err: int, params: bytes) -> None:
        delay = s.get("return_delay_time") * xt.RETURN_DELAY_UNIT_US * 1e-6
        if delay > 0.0:
            time.sleep(delay)
        length = len(params) + 4
        pkt = [0xFF, 0xFF, 0xFD, 0x00, s.servo_id, length & 0xFF, length >> 8, _INST_STATUS,
               self._error_byte(s, err), *params, 0, 0]
        pkt = _PH.addStuffing(pkt)
        crc = _PH.updateCRC(0, pkt, len(pkt) - 2)
        pkt[-2], pkt[-1] = crc & 0xFF, crc >> 8
        self._send(s, pkt, 9)

    def _fast_reply(self, order: list[SimXL430 | None], addr: int, length: int, clk: float,
                    expected: int) -> None:
        """One status packet for all (Protocol 2.0 FAST SYNC READ as dynamixel_sdk frames it):
        header with ID 0xFE and the length of all ``expected`` slots, then per servo ERR, ID, data
        and the CRC of everything so far; the last slot's CRC closes the packet. A silent servo
        leaves its slot out, so the packet ends short, as on a real bus."""
        present = [s for s in order if s is not None]
        if not present:
            return
        first = present[0]
        delay = first.get("return_delay_time") * xt.RETURN_DELAY_UNIT_US * 1e-6
        if delay > 0.0:
            time.sleep(delay)
        total_len = 1 + expected * (length + 4)
        pkt = [0xFF, 0xFF, 0xFD, 0x00, _BROADCAST, total_len & 0xFF, total_len >> 8, _INST_STATUS]
        corrupt_at = None
        crc = _PH.updateCRC(0, pkt, len(pkt))
        for s in present:
            err, data = s.read(addr, length, clk)
            if err:
                data = bytes(length)
            start = len(pkt)
            slot = [self._error_byte(s, err), s.servo_id, *data]
            crc = _PH.updateCRC(crc, slot, len(slot))  # CRC of everything so far
            pkt += slot
            pkt += [crc & 0xFF, crc >> 8]
            crc = _PH.updateCRC(crc, pkt[-2:], 2)
            s.tx_packets += 1
            if s._corrupt > 0 and corrupt_at is None:
                s._corrupt -= 1
                corrupt_at = start + 2 if length else start
        if corrupt_at is not None:
            pkt[corrupt_at] ^= 0x01
        self.stats["status_packets"] += 1
        self.endpoint.write(bytes(pkt))

    def _send(self, s: SimXL430, pkt: list[int], corrupt_at: int) -> None:
        if s._corrupt > 0:
            s._corrupt -= 1
            pkt[min(corrupt_at, len(pkt) - 3)] ^= 0x01
        s.tx_packets += 1
        self.stats["status_packets"] += 1
        self.endpoint.write(bytes(pkt))
