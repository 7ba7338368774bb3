"""Driver for the six Dynamixel XL430-W250-T gimbal servos (Protocol 2.0, one half-duplex bus).

The port, set-up's instruction/status packets, their CRC and byte stuffing are the official
``dynamixel_sdk``'s (PortHandler, Protocol2PacketHandler, GroupSyncWrite, GroupSyncRead). The
cycle's own packets (the SYNC WRITE of Goal PWM, the FAST SYNC READ and its status) are built and
parsed by ``flightstack.hal.protocol2``'s compiled kernels in buffers allocated once, and written
and read on the port's file descriptor (``codec="compiled"``, the default; the SDK's are the
oracle, and ``codec="sdk"`` keeps them in the cycle too); the plain SYNC READ fallback is the SDK's.
This module adds what the vehicle needs on top:

* ``identify``: PING every servo, refuse anything whose Model Number(0) is not 1060 (XL430-W250).
* ``configure``: with torque off: Return Delay Time(9) 0, Operating Mode(11) 16 (PWM), PWM
  Limit(36), temperature and voltage limits, Shutdown(63), the indirect-address block that makes
  the cycle's feedback one contiguous read (Indirect Address 1..18 -> Indirect Data 1..18 at 224),
  and Bus Watchdog(98).
* ``cycle(tau)``: one SYNC WRITE of Goal PWM(100) to all six, then one (FAST) SYNC READ of
  position, velocity, PWM, load, input voltage, temperature, hardware error status, torque enable
  and bus watchdog from all six; faults are evaluated from what came back. Nothing raises out of
  the cycle: faults are latched and listed by ``faults()``.

Torque to PWM (the XL430 has no current mode). In PWM mode Goal PWM(100) sets the motor's duty
cycle d = PWM / 885. Model: a DC motor behind the gearbox, linear in duty and speed, referred to
the output shaft (the datasheet's torque-speed line):

    tau = tau_stall (V / V_nom) d - tau_stall omega / omega_0,   so
    PWM = 885 (tau / tau_stall + omega / omega_0) (V_nom / V),  clipped to +-PWM Limit(36)

with tau_stall = 1.4 N m and omega_0 = 57 rev/min at V_nom = 11.1 V (``flightstack.model.XL430``),
V the servo's measured input voltage. Assumptions: the motor is linear (constant torque constant
and resistance, no saturation, winding inductance neglected: electrical time constant << the
cycle); no friction or gear losses beyond what the datasheet line already contains (the line's
torque/current ratio 1.077 N m/A against its back-EMF 1.86 V s/rad says the gear train passes about
58 %; static friction and backlash are not modelled); stall torque scales with V (true to 1 % at
12 V, 13 % optimistic at 9 V); omega is the servo's own last reported velocity (0.229 rev/min
counts, one cycle old) unless the caller passes the gimbal-axis rates. The torque reaching the
gimbal is also reduced by the gear train's reflected rotor inertia times the axis acceleration,
which this map does not know.

Faults (``faults()``, latched until ``clear_faults``; counted in reads, which are cycles when
``read_every`` is 1):

* ``no_response``: ``miss_limit`` (2) consecutive reads without a valid status from a servo (a
  silent servo, or every packet of it corrupted) -> raised at the 2nd read. A read with a silent
  servo lasts its wire time plus about two receive timeouts (the fast read fails, the same-cycle
  plain SYNC READ waits the missing status out): about 2 x (0.5 + 2 latency_ms) ms (the measured
  time is in docs/measured.md, "The hardware HAL").
* ``hardware_error`` (Alert bit or Hardware Error Status), ``overheat`` (>= overheat_c, 70 degC by
  default, below the servo's own 72 degC shutdown), ``torque_off`` (a shutdown took the torque),
  ``bus_watchdog`` (the servo stopped itself): at the first read that shows it (0.4-0.6 ms).
* ``brownout`` / ``overvoltage``: 2 consecutive reads outside the window (one bad sample is not a
  brown-out).
* a corrupted status packet is counted (``stats["corrupt"]``) and is a miss for that servo in
  that read; ``bus_error``: the port itself failed.

The cycle never raises; set-up calls (open, identify, configure, enable) raise DynamixelError
subclasses with the servo named. The driver is not thread-safe: one thread cycles it.

Bus budget: see ``bus_budget`` (numbers in its docstring).

Frames: servo k drives gimbal axis k of ``ids`` = (TA1 outer, TA1 inner, TA2 outer, ...), the
outer axis along leg i (``flightstack.model.gimbal_axes``), the inner axis perpendicular to it
and to the propeller axis. ``signs[k]`` maps the servo's CCW-positive direction to the gimbal
axis' positive direction (Drive Mode(10)'s reverse bit inverts only position on the XL430, not
PWM, so the sign is applied here); ``zero_counts[k]`` is the servo position at gimbal angle 0.
"""

from __future__ import annotations

