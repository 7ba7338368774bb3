"""Simulated devices: byte-exact Protocol 2.0 against the e-manual's example packets, the VESC
framing, the servo and motor physics, protection and fault injection, and the serving entry
points (serve_devices, python -m sim.devices)."""

from __future__ import annotations

import binascii
import json
import math
import os
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from flightstack import xl430_table as xt
from sim.devices import serve_devices
from sim.devices.vesc_esc import SimVesc, SimVescPort
from sim.devices.xl430_bus import SimXL430Bus

ROOT = Path(__file__).resolve().parents[1]


def _exchange(ser: serial.Serial, request: bytes, expect: int, timeout: float = 2.0) -> bytes:
    """Write ``request``, collect ``expect`` bytes (or what came by ``timeout``)."""
    ser.reset_input_buffer()
    ser.write(request)
    out = b""
    deadline = time.monotonic() + timeout
    while len(out) < expect and time.monotonic() < deadline:
        select.select([ser.fileno()], [], [], 0.05)
        out += ser.read(expect - len(out))
    return out


@pytest.fixture
def xm430_bus():
    """Two servos configured as the e-manual's Protocol 2.0 examples (XM430-W210: model 1030,
    firmware 38), IDs 1 and 2, return delay 0."""
    bus = SimXL430Bus([1, 2], realtime=False, model_number={1: 1030, 2: 1030}, firmware_version=38)
    for s in bus.servos:
        s.set("return_delay_time", 0)
    bus.start()
    ser = serial.Serial(bus.path, 1_000_000, timeout=0)
    yield bus, ser
    ser.close()
    bus.close()


# --- Protocol 2.0, byte for byte (e-manual "Protocol 2.0", Instruction Details examples) ---------
@pytest.mark.timeout(20)
def test_ping_example_bytes(xm430_bus) -> None:
    bus, ser = xm430_bus
    got = _exchange(ser, bytes.fromhex("FFFFFD0001030001194E"), 14)
    assert got == bytes.fromhex("FFFFFD00010700550006042665 5D".replace(" ", ""))


@pytest.mark.timeout(20)
def test_broadcast_ping_example_bytes(xm430_bus) -> None:
    bus, ser = xm430_bus
    got = _exchange(ser, bytes.fromhex("FFFFFD00FE0300013142"), 28)
    assert got == bytes.fromhex("FFFFFD000107005500060426655D" "FFFFFD0002070055000604266F6D")


@pytest.mark.timeout(20)
def test_read_and_sync_read_example_bytes(xm430_bus) -> None:
    bus, ser = xm430_bus
    count = 2.0 * math.pi / xt.PULSES_PER_REV
    bus.servo(1).theta = 166 * count  # Present Position 166 (0xA6)
    bus.servo(2).theta = 2079 * count  # Present Position 2079 (0x081F)
    got = _exchange(ser, bytes.fromhex("FFFFFD0001070002840004001D15"), 15)
    assert got == bytes.fromhex("FFFFFD0001080055 00A6000000 8CC0".replace(" ", ""))
    got = _exchange(ser, bytes.fromhex("FFFFFD00FE09008284000400 0102CEFA".replace(" ", "")), 30)
    assert got == bytes.fromhex("FFFFFD000108005500A60000008CC0" "FFFFFD0002080055001F080000BABE")


@pytest.mark.timeout(20)
def test_write_and_sync_write_example_bytes(xm430_bus) -> None:
    bus, ser = xm430_bus
    got = _exchange(ser, bytes.fromhex("FFFFFD0001090003740000020000CA89"), 11)
    assert got == bytes.fromhex("FFFFFD0001040055 00A10C".replace(" ", ""))
    assert bus.servo(1).get("goal_position") == 512
    sync = bytes.fromhex("FFFFFD00FE11008374000400" "0196000000" "02AA000000" "8287")
    got = _exchange(ser, sync, 1, timeout=0.3)
    assert got == b""  # SYNC WRITE has no status packet
    assert bus.servo(1).get("goal_position") == 150
    assert bus.servo(2).get("goal_position") == 170


