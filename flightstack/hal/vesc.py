"""VESC UART protocol and a driver for the three reversible spin-motor ESCs.

Framing (VESC firmware ``comm/packet.c``): ``2, len, payload, crc_hi, crc_lo, 3`` for payloads of
1..255 bytes, ``3, len_hi, len_lo, payload, crc_hi, crc_lo, 3`` for 255..65535. The CRC is
CRC-16/XMODEM (CCITT polynomial 0x1021, initial value 0, no reflection, no final XOR) over the
payload, big-endian: here ``binascii.crc_hqx(payload, 0)`` from the standard library (check value
0x31C3 for b"123456789"). The payload's first byte is the command (``COMM_PACKET_ID`` in the
firmware's ``datatypes.h``); numbers are big-endian, scaled as ``comm/commands.c`` scales them:
COMM_SET_CURRENT and COMM_SET_CURRENT_BRAKE int32 mA, COMM_SET_RPM int32 electrical rpm,
COMM_SET_DUTY int32 duty x 1e5; COMM_GET_VALUES answers the fields of ``VALUE_FIELDS``.

Why not pyvesc: its last release (1.0.5) is from 2017; its GetValues layout is fixed to the
firmware 3.x field list, so newer firmware's longer replies (controller id, MOSFET temperatures,
vd/vq, status) are not read; it has no COMM_GET_VALUES_SELECTIVE, no COMM_ALIVE helper, no
stream decoder with resynchronisation counters, and it pulls in an extra CRC package. The framing
is ~60 lines, so it is written here against the firmware source and tested with known frames
(e.g. COMM_GET_VALUES is ``02 01 04 40 84 03``).

Spin torque to current: tau = K_t I with K_t = 60 / (2 pi K_v) [N m/A], K_v the motor's speed
constant [rev/min/V] (VESC's "motor current" is the q-axis current in amplitude-invariant
scaling, for which this is the usual approximation; with VESC Tool's detected flux linkage
lambda [Wb] and p pole pairs, K_t = 1.5 p lambda is the better figure: pass ``kt`` directly).
Default K_v = 900 rev/min/V: K_t = 10.6 mN m/A, hover's 0.086 N m is 8.1 A and the 0.3 N m limit
28 A; at 11.1 V the no-load speed is ~1050 rad/s, above hover's 744 rad/s. An optional no-load
current I_0 [A] (iron loss and bearing friction) is added in the direction of the torque.
Assumptions: torque linear in current (no saturation), ideal FOC current loop.

Safety: nothing runs unless ``arm()`` succeeded; ``disarm()`` stops (brake current while the rotor
turns faster than ``stop_erpm``, then release); a watchdog thread stops every motor when neither
``cycle`` nor ``hold`` came within ``command_timeout_s`` (latched ``command_timeout`` fault, the
driver disarms), and keeps the stop going while nobody cycles; an ESC that sends no telemetry for
``link_timeout_s`` is faulted ``link_lost`` and only gets stop commands (``stop_on_link_loss``);
and the ESC's own timeout (VESC app setting ``timeout_msec``, firmware default 1000 ms: set it to
~100 ms in VESC Tool) releases the motor if this host dies altogether.

UART budget (10 bit times per byte): COMM_SET_CURRENT is a 10-byte frame, COMM_GET_VALUES a 6-byte
request and a 70-byte reply (65-byte payload, firmware 5.x; 6.x appends 9 more). At the VESC's
default 115200 bit/s: 868 us per current command (at most 1.15 kHz, below the 2 kHz vectoring
rate) and 6.1 ms per telemetry reply. At 921600 bit/s (``app_uart_baudrate``; the default here):
109 us per command and 760 us per reply, so 2 kHz commands use 22 % of the TX line and 200 Hz
telemetry 15 % of RX, on each of the three ports (``uart_budget``).
"""

from __future__ import annotations

import binascii
import math
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import serial

__all__ = [
    "COMM_FW_VERSION", "COMM_GET_VALUES", "COMM_SET_DUTY", "COMM_SET_CURRENT",
    "COMM_SET_CURRENT_BRAKE", "COMM_SET_RPM", "COMM_REBOOT", "COMM_ALIVE", "COMM_FORWARD_CAN",
    "COMM_GET_VALUES_SELECTIVE", "FAULT_CODES", "VALUE_FIELDS",
    "crc16", "encode_frame", "FrameDecoder",
    "set_current", "set_current_brake", "set_rpm", "set_duty", "get_values", "get_values_selective",
    "alive", "fw_version", "forward_can", "parse_values", "parse_fw_version", "VescValues",
    "FwVersion", "SpinMotor", "EscReadings", "EscFault", "VescError", "VescEscDriver",
    "uart_budget", "ESC_FAULT_KINDS",
]

