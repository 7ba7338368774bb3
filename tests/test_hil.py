"""The hardware HAL (flightstack.hal.hardware) against the simulated devices: first the HAL alone
(arming follows the command, torques reach the servos and the ESCs, faults, motor stop), then the
hardware-in-the-loop bench end to end: the plant, the devices bridge and ``tricopter stack --hal
hardware`` as three processes over zenoh and pseudo-terminals (arm, take off and hold, read back,
a servo that stops answering, the failsafe, motors stopped)."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from flightstack.bus import InProcessBus
from flightstack.hal.hardware import HardwareActuators, axis_torques
from flightstack.model import VehicleParams
from flightstack.msg import messages as msg
from flightstack.msg.topics import ACTUATOR_STATUS
from sim.devices import serve_devices
from sim.harness.hil import HilConfig, run_hil

F = msg.ActuatorFault


def _wait(cond, timeout: float = 10.0, step=None) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if step is not None:
            step()
        if cond():
            return True
        time.sleep(0.002)
    return cond()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("mode", ["command", "periodic"])
def test_hal_arms_commands_faults_and_stops_the_motors(mode: str) -> None:
    """In one process (the devices share the GIL with the HAL: generous timeouts), devices with
    their own physics: the command's torques reach the servos with the gimbal geometry, spin
    torque spins the motors, disarming brakes them and takes the servo torque off, an overheating
    servo and an ESC fault code are reported, and close() leaves every motor released. In
    "periodic" mode (real time) the servos are cycled by the compiled loop without the GIL."""
    h = serve_devices(6, 3)
    bus = InProcessBus()
    statuses: list[msg.ActuatorStatus] = []
    bus.subscribe(ACTUATOR_STATUS, statuses.append)
    legs = np.asarray(VehicleParams().r, dtype=float)
    tilt = 0.1  # every TA tilted about its outer (leg) axis: the inner axis leaves the horizontal
    R0i = np.empty((3, 3, 3))
    for i in range(3):
        a = legs[i] / np.linalg.norm(legs[i])
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R0i[i] = np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * K @ K
    stack = SimpleNamespace(est=SimpleNamespace(R0i=R0i, w_rel=np.zeros((3, 3))), bundle=None,
                            vehicle_params=VehicleParams(), bus=bus)
    hal = HardwareActuators(h.servo_port, h.esc_ports, latency_ms=100.0, servo_kw={"watchdog_ms": 1000.0},
                            esc_kw={"link_timeout_s": 1.0, "command_timeout_s": 0.5},
                            switch_interval_s=None, stack=stack, mode=mode, rt_priority=None).start()
    try:
        assert {v["model"] for v in hal.info["servos"].values()} == {1060} and len(hal.info["escs"]) == 3
        u = np.array([[0.0, 0.06, 0.02], [0.06, 0.0, 0.02], [0.0, -0.06, 0.02]])  # ^i u_i [N m]
        tau = axis_torques(u, R0i, legs)
        assert np.allclose(tau[:, 2], 0.02)  # the spin torque is ^i u_i3
        k = [0]

        def command(armed: bool) -> None:
            hal.actuate(msg.ActuatorCommand(t=k[0] * 5e-4, step=k[0], u=u if armed else np.zeros((3, 3)),
                                            armed=armed))
            k[0] += 1
            time.sleep(0.001)

        # armed: torque on, the servos turn the way the axis torques say, the rotors spin up
        assert _wait(lambda: all(s.get("torque_enable") for s in h.bus.servos), step=lambda: command(True))
        assert _wait(lambda: min(e.omega for e in h.escs) > 30.0, step=lambda: command(True))
        moving = [s.omega for s in h.bus.servos]
        for j, s in enumerate(h.bus.servos):
            t_ax = tau[j // 2, j % 2]
            if abs(t_ax) > 0.03:  # above the servos' 0.02 N m Coulomb friction
                assert np.sign(moving[j]) == np.sign(t_ax), (s.servo_id, t_ax, moving[j])
        e_read = hal.esc.readings
        assert _wait(lambda: np.all(e_read.speed > 20.0), step=lambda: command(True))  # telemetry read back
        assert hal.faults() == (F(0), "")
        # disarmed: the ESCs brake to a stop, the servo torque goes off
        def idle() -> None:
            command(False)

        assert _wait(lambda: not any(s.get("torque_enable") for s in h.bus.servos), step=idle)
        assert _wait(lambda: all(e.mode in ("brake", "off") for e in h.escs), step=idle)
        assert _wait(lambda: max(abs(e.omega) for e in h.escs) < 1.0, timeout=20.0, step=idle)
        # faults: an overheating servo and an ESC fault code, within a few cycles
        h.bus.servo(21).set_temperature(71.0)
        h.escs[1].inject_fault(4)  # abs_over_current
        assert _wait(lambda: hal.faults()[0] & F.SERVO_OVERHEAT and hal.faults()[0] & F.ESC_FAULT,
                     step=idle)
        bits, text = hal.faults()
        assert "servo 21 overheat" in text and "ESC 2 esc_fault" in text
        assert _wait(lambda: any(st.faults & F.SERVO_OVERHEAT for st in statuses))  # on actuator_status
        rep = hal.report()
        if mode == "command":  # one servo cycle per command
            assert rep["counts"]["servo_cycles"] == rep["counts"]["cycles"] > 0
        else:  # the loop's own grid (as fast as in-process devices answer), a read every 2nd write
            c = rep["counts"]
            assert c["servo_cycles"] > 20 and c["servo_reads"] >= c["servo_cycles"] // 2 - 2
        assert {f["kind"] for f in rep["faults"]} >= {"overheat", "esc_fault"}
        # armed once more, then closed while commanding: close() stops everything
        h.escs[1].clear_fault()
        for _ in range(20):
            command(True)
    finally:
        hal.close()
        h.close()
    assert all(e.mode == "off" and e.target == 0.0 for e in h.escs)
    assert not any(s.get("torque_enable") for s in h.bus.servos)


@pytest.mark.timeout(240)
def test_hardware_in_the_loop_bench(tmp_path) -> None:
    """Plant (PWM-servo actuators), devices bridge and the stack on its hardware HAL, in lockstep:
    the stack arms, takes off to 0.25 m and holds through the real protocols; what it reads back
    from the servos and ESCs matches the plant; servo 12 falls silent at t = 2.4 s, the fault is
    raised within 2 reads and the commander lands; at the end the HAL stops the motors."""
    t_fault = 2.4
    rep = run_hil(HilConfig(
        hover=0.25, duration=3.0, seed=1, injections=[f"silent:12@{t_fault}"], out_dir=str(tmp_path),
        # a loaded 2-core machine (the suite on both cores) stalls processes by 50-400 ms at times:
        # wall-clock timeouts above that (simulated time is unaffected)
        stack_args=["--servo-latency-ms", "100", "--esc-link-timeout", "2", "--esc-command-timeout", "1",
                    "--hal-hold-max", "30"],
        timeout_s=200.0))
    print(f"\nHIL bench: wall {rep['wall_seconds']:.1f} s, CPU {rep['cpu_seconds']}")
    assert rep["exit_codes"] == {"devices": 0, "plant": 0, "stack": 0}
    stack, dev, plant = rep["stack"], rep["devices"], rep["plant"]
    hal = stack["hal"]
    n = round(3.0 * 2000)
    # the loop closed through the serial protocols: every exchange answered by the devices, one
    # servo write and one ESC write per command
    assert plant["exchanges"] == n and not plant["stack_lost"]
    # "late": answered after the bounded 0.5 s wall-clock wait (a stalled process on a loaded machine)
    assert dev["counts"]["answers"] == n and dev["counts"]["late"] <= n // 100
    c = hal["counts"]
    assert c["servo_cycles"] == c["esc_cycles"] == c["cycles"]
    assert 0 <= c["commands"] - c["cycles"] - c["overwritten"] <= 1  # the last may wait at close
    # a re-sent exchange is answered twice in lockstep; a stalled I/O thread (a loaded machine) lets
    # a newer command overwrite one not yet written: both rare
    assert c["overwritten"] <= n // 100
    # feedback every 2nd write until the fault (then every 50th: each read waits for servo 12)
    assert c["servo_reads"] >= round(t_fault * 2000) // 2 - 2
    # armed, took off, held
    msgs = stack["messages"]
    assert msgs[:4] == ["Armed", "Mode TAKEOFF", "Takeoff detected", "Mode HOLD"], msgs
    assert stack["hold_seconds"] > 0.2 and stack["position_error_max_m"] < 0.1, (hal["faults"], msgs)
    # read back: servo positions (2 pi / 4096 counts) and velocities, ESC speeds of the plant's motion
    rb = hal["readback_error"]
    assert rb["servo_angle_rad"]["rms"] < 2 * 2 * math.pi / 4096 and rb["servo_angle_rad"]["n"] > 1000
    assert rb["servo_rate_rad_s"]["rms"] < 0.5
    assert rb["esc_speed_rad_s"]["rms"] < 2.0
    last = hal["last_readback"]
    assert min(last["esc_speed_rad_s"]) > 600.0  # spinning near hover's 744 rad/s
    assert np.allclose(last["esc_speed_rad_s"], last["plant_spin_rad_s"], atol=3.0)
    # the fault: servo 12 no_response within 2 reads (read_every 2: 2 ms of simulated time), then
    # the commander's failsafe lands
    faults = hal["faults"]
    assert [(f["id"], f["kind"]) for f in faults] == [(12, "no_response")], faults
    print(f"servo 12 latched no_response {1e3 * (faults[0]['t_sim'] - t_fault):.2f} ms of simulated time "
          "after it fell silent")
    assert 0.0 <= faults[0]["t_sim"] - t_fault <= 0.0025
    assert dev["injections"][0]["done_t"] == pytest.approx(t_fault)
    assert "Failsafe: actuator fault (servo 12 no_response)" in msgs and "Mode LAND" in msgs
    assert stack["nav_state"] in ("LAND", "IDLE")
    # motors stopped: after the stack closed its HAL the ESCs are released, the servos that still
    # listen have their torque off, the silent one stopped itself (bus watchdog)
    for e in dev["escs"]:
        assert e["mode"] == "off" and e["current_a"] == 0.0
    for sid, s in dev["servos"].items():
        if s["silent"]:
            assert sid == "12" and s["bus_watchdog"] == -1 and s["applied_pwm"] == 0
        else:
            assert s["torque_enable"] == 0 and s["applied_pwm"] == 0