@pytest.mark.timeout(20)
def test_crc_error_and_resync(xm430_bus) -> None:
    bus, ser = xm430_bus
    bad = bytearray.fromhex("FFFFFD0001030001194E")
    bad[-1] ^= 0xFF
    got = _exchange(ser, bytes(bad), 11)
    assert got[:9] == bytes.fromhex("FFFFFD00010400 55 03".replace(" ", ""))  # CRC Error (0x03)
    assert bus.stats["crc_errors"] == 1
    # garbage before a valid packet is skipped
    got = _exchange(ser, b"\x00\xff\x13\xfd" + bytes.fromhex("FFFFFD0001030001194E"), 14)
    assert got == bytes.fromhex("FFFFFD000107005500060426655D")


@pytest.mark.timeout(20)
def test_byte_stuffed_instruction_packet(xm430_bus) -> None:
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    bus, ser = xm430_bus
    ser.close()
    port = PortHandler(bus.path)
    assert port.openPort()
    ph = PacketHandler(2.0)
    try:
        # -131073 is FF FF FD FF little-endian: the SDK stuffs a 0xFD, the servo must unstuff it
        for _ in range(5):  # the stock SDK port spins for its answer: retry if starved under load
            res, err = ph.write4ByteTxRx(port, 1, xt.item("goal_position").address, -131073 & 0xFFFFFFFF)
            if res == COMM_SUCCESS:
                break
        assert res == COMM_SUCCESS and err == 0
        assert bus.servo(1).get("goal_position") == -131073
        assert bus.stats["crc_errors"] == 0
    finally:
        port.closePort()


# --- the control table against the e-manual (independent spot checks) ----------------------------
def test_control_table_rows() -> None:
    rows = {  # name: (address, size, access, initial)  from the XL430-W250-T e-manual tables
        "model_number": (0, 2, "R", 1060), "firmware_version": (6, 1, "R", None),
        "id": (7, 1, "RW", 1), "baud_rate": (8, 1, "RW", 1), "return_delay_time": (9, 1, "RW", 250),
        "operating_mode": (11, 1, "RW", 3), "temperature_limit": (31, 1, "RW", 72),
        "max_voltage_limit": (32, 2, "RW", 140), "min_voltage_limit": (34, 2, "RW", 60),
        "pwm_limit": (36, 2, "RW", 885), "velocity_limit": (44, 4, "RW", 265),
        "shutdown": (63, 1, "RW", 52), "torque_enable": (64, 1, "RW", 0),
        "hardware_error_status": (70, 1, "R", 0), "bus_watchdog": (98, 1, "RW", 0),
        "goal_pwm": (100, 2, "RW", None), "present_pwm": (124, 2, "R", None),
        "present_load": (126, 2, "R", None), "present_velocity": (128, 4, "R", None),
        "present_position": (132, 4, "R", None), "present_input_voltage": (144, 2, "R", None),
        "present_temperature": (146, 1, "R", None), "indirect_address_1": (168, 2, "RW", 224),
        "indirect_address_28": (222, 2, "RW", 251), "indirect_data_1": (224, 1, "RW", 0),
        "indirect_address_29": (578, 2, "RW", 634), "indirect_data_56": (661, 1, "RW", 0),
    }
    for name, (addr, size, access, initial) in rows.items():
        it = xt.item(name)
        assert (it.address, it.size, it.access, it.initial) == (addr, size, access, initial), name
    assert xt.item("present_velocity").unit == pytest.approx(0.229)
    assert xt.item("bus_watchdog").unit == 20.0 and xt.item("return_delay_time").unit == 2.0
    assert xt.OPERATING_MODE["pwm"] == 16 and xt.BAUD_RATE_CODE[4_500_000] == 7
    assert xt.SHUTDOWN_DEFAULT == 52
    assert xt.decode_hw_error(0x35) == ["input_voltage", "overheating", "electrical_shock", "overload"]
    addrs = [a for it in xt.TABLE for a in range(it.address, it.address + it.size)]
    assert len(addrs) == len(set(addrs)), "items overlap"
    with pytest.raises(KeyError, match="no item"):
        xt.item("goal_current")  # the XL430 has no current mode