import math
import os
import select
import struct
import termios
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from dynamixel_sdk import (
    BROADCAST_ID,
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    PKT_ERROR,
    PKT_ID,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from flightstack import xl430_table as xt
from flightstack.hal import protocol2 as p2
from flightstack.model import XL430

__all__ = [
    "warm_kernels",
    "DEFAULT_IDS",
    "READ_FIELDS",
    "READ_LEN",
    "READ_ADDRESS",
    "DynamixelError",
    "DynamixelIdentifyError",
    "DynamixelConfigError",
    "ServoInfo",
    "ServoFault",
    "ServoReadings",
    "TorqueMap",
    "BusBudget",
    "bus_budget",
    "XL430Driver",
    "FAULT_KINDS",
]

#: Servo IDs 10 i + j: TA i = 1, 2, 3, axis j = 1 (outer, along the leg), 2 (inner).
DEFAULT_IDS: tuple[int, ...] = (11, 12, 21, 22, 31, 32)

#: Fields of the cycle's feedback, in the order of Indirect Data 1.. (struct format '<iihhHBBBb').
READ_FIELDS: tuple[str, ...] = (
    "present_position",
    "present_velocity",
    "present_pwm",
    "present_load",
    "present_input_voltage",
    "present_temperature",
    "hardware_error_status",
    "torque_enable",
    "bus_watchdog",
)
_READ_STRUCT = struct.Struct("<iihhHBBBb")
READ_LEN = _READ_STRUCT.size  # 18 bytes per servo
#: Indirect Data 1 (e-manual "Indirect Address, Indirect Data"): the cycle reads here.
READ_ADDRESS = xt.item("indirect_data_1").address
_INDIRECT_ADDRESS_1 = xt.item("indirect_address_1").address

_GOAL_PWM = xt.item("goal_pwm")
_TORQUE_ENABLE = xt.item("torque_enable")
_RAD_PER_COUNT = 2.0 * math.pi / xt.PULSES_PER_REV
_RADS_PER_VEL_COUNT = xt.VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0

#: Fault kinds ``faults()`` can report.
FAULT_KINDS = (
    "no_response",  # no valid status packet for ``miss_limit`` consecutive reads
    "hardware_error",  # Alert bit or Hardware Error Status(70) != 0
    "overheat",  # Present Temperature(146) >= overheat_c
    "brownout",  # Present Input Voltage(144) < brownout_v for 2 consecutive reads
    "overvoltage",  # Present Input Voltage(144) > overvoltage_v for 2 consecutive reads
    "torque_off",  # Torque Enable(64) read 0 while the driver had it enabled (a shutdown)
    "bus_watchdog",  # Bus Watchdog(98) read -1: the servo stopped itself for lack of packets
    "bus_error",  # the port itself failed (write error, exception in the SDK)
)


class DynamixelError(RuntimeError):
    """A setup-time failure of the servo bus (raised by open/identify/configure/enable only)."""


class DynamixelIdentifyError(DynamixelError):
    """A servo did not answer PING, or is not an XL430-W250 (Model Number(0) != 1060)."""


class DynamixelConfigError(DynamixelError):
    """A configuration write was refused or not acknowledged."""


@dataclass(frozen=True)
class ServoInfo:
    """What PING and a READ of Firmware Version(6) returned."""

    servo_id: int
    model_number: int
    firmware_version: int


@dataclass
class ServoFault:
    """A latched servo fault.

    kind     one of ``FAULT_KINDS``
    detail   human-readable cause (hardware error bit names, the temperature, ...)
    cycle    the driver's read-cycle count when it was raised
    time     time.monotonic() when it was raised [s]
    """

    servo_id: int
    kind: str
    detail: str
    cycle: int
    time: float


@dataclass
class ServoReadings:
    """The latest feedback of the six servos, arrays in ``ids`` order, gimbal-axis sign applied.

    angle        gimbal angle (sign (counts - zero) 2 pi / 4096) [rad]
    rate         gimbal-axis rate (Present Velocity, 0.229 rev/min counts) [rad/s]
    pwm          Present PWM(124) in the gimbal-axis sign [counts, 885 = 100 %]
    load         Present Load(126) in the gimbal-axis sign [% of maximum output]
    voltage      Present Input Voltage(144) [V]
    temperature  Present Temperature(146) [degC]
    hw_error     Hardware Error Status(70) bits
    torque_on    Torque Enable(64)
    watchdog     Bus Watchdog(98) (-1: tripped)
    fresh        True where this cycle's read returned a valid status for that servo
    stamp        time.monotonic() of each servo's latest valid status [s]
    pwm_command  the Goal PWM written this cycle, gimbal-axis sign [counts]
    """

    n: int
    angle: np.ndarray = field(init=False)
    rate: np.ndarray = field(init=False)
    pwm: np.ndarray = field(init=False)
    load: np.ndarray = field(init=False)
    voltage: np.ndarray = field(init=False)
    temperature: np.ndarray = field(init=False)
    hw_error: np.ndarray = field(init=False)
    torque_on: np.ndarray = field(init=False)
    watchdog: np.ndarray = field(init=False)
    fresh: np.ndarray = field(init=False)
    stamp: np.ndarray = field(init=False)
    pwm_command: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        self.angle = np.zeros(n)
        self.rate = np.zeros(n)
        self.pwm = np.zeros(n)
        self.load = np.zeros(n)
        self.voltage = np.full(n, np.nan)
        self.temperature = np.full(n, np.nan)
        self.hw_error = np.zeros(n, dtype=np.int64)
        self.torque_on = np.zeros(n, dtype=bool)
        self.watchdog = np.zeros(n, dtype=np.int64)
        self.fresh = np.zeros(n, dtype=bool)
        self.stamp = np.full(n, -np.inf)
        self.pwm_command = np.zeros(n, dtype=np.int64)


@dataclass(frozen=True)
class TorqueMap:
    """Gimbal-axis torque <-> Goal PWM through the XL430's torque-speed line (module docstring).

    stall_torque   tau_stall at v_nominal [N m]
    no_load_speed  omega_0 at v_nominal [rad/s]
    v_nominal      supply voltage of the datasheet point [V]
    pwm_full       Goal PWM of 100 % duty [counts] (PWM Limit(36) maximum, 885)
    pwm_limit      the configured PWM Limit(36) [counts]: commands are clipped to +-pwm_limit
    v_floor        measured voltages below this are not compensated further [V] (the XL430's
                   minimum input voltage, 6.5 V)
    """

    stall_torque: float = XL430().stall_torque
    no_load_speed: float = XL430().no_load_speed
    v_nominal: float = XL430().supply_voltage
    pwm_full: int = xt.PWM_FULL_SCALE
    pwm_limit: int = xt.PWM_FULL_SCALE
    v_floor: float = 6.5

    def pwm(self, tau: np.ndarray, omega: np.ndarray, voltage: np.ndarray | float) -> np.ndarray:
        """Goal PWM [counts] (int64, clipped) for torque ``tau`` [N m] at speed ``omega`` [rad/s]
        with supply ``voltage`` [V] (NaN or missing readings use ``v_nominal``)."""
        v = np.asarray(voltage, dtype=float)
        v = np.where(np.isfinite(v), np.maximum(v, self.v_floor), self.v_nominal)
        duty = (np.asarray(tau, float) / self.stall_torque + np.asarray(omega, float) / self.no_load_speed)
        duty = duty * (self.v_nominal / v)
        out = np.rint(duty * self.pwm_full)
        return np.clip(out, -self.pwm_limit, self.pwm_limit).astype(np.int64)

    def torque(self, pwm: np.ndarray, omega: np.ndarray, voltage: np.ndarray | float) -> np.ndarray:
        """The model's output torque [N m] for Goal PWM ``pwm`` [counts] at ``omega`` [rad/s]."""
        v = np.asarray(voltage, dtype=float)
        v = np.where(np.isfinite(v), v, self.v_nominal)
        duty = np.asarray(pwm, float) / self.pwm_full
        return self.stall_torque * (duty * v / self.v_nominal - np.asarray(omega, float) / self.no_load_speed)


# ------------------------------------------------------------------------------------------------
# Bus budget
# ------------------------------------------------------------------------------------------------
# Protocol 2.0 packet sizes (e-manual "Protocol 2.0": Instruction Packet, Status Packet, Sync Read,
# Sync Write; Fast Sync Read as dynamixel_sdk's Protocol2PacketHandler frames it):
#   instruction header FF FF FD 00 | ID | LEN_L LEN_H | INST = 8 bytes, CRC 2 bytes
#   SYNC WRITE  : 8 + 4 (address, length) + n (1 + L) + 2 = 14 + n (1 + L)
#   SYNC READ   : 8 + 4 + n + 2 = 14 + n; then n status packets of 11 + L each
#                 (header 4, ID, LEN 2, INST 0x55, ERR, L data, CRC 2)
#   FAST SYNC RD: same request (INST 0x8A); one status packet 8 + n (ERR, ID, L data, CRC 2)
# One UART byte is 10 bit times (8N1, e-manual "TTL Half Duplex ... 8bit, 1stop, No Parity").
_HDR = 8
_CRC = 2


@dataclass(frozen=True)
class BusBudget:
    """Bytes and time of one servo cycle on the bus (``bus_budget``). Times in microseconds."""

    baudrate: int
    n_servos: int
    read_len: int
    fast: bool
    write_bytes: int
    request_bytes: int
    reply_bytes: int
    byte_us: float
    wire_us: float
    gap_us: float

    @property
    def total_bytes(self) -> int:
        return self.write_bytes + self.request_bytes + self.reply_bytes

    @property
    def cycle_us(self) -> float:
        """Write + read, wire time plus gaps [us]."""
        return self.wire_us + self.gap_us

    @property
    def write_us(self) -> float:
        """The SYNC WRITE alone [us] (a write-only cycle)."""
        return self.write_bytes * self.byte_us

    @property
    def max_rate_hz(self) -> float:
        """Write + read cycles per second the bus carries at 100 % load."""
        return 1e6 / self.cycle_us


def bus_budget(baudrate: int = 4_500_000, n_servos: int = 6, *, write_len: int = 2,
               read_len: int = READ_LEN, fast: bool = True, return_delay_us: float = 0.0,
               device_us: float = 0.0, host_turnaround_us: float = 0.0) -> BusBudget:
    """Bus time of one cycle: SYNC WRITE of ``write_len`` bytes to ``n_servos``, then a SYNC READ
    (``fast``: FAST SYNC READ) of ``read_len`` bytes from each.

    Gaps: each status packet (each slot of a fast reply) waits ``device_us`` of servo-side
    processing, the first (every one, in a plain sync read) also Return Delay Time(9)
    ``return_delay_us``; ``host_turnaround_us`` is paid once per read (the host's RX turnaround:
    ~0 on a native UART with a direction pin, one USB (micro)frame or the FTDI latency timer on a
    USB adapter such as the U2D2). The device-side figure is not documented by ROBOTIS: it is an
    assumption the caller states.

    With this driver's layout (write 2, read 18 bytes, 6 servos) the bytes are: SYNC WRITE 32,
    SYNC READ request 20, replies 140 (fast) or 174 (plain): 192 / 226 bytes a cycle. At 4.5 Mbps
    (2.222 us/byte) that is 427 us fast / 502 us plain of wire time, at most 2.34 / 1.99 kHz with
    no gaps at all; with an assumed 20 us of servo processing per status and no host turnaround
    547 / 622 us (1.83 / 1.61 kHz); a USB adapter's turnaround (~250 us) brings it to ~1.25 kHz.
    At 4 Mbps (the SDK's own maximum) 480 / 565 us wire. A SYNC WRITE alone is 71 us (14 kHz).
    So write + full read does not fit the 2 kHz vectoring period (500 us) with any margin, and
    nothing near the gimbal option's 5 kHz (200 us): writes every cycle with the read decimated
    (``read_every=2``: 2 x 71 + 547 = 689 us per 1 ms, 69 % load) carry 2 kHz commands with 1 kHz
    feedback; 5 kHz writes (36 % load) leave 129 us per slot, room for one servo's plain READ
    (43 bytes, 96 us + processing) per slot at best.
    """
    if baudrate <= 0 or n_servos <= 0:
        raise ValueError("bus_budget: baudrate and n_servos must be positive")
    write_bytes = 14 + n_servos * (1 + write_len)
    request_bytes = 14 + n_servos
    if fast:
        reply_bytes = _HDR + n_servos * (read_len + 2 + _CRC)
        gap = return_delay_us + n_servos * device_us + host_turnaround_us
    else:
        reply_bytes = n_servos * (11 + read_len)
        gap = n_servos * (return_delay_us + device_us) + host_turnaround_us
    byte_us = 10.0 * 1e6 / baudrate
    wire = (write_bytes + request_bytes + reply_bytes) * byte_us
    return BusBudget(baudrate, n_servos, read_len, fast, write_bytes, request_bytes, reply_bytes,
                     byte_us, wire, gap)


# ------------------------------------------------------------------------------------------------
# The compiled cycle: Goal PWM -> SYNC WRITE, FAST SYNC READ slots -> readings
# ------------------------------------------------------------------------------------------------
@nb.njit(cache=True, nogil=True)
def _write_kernel(tau: np.ndarray, omega: np.ndarray, voltage: np.ndarray, enabled: bool,
                  stall: float, w0: float, v_nom: float, v_floor: float, full: float, limit: int,
                  signs: np.ndarray, ids: np.ndarray, pwm_out: np.ndarray, data: np.ndarray,
                  tx: np.ndarray, tmp: np.ndarray) -> int:
    """``TorqueMap.pwm`` (same operations, so the same integers) into ``pwm_out``, then the SYNC
    WRITE of Goal PWM(100) with the servo signs into ``tx``; returns its length [bytes]."""
    for k in range(tau.shape[0]):
        if enabled:
            v = voltage[k]
            v = max(v, v_floor) if np.isfinite(v) else v_nom
            duty = tau[k] / stall + omega[k] / w0
            duty = duty * (v_nom / v)
            out = np.rint(duty * full)
            out = min(max(out, -limit), limit)
            pwm_out[k] = np.int64(out)
        else:
            pwm_out[k] = 0
    p2.pack_goal_pwm(pwm_out, signs, data)
    return p2.build_sync_write(tx, tmp, 100, ids, data)


@nb.njit(cache=True, nogil=True)
def _decode_kernel(rdata: np.ndarray, got: np.ndarray, err: np.ndarray, signs: np.ndarray,
                   zero: np.ndarray, angle: np.ndarray, rate: np.ndarray, pwm: np.ndarray,
                   load: np.ndarray, voltage: np.ndarray, temperature: np.ndarray,
                   hw_error: np.ndarray, torque_on: np.ndarray, watchdog: np.ndarray,
                   fresh: np.ndarray, status_err: np.ndarray, rad_per_count: float,
                   rads_per_vel: float, load_unit: float, volt_unit: float) -> int:
    """``XL430Driver._store`` of every servo with ``got[k]`` (the '<iihhHBBBb' fields of
    READ_FIELDS, gimbal-axis sign applied); returns how many carried a status error."""
    n_err = 0
    for k in range(rdata.shape[0]):
        if not got[k]:
            continue
        d = rdata[k]
        pos = np.int64(d[0]) | (np.int64(d[1]) << 8) | (np.int64(d[2]) << 16) | (np.int64(d[3]) << 24)
        vel = np.int64(d[4]) | (np.int64(d[5]) << 8) | (np.int64(d[6]) << 16) | (np.int64(d[7]) << 24)
        pw = np.int64(d[8]) | (np.int64(d[9]) << 8)
        ld = np.int64(d[10]) | (np.int64(d[11]) << 8)
        pos = pos - (1 << 32) if pos >= (1 << 31) else pos
        vel = vel - (1 << 32) if vel >= (1 << 31) else vel
        pw = pw - (1 << 16) if pw >= (1 << 15) else pw
        ld = ld - (1 << 16) if ld >= (1 << 15) else ld
        volt = np.int64(d[12]) | (np.int64(d[13]) << 8)
        wd = np.int64(d[17])
        wd = wd - 256 if wd >= 128 else wd
        s = signs[k]
        angle[k] = s * (pos - zero[k]) * rad_per_count
        rate[k] = s * vel * rads_per_vel
        pwm[k] = s * pw
        load[k] = s * ld * load_unit
        voltage[k] = volt * volt_unit
        temperature[k] = d[14]
        hw_error[k] = d[15]
        torque_on[k] = d[16] != 0
        watchdog[k] = wd
        fresh[k] = True
        if err[k] & 0x7F:
            n_err += 1
        status_err[k] = err[k]
    return n_err


# ------------------------------------------------------------------------------------------------
# Port
# ------------------------------------------------------------------------------------------------
class _Port(PortHandler):
    """The SDK's PortHandler with three changes, all on the host side:

    * the XL430's baud rates (Baud Rate(8) codes, 4.5 Mbps included; the SDK's list stops at 4 M),
    * a receive timeout of the packet's wire time plus ``latency_ms`` instead of the SDK's fixed
      2 x 16 ms + 2 ms (its LATENCY_TIMER assumes an FTDI adapter at default latency; with that a
      silent servo would stall every cycle by 34 ms),
    * waiting for bytes in select() instead of spinning on a non-blocking read.
    """

    def __init__(self, port_name: str, latency_ms: float) -> None:
        super().__init__(port_name)
        self.latency_ms = float(latency_ms)

    def getCFlagBaud(self, baudrate: int) -> int:
        return baudrate if baudrate in xt.BAUD_RATE_CODE else -1

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_ms

    def readPort(self, length: int) -> bytes:
        data = self.ser.read(length)
        if data:
            return data
        remaining_ms = self.packet_timeout - self.getTimeSinceStart()
        if remaining_ms > 0.0:
            select.select([self.ser.fileno()], [], [], min(remaining_ms, 5.0) * 1e-3)
            return self.ser.read(length)
        return b""


# ------------------------------------------------------------------------------------------------
# Driver
# ------------------------------------------------------------------------------------------------
class XL430Driver:
    """The six gimbal servos on one Protocol 2.0 bus (module docstring).

    port          serial device (a U2D2, a native UART, or a simulated bus' pty)
    ids           servo IDs in gimbal-axis order (TA1 outer, TA1 inner, TA2 outer, ...)
    baudrate      bus speed [bit/s], one of the Baud Rate(8) values; the servos must already be
                  at it (this driver does not change Baud Rate(8))
    signs         +-1 per servo: servo CCW-positive -> gimbal-axis positive
    zero_counts   Present Position(132) at gimbal angle 0, per servo [pulse]
    read_mode     "fast" (FAST SYNC READ, one status packet; falls back to a plain SYNC READ for
                  ``fast_retry`` reads after any failure, to see which servo failed) or "sync"
    read_every    read feedback every n-th cycle (1: every cycle); writes happen every cycle
    latency_ms    receive timeout beyond the packet's wire time [ms]: the adapter's latency
                  (a U2D2's FTDI latency timer, set it to 1 ms) plus scheduling margin
    watchdog_ms   Bus Watchdog(98) [ms] (rounded up to 20 ms units; 0 disables)
    miss_limit    consecutive reads without a valid status that raise ``no_response``
    overheat_c    Present Temperature at or above which ``overheat`` is raised [degC]
    brownout_v, overvoltage_v   input-voltage window [V]; 2 consecutive reads outside raise
    temperature_limit_c  Temperature Limit(31) written to the servos [degC]
    pwm_limit     PWM Limit(36) written to the servos [counts]
    torque_map    torque <-> PWM model (``TorqueMap``)
    codec         "compiled" (the cycle's SYNC WRITE and FAST SYNC READ built and parsed by
                  ``flightstack.hal.protocol2`` in preallocated buffers, written and read on the
                  port's file descriptor) or "sdk" (dynamixel_sdk's GroupSyncWrite/GroupSyncRead
                  for those too); set-up and the plain SYNC READ fallback use the SDK either way
    """

    def __init__(self, port: str, ids: Sequence[int] = DEFAULT_IDS, *, baudrate: int = 4_500_000,
                 signs: Sequence[int] | None = None, zero_counts: Sequence[int] | None = None,
                 read_mode: str = "fast", read_every: int = 1, fast_retry: int = 50,
                 latency_ms: float = 2.0, watchdog_ms: float = 100.0, miss_limit: int = 2,
                 overheat_c: float = 70.0, brownout_v: float = 9.5, overvoltage_v: float = 13.0,
                 temperature_limit_c: int = 72, pwm_limit: int = xt.PWM_FULL_SCALE,
                 torque_map: TorqueMap | None = None, codec: str = "compiled") -> None:
        if codec not in ("compiled", "sdk"):
            raise ValueError(f"codec: expected 'compiled' or 'sdk', got {codec!r}")
        self.codec = codec
        self.ids = tuple(int(i) for i in ids)
        if len(set(self.ids)) != len(self.ids) or not all(0 <= i <= 252 for i in self.ids):
            raise ValueError(f"ids: expected distinct IDs in 0..252, got {self.ids}")
        if baudrate not in xt.BAUD_RATE_CODE:
            raise ValueError(f"baudrate: {baudrate} is not an XL430 Baud Rate(8) value "
                             f"{sorted(xt.BAUD_RATE_CODE)}")
        if read_mode not in ("fast", "sync"):
            raise ValueError(f"read_mode: expected 'fast' or 'sync', got {read_mode!r}")
        n = len(self.ids)
        self.n = n
        self.port_name = port
        self.baudrate = int(baudrate)
        self.signs = np.array(signs if signs is not None else [1] * n, dtype=float)
        self.zero_counts = np.array(zero_counts if zero_counts is not None else [0] * n, dtype=float)
        if self.signs.shape != (n,) or not np.all(np.abs(self.signs) == 1.0):
            raise ValueError("signs: expected one +-1 per servo")
        if self.zero_counts.shape != (n,):
            raise ValueError("zero_counts: expected one value per servo")
        self.read_mode = read_mode
        self.read_every = max(1, int(read_every))
        self.fast_retry = max(1, int(fast_retry))
        self.latency_ms = float(latency_ms)
        self.watchdog_ms = float(watchdog_ms)
        self.miss_limit = max(1, int(miss_limit))
        self.overheat_c = float(overheat_c)
        self.brownout_v = float(brownout_v)
        self.overvoltage_v = float(overvoltage_v)
        self.temperature_limit_c = int(temperature_limit_c)
        self.pwm_limit = int(pwm_limit)
        self.torque_map = torque_map or TorqueMap(pwm_limit=self.pwm_limit)

        self._port: _Port | None = None
        self._ph = PacketHandler(2.0)
        self._gsw: GroupSyncWrite | None = None
        self._gsr: GroupSyncRead | None = None
        self._index = {sid: k for k, sid in enumerate(self.ids)}
        self.readings = ServoReadings(n)
        self.info: dict[int, ServoInfo] = {}
        self.enabled = False
        self._faults: dict[tuple[int, str], ServoFault] = {}
        self._misses = np.zeros(n, dtype=np.int64)
        self._v_low = np.zeros(n, dtype=np.int64)
        self._v_high = np.zeros(n, dtype=np.int64)
        self._status_err = np.zeros(n, dtype=np.int64)
        self._fast_ok = read_mode == "fast"
        self._fast_hold = 0
        self._cycle = 0
        self._reads = 0
        self.stats: dict[str, float] = {
            "cycles": 0, "reads": 0, "missed": 0, "corrupt": 0, "stray": 0, "status_errors": 0,
            "fast_failures": 0, "fast_short": 0, "bus_errors": 0, "last_cycle_s": 0.0,
            "max_cycle_s": 0.0,
        }
        # the compiled cycle's buffers (``open``), allocated once
        n_tx = p2.max_packet_len(n, max(_GOAL_PWM.size, 1))
        self._ids_u8 = np.array(self.ids, dtype=np.uint8)
        self._tx = np.zeros(n_tx, dtype=np.uint8)
        self._tmp = np.zeros(n_tx, dtype=np.uint8)
        self._tx_view = memoryview(self._tx)
        self._wdata = np.zeros((n, _GOAL_PWM.size), dtype=np.uint8)
        self._pwm = np.zeros(n, dtype=np.int64)
        self._rx = np.zeros(4096, dtype=np.uint8)
        self._rx_view = memoryview(self._rx)
        self._rdata = np.zeros((n, READ_LEN), dtype=np.uint8)
        self._rerr = np.zeros(n, dtype=np.uint8)
        self._got = np.zeros(n, dtype=np.bool_)
        self._fast_req = b""
        self._fast_reply_len = 8 + n * (READ_LEN + 4)
        self._fd = -1
        self._poll: select.poll | None = None

    # --- port ------------------------------------------------------------------------------------
    def open(self) -> XL430Driver:
        """Open the port at ``baudrate``; raises DynamixelError if it cannot."""
        port = _Port(self.port_name, self.latency_ms)
        try:
            ok = port.setBaudRate(self.baudrate)
        except Exception as exc:  # serial.SerialException, OSError
            raise DynamixelError(f"{self.port_name}: cannot open: {exc}") from exc
        if not ok:
            raise DynamixelError(f"{self.port_name}: cannot open at {self.baudrate} bit/s")
        self._port = port
        self._gsw = GroupSyncWrite(port, self._ph, _GOAL_PWM.address, _GOAL_PWM.size)
        for sid in self.ids:
            self._gsw.addParam(sid, [0, 0])
        self._gsr = GroupSyncRead(port, self._ph, READ_ADDRESS, READ_LEN)
        for sid in self.ids:
            self._gsr.addParam(sid)
        m = p2.build_sync_read(self._tx, self._tmp, READ_ADDRESS, READ_LEN, self._ids_u8, True)
        self._fast_req = bytes(self._tx[:m])
        self._fd = port.ser.fileno()
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)
        return self

    def close(self) -> None:
        """Torque off (best effort, broadcast) and close the port."""
        if self._port is None:
            return
        try:
            self.disable()
        except Exception:  # closing must not fail on a dead bus
            pass
        try:
            self._port.closePort()
        finally:
            self._port = None
            self._fd = -1
            self._poll = None

    def __enter__(self) -> XL430Driver:
        if self._port is None:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> _Port:
        if self._port is None:
            raise DynamixelError("the servo port is not open (call open())")
        return self._port

    # --- set-up (may raise) -----------------------------------------------------------------------
    def identify(self, retries: int = 3) -> dict[int, ServoInfo]:
        """PING every servo and read Firmware Version(6).

        Raises DynamixelIdentifyError naming the servo if one does not answer or its Model
        Number(0) is not 1060 (XL430-W250).
        """
        out: dict[int, ServoInfo] = {}
        for sid in self.ids:
            model, res, err = 0, COMM_RX_TIMEOUT, 0
            for _ in range(max(1, retries)):
                model, res, err = self._ph.ping(self.port, sid)
                if res == COMM_SUCCESS:
                    break
            if res != COMM_SUCCESS:
                raise DynamixelIdentifyError(
                    f"servo {sid}: no answer to PING ({self._ph.getTxRxResult(res)})")
            if model != xt.MODEL_NUMBER_XL430_W250:
                raise DynamixelIdentifyError(
                    f"servo {sid}: model number {model}, expected {xt.MODEL_NUMBER_XL430_W250} "
                    f"(XL430-W250); refusing to drive it")
            fw = self._read(sid, "firmware_version")
            out[sid] = ServoInfo(sid, model, fw)
        self.info = out
        return out

    def configure(self) -> None:
        """Write the configuration (module docstring) to every servo, torque off; verify it."""
        indirect = []
        for name in READ_FIELDS:
            it = xt.item(name)
            indirect.extend(range(it.address, it.address + it.size))
        assert len(indirect) == READ_LEN
        block = b"".join(a.to_bytes(2, "little") for a in indirect)
        wd = 0
        if self.watchdog_ms > 0:
            wd = min(127, max(1, math.ceil(self.watchdog_ms / xt.BUS_WATCHDOG_UNIT_MS)))
        for sid in self.ids:
            self._write(sid, "torque_enable", 0)
            self._write(sid, "bus_watchdog", 0)  # clears a watchdog error too
            self._write(sid, "return_delay_time", 0)
            self._write(sid, "operating_mode", xt.OPERATING_MODE["pwm"])
            self._write(sid, "drive_mode", 0)
            self._write(sid, "pwm_limit", self.pwm_limit)
            self._write(sid, "temperature_limit", self.temperature_limit_c)
            self._write(sid, "max_voltage_limit", int(round(self.overvoltage_v / xt.VOLTAGE_UNIT_V)))
            self._write(sid, "min_voltage_limit", int(round(self.brownout_v / xt.VOLTAGE_UNIT_V)))
            self._write(sid, "shutdown", xt.SHUTDOWN_DEFAULT)
            self._write_raw(sid, _INDIRECT_ADDRESS_1, block, "indirect addresses 1..18")
            self._write(sid, "goal_pwm", 0)
            self._write(sid, "bus_watchdog", wd)
            mode = self._read(sid, "operating_mode")
            if mode != xt.OPERATING_MODE["pwm"]:
                raise DynamixelConfigError(f"servo {sid}: Operating Mode reads {mode} after writing 16")
            if self._read_raw(sid, _INDIRECT_ADDRESS_1, len(block), "indirect addresses") != block:
                raise DynamixelConfigError(f"servo {sid}: indirect address block did not verify")

    def enable(self) -> None:
        """Goal PWM 0, then Torque Enable(64) = 1 on every servo, each acknowledged."""
        for sid in self.ids:
            self._write(sid, "goal_pwm", 0)
            self._write(sid, "torque_enable", 1)
        self._misses[:] = 0
        self.enabled = True

    def disable(self) -> None:
        """Goal PWM 0 and Torque Enable(64) = 0 on all servos by broadcast SYNC WRITEs (no status
        needed, so it works with a servo missing)."""
        self.enabled = False
        port = self.port
        zero = GroupSyncWrite(port, self._ph, _GOAL_PWM.address, _GOAL_PWM.size)
        off = GroupSyncWrite(port, self._ph, _TORQUE_ENABLE.address, _TORQUE_ENABLE.size)
        for sid in self.ids:
            zero.addParam(sid, [0, 0])
            off.addParam(sid, [0])
        zero.txPacket()
        off.txPacket()

    def reboot(self, servo_id: int) -> bool:
        """REBOOT one servo (the only way to clear a shutdown, e-manual "Shutdown(63)")."""
        res, _ = self._ph.reboot(self.port, servo_id)
        return res == COMM_SUCCESS

    # --- the cycle (never raises) -----------------------------------------------------------------
    def cycle(self, tau: np.ndarray | Sequence[float], omega: np.ndarray | None = None) -> ServoReadings:
        """Command gimbal-axis torques ``tau`` [N m] ((n,) or (3, 2), ``ids`` order, gimbal-axis
        sign) and read the feedback (every ``read_every``-th call).

        ``omega`` [rad/s], same shape, are the gimbal-axis rates for the torque map; default the
        servos' last reported velocities. Returns ``readings`` (updated in place). With torque
        disabled the command is 0. Faults are latched (``faults()``), never raised.
        """
        t0 = time.perf_counter()
        self._cycle += 1
        self.stats["cycles"] += 1
        r = self.readings
        try:
            if self.codec == "compiled":
                self._write_compiled(tau, omega)
            else:
                self._write_sdk(tau, omega)
            if (self._cycle - 1) % self.read_every == 0:
                self._read_cycle()
        except Exception as exc:  # the SDK or the port raised: report, never escape the cycle
            self._bus_error(f"{type(exc).__name__}: {exc}")
            if self._port is not None:
                self._port.is_using = False
        dt = time.perf_counter() - t0
        self.stats["last_cycle_s"] = dt
        self.stats["max_cycle_s"] = max(self.stats["max_cycle_s"], dt)
        return r

    def faults(self) -> list[ServoFault]:
        """The latched faults, oldest first."""
        return sorted(self._faults.values(), key=lambda f: (f.cycle, f.servo_id, f.kind))

    def clear_faults(self) -> None:
        """Forget latched faults (a fault whose cause persists is raised again on the next read)."""
        self._faults.clear()
        self._misses[:] = 0
        self._v_low[:] = 0
        self._v_high[:] = 0

    def gimbal_angles(self) -> np.ndarray:
        """(n // 2, 2) [outer, inner] gimbal angles per TA [rad] (latest readings)."""
        return self.readings.angle.reshape(-1, 2).copy()

    # --- internals ---------------------------------------------------------------------------------
    def _write_sdk(self, tau, omega) -> None:
        r = self.readings
        if self.enabled:
            t = np.asarray(tau, dtype=float).reshape(self.n)
            w = r.rate if omega is None else np.asarray(omega, dtype=float).reshape(self.n)
            pwm_axis = self.torque_map.pwm(t, w, r.voltage)
        else:
            pwm_axis = np.zeros(self.n, dtype=np.int64)
        r.pwm_command[:] = pwm_axis
        servo_pwm = (pwm_axis * self.signs.astype(np.int64)).tolist()
        gsw = self._gsw
        for sid, p in zip(self.ids, servo_pwm, strict=True):
            p &= 0xFFFF
            gsw.data_dict[sid] = [p & 0xFF, p >> 8]
        gsw.is_param_changed = True
        res = gsw.txPacket()
        if res != COMM_SUCCESS:
            self._bus_error(f"SYNC WRITE failed: {self._ph.getTxRxResult(res)}")

    def _write_compiled(self, tau, omega) -> None:
        r = self.readings
        m = self.torque_map
        t = np.asarray(tau, dtype=float).reshape(self.n)
        w = r.rate if omega is None else np.asarray(omega, dtype=float).reshape(self.n)
        k = _write_kernel(t, w, r.voltage, self.enabled, m.stall_torque, m.no_load_speed, m.v_nominal,
                          m.v_floor, float(m.pwm_full), m.pwm_limit, self.signs, self._ids_u8, self._pwm,
                          self._wdata, self._tx, self._tmp)
        r.pwm_command[:] = self._pwm
        if os.write(self._fd, self._tx_view[:k]) != k:
            self._bus_error("SYNC WRITE: short write")

    def _read_cycle(self) -> None:
        self._reads += 1
        self.stats["reads"] += 1
        r = self.readings
        r.fresh[:] = False
        use_fast = self.read_mode == "fast" and self._fast_ok
        if use_fast:
            ok = self._fast_read_compiled() if self.codec == "compiled" else self._fast_read()
            if not ok:
                self.stats["fast_failures"] += 1
                self._fast_ok = False
                self._fast_hold = self.fast_retry
                r.fresh[:] = False
                self._sync_read()  # same cycle: find out which servo failed
        else:
            self._sync_read()
            if self.read_mode == "fast":
                self._fast_hold -= 1
                if self._fast_hold <= 0 and bool(np.all(r.fresh)):
                    self._fast_ok = True
        self._evaluate()

    def _fast_read_compiled(self) -> bool:
        """FAST SYNC READ on the port's descriptor, parsed by ``protocol2``. A packet that ends
        short (a silent servo) still gives the slots that arrived, each checked by its CRC: those
        servos are fresh and the read counts as done (``fast_short``); a corrupted packet is a
        failure (the caller falls back to a plain SYNC READ)."""
        fd, rx, got = self._fd, self._rx, self._got
        termios.tcflush(fd, termios.TCIFLUSH)  # stale bytes out, as the SDK's clearPort
        if os.write(fd, self._fast_req) != len(self._fast_req):
            self._bus_error("FAST SYNC READ request: short write")
            return False
        port = self.port
        deadline = time.perf_counter() + (port.tx_time_per_byte * self._fast_reply_len
                                          + port.latency_ms) * 1e-3
        got[:] = False
        n, start, res = 0, 0, p2.FRAME_NEED_MORE
        poll = self._poll
        while True:
            res, start, _total = p2.frame_status(rx, 0, n, BROADCAST_ID)
            if res != p2.FRAME_NEED_MORE or n >= rx.size:
                break
            # what has arrived first (the descriptor does not block): a thread that was not
            # scheduled until after its deadline still takes the reply that came in time
            try:
                k = os.readv(fd, [self._rx_view[n:]])
            except BlockingIOError:
                k = 0
            if k > 0:
                n += k
                continue
            wait_ms = (deadline - time.perf_counter()) * 1e3
            if wait_ms <= 0.0:
                break
            poll.poll(wait_ms)
        if res == p2.FRAME_CORRUPT:
            self.stats["corrupt"] += 1
            return False
        if n - start < 8:
            return False
        end = start + _total if res == p2.FRAME_OK else n
        taken = p2.parse_fast_status(rx, start, end - start, self._ids_u8, READ_LEN, self._rdata,
                                     self._rerr, got)
        if taken == 0:
            return False
        r = self.readings
        self.stats["status_errors"] += _decode_kernel(
            self._rdata, got, self._rerr, self.signs, self.zero_counts, r.angle, r.rate, r.pwm, r.load,
            r.voltage, r.temperature, r.hw_error, r.torque_on, r.watchdog, r.fresh, self._status_err,
            _RAD_PER_COUNT, _RADS_PER_VEL_COUNT, xt.LOAD_UNIT_PERCENT, xt.VOLTAGE_UNIT_V)
        r.stamp[got] = time.monotonic()
        if taken < self.n:
            if res == p2.FRAME_OK:  # a complete packet with a slot not for us: corrupt
                self.stats["corrupt"] += 1
                return False
            self.stats["fast_short"] += 1
        return True

    def _sync_read(self) -> None:
        ph, port = self._ph, self.port
        res = self._gsr.txPacket()
        if res != COMM_SUCCESS:
            self._bus_error(f"SYNC READ request failed: {ph.getTxRxResult(res)}")
            return
        pending = set(self.ids)
        while pending:
            rx, res = ph.rxPacket(port, False)
            if res == COMM_SUCCESS:
                sid = rx[PKT_ID]
                # LEN after the SDK's removeStuffing (which leaves the list its stuffed length)
                n_params = (rx[5] | rx[6] << 8) - 4
                if sid in pending and n_params == READ_LEN:
                    self._store(sid, rx[PKT_ERROR], bytes(rx[9:9 + READ_LEN]))
                    pending.discard(sid)
                elif sid in pending:
                    self.stats["corrupt"] += 1
                else:
                    self.stats["stray"] += 1
            elif res == COMM_RX_CORRUPT:
                self.stats["corrupt"] += 1
            else:  # COMM_RX_TIMEOUT: the rest did not answer in time
                break
        port.is_using = False

    def _fast_read(self) -> bool:
        ph, port = self._ph, self.port
        res = self._gsr.fastSyncReadTxPacket()
        if res != COMM_SUCCESS:
            self._bus_error(f"FAST SYNC READ request failed: {ph.getTxRxResult(res)}")
            return False
        rx, res = ph.rxPacket(port, True)
        port.is_using = False
        slot = READ_LEN + 4  # ERR, ID, data, CRC
        if res != COMM_SUCCESS:
            if res == COMM_RX_CORRUPT:
                self.stats["corrupt"] += 1
            return False
        if rx[PKT_ID] != BROADCAST_ID or len(rx) != 8 + self.n * slot:
            self.stats["corrupt"] += 1
            return False
        ids = [rx[8 + k * slot + 1] for k in range(self.n)]
        if sorted(ids) != sorted(self.ids):
            self.stats["corrupt"] += 1
            return False
        raw = bytes(rx)
        for k, sid in enumerate(ids):
            o = 8 + k * slot
            self._store(sid, raw[o], raw[o + 2:o + 2 + READ_LEN])
        return True

    def _store(self, sid: int, error: int, data: bytes) -> None:
        k = self._index[sid]
        pos, vel, pwm, load, volt, temp, hwerr, torque, wd = _READ_STRUCT.unpack(data)
        r = self.readings
        s = self.signs[k]
        r.angle[k] = s * (pos - self.zero_counts[k]) * _RAD_PER_COUNT
        r.rate[k] = s * vel * _RADS_PER_VEL_COUNT
        r.pwm[k] = s * pwm
        r.load[k] = s * load * xt.LOAD_UNIT_PERCENT
        r.voltage[k] = volt * xt.VOLTAGE_UNIT_V
        r.temperature[k] = temp
        r.hw_error[k] = hwerr
        r.torque_on[k] = bool(torque)
        r.watchdog[k] = wd
        r.fresh[k] = True
        r.stamp[k] = time.monotonic()
        if error & 0x7F:
            self.stats["status_errors"] += 1
        self._status_err[k] = error

    def _evaluate(self) -> None:
        r = self.readings
        for k, sid in enumerate(self.ids):
            if not r.fresh[k]:
                self.stats["missed"] += 1
                self._misses[k] += 1
                if self._misses[k] >= self.miss_limit:
                    self._raise(sid, "no_response", f"no valid status for {self._misses[k]} reads")
                continue
            self._misses[k] = 0
            alert = bool(self._status_err[k] & xt.STATUS_ALERT)
            if r.hw_error[k] or alert:
                names = xt.decode_hw_error(int(r.hw_error[k])) or ["alert"]
                self._raise(sid, "hardware_error", ", ".join(names))
            if r.temperature[k] >= self.overheat_c:
                self._raise(sid, "overheat", f"{r.temperature[k]:.0f} degC >= {self.overheat_c:.0f}")
            v = r.voltage[k]
            self._v_low[k] = self._v_low[k] + 1 if v < self.brownout_v else 0
            self._v_high[k] = self._v_high[k] + 1 if v > self.overvoltage_v else 0
            if self._v_low[k] >= 2:
                self._raise(sid, "brownout", f"{v:.1f} V < {self.brownout_v:.1f} V")
            if self._v_high[k] >= 2:
                self._raise(sid, "overvoltage", f"{v:.1f} V > {self.overvoltage_v:.1f} V")
            if self.enabled and not r.torque_on[k]:
                self._raise(sid, "torque_off", "Torque Enable reads 0 (servo shut down)")
            if r.watchdog[k] == -1:
                self._raise(sid, "bus_watchdog", "Bus Watchdog tripped (-1): servo stopped")

    def _raise(self, sid: int, kind: str, detail: str) -> None:
        key = (sid, kind)
        if key not in self._faults:
            self._faults[key] = ServoFault(sid, kind, detail, self._reads, time.monotonic())

    def _bus_error(self, detail: str) -> None:
        self.stats["bus_errors"] += 1
        for sid in self.ids:
            self._raise(sid, "bus_error", detail)

    def _write(self, sid: int, name: str, value: int, retries: int = 3) -> None:
        it = xt.item(name)
        self._write_raw(sid, it.address, it.encode(value), f"{name}={value}", retries)

    def _write_raw(self, sid: int, address: int, data: bytes, what: str, retries: int = 3) -> None:
        res, err = COMM_RX_TIMEOUT, 0
        for _ in range(max(1, retries)):
            res, err = self._ph.writeTxRx(self.port, sid, address, len(data), list(data))
            if res == COMM_SUCCESS:
                break
        if res != COMM_SUCCESS:
            raise DynamixelConfigError(f"servo {sid}: writing {what}: {self._ph.getTxRxResult(res)}")
        if err & 0x7F:
            raise DynamixelConfigError(
                f"servo {sid}: writing {what} refused: {xt.STATUS_ERRORS.get(err & 0x7F, err)}")

    def _read(self, sid: int, name: str, retries: int = 3) -> int:
        it = xt.item(name)
        return it.decode(self._read_raw(sid, it.address, it.size, name, retries))

    def _read_raw(self, sid: int, address: int, length: int, what: str, retries: int = 3) -> bytes:
        data, res, err = [], COMM_RX_TIMEOUT, 0
        for _ in range(max(1, retries)):
            data, res, err = self._ph.readTxRx(self.port, sid, address, length)
            if res == COMM_SUCCESS and len(data) == length:
                break
        if res != COMM_SUCCESS or len(data) != length:
            raise DynamixelError(f"servo {sid}: reading {what}: {self._ph.getTxRxResult(res)}")
        if err & 0x7F:
            raise DynamixelError(f"servo {sid}: reading {what} refused: "
                                 f"{xt.STATUS_ERRORS.get(err & 0x7F, err)}")
        return bytes(data)


