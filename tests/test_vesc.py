"""The VESC protocol codec and the ESC driver against simulated ESCs over ptys: framing and CRC,
telemetry decoding, arming, torque -> current spinning the motor, read-back, the command watchdog,
disarm, lost links, ESC faults, CAN forwarding."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from flightstack.hal import vesc
from flightstack.hal.vesc import FrameDecoder, SpinMotor, VescError, VescEscDriver
from sim.devices import serve_devices

# wall-clock tests of devices served by threads of this process: never beside tests/test_sitl.py, whose
# processes starve these threads on a 2-core machine (one xdist worker runs the group in turn)
pytestmark = pytest.mark.xdist_group("wall_clock")


def _driver(ports, **kw) -> VescEscDriver:
    """A driver with timeouts loose enough for in-process devices on a loaded 2-core machine,
    unless the test is about them."""
    kw.setdefault("command_timeout_s", 1.0)
    kw.setdefault("link_timeout_s", 1.0)
    return VescEscDriver(ports, **kw).open()


def _spin(d: VescEscDriver, tau, seconds: float, period: float = 0.002):
    t0 = time.monotonic()
    r = d.readings
    while time.monotonic() - t0 < seconds:
        r = d.cycle(tau)
        time.sleep(period)
    return r


# --- codec ------------------------------------------------------------------------------------------
def test_crc_and_frames() -> None:
    assert vesc.crc16(b"123456789") == 0x31C3  # CRC-16/XMODEM check value
    assert vesc.encode_frame(vesc.get_values()) == bytes.fromhex("020104408403")
    f = vesc.encode_frame(vesc.set_current(-2.5))
    assert f[:3] == bytes([2, 5, vesc.COMM_SET_CURRENT]) and f[-1] == 3
    assert struct.unpack(">i", f[3:7])[0] == -2500  # mA
    assert vesc.set_current_brake(-3.0)[1:] == struct.pack(">i", 3000)
    assert vesc.set_rpm(12345.4)[1:] == struct.pack(">i", 12345)
    assert vesc.forward_can(2, vesc.alive()) == bytes([34, 2, 30])
    long = vesc.encode_frame(bytes(300))
    assert long[:3] == bytes([3, 1, 44]) and len(long) == 306
    with pytest.raises(ValueError):
        vesc.encode_frame(b"")


def test_decoder_resynchronises() -> None:
    dec = FrameDecoder()
    a, b = vesc.encode_frame(b"\x04abc"), vesc.encode_frame(bytes(300))
    bad = bytearray(vesc.encode_frame(b"\x04xyz"))
    bad[3] ^= 0x40  # corrupt payload: CRC fails
    stream = b"\x00\x99" + a + bytes(bad) + b + a
    out = []
    for i in range(0, len(stream), 7):  # arrives in pieces
        out += dec.feed(stream[i:i + 7])
    assert out == [b"\x04abc", bytes(300), b"\x04abc"]
    assert dec.crc_errors == 1 and dec.frames == 3 and dec.discarded >= 2
    # a corrupted length promises more than comes: given up after stale_s of silence
    dec = FrameDecoder(stale_s=0.005)
    assert dec.feed(b"\x02\xc8" + a, now=0.0) == []  # 200 bytes announced
    got = []
    for k in range(1, 20):
        got += dec.feed(b"", now=0.01 * k)
    assert got == [b"\x04abc"] and dec.framing_errors >= 1


def test_parse_values() -> None:
    body = struct.pack(">hhiiiihihiiiiiiBiBhhh", 451, 382, 1234, 567, 0, 1234, 512, -21000, 111,
                       10, 0, 111, 0, 4242, 4343, 0, 90_000_000, 3, 450, 451, 452)
    v = vesc.parse_values(bytes([vesc.COMM_GET_VALUES]) + body + b"\x00" * 9)  # fw 6 trailing fields
    assert v.temp_fet == pytest.approx(45.1) and v.temp_motor == pytest.approx(38.2)
    assert v.current_motor == pytest.approx(12.34) and v.current_in == pytest.approx(5.67)
    assert v.duty == pytest.approx(0.512) and v.erpm == -21000 and v.v_in == pytest.approx(11.1)
    assert v.tachometer == 4242 and v.fault_code == 0 and v.controller_id == 3
    assert v.pid_pos == pytest.approx(90.0) and v.temp_mos == pytest.approx((45.0, 45.1, 45.2))
    old = vesc.parse_values(bytes([vesc.COMM_GET_VALUES]) + body[:struct.calcsize(">hhiiiihihiiiiiiB")])
    assert old.fault_code == 0 and old.controller_id is None  # firmware 3.x stops at the fault code
    sel = vesc.parse_values(struct.pack(">BIihi", 50, (1 << 7) | (1 << 8) | (1 << 14), 7000, 120, 9))
    assert sel.erpm == 7000 and sel.v_in == pytest.approx(12.0) and sel.tachometer_abs == 9
    assert sel.temp_fet is None
    with pytest.raises(ValueError):
        vesc.parse_values(bytes([vesc.COMM_GET_VALUES, 1, 2]))


def test_torque_to_current_and_budget() -> None:
    m = SpinMotor()
    assert m.kt == pytest.approx(60 / (2 * math.pi * 900))  # 10.6 mN m/A
    d = VescEscDriver(["a", "b", "c"], directions=[1, -1, 1], current_max=20.0)
    assert d.torque_to_current(0, 0.086) == pytest.approx(0.086 / m.kt)  # hover: 8.1 A
    assert d.torque_to_current(1, 0.086) == pytest.approx(-0.086 / m.kt)
    assert d.torque_to_current(2, 0.3) == 20.0  # clipped
    assert SpinMotor(kt_measured=0.02).kt == 0.02
    assert m.rad_s_to_erpm(m.erpm_to_rad_s(12000.0)) == pytest.approx(12000.0)
    b = vesc.uart_budget(115200)
    assert b["command_us"] == pytest.approx(10 * 10 / 0.1152, rel=1e-6) and b["max_command_hz"] < 2000
    b = vesc.uart_budget(921600)
    assert b["tx_load"] < 0.3 and b["rx_load"] < 0.2
    with pytest.raises(ValueError):
        VescEscDriver(["a", "b"], can_ids=[None, 1, 2])


# --- driver against the simulated ESCs --------------------------------------------------------------------
@pytest.fixture
def escs():
    h = serve_devices(0, 3, esc_timeout_s=0.5)
    yield h
    h.close()


@pytest.mark.timeout(60)
def test_current_spins_the_motor_and_values_come_back(escs) -> None:
    d = _driver(escs.esc_ports, directions=[1, 1, -1])
    try:
        info = d.identify()
        assert [(i.major, i.minor, i.hw_name) for i in info] == [(6, 2, "60")] * 3
        r = _spin(d, [0.1, 0.1, 0.1], 0.3)
        assert (r.speed == 0).all() and not d.armed  # not armed: nothing turns
        assert all(e.omega == 0.0 for e in escs.escs)
        assert d.arm(), d.arm_refusal
        r = _spin(d, [0.1, 0.05, 0.1], 2.0)
        e0, e1, e2 = escs.escs
        assert e0.i_q == pytest.approx(0.1 / d.motor.kt, rel=1e-3)
        assert e2.i_q == pytest.approx(-0.1 / d.motor.kt, rel=1e-3)  # reversed ESC
        assert e0.omega > 600.0 and e1.omega < e0.omega and e2.omega < -600.0
        assert r.speed[0] == pytest.approx(e0.omega, rel=0.02)
        assert r.speed[2] == pytest.approx(-e2.omega, rel=0.02) and r.speed[2] > 600.0
        assert r.current_motor[0] == pytest.approx(9.42, abs=0.01)
        assert r.v_in == pytest.approx([11.1] * 3) and (r.temp_fet >= 25.0).all()
        assert (r.fault_code == 0).all() and (r.controller_id == [0, 1, 2]).all()
        assert r.erpm[0] == pytest.approx(e0.erpm, rel=0.02)
        assert not d.faults() and d.stats["crc_errors"] == 0
        d.disarm()
        r = _spin(d, [0.1, 0.1, 0.1], 1.5)
        t0 = time.monotonic()  # the simulated motors run on the wall clock: allow a loaded machine
        while not all(e.omega == 0.0 for e in escs.escs) and time.monotonic() - t0 < 10.0:
            r = _spin(d, [0.1, 0.1, 0.1], 0.2)
        assert all(e.omega == 0.0 for e in escs.escs)  # braked to a stop, then released
        assert all(e.mode == "off" for e in escs.escs)
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_watchdog_stops_the_motors_when_commands_stop(escs) -> None:
    d = _driver(escs.esc_ports, command_timeout_s=0.25)
    try:
        assert d.arm(), d.arm_refusal
        _spin(d, [0.1] * 3, 1.0)
        d.cycle([0.1] * 3)
        t_stop = time.monotonic()  # the loop hangs from here
        assert all(e.omega > 500.0 for e in escs.escs) and not d.faults()
        time.sleep(0.6)
        assert not d.armed
        f = [x for x in d.faults() if x.kind == "command_timeout"]
        assert len(f) == 3 and 0.24 <= f[0].time - t_stop < 0.25 + 0.3
        assert all(e.mode == "brake" for e in escs.escs)
        time.sleep(1.5)
        assert all(e.omega == 0.0 for e in escs.escs)  # the watchdog kept the stop going
        assert not d.arm()  # latched
        d.clear_faults()
        assert d.arm()
        d.disarm()
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_hold_keeps_commands_alive() -> None:
    """COMM_ALIVE every 5 ms keeps the ESCs' own command watchdog (1 s here) from releasing the motors
    over 2.5 s without a new command. (The devices share this process' GIL with the driver: a
    watchdog of 1 s rather than 0.5 s, so a loaded machine's stall of this thread is not taken for
    a missing keep-alive; the largest gap between two holds is in the message.)"""
    escs = serve_devices(0, 3, esc_timeout_s=1.0)
    d = _driver(escs.esc_ports)
    try:
        assert d.arm()
        d.cycle([0.08] * 3)
        t0 = last = time.monotonic()
        gap = 0.0
        while time.monotonic() - t0 < 2.5:  # longer than the ESCs' own timeout
            d.hold()
            now = time.monotonic()
            gap, last = max(gap, now - last), now
            time.sleep(0.005)
        assert d.armed and not d.faults()
        assert all(e.mode == "current" and e.timeouts == 0 for e in escs.escs), (
            gap, [(e.mode, e.timeouts) for e in escs.escs])
    finally:
        d.close()
        escs.close()


@pytest.mark.timeout(60)
def test_lost_link_and_esc_faults(escs) -> None:
    d = _driver(escs.esc_ports, link_timeout_s=0.4)
    try:
        assert d.arm()
        _spin(d, [0.1] * 3, 0.5)
        assert not d.faults()
        lost = escs.escs[1]
        lost.silent = True  # the cable is cut
        t0 = time.monotonic()
        while not any(f.kind == "link_lost" for f in d.faults()):
            d.cycle([0.1] * 3)
            time.sleep(0.002)
            assert time.monotonic() - t0 < 2.0
        f = d.faults()
        assert [x.esc for x in f] == [1]
        assert 0.39 < f[0].time - t0 < 0.4 + 0.3
        d.cycle([0.1] * 3)  # from the next cycle on it only gets stop commands
        assert d.readings.current_command[1] == 0.0 and d.readings.current_command[0] > 0
        time.sleep(0.3)  # the deaf ESC's own 0.5 s timeout released its motor
        assert lost.mode == "timeout" and lost.i_q == 0.0
        escs.escs[0].inject_fault(5)  # FAULT_CODE_OVER_TEMP_FET
        escs.escs[2].set_v_in(8.5)
        t0 = time.monotonic()
        want = {(0, "esc_fault"), (2, "undervoltage")}
        while not want <= {(f.esc, f.kind) for f in d.faults()}:
            d.cycle([0.1] * 3)
            time.sleep(0.002)
            assert time.monotonic() - t0 < 2.0, d.faults()
        assert next(f for f in d.faults() if f.kind == "esc_fault").detail == "over_temp_fet"
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_corrupted_replies_are_counted(escs) -> None:
    d = _driver(escs.esc_ports)
    try:
        assert d.arm()
        escs.escs[0].corrupt(5)
        _spin(d, [0.05] * 3, 0.3)
        assert d.stats["crc_errors"] + d.stats["framing_errors"] >= 5
        assert not d.faults() and d.readings.stamp[0] > time.monotonic() - 0.5
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_can_forwarding_on_one_port() -> None:
    with serve_devices(0, 3, esc_can=True, esc_timeout_s=0.5) as h:
        d = _driver(h.esc_ports, can_ids=h.esc_can_ids)
        try:
            assert len(d.identify()) == 3
            assert d.arm(), d.arm_refusal
            r = _spin(d, [0.1, 0.06, 0.03], 1.5)
            w = [e.omega for e in h.escs]
            assert w[0] > w[1] > w[2] > 100.0
            assert r.speed == pytest.approx(w, rel=0.03)
            assert list(r.controller_id) == [0, 1, 2]
            d.disarm()
        finally:
            d.close()


def test_open_failure_is_reported() -> None:
    with pytest.raises(VescError):
        VescEscDriver(["/dev/does-not-exist"]).open()
    d = VescEscDriver(["/dev/does-not-exist"])
    assert d.cycle([0.1]).current_command[0] == 0.0  # never opened: the cycle reports, not raises
    assert any(f.kind == "bus_error" for f in d.faults())
    assert np.isnan(d.readings.v_in).all()