# --- servo physics (manual clock) --------------------------------------------------------------------
def _pwm_servo(bus: SimXL430Bus, sid: int, pwm: int) -> None:
    s = bus.servo(sid)
    s.set("operating_mode", 16)
    s.set("goal_pwm", pwm)
    s.set("torque_enable", 1)


def test_servo_follows_torque_speed_line() -> None:
    bus = SimXL430Bus([1, 2], realtime=False)
    try:
        _pwm_servo(bus, 1, 885)
        _pwm_servo(bus, 2, -442)
        bus.advance(0.5)
        s1, s2 = bus.servo(1), bus.servo(2)
        w0 = 57.0 * 2 * math.pi / 60.0
        # steady state: tau_stall (d - w / w0) = friction  ->  w = w0 (d - friction / tau_stall)
        f1 = (s1.coulomb + s1.viscous * s1.omega) / 1.4
        assert s1.omega == pytest.approx(w0 * (1.0 - f1), rel=1e-3)
        f2 = (0.02 + 1e-3 * abs(s2.omega)) / 1.4
        assert s2.omega < 0 and s2.omega == pytest.approx(-w0 * (442 / 885 - f2), rel=1e-3)
        assert s1.theta > 0 and s2.theta < 0
        # at 9.0 V the datasheet's no-load speed is 47 rev/min
        s1.set_supply_voltage(9.0)
        bus.advance(0.5)
        w9 = 47.0 * 2 * math.pi / 60.0
        assert s1.omega == pytest.approx(w9 * (1 - (0.02 + 1e-3 * s1.omega) / 1.0), rel=2e-3)
        # stall torque against an external load: 1.4 N m at full PWM holds 1.39 N m of load
        s1.set_supply_voltage(11.1)
        s1.load_torque = 1.39
        bus.advance(2.0)
        assert abs(s1.omega) < 0.05
        s1.refresh(bus.clock)
        assert s1.get("present_load") == pytest.approx(1000, abs=10)
    finally:
        bus.close()


def test_servo_heats_and_shuts_down() -> None:
    bus = SimXL430Bus([1], realtime=False)
    try:
        s = bus.servo(1)
        _pwm_servo(bus, 1, 885)
        s.set("shutdown", 0)  # no protection yet: watch it heat
        s.external = True
        s.drive(0.0, 0.0)  # held at stall: 1.3 A
        t0 = s.temp_c
        bus.advance(30.0)
        assert s.current == pytest.approx(1.3) and s.output_torque == pytest.approx(1.4)
        assert s.temp_c > t0 + 20.0  # 14.4 W into 15 J/K through 8 K/W: +25 K in 30 s
        assert s.hardware_error() & xt.HWERR_OVERLOAD  # stalled at full output for > 2 s
        assert s.get("torque_enable") == 1
        s.set("shutdown", xt.SHUTDOWN_DEFAULT)
        bus.advance(0.001)
        assert s.get("torque_enable") == 0  # Shutdown(63) includes overload
        s.external = False
        # only a REBOOT clears a shutdown
        assert s.write(64, b"\x01", bus.clock) == 0x01  # Result Fail
        s._reset_ram()
        s.load_torque = 0.0
        s.set_temperature(80.0)
        s.set("torque_enable", 1)
        bus.advance(0.01)
        assert s.hardware_error() & xt.HWERR_OVERHEATING and s.get("torque_enable") == 0
    finally:
        bus.close()