def warm_kernels() -> None:
    """Run the compiled cycle's kernels once with the driver's argument types (the warm-up)."""
    d = XL430Driver("/dev/null")
    m = d.torque_map
    r = d.readings
    k = _write_kernel(np.zeros(d.n), np.zeros(d.n), r.voltage, True, m.stall_torque, m.no_load_speed,
                      m.v_nominal, m.v_floor, float(m.pwm_full), m.pwm_limit, d.signs, d._ids_u8, d._pwm,
                      d._wdata, d._tx, d._tmp)
    p2.build_sync_read(d._tx, d._tmp, READ_ADDRESS, READ_LEN, d._ids_u8, True)
    d._rx[:k] = d._tx[:k]
    p2.frame_status(d._rx, 0, k, BROADCAST_ID)
    p2.remove_stuffing(d._rx, 0)
    p2.parse_fast_status(d._rx, 0, k, d._ids_u8, READ_LEN, d._rdata, d._rerr, d._got)
    _decode_kernel(d._rdata, d._got, d._rerr, d.signs, d.zero_counts, r.angle, r.rate, r.pwm, r.load,
                   r.voltage, r.temperature, r.hw_error, r.torque_on, r.watchdog, r.fresh, d._status_err,
                   _RAD_PER_COUNT, _RADS_PER_VEL_COUNT, xt.LOAD_UNIT_PERCENT, xt.VOLTAGE_UNIT_V)