# --- COMM_PACKET_ID (firmware datatypes.h) -------------------------------------------------------
COMM_FW_VERSION = 0
COMM_GET_VALUES = 4
COMM_SET_DUTY = 5
COMM_SET_CURRENT = 6
COMM_SET_CURRENT_BRAKE = 7
COMM_SET_RPM = 8
COMM_REBOOT = 29
COMM_ALIVE = 30
COMM_FORWARD_CAN = 34
COMM_GET_VALUES_SELECTIVE = 50

# --- mc_fault_code (firmware datatypes.h) --------------------------------------------------------
FAULT_CODES: dict[int, str] = {
    0: "none", 1: "over_voltage", 2: "under_voltage", 3: "drv", 4: "abs_over_current",
    5: "over_temp_fet", 6: "over_temp_motor", 7: "gate_driver_over_voltage",
    8: "gate_driver_under_voltage", 9: "mcu_under_voltage", 10: "booting_from_watchdog_reset",
    11: "encoder_spi", 12: "encoder_sincos_below_min_amplitude",
    13: "encoder_sincos_above_max_amplitude", 14: "flash_corruption",
    15: "high_offset_current_sensor_1", 16: "high_offset_current_sensor_2",
    17: "high_offset_current_sensor_3", 18: "unbalanced_currents", 19: "brk",
    20: "resolver_lot", 21: "resolver_dos", 22: "resolver_los", 23: "flash_corruption_app_cfg",
    24: "flash_corruption_mc_cfg", 25: "encoder_no_magnet", 26: "encoder_magnet_too_strong",
    27: "phase_filter", 28: "encoder_fault", 29: "lv_output_fault",
}

#: COMM_GET_VALUES fields in order (commands.c): (mask bit, name, struct format, divisor).
#: Bit 18 carries the three MOSFET temperatures. Note: the firmware tests bit 14 with ``&&``, so
#: tachometer_abs is sent whenever the mask is non-zero; selective masks here always include it.
VALUE_FIELDS: tuple[tuple[int, str, str, float], ...] = (
    (0, "temp_fet", ">h", 1e1),
    (1, "temp_motor", ">h", 1e1),
    (2, "current_motor", ">i", 1e2),
    (3, "current_in", ">i", 1e2),
    (4, "id", ">i", 1e2),
    (5, "iq", ">i", 1e2),
    (6, "duty", ">h", 1e3),
    (7, "erpm", ">i", 1e0),
    (8, "v_in", ">h", 1e1),
    (9, "amp_hours", ">i", 1e4),
    (10, "amp_hours_charged", ">i", 1e4),
    (11, "watt_hours", ">i", 1e4),
    (12, "watt_hours_charged", ">i", 1e4),
    (13, "tachometer", ">i", 1e0),
    (14, "tachometer_abs", ">i", 1e0),
    (15, "fault_code", ">B", 1e0),
    (16, "pid_pos", ">i", 1e6),
    (17, "controller_id", ">B", 1e0),
    (18, "temp_mos", ">hhh", 1e1),
)
_MAX_PAYLOAD = 512  # the firmware's PACKET_MAX_PL_LEN for its UART/USB ports


def crc16(payload: bytes) -> int:
    """CRC-16/XMODEM of ``payload`` (VESC's crc16, ``binascii.crc_hqx`` with initial value 0)."""
    return binascii.crc_hqx(payload, 0)


def encode_frame(payload: bytes) -> bytes:
    """One VESC UART frame around ``payload`` (1..65535 bytes)."""
    n = len(payload)
    if not 1 <= n <= 65535:
        raise ValueError(f"VESC payload length {n} outside 1..65535")
    head = bytes([2, n]) if n <= 255 else bytes([3, n >> 8, n & 0xFF])
    return head + payload + crc16(payload).to_bytes(2, "big") + b"\x03"