def test_bus_watchdog_and_access_rules() -> None:
    bus = SimXL430Bus([1], realtime=False)
    try:
        s = bus.servo(1)
        s.set("operating_mode", 16)
        assert s.write(100, struct.pack("<h", 300), 0.0) == 0
        assert s.write(100, struct.pack("<h", 900), 0.0) == 0x04  # beyond +-885: Data Range Error
        s.set("pwm_limit", 500)
        assert s.write(100, struct.pack("<h", -600), 0.0) == 0x06  # beyond PWM Limit: Data Limit Error
        s.set("pwm_limit", 885)
        assert s.write(132, bytes(4), 0.0) == 0x07  # read-only: Access Error
        assert s.write(14, bytes(1), 0.0) == 0x07  # no item there
        assert s.write(100, b"\x00", 0.0) == 0x05  # half an item: Data Length Error
        assert s.write(11, b"\x05", 0.0) == 0x04  # no operating mode 5: Data Range Error
        assert s.write(64, b"\x01", 0.0) == 0
        assert s.write(11, b"\x10", 0.0) == 0x07  # EEPROM locked while torque is on
        assert s.write(98, b"\x02", 0.0) == 0  # watchdog 40 ms
        s.feed(bus.clock)
        bus.advance(0.03)
        assert s.applied_pwm == 300 and s.get("bus_watchdog") == 2
        bus.advance(0.02)
        assert s.get("bus_watchdog") == -1 and s.applied_pwm == 0
        assert s.write(100, struct.pack("<h", 100), bus.clock) == 0x04  # goals read-only
        assert s.write(98, b"\x00", bus.clock) == 0  # clears it
        assert s.write(100, struct.pack("<h", 100), bus.clock) == 0
        # changing the operating mode resets Goal PWM to PWM Limit (e-manual note)
        s.set("torque_enable", 0)
        assert s.write(11, b"\x03", 0.0) == 0 and s.get("goal_pwm") == 885
    finally:
        bus.close()


# --- VESC framing and motor ----------------------------------------------------------------------------
def _vesc_frame(payload: bytes) -> bytes:
    crc = binascii.crc_hqx(payload, 0)
    n = len(payload)
    head = bytes([2, n]) if n <= 255 else bytes([3, n >> 8, n & 255])
    return head + payload + bytes([crc >> 8, crc & 255, 3])


def _read_frame(ser: serial.Serial, timeout: float = 2.0) -> bytes:
    """One VESC frame's payload from ``ser`` (checks start, length, CRC and stop byte)."""
    buf = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        select.select([ser.fileno()], [], [], 0.05)
        buf += ser.read(4096)
        if len(buf) >= 2 and buf[0] == 2 and len(buf) >= buf[1] + 5:
            n = buf[1]
            payload = buf[2:2 + n]
            assert buf[2 + n + 2] == 3
            assert int.from_bytes(buf[2 + n:4 + n], "big") == binascii.crc_hqx(payload, 0)
            return payload
    raise AssertionError(f"no VESC frame, got {buf!r}")


@pytest.mark.timeout(20)
def test_vesc_wire_format() -> None:
    assert binascii.crc_hqx(b"123456789", 0) == 0x31C3  # CRC-16/XMODEM check value
    assert _vesc_frame(bytes([4])) == bytes.fromhex("020104408403")  # the well-known GET_VALUES
    port = SimVescPort([SimVesc(7)], realtime=False).start()
    ser = serial.Serial(port.path, 115200, timeout=0)
    try:
        ser.write(b"\x55\x02\xff" + _vesc_frame(bytes([4])))  # garbage first: the ESC resynchronises
        p = _read_frame(ser)
        assert p[0] == 4 and len(p) == 65  # firmware 5.x field list, up to the MOSFET temperatures
        assert p[1 + 2 + 2 + 4 * 4 + 2 + 4:][:2] == struct.pack(">h", 111)  # v_in 11.1 V
        assert p[58] == 7  # controller id
        ser.write(_vesc_frame(struct.pack(">BI", 50, (1 << 7) | (1 << 8))))
        p = _read_frame(ser)  # erpm, v_in and (firmware quirk) tachometer_abs
        assert p[0] == 50 and len(p) == 1 + 4 + 4 + 2 + 4
        ser.write(_vesc_frame(bytes([0])))
        p = _read_frame(ser)
        assert p[:3] == bytes([0, 6, 2]) and p[3:6] == b"60\x00"
        assert port.stats["bad_bytes"] == 3
    finally:
        ser.close()
        port.close()


