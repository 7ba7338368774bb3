"""The XL430 driver against the simulated bus over a pty: identify, configure, enable, torque
commands that move the servos the right way, sync reads of every field, faults (a servo that
stops answering, corrupted packets, a wrong model, overheat, brown-out, hardware errors, the bus
watchdog) and the measured cycle time; the bus budget and the torque map."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flightstack import xl430_table as xt
from flightstack.hal.dynamixel import (
    DynamixelIdentifyError,
    TorqueMap,
    XL430Driver,
    bus_budget,
)
from sim.devices import serve_devices

# wall-clock tests of devices served by threads of this process: never beside tests/test_sitl.py, whose
# processes starve these threads on a 2-core machine (one xdist worker runs the group in turn)
pytestmark = pytest.mark.xdist_group("wall_clock")

ROOT = Path(__file__).resolve().parents[1]
RAD = 2.0 * math.pi / xt.PULSES_PER_REV
# In-process devices share the GIL with the test on a loaded 2-core machine (the suite runs on
# both cores beside the scenarios): a generous receive latency and bus watchdog keep healthy
# servos from timing out; the fault tests count reads, not milliseconds.
LATENCY_MS = 100.0
WATCHDOG_MS = 1000.0


@pytest.fixture
def devices():
    h = serve_devices(6, 0)
    yield h
    h.close()


def _driver(h, **kw) -> XL430Driver:
    kw.setdefault("latency_ms", LATENCY_MS)
    kw.setdefault("watchdog_ms", WATCHDOG_MS)
    return XL430Driver(h.servo_port, **kw).open()


def _ready(h, **kw) -> XL430Driver:
    d = _driver(h, **kw)
    d.identify()
    d.configure()
    d.enable()
    return d


def _kinds(d: XL430Driver, sid: int) -> set[str]:
    return {f.kind for f in d.faults() if f.servo_id == sid}


def _reads_until(d: XL430Driver, sid: int, kind: str, tau=None, limit: int = 20) -> int:
    """Cycle until servo ``sid`` has fault ``kind``; the number of reads it took."""
    tau = np.zeros(6) if tau is None else tau
    for n in range(1, limit + 1):
        d.cycle(tau)
        if kind in _kinds(d, sid):
            return n
    raise AssertionError(f"servo {sid}: no {kind} fault in {limit} reads; faults {d.faults()}")


# --- budget and torque map -------------------------------------------------------------------------
def test_bus_budget() -> None:
    fast = bus_budget(4_500_000)
    plain = bus_budget(4_500_000, fast=False)
    assert (fast.write_bytes, fast.request_bytes, fast.reply_bytes) == (32, 20, 140)
    assert plain.reply_bytes == 6 * (11 + 18)
    assert fast.byte_us == pytest.approx(10 / 4.5)
    assert fast.wire_us == pytest.approx(192 * 10 / 4.5)  # 426.7 us
    assert plain.wire_us == pytest.approx(226 * 10 / 4.5)  # 502.2 us
    assert fast.write_us == pytest.approx(32 * 10 / 4.5)  # 71.1 us
    real = bus_budget(4_500_000, device_us=20.0)
    assert real.cycle_us == pytest.approx(426.67 + 120.0, abs=0.1)
    assert real.max_rate_hz < 2000.0  # write + full read does not fit the 2 kHz period
    assert bus_budget(4_000_000).wire_us == pytest.approx(480.0)
    assert bus_budget(1_000_000).max_rate_hz == pytest.approx(1e6 / 1920.0)


def test_torque_map() -> None:
    m = TorqueMap()
    w0 = 57.0 * 2 * math.pi / 60.0
    assert m.stall_torque == pytest.approx(1.4) and m.no_load_speed == pytest.approx(w0)
    assert m.pwm(1.4, 0.0, 11.1) == 885
    assert m.pwm(0.0, w0, 11.1) == 885  # full duty just holds the no-load speed
    assert m.pwm(-0.7, 0.0, 11.1) == pytest.approx(-442.5, abs=0.5)
    assert m.pwm(0.7, 0.0, 9.0) == pytest.approx(442.5 * 11.1 / 9.0, abs=0.5)  # low battery: more duty
    assert m.pwm(0.7, 0.0, np.nan) == pytest.approx(442.5, abs=0.5)  # no reading yet: nominal
    assert m.pwm(3.0, 1.0, 11.1) == 885 and m.pwm(-3.0, -1.0, 11.1) == -885  # clipped
    assert TorqueMap(pwm_limit=500).pwm(1.4, 0.0, 11.1) == 500
    rng = np.random.default_rng(1)
    tau = rng.uniform(-0.6, 0.6, 50)
    w = rng.uniform(-2.0, 2.0, 50)
    v = rng.uniform(10.0, 12.0, 50)
    back = m.torque(m.pwm(tau, w, v), w, v)
    assert np.max(np.abs(back - tau)) <= 0.5 * 1.4 / 885 * 12.0 / 11.1 + 1e-12  # one count


# --- set-up -------------------------------------------------------------------------------------------------
@pytest.mark.timeout(60)
def test_identify_and_configure(devices) -> None:
    d = _driver(devices, watchdog_ms=100.0)
    try:
        info = d.identify()
        assert sorted(info) == [11, 12, 21, 22, 31, 32]
        assert all(i.model_number == 1060 and i.firmware_version == 46 for i in info.values())
        d.configure()
        pos = xt.item("present_position").address
        for s in devices.bus.servos:
            assert s.get("operating_mode") == 16 and s.get("return_delay_time") == 0
            assert s.get("bus_watchdog") == 5  # 100 ms in 20 ms units
            assert s.get("goal_pwm") == 0 and s.get("torque_enable") == 0
            assert s.get("min_voltage_limit") == 95 and s.get("temperature_limit") == 72
            assert [s.get(f"indirect_address_{k}") for k in range(1, 5)] == [pos, pos + 1, pos + 2, pos + 3]
        d.enable()
        assert all(s.get("torque_enable") == 1 for s in devices.bus.servos)
        d.disable()
        time.sleep(0.02)
        assert all(s.get("torque_enable") == 0 and s.get("goal_pwm") == 0 for s in devices.bus.servos)
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_wrong_model_number_is_refused(devices) -> None:
    devices.bus.servo(21).set_model_number(1020)  # an XM430-W350 on the bus
    d = _driver(devices)
    try:
        with pytest.raises(DynamixelIdentifyError, match=r"servo 21: model number 1020, expected 1060"):
            d.identify()
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_missing_servo_is_refused(devices) -> None:
    devices.bus.servo(31).silent = True
    d = _driver(devices)
    try:
        with pytest.raises(DynamixelIdentifyError, match=r"servo 31: no answer to PING"):
            d.identify()
    finally:
        d.close()


# --- the loop -----------------------------------------------------------------------------------------------
@pytest.mark.timeout(60)
@pytest.mark.parametrize("read_mode", ["fast", "sync"])
def test_torque_moves_servos_the_right_way(devices, read_mode: str) -> None:
    signs = [1, -1, 1, 1, 1, 1]
    d = _ready(devices, signs=signs, read_mode=read_mode)
    try:
        tau = np.array([0.3, 0.3, 0.0, 0.0, -0.3, 0.0])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.4:
            r = d.cycle(tau)
        bus = devices.bus
        s11, s12, s21, s31 = (bus.servo(i) for i in (11, 12, 21, 31))
        assert s11.omega > 1.0 and s11.theta > 0.05  # positive torque turns it positive
        assert s12.omega < -1.0  # servo 12 is mounted reversed: servo CCW is gimbal negative
        assert s31.omega < -1.0
        assert s21.theta == 0.0 and s21.applied_pwm == 0  # no torque, friction holds it
        assert r.rate[0] > 1.0 and r.rate[1] > 1.0 and r.rate[4] < -1.0
        assert r.angle[0] > 0.05 and r.angle[1] > 0.05 and r.angle[4] < -0.05
        # the PWM the map sent: tau/tau_stall + omega/omega_0 (saturating as the servo speeds up)
        assert r.pwm_command[0] > 0 and r.pwm_command[1] > 0 and r.pwm_command[4] < 0
        d.cycle(np.zeros(6))
        assert r.angle[0] == pytest.approx(s11.theta, abs=0.02)  # one cycle of motion at ~6 rad/s
        assert r.angle[1] == pytest.approx(-s12.theta, abs=0.02)
        assert not d.faults()
        assert d.stats["bus_errors"] == 0
    finally:
        d.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("read_mode", ["fast", "sync"])
def test_sync_read_reports_every_field(devices, read_mode: str) -> None:
    d = _driver(devices, read_mode=read_mode, zero_counts=[100, 0, 0, 0, 0, 0])
    try:
        d.identify()
        d.configure()
        bus = devices.bus
        for k, s in enumerate(bus.servos):
            s.theta = (500 + 100 * k) * RAD
            s.set_temperature(30.0 + k)
            s.set_supply_voltage(11.0 + 0.1 * k)
        r = d.cycle(np.zeros(6))
        assert r.fresh.all()
        want_angle = [(500 + 100 * k - (100 if k == 0 else 0)) * RAD for k in range(6)]
        assert r.angle == pytest.approx(want_angle)
        assert r.voltage == pytest.approx([11.0 + 0.1 * k for k in range(6)])
        assert r.temperature == pytest.approx([30.0 + k for k in range(6)])
        assert (r.watchdog == WATCHDOG_MS / 20).all() and not r.torque_on.any() and (r.hw_error == 0).all()
        assert (r.pwm == 0).all() and (r.load == 0).all() and (r.rate == 0).all()
        assert d.gimbal_angles().shape == (3, 2)
        assert not d.faults()
    finally:
        d.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("read_mode,codec", [("fast", "compiled"), ("fast", "sdk"), ("sync", "compiled")])
def test_byte_stuffing_in_status_packets(devices, read_mode: str, codec: str) -> None:
    d = _driver(devices, read_mode=read_mode, codec=codec)
    try:
        d.identify()
        d.configure()
        counts = 0x00FDFFFF  # little-endian FF FF FD 00: a header pattern inside the data
        devices.bus.servo(21).theta = counts * RAD
        r = d.cycle(np.zeros(6))
        assert r.fresh.all() and round(r.angle[2] / RAD) == counts
        assert d.stats["corrupt"] == 0
    finally:
        d.close()


# --- faults -------------------------------------------------------------------------------------------------
@pytest.mark.timeout(90)
@pytest.mark.parametrize("codec", ["compiled", "sdk"])
def test_servo_that_stops_answering_is_faulted_within_two_reads(devices, codec: str) -> None:
    d = _ready(devices, codec=codec)
    try:
        for _ in range(20):
            d.cycle(np.full(6, 0.05))
        assert not d.faults()
        devices.bus.servo(22).silent = True
        t0 = time.monotonic()
        n = _reads_until(d, 22, "no_response", tau=np.full(6, 0.05))
        dt = time.monotonic() - t0
        assert n == d.miss_limit == 2
        print(f"servo loss detected after {dt * 1e3:.1f} ms ({n} reads)")  # the read count is the contract
        assert d.readings.fresh.sum() == 5 and not d.readings.fresh[3]  # the others keep reporting
        assert {f.servo_id for f in d.faults()} == {22}
        if codec == "sdk":
            assert d.stats["fast_failures"] >= 1  # the fast read failed; a plain sync read found who
        else:  # the slots that came, each with its CRC, named who is missing: no fallback needed
            assert d.stats["fast_short"] >= 2 and d.stats["fast_failures"] == 0
        # the servo that hears nothing stops itself after its Bus Watchdog
        time.sleep(WATCHDOG_MS * 1e-3 + 0.2)
        s22 = devices.bus.servo(22)
        assert s22.get("bus_watchdog") == -1 and s22.applied_pwm == 0
        # it comes back: a REBOOT-free recovery after clearing (its watchdog error is reported)
        s22.silent = False
        d.clear_faults()
        for _ in range(3):
            d.cycle(np.zeros(6))
        assert _kinds(d, 22) == {"bus_watchdog"}
    finally:
        d.close()


@pytest.mark.timeout(90)
def test_corrupted_packets_are_counted_and_handled(devices) -> None:
    d = _ready(devices, read_mode="sync", latency_ms=300.0)  # no stray timeout may add a miss
    try:
        for _ in range(5):
            d.cycle(np.zeros(6))
        devices.bus.servo(12).corrupt(1)
        for _ in range(5):
            d.cycle(np.zeros(6))
        assert d.stats["corrupt"] == 1 and d.stats["missed"] >= 1
        assert not d.faults()  # one bad packet is a miss, not a fault
        devices.bus.servo(12).corrupt(10_000)
        assert _reads_until(d, 12, "no_response") == 2
        assert {f.servo_id for f in d.faults()} == {12}
        devices.bus.servo(12).corrupt(0)
        d.clear_faults()
        devices.bus.inject_garbage(b"\xff\xff\xfd\x00\x0b\xff\x7f" + bytes(range(40)))
        for _ in range(5):
            d.cycle(np.zeros(6))
        assert not d.faults()
    finally:
        d.close()


@pytest.mark.timeout(90)
def test_fast_read_falls_back_and_recovers(devices) -> None:
    d = _ready(devices, read_mode="fast", fast_retry=5)
    try:
        d.cycle(np.zeros(6))
        devices.bus.servo(31).corrupt(1)
        d.cycle(np.zeros(6))
        assert d.stats["fast_failures"] == 1 and d.readings.fresh.all()  # same-cycle sync read
        for _ in range(8):
            d.cycle(np.zeros(6))
        assert d._fast_ok and not d.faults()
    finally:
        d.close()


@pytest.mark.timeout(90)
def test_overheat_brownout_and_hardware_errors(devices) -> None:
    d = _ready(devices)
    try:
        for _ in range(5):
            d.cycle(np.zeros(6))
        bus = devices.bus
        bus.servo(11).set_temperature(71.0)  # above the driver's 70 degC, below the servo's 72
        assert _reads_until(d, 11, "overheat") == 1
        assert "torque_off" not in _kinds(d, 11)
        bus.servo(21).set_supply_voltage(8.5)  # brown-out
        assert _reads_until(d, 21, "brownout") == 2
        assert "hardware_error" in _kinds(d, 21)  # below Min Voltage Limit: Input Voltage bit
        bus.servo(31).inject_hardware_error(xt.HWERR_ELECTRICAL_SHOCK)
        assert _reads_until(d, 31, "hardware_error") <= 2
        f = next(f for f in d.faults() if f.servo_id == 31 and f.kind == "hardware_error")
        assert "electrical_shock" in f.detail
        assert _reads_until(d, 31, "torque_off") <= 2  # Shutdown(63) took its torque
        bus.servo(12).set_temperature(75.0)  # past the servo's own limit: it shuts down
        assert _reads_until(d, 12, "overheat") == 1
        assert _reads_until(d, 12, "torque_off") <= 2
        assert {"hardware_error", "overheat", "torque_off"} <= _kinds(d, 12)
        assert d.reboot(31)
        d.clear_faults()
        d.cycle(np.zeros(6))
        assert "hardware_error" not in _kinds(d, 31)
    finally:
        d.close()


@pytest.mark.timeout(90)
def test_bus_watchdog_trips_when_the_cycle_stops(devices) -> None:
    d = _ready(devices, watchdog_ms=40.0)
    try:
        for _ in range(10):
            d.cycle(np.full(6, 0.2))
        assert all(s.get("bus_watchdog") == 2 for s in devices.bus.servos)
        time.sleep(0.2)  # the flight stack hangs for 200 ms
        assert all(s.get("bus_watchdog") == -1 and s.applied_pwm == 0 for s in devices.bus.servos)
        d.cycle(np.full(6, 0.2))
        assert {f.kind for f in d.faults()} == {"bus_watchdog"} and len(d.faults()) == 6
    finally:
        d.close()


@pytest.mark.timeout(60)
def test_cycle_never_raises(devices) -> None:
    d = _ready(devices)
    d.cycle(np.zeros(6))
    devices.close()  # the bus disappears under the driver
    for _ in range(3):
        d.cycle(np.zeros(6))
    assert d.faults()  # no_response or bus_error, but no exception
    d._port.closePort()
    d.cycle(np.zeros(6))
    assert any(f.kind == "bus_error" for f in d.faults())
    d._port = None


# --- the measured cycle time ------------------------------------------------------------------------
@pytest.mark.timeout(120)
def test_measured_cycle_time_against_a_separate_process() -> None:
    """Sync write + fast sync read of six servos, the devices in their own process (as real servos
    would be); the pty has no baud limit, so this is the Python-side cost of the cycle."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "sim.devices", "--escs", "0"], stdout=subprocess.PIPE,
                         text=True, cwd=ROOT, env=env)
    try:
        port = json.loads(p.stdout.readline())["servo_port"]
        out = {}
        for mode in ("fast", "sync"):
            d = XL430Driver(port, read_mode=mode, latency_ms=LATENCY_MS).open()
            d.identify()
            d.configure()
            d.enable()
            d.port.latency_ms = 5.0  # the loop's own timeout
            for _ in range(50):
                d.cycle(np.zeros(6))
            ts = np.empty(1000)
            for i in range(ts.size):
                t = time.perf_counter()
                d.cycle(np.zeros(6))
                ts[i] = time.perf_counter() - t
            d.close()
            out[mode] = {"median_ms": 1e3 * float(np.median(ts)),
                         "p99_ms": 1e3 * float(np.percentile(ts, 99)), "missed": d.stats["missed"]}
        budget = bus_budget(4_500_000)
        print(f"\nXL430 cycle, Python side: {out}; bus wire time at 4.5 Mbps {budget.wire_us:.0f} us")
        assert out["fast"]["median_ms"] < 10.0 and out["sync"]["median_ms"] < 10.0
    finally:
        p.terminate()
        p.wait(10)