class FrameDecoder:
    """Stream decoder with the firmware's resynchronisation: a byte that cannot start a valid
    frame (bad start byte, length, stop byte or CRC) is dropped and decoding retried one byte on.
    A partial frame that no byte has extended for ``stale_s`` [s] (a corrupted length byte
    promising more than will come) is given up the same way, so an idle line cannot hide the next
    reply.

    Counters: ``frames`` decoded, ``crc_errors`` (complete frames whose CRC failed),
    ``framing_errors`` (bad start/stop/length, stale partials), ``discarded`` bytes.
    """

    def __init__(self, max_payload: int = _MAX_PAYLOAD, stale_s: float = 0.005) -> None:
        self.max_payload = max_payload
        self.stale_s = float(stale_s)
        self._last = 0.0
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.discarded = 0

    def _drop(self) -> None:
        del self._buf[:1]
        self.discarded += 1

    def feed(self, data: bytes, now: float | None = None) -> list[bytes]:
        """Add received bytes (``now``: time.monotonic() [s], for the staleness rule); return the
        payloads of the frames completed."""
        buf = self._buf
        now = time.monotonic() if now is None else now
        if data:
            self._last = now
        elif buf and now - self._last > self.stale_s:
            self.framing_errors += 1
            self._drop()
            self._last = now
        buf.extend(data)
        out: list[bytes] = []
        while buf:
            start = buf[0]
            if start == 2:
                if len(buf) < 2:
                    break
                hl, n = 2, buf[1]
                valid = n >= 1
            elif start == 3:
                if len(buf) < 3:
                    break
                hl, n = 3, buf[1] << 8 | buf[2]
                valid = n >= 255  # packet.c: a shorter payload must use the short form
            else:
                self.framing_errors += 1
                self._drop()
                continue
            if not valid or n > self.max_payload:
                self.framing_errors += 1
                self._drop()
                continue
            total = hl + n + 3
            if len(buf) < total:
                break
            if buf[total - 1] != 3:
                self.framing_errors += 1
                self._drop()
                continue
            payload = bytes(buf[hl:hl + n])
            if crc16(payload) != (buf[hl + n] << 8 | buf[hl + n + 1]):
                self.crc_errors += 1
                self._drop()
                continue
            del buf[:total]
            self.frames += 1
            out.append(payload)
        return out


# --- command payloads -------------------------------------------------------------------------------
def set_current(amps: float) -> bytes:
    """COMM_SET_CURRENT: motor current [A] (int32 mA); negative reverses."""
    return struct.pack(">Bi", COMM_SET_CURRENT, int(round(amps * 1000.0)))


def set_current_brake(amps: float) -> bytes:
    """COMM_SET_CURRENT_BRAKE: braking current [A] (int32 mA), opposes rotation either way."""
    return struct.pack(">Bi", COMM_SET_CURRENT_BRAKE, int(round(abs(amps) * 1000.0)))


def set_rpm(erpm: float) -> bytes:
    """COMM_SET_RPM: speed set point [electrical rev/min] (int32)."""
    return struct.pack(">Bi", COMM_SET_RPM, int(round(erpm)))


def set_duty(duty: float) -> bytes:
    """COMM_SET_DUTY: duty cycle -1..1 (int32 x 1e5)."""
    return struct.pack(">Bi", COMM_SET_DUTY, int(round(duty * 100000.0)))


def get_values() -> bytes:
    return bytes([COMM_GET_VALUES])


def get_values_selective(mask: int) -> bytes:
    return struct.pack(">BI", COMM_GET_VALUES_SELECTIVE, mask | (1 << 14))


def alive() -> bytes:
    """COMM_ALIVE: resets the ESC's command timeout without changing the command."""
    return bytes([COMM_ALIVE])


def fw_version() -> bytes:
    return bytes([COMM_FW_VERSION])


def forward_can(can_id: int, payload: bytes) -> bytes:
    """COMM_FORWARD_CAN: ``payload`` for the ESC with controller id ``can_id`` on the CAN bus."""
    return bytes([COMM_FORWARD_CAN, can_id & 0xFF]) + payload


@dataclass
class VescValues:
    """A decoded COMM_GET_VALUES(_SELECTIVE) reply; fields absent from the reply are None.

    temperatures [degC], currents [A] (current_motor: q-axis motor current, current_in: battery),
    duty [-1..1], erpm [electrical rev/min], v_in [V], amp/watt hours [A h]/[W h], tachometer
    [counts, 6 per electrical revolution], fault_code (``FAULT_CODES``), pid_pos [deg],
    controller_id, temp_mos (3,) [degC].
    """

    temp_fet: float | None = None
    temp_motor: float | None = None
    current_motor: float | None = None
    current_in: float | None = None
    id: float | None = None
    iq: float | None = None
    duty: float | None = None
    erpm: float | None = None
    v_in: float | None = None
    amp_hours: float | None = None
    amp_hours_charged: float | None = None
    watt_hours: float | None = None
    watt_hours_charged: float | None = None
    tachometer: float | None = None
    tachometer_abs: float | None = None
    fault_code: int | None = None
    pid_pos: float | None = None
    controller_id: int | None = None
    temp_mos: tuple[float, float, float] | None = None