def test_vesc_motor_physics() -> None:
    e = SimVesc(0, timeout_s=0.1)
    port = SimVescPort([e], realtime=False)
    try:
        e.handle(struct.pack(">Bi", 6, 9420), port.clock)  # 9.42 A
        port.advance(3.0)
        # steady state: K_t I = k_d w^2 + friction
        w = math.sqrt((e.kt * 9.42 - e.friction) / e.drag)
        # (the command timed out after 0.1 s: nothing refreshed it)
        assert e.mode == "timeout" and e.timeouts == 1 and e.omega < w
        e.handle(struct.pack(">Bi", 6, 9420), port.clock)
        for _ in range(300):
            e.handle(bytes([30]), port.clock)  # COMM_ALIVE keeps it
            port.advance(0.01)
        assert e.omega == pytest.approx(w, rel=1e-3) and e.i_q == pytest.approx(9.42, rel=1e-6)
        assert e.erpm == pytest.approx(e.omega * 7 * 60 / (2 * math.pi))
        e.handle(struct.pack(">Bi", 7, 3000), port.clock)  # brake 3 A
        for _ in range(500):
            e.handle(bytes([30]), port.clock)
            port.advance(0.01)
            if e.omega == 0.0:
                break
        assert e.omega == 0.0  # stopped, never reversed
        e.handle(struct.pack(">Bi", 8, 30000), port.clock)  # speed loop: 30000 erpm
        for _ in range(300):
            e.handle(bytes([30]), port.clock)
            port.advance(0.01)
        assert e.erpm == pytest.approx(30000, rel=0.01)
        e.set_v_in(7.0)  # below min_vin: under-voltage fault, motor released
        port.advance(0.01)
        assert e.fault_code == 2 and e.i_q == 0.0
        e.set_v_in(11.1)
        e.inject_fault(5)  # over_temp_fet
        assert e._values(0xFFFFFFFF, False)[1 + 2 + 2 + 16 + 2 + 4 + 2 + 16 + 8] == 5
    finally:
        port.close()


# --- entry points ------------------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_serve_devices_handle() -> None:
    with serve_devices(6, 3) as h:
        assert h.servo_port and os.path.exists(h.servo_port)
        assert len(h.esc_ports) == 3 and len(set(h.esc_ports)) == 3
        assert [s.servo_id for s in h.bus.servos] == [11, 12, 21, 22, 31, 32]
        time.sleep(0.05)
        assert h.errors() == []
    with serve_devices(0, 3, esc_can=True) as h:
        assert h.servo_port is None and len(h.esc_ports) == 1 and h.esc_can_ids == [None, 1, 2]


@pytest.mark.timeout(60)
def test_main_prints_ports_and_stops_on_sigint() -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "sim.devices", "--servo-ids", "1,2,3", "--escs", "2"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    try:
        info = json.loads(p.stdout.readline())
        assert len(info["esc_ports"]) == 2 and info["esc_can_ids"] == [None, None]
        ser = serial.Serial(info["servo_port"], 4_500_000, timeout=0)
        got = _exchange(ser, bytes.fromhex("FFFFFD0001030001194E"), 14)
        ser.close()
        assert got[:7] == bytes.fromhex("FFFFFD00010700") and got[9:11] == (1060).to_bytes(2, "little")
        p.send_signal(signal.SIGINT)
        assert p.wait(10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