# --- the compiled loop without the GIL -------------------------------------------------------------
@pytest.mark.timeout(60)
def test_nogil_loop_writes_reads_and_latches_a_silent_servo_within_two_reads(devices) -> None:
    from flightstack.hal.xl430_loop import READS, XL430Loop

    d = _ready(devices, signs=[1, -1, 1, 1, 1, 1], read_every=2)
    d.port.latency_ms = 20.0
    loop = XL430Loop(d, rate_hz=1000.0).start()
    try:
        loop.command(np.array([0.3, 0.3, 0.0, 0.0, -0.3, 0.0]))
        time.sleep(0.4)
        assert loop.poll()
        bus = devices.bus
        s11, s12, s31 = (bus.servo(i) for i in (11, 12, 31))
        assert s11.omega > 1.0 and s12.omega < -1.0 and s31.omega < -1.0  # as the driver's cycle
        r = d.readings
        assert r.fresh.all() and r.angle[0] > 0.05 and r.angle[1] > 0.05 and r.angle[4] < -0.05
        assert r.pwm_command[0] > 0 and r.pwm_command[4] < 0
        st = d.stats
        assert st["loop_writes"] > 100 and st["loop_reads"] >= st["loop_writes"] // 2 - 1
        assert not d.faults()
        # a servo goes silent between two reads: latched at the 2nd read after, the others fresh
        with loop.paused():
            bus.servo(22).silent = True
            r0 = int(loop.counters[READS])
        t0 = time.monotonic()
        while not any(f.servo_id == 22 for f in d.faults()) and time.monotonic() - t0 < 5.0:
            time.sleep(0.005)
            loop.poll()
        f = next(f for f in d.faults() if f.servo_id == 22)
        assert f.kind == "no_response" and f.cycle - r0 == d.miss_limit == 2
        assert {x.servo_id for x in d.faults()} == {22} and r.fresh.sum() == 5 and not r.fresh[3]
        # set-up calls run with the loop paused; its latches clear with the driver's
        bus.servo(22).silent = False
        loop.clear_faults()
        with loop.paused():
            d.disable()
        time.sleep(0.1)
        loop.poll()
        assert not d.faults() and not any(s.get("torque_enable") for s in bus.servos)
        assert (r.pwm_command == 0).all()  # torque off: the loop writes 0
    finally:
        loop.stop()
        d.close()