def parse_values(payload: bytes) -> VescValues:
    """Decode COMM_GET_VALUES or COMM_GET_VALUES_SELECTIVE; trailing fields of newer firmware are
    ignored. Raises ValueError if the payload is not such a reply or is cut short."""
    if not payload or payload[0] not in (COMM_GET_VALUES, COMM_GET_VALUES_SELECTIVE):
        raise ValueError("not a COMM_GET_VALUES reply")
    idx = 1
    mask = 0xFFFFFFFF
    if payload[0] == COMM_GET_VALUES_SELECTIVE:
        (mask,) = struct.unpack_from(">I", payload, 1)
        idx = 5
    out = VescValues()
    for bit, name, fmt, div in VALUE_FIELDS:
        if not mask & (1 << bit) and not (bit == 14 and mask):
            continue
        size = struct.calcsize(fmt)
        if idx + size > len(payload):
            if payload[0] == COMM_GET_VALUES and bit >= 16:
                break  # older firmware stops after the fault code
            raise ValueError(f"COMM_GET_VALUES reply cut short at {name}")
        vals = struct.unpack_from(fmt, payload, idx)
        idx += size
        if name == "temp_mos":
            out.temp_mos = tuple(v / div for v in vals)  # type: ignore[assignment]
        elif name in ("fault_code", "controller_id"):
            setattr(out, name, int(vals[0]))
        else:
            setattr(out, name, vals[0] / div)
    return out


@dataclass(frozen=True)
class FwVersion:
    major: int
    minor: int
    hw_name: str
    uuid: bytes


def parse_fw_version(payload: bytes) -> FwVersion:
    """Decode a COMM_FW_VERSION reply (major, minor, NUL-terminated hardware name, 12-byte UUID)."""
    if len(payload) < 3 or payload[0] != COMM_FW_VERSION:
        raise ValueError("not a COMM_FW_VERSION reply")
    end = payload.find(b"\x00", 3)
    end = len(payload) if end < 0 else end
    name = payload[3:end].decode("ascii", "replace")
    uuid = payload[end + 1:end + 13]
    return FwVersion(payload[1], payload[2], name, bytes(uuid))


def uart_budget(baudrate: int = 921_600, command_hz: float = 2000.0,
                telemetry_hz: float = 200.0, reply_payload: int = 65) -> dict[str, float]:
    """Per-port UART load: current commands at ``command_hz`` and COMM_GET_VALUES polls at
    ``telemetry_hz`` (reply of ``reply_payload`` bytes). Times [us], loads as fractions."""
    byte_us = 10.0 * 1e6 / baudrate
    cmd, req, rep = 10, 6, reply_payload + 5
    return {
        "byte_us": byte_us,
        "command_us": cmd * byte_us,
        "request_us": req * byte_us,
        "reply_us": rep * byte_us,
        "max_command_hz": 1e6 / (cmd * byte_us),
        "tx_load": (command_hz * cmd + telemetry_hz * req) * byte_us * 1e-6,
        "rx_load": telemetry_hz * rep * byte_us * 1e-6,
    }


# --- the driver ---------------------------------------------------------------------------------------
class VescError(RuntimeError):
    """Set-up failure of the ESC links (open, identify)."""


ESC_FAULT_KINDS = (
    "link_lost",  # no telemetry for link_timeout_s
    "esc_fault",  # the ESC reports a fault code
    "undervoltage",  # v_in below min_voltage_v on 2 consecutive replies
    "command_timeout",  # neither cycle() nor hold() within command_timeout_s while armed
    "bus_error",  # the serial port failed
)


@dataclass(frozen=True)
class SpinMotor:
    """The spin motor: K_v [rev/min/V], pole pairs, no-load current I_0 [A], and optionally a
    measured torque constant ``kt`` [N m/A] that overrides 60 / (2 pi K_v)."""

    kv_rpm_per_v: float = 900.0
    pole_pairs: int = 7
    no_load_current: float = 0.0
    kt_measured: float | None = None

    @property
    def kt(self) -> float:
        """Torque constant [N m/A]."""
        if self.kt_measured is not None:
            return float(self.kt_measured)
        return 60.0 / (2.0 * math.pi * self.kv_rpm_per_v)

    def erpm_to_rad_s(self, erpm: float) -> float:
        return erpm / self.pole_pairs * 2.0 * math.pi / 60.0

    def rad_s_to_erpm(self, omega: float) -> float:
        return omega * self.pole_pairs * 60.0 / (2.0 * math.pi)


@dataclass
class EscReadings:
    """Latest telemetry of the ESCs, arrays in ESC order; speeds in the spin direction.

    speed [rad/s] (mechanical), erpm [electrical rev/min], current_motor/current_in [A], duty,
    v_in [V], temp_fet/temp_motor [degC], fault_code, tachometer [counts], fresh (a reply since
    the previous cycle), stamp (time.monotonic() of the latest reply) [s], current_command [A]
    (what was sent this cycle; 0 when stopped), controller_id.
    """

    n: int
    speed: np.ndarray = field(init=False)
    erpm: np.ndarray = field(init=False)
    current_motor: np.ndarray = field(init=False)
    current_in: np.ndarray = field(init=False)
    duty: np.ndarray = field(init=False)
    v_in: np.ndarray = field(init=False)
    temp_fet: np.ndarray = field(init=False)
    temp_motor: np.ndarray = field(init=False)
    fault_code: np.ndarray = field(init=False)
    tachometer: np.ndarray = field(init=False)
    fresh: np.ndarray = field(init=False)
    stamp: np.ndarray = field(init=False)
    current_command: np.ndarray = field(init=False)
    controller_id: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        for name in ("speed", "erpm", "current_motor", "current_in", "duty", "current_command"):
            setattr(self, name, np.zeros(n))
        for name in ("v_in", "temp_fet", "temp_motor"):
            setattr(self, name, np.full(n, np.nan))
        self.fault_code = np.zeros(n, dtype=np.int64)
        self.tachometer = np.zeros(n, dtype=np.int64)
        self.fresh = np.zeros(n, dtype=bool)
        self.stamp = np.full(n, -np.inf)
        self.controller_id = np.full(n, -1, dtype=np.int64)


@dataclass
class EscFault:
    """A latched ESC fault: ESC index, kind (``ESC_FAULT_KINDS``), detail, time.monotonic() [s]."""

    esc: int
    kind: str
    detail: str
    time: float


class _Link:
    """One serial port with its decoder."""

    def __init__(self, path: str, baudrate: int) -> None:
        self.path = path
        self.ser = serial.Serial(path, baudrate, timeout=0)
        self.decoder = FrameDecoder()

    def send(self, payload: bytes) -> None:
        self.ser.write(encode_frame(payload))

    def receive(self) -> list[bytes]:
        n = self.ser.in_waiting
        return self.decoder.feed(self.ser.read(n) if n else b"")

    def close(self) -> None:
        self.ser.close()


class VescEscDriver:
    """Three (or n) VESC ESCs, each on its own UART port or behind one port by CAN forwarding.

    ports            serial devices; one per ESC, or a single one with ``can_ids``
    can_ids          per ESC: None for the ESC on the port itself, else its CAN controller id
                     (reached by COMM_FORWARD_CAN through the port's ESC)
    baudrate         UART speed [bit/s] (the ESCs' app_uart_baudrate)
    motor            ``SpinMotor`` (torque constant, pole pairs)
    directions       +-1 per ESC: positive spin torque -> positive motor current
    current_max      |command| limit [A]
    brake_current    braking current used to stop [A]
    stop_erpm        below this |erpm| a stopping motor is released instead of braked
    command_timeout_s  watchdog: no cycle()/hold() for this long while armed stops everything
    link_timeout_s   no telemetry for this long faults the ESC (``link_lost``)
    telemetry_period_s  COMM_GET_VALUES poll period per ESC [s]
    min_voltage_v    undervoltage fault threshold [V]
    stop_on_link_loss  a link_lost ESC gets only stop commands until ``clear_faults``
    """

    def __init__(self, ports: Sequence[str], *, can_ids: Sequence[int | None] | None = None,
                 baudrate: int = 921_600, motor: SpinMotor | None = None,
                 directions: Sequence[int] | None = None, current_max: float = 30.0,
                 brake_current: float = 3.0, stop_erpm: float = 300.0,
                 command_timeout_s: float = 0.05, link_timeout_s: float = 0.1,
                 telemetry_period_s: float = 0.005, min_voltage_v: float = 9.0,
                 stop_on_link_loss: bool = True) -> None:
        ports = list(ports)
        if can_ids is None:
            can_ids = [None] * len(ports)
        can_ids = list(can_ids)
        if len(ports) == 1 and len(can_ids) >= 1:
            self._port_of = [0] * len(can_ids)
        elif len(ports) == len(can_ids):
            self._port_of = list(range(len(ports)))
        else:
            raise ValueError("ports/can_ids: one port per ESC, or one port with a can id per ESC")
        if len(ports) == 1 and len(can_ids) > 1 and sum(c is None for c in can_ids) > 1:
            raise ValueError("can_ids: only one ESC can sit on the port itself (can id None)")
        self.n = len(can_ids)
        self.port_paths = ports
        self.can_ids = can_ids
        self.baudrate = int(baudrate)
        self.motor = motor or SpinMotor()
        self.directions = np.array(directions if directions is not None else [1] * self.n, dtype=float)
        if self.directions.shape != (self.n,) or not np.all(np.abs(self.directions) == 1.0):
            raise ValueError("directions: expected one +-1 per ESC")
        self.current_max = float(current_max)
        self.brake_current = float(brake_current)
        self.stop_erpm = float(stop_erpm)
        self.command_timeout_s = float(command_timeout_s)
        self.link_timeout_s = float(link_timeout_s)
        self.telemetry_period_s = float(telemetry_period_s)
        self.min_voltage_v = float(min_voltage_v)
        self.stop_on_link_loss = bool(stop_on_link_loss)
        self.readings = EscReadings(self.n)
        self.info: list[FwVersion | None] = [None] * self.n
        self.armed = False
        self._links: list[_Link] = []
        self._lock = threading.RLock()
        self._faults: dict[tuple[int, str], EscFault] = {}
        self._stopped = np.zeros(self.n, dtype=bool)  # per-ESC stop (link lost)
        self._v_low = np.zeros(self.n, dtype=np.int64)
        self._last_command = -math.inf
        self._last_service = -math.inf
        self._last_poll = -math.inf
        self._poll_started = math.inf
        self._watchdog: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self.stats = {"cycles": 0, "frames": 0, "crc_errors": 0, "framing_errors": 0,
                      "unattributed": 0, "bus_errors": 0, "watchdog_stops": 0}

    # --- life ----------------------------------------------------------------------------------------
    def open(self) -> VescEscDriver:
        """Open the ports and start the watchdog thread; raises VescError if a port cannot open."""
        try:
            self._links = [_Link(p, self.baudrate) for p in self.port_paths]
        except (serial.SerialException, OSError) as exc:
            for link in self._links:
                link.close()
            self._links = []
            raise VescError(f"cannot open ESC port: {exc}") from exc
        self._stop_evt.clear()
        self._watchdog = threading.Thread(target=self._watch, name="vesc-watchdog", daemon=True)
        self._watchdog.start()
        return self

    def close(self) -> None:
        """Disarm (stop commands), stop the watchdog and close the ports."""
        if not self._links:
            return
        with self._lock:
            self.armed = False
            try:
                self._send_stop(time.monotonic(), release=True)
            except Exception:
                pass
        self._stop_evt.set()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
        with self._lock:
            for link in self._links:
                link.close()
            self._links = []

    def __enter__(self) -> VescEscDriver:
        if not self._links:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- set-up ------------------------------------------------------------------------------------
    def identify(self, timeout_s: float = 0.5) -> list[FwVersion]:
        """COMM_FW_VERSION to every ESC; raises VescError naming the ones that did not answer."""
        with self._lock:
            got: dict[int, FwVersion] = {}
            for k in range(self.n):
                self._send(k, fw_version())
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline and k not in got:
                    for payload in self._links[self._port_of[k]].receive():
                        if payload and payload[0] == COMM_FW_VERSION:
                            got[k] = parse_fw_version(payload)
                        else:
                            self._absorb(self._port_of[k], payload, time.monotonic())
                    time.sleep(0.001)
            missing = [k for k in range(self.n) if k not in got]
            if missing:
                raise VescError(f"ESC(s) {missing} did not answer COMM_FW_VERSION within {timeout_s} s")
            self.info = [got[k] for k in range(self.n)]
            return self.info

    def arm(self) -> bool:
        """Arm if every ESC answered telemetry within ``link_timeout_s`` and no fault is latched.
        Returns whether it armed; ``arm_refusal`` says why not."""
        with self._lock:
            t_req = time.monotonic()
            self._poll(t_req, force=True)
            deadline = t_req + self.link_timeout_s
            while True:
                self._receive(time.monotonic())
                if np.all(self.readings.stamp >= t_req) or time.monotonic() > deadline:
                    break
                time.sleep(0.001)
            stale = [k for k in range(self.n) if self.readings.stamp[k] < t_req]
            if stale:
                self.arm_refusal = f"no telemetry from ESC(s) {stale}"
                return False
            if self._faults:
                self.arm_refusal = "faults latched: " + ", ".join(f"{f.esc}:{f.kind}" for f in self.faults())
                return False
            self.arm_refusal = ""
            self.armed = True
            self._last_command = time.monotonic()
            return True

    def disarm(self) -> None:
        """Stop all motors now (brake, then release) and refuse commands until ``arm()``."""
        with self._lock:
            self.armed = False
            self._send_stop(time.monotonic())

    def clear_faults(self) -> None:
        with self._lock:
            self._faults.clear()
            self._stopped[:] = False
            self._v_low[:] = 0

    def faults(self) -> list[EscFault]:
        """Latched faults, oldest first."""
        with self._lock:
            return sorted(self._faults.values(), key=lambda f: (f.time, f.esc, f.kind))

    # --- the cycle (never raises) -------------------------------------------------------------------
    def cycle(self, tau: Sequence[float] | np.ndarray) -> EscReadings:
        """Command spin torques ``tau`` [N m] (n,) (TA frame, about the propeller axis) when armed
        (otherwise stop), poll telemetry when due, decode what arrived, evaluate faults."""
        now = time.monotonic()
        with self._lock:
            self.stats["cycles"] += 1
            self.readings.fresh[:] = False
            try:
                t = np.asarray(tau, dtype=float).reshape(self.n)
                self._last_command = now
                self._last_service = now
                for k in range(self.n):
                    if self.armed and not self._stopped[k]:
                        amps = self.torque_to_current(k, t[k])
                        self.readings.current_command[k] = amps
                        self._send(k, set_current(amps))
                    else:
                        self._stop_one(k)
                self._poll(now)
                self._receive(now)
                self._evaluate(now)
            except Exception as exc:  # never escape the cycle
                self._fault(-1, "bus_error", f"{type(exc).__name__}: {exc}", now)
                self.stats["bus_errors"] += 1
            return self.readings

    def hold(self) -> None:
        """Keep the last commands alive (COMM_ALIVE to every ESC) without sending new ones."""
        now = time.monotonic()
        with self._lock:
            try:
                self._last_command = now
                self._last_service = now
                for k in range(self.n):
                    self._send(k, alive())
                self._poll(now)
                self._receive(now)
                self._evaluate(now)
            except Exception as exc:
                self._fault(-1, "bus_error", f"{type(exc).__name__}: {exc}", now)

    def set_rpm(self, erpm: Sequence[float]) -> None:
        """Speed mode (bench use): COMM_SET_RPM [electrical rev/min] to each ESC when armed."""
        now = time.monotonic()
        with self._lock:
            self._last_command = now
            self._last_service = now
            for k in range(self.n):
                if self.armed and not self._stopped[k]:
                    self._send(k, set_rpm(self.directions[k] * erpm[k]))
            self._poll(now)
            self._receive(now)
            self._evaluate(now)

    def torque_to_current(self, k: int, tau: float) -> float:
        """Motor current [A] for spin torque ``tau`` [N m] on ESC k (clipped to current_max)."""
        amps = tau / self.motor.kt
        if tau != 0.0:
            amps += math.copysign(self.motor.no_load_current, tau)
        amps = max(-self.current_max, min(self.current_max, amps))
        return float(self.directions[k] * amps)

    # --- internals -------------------------------------------------------------------------------------
    def _send(self, k: int, payload: bytes) -> None:
        cid = self.can_ids[k]
        if cid is not None:
            payload = forward_can(cid, payload)
        self._links[self._port_of[k]].send(payload)

    def _stop_one(self, k: int) -> None:
        r = self.readings
        r.current_command[k] = 0.0
        spinning = not np.isfinite(r.stamp[k]) or abs(r.erpm[k]) > self.stop_erpm or self._stopped[k]
        self._send(k, set_current_brake(self.brake_current) if spinning else set_current(0.0))

    def _send_stop(self, now: float, release: bool = False) -> None:
        for k in range(self.n):
            if release:
                self._send(k, set_current(0.0))
            else:
                self._stop_one(k)

    def _poll(self, now: float, force: bool = False) -> None:
        if force or now - self._last_poll >= self.telemetry_period_s:
            self._last_poll = now
            if not math.isfinite(self._poll_started):
                self._poll_started = now
            for k in range(self.n):
                self._send(k, get_values())

    def _receive(self, now: float) -> None:
        for p, link in enumerate(self._links):
            for payload in link.receive():
                self._absorb(p, payload, now)
        self.stats["frames"] = sum(lk.decoder.frames for lk in self._links)
        self.stats["crc_errors"] = sum(lk.decoder.crc_errors for lk in self._links)
        self.stats["framing_errors"] = sum(lk.decoder.framing_errors for lk in self._links)

    def _absorb(self, port: int, payload: bytes, now: float) -> None:
        if not payload or payload[0] not in (COMM_GET_VALUES, COMM_GET_VALUES_SELECTIVE):
            return
        try:
            v = parse_values(payload)
        except ValueError:
            self.stats["unattributed"] += 1
            return
        k = self._attribute(port, v)
        if k is None:
            self.stats["unattributed"] += 1
            return
        r = self.readings
        d = self.directions[k]
        r.erpm[k] = d * (v.erpm or 0.0)
        r.speed[k] = self.motor.erpm_to_rad_s(r.erpm[k])
        r.current_motor[k] = d * (v.current_motor or 0.0)
        r.current_in[k] = v.current_in if v.current_in is not None else np.nan
        r.duty[k] = d * (v.duty or 0.0)
        r.v_in[k] = v.v_in if v.v_in is not None else np.nan
        r.temp_fet[k] = v.temp_fet if v.temp_fet is not None else np.nan
        r.temp_motor[k] = v.temp_motor if v.temp_motor is not None else np.nan
        r.fault_code[k] = v.fault_code or 0
        r.tachometer[k] = int(v.tachometer or 0)
        r.controller_id[k] = -1 if v.controller_id is None else v.controller_id
        r.fresh[k] = True
        r.stamp[k] = now
        if v.v_in is not None:
            self._v_low[k] = self._v_low[k] + 1 if v.v_in < self.min_voltage_v else 0

    def _attribute(self, port: int, v: VescValues) -> int | None:
        on_port = [k for k in range(self.n) if self._port_of[k] == port]
        if len(on_port) == 1:
            return on_port[0]
        for k in on_port:
            if self.can_ids[k] is not None and v.controller_id == self.can_ids[k]:
                return k
        local = [k for k in on_port if self.can_ids[k] is None]
        return local[0] if local else None

    def _evaluate(self, now: float) -> None:
        r = self.readings
        for k in range(self.n):
            since = r.stamp[k] if np.isfinite(r.stamp[k]) else self._poll_started
            if now - since > self.link_timeout_s:
                self._fault(k, "link_lost", f"no telemetry for {now - since:.3f} s", now)
                if self.stop_on_link_loss:
                    self._stopped[k] = True
            if r.fault_code[k]:
                code = int(r.fault_code[k])
                self._fault(k, "esc_fault", FAULT_CODES.get(code, f"code {code}"), now)
            if self._v_low[k] >= 2:
                self._fault(k, "undervoltage", f"{r.v_in[k]:.1f} V < {self.min_voltage_v:.1f} V", now)

    def _fault(self, k: int, kind: str, detail: str, now: float) -> None:
        ks = range(self.n) if k < 0 else [k]
        for j in ks:
            self._faults.setdefault((j, kind), EscFault(j, kind, detail, now))

    def _watch(self) -> None:
        period = max(0.002, min(0.01, self.command_timeout_s / 4.0))
        while not self._stop_evt.wait(period):
            now = time.monotonic()
            with self._lock:
                if not self._links:
                    return
                try:
                    if self.armed and now - self._last_command > self.command_timeout_s:
                        self.armed = False
                        self.stats["watchdog_stops"] += 1
                        self._fault(-1, "command_timeout",
                                    f"no command for {now - self._last_command:.3f} s", now)
                        self._send_stop(now)
                        self._last_service = now
                    elif not self.armed and now - self._last_service > 0.02:
                        # nobody cycles: keep the stop sequence and the telemetry going
                        self._send_stop(now)
                        self._poll(now)
                        self._receive(now)
                        self._evaluate(now)
                        self._last_service = now
                except Exception as exc:
                    self._fault(-1, "bus_error", f"{type(exc).__name__}: {exc}", now)
