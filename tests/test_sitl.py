"""SITL integration: the plant and the flight stack as real processes over a real zenoh session on
loopback, on free ports picked here."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from flightstack.bus import free_endpoint
from sim.harness.sitl import SitlConfig, run_sitl
from tests.procs import stop

# in the "wall_clock" group: not beside the in-process device tests (tests/test_vesc.py)
pytestmark = [pytest.mark.timeout(300), pytest.mark.xdist_group("wall_clock")]

CLI = [sys.executable, "-m", "sim.harness.cli"]
QUIET = ["--no-mavlink", "--log-dir", ""]  # no fixed MAVLink ports (tests run in parallel), no log folder


@pytest.mark.slow
def test_lockstep_hover_across_two_processes(tmp_path) -> None:
    rep = run_sitl(SitlConfig(speed=None, hover=1.0, duration=12.0, seed=3, report=str(tmp_path / "r.json"),
                              extra_stack_args=QUIET))
    assert rep["exit_codes"] == {"plant": 0, "stack": 0}
    stack, plant = rep["stack"], rep["plant"]
    assert stack["nav_state"] == "HOLD" and stack["hold_seconds"] > 5.0
    assert rep["position_error_max_m"] < 0.05  # hover under noise, wind and parameter errors
    assert rep["psi0_max_pct"] < 0.5
    assert rep["attitude_estimate_error_rms_deg"] < 0.1582
    assert stack["estimator"]["latched_faults"] == [] and stack["estimator"]["counters"]["mocap_used"] > 1000
    assert plant["exchanges"] == 24_000 and not plant["stack_lost"]
    assert set(rep["tasks"]) >= {"pose", "vectoring", "commander"}
    assert rep["tasks"]["vectoring"]["runs"] == 24_000 and rep["tasks"]["pose"]["runs"] == 6_000
    # the 2 kHz call's stages, timed inside it: all but the samples with a pose (100 Hz) and the
    # arming ran compiled
    st = stack["stages"]
    assert set(st) == {"estimator", "vectoring", "output"}
    assert all(0.9 * 24_000 < s["runs"] < 24_000 and 0.0 < s["exec_p50_s"] <= s["exec_p99_s"]
               for s in st.values())
    assert json.loads((tmp_path / "r.json").read_text())["real_time_factor"] > 0
    # both loops ran with the start-up heap frozen out of the garbage collector's walks
    assert stack["gc"]["frozen"] > 1000 and plant["gc"]["frozen"] > 1000


@pytest.mark.slow
def test_same_seed_same_flight() -> None:
    # the first run blocks on zenoh's default transport, the second busy-waits on both sides over the
    # low-latency transport: the same flight
    a = run_sitl(SitlConfig(speed=None, hover=0.5, duration=4.0, seed=11, extra_stack_args=QUIET,
                            low_latency=False))
    b = run_sitl(SitlConfig(speed=None, hover=0.5, duration=4.0, seed=11, extra_stack_args=QUIET, spin=True,
                            low_latency=True))
    assert a["plant"]["final_position_m"] == b["plant"]["final_position_m"]
    c = run_sitl(SitlConfig(speed=None, hover=0.5, duration=4.0, seed=12, extra_stack_args=QUIET))
    assert a["plant"]["final_position_m"] != c["plant"]["final_position_m"]


def _start(args: list[str], tmp_path, name: str) -> tuple[subprocess.Popen, str]:
    report = str(tmp_path / f"{name}.json")
    return subprocess.Popen([*CLI, *args, "--report", report]), report


@pytest.mark.parametrize(("victim", "wait"),
                         [("plant", "--no-spin"), ("plant", "--spin"), ("stack", "--spin")])
def test_a_killed_peer_is_detected_and_the_survivor_fails_safe(tmp_path, victim, wait) -> None:
    """SIGKILL one side mid-flight: the stack reports the lost plant and stops its motors; the plant
    reports the lost stack; each within the stated 2 s timeout, blocking or busy-waiting."""
    from flightstack.bus import ZenohBus
    from flightstack.msg.topics import COMMANDER_STATUS

    ep, ep_stack = free_endpoint(), free_endpoint()
    procs = {"plant": _start(["sim", "--listen", ep, "--speed", "max", wait], tmp_path, "plant"),
             "stack": _start(["stack", "--connect", ep, "--listen", ep_stack, "--hover", "1.0", *QUIET, wait],
                             tmp_path, "stack")}
    survivor = "stack" if victim == "plant" else "plant"
    try:
        # exchanging: the stack's clock (its commander status) past 2 s of flight; a loaded machine
        # starts two numba processes slowly, so this waits for the flight, not for a wall time
        with ZenohBus(connect=[ep_stack]) as bus:
            status = bus.mailbox(COMMANDER_STATUS).wait_for(lambda m: m.t > 2.0, timeout=240)
        assert status is not None
        assert all(p.poll() is None for p, _ in procs.values())
        procs[victim][0].send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        rc = procs[survivor][0].wait(timeout=90)
        detected = time.monotonic() - t0
    finally:
        for p, _ in procs.values():
            if p.poll() is None:
                p.kill()
    assert rc == 1
    rep = json.loads(open(procs[survivor][1]).read())
    assert rep["exchanges"] > 100
    assert rep["plant_lost"] is True if survivor == "stack" else rep["stack_lost"] is True
    assert detected < 2.0 + 5.0  # the stated 2 s timeout, plus process shutdown


def test_malformed_message_on_a_topic_is_counted_and_dropped(tmp_path) -> None:
    from flightstack.bus import ZenohBus
    from flightstack.msg.topics import COMMANDER_STATUS

    ep, ep_stack = free_endpoint(), free_endpoint()
    # the per-sample exchange over zenoh (on one host it is shared memory by default): the path a
    # malformed sample can come in by
    plant, _ = _start(["sim", "--listen", ep, "--speed", "1", "--duration", "6", "--exchange", "zenoh"],
                      tmp_path, "plant")
    stack, stack_rep = _start(["stack", "--connect", ep, "--listen", ep_stack, "--duration", "6",
                               "--no-mavlink", "--log-dir", "", "--exchange", "zenoh"], tmp_path, "stack")
    try:
        with ZenohBus(connect=[ep_stack]) as bus:  # a third peer, talking to the stack directly
            assert bus.wait_connected(1, timeout=20)
            # the stack's loop is running (it subscribes to sensors once both sides are ready)
            assert bus.mailbox(COMMANDER_STATUS).wait_for(None, timeout=120) is not None
            for _ in range(20):
                bus.publish_raw("sensors", b"\x00garbage that is no SensorBundle")
                time.sleep(0.05)
        # tricopter status reads the running stack's scheduler and commander status topics
        st = subprocess.run([*CLI, "status", "--connect", ep_stack, "--timeout", "30"], capture_output=True,
                            text=True, timeout=60)
        assert st.returncode == 0, st.stderr
        assert "vectoring" in st.stdout and "2000.0" in st.stdout and "DISARMED" in st.stdout
        assert stack.wait(timeout=120) == 0 and plant.wait(timeout=60) == 0
    finally:
        for p in (plant, stack):
            if p.poll() is None:
                p.kill()
    rep = json.loads(open(stack_rep).read())
    assert rep["bus"]["sensors"]["decode_errors"] >= 1
    assert rep["exchanges"] == 12000 and not rep["plant_lost"]


def test_parameters_set_at_start_up(tmp_path) -> None:
    """``--param NAME=VALUE`` (PX4's ``param set`` at start-up) reaches the stack through ``sitl``
    and shows in its report; an unknown name or a value out of range is refused before flying."""
    rep = run_sitl(SitlConfig(speed=None, duration=0.5, seed=1, report=str(tmp_path / "r.json"),
                              extra_stack_args=[*QUIET, "--param", "TRI_VEC_DLY=5e-4", "--param=TRI_KW=90"]))
    assert rep["exit_codes"] == {"plant": 0, "stack": 0}
    changed = rep["stack"]["params_changed"]
    assert set(changed) == {"TRI_VEC_DLY", "TRI_KW"}
    assert changed["TRI_VEC_DLY"] == pytest.approx(5e-4) and changed["TRI_KW"] == pytest.approx(90.0)
    for bad, why in (("NOPE=1", "unknown parameter 'NOPE'"), ("TRI_VEC_DLY=1", "outside"),
                     ("TRI_KW", "expected NAME=VALUE")):
        r = subprocess.run([*CLI, "stack", *QUIET, "--param", bad, "--connect", free_endpoint()],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and why in r.stderr, (bad, r.returncode, r.stderr)


def _mavlink_ports() -> tuple[list[str], int]:
    from sim.harness.mavlink_testing import free_udp_port

    gcs_port = free_udp_port()
    return ["--gcs-port", str(gcs_port), "--api-port", str(free_udp_port()), "--gcs-listen", "0",
            "--api-listen", "0"], gcs_port


def test_three_processes_plant_stack_and_bridge_start_serve_and_stop(tmp_path) -> None:
    """``tricopter sitl`` runs the bridge as a third process: a ground station hears it once the
    flight runs, reads a parameter through it (a query across the processes), and the launcher
    stops all three, each by its own pid, with its report."""
    import threading

    import gcs

    ports, gcs_port = _mavlink_ports()
    seen: dict = {}

    def client() -> None:
        v = gcs.Vehicle(f"udpin:127.0.0.1:{gcs_port}")
        try:
            v.wait_heartbeat(200.0)
            seen["heartbeat"] = True
            seen["MIS_TAKEOFF_ALT"] = v.param_get("MIS_TAKEOFF_ALT", timeout=3.0)
        except gcs.GcsError as exc:
            seen["error"] = str(exc)
        finally:
            v.close()

    th = threading.Thread(target=client, daemon=True)
    th.start()
    rep = run_sitl(SitlConfig(speed=1.0, hover=1.0, duration=8.0, seed=2, extra_stack_args=["--log-dir", ""],
                              mavlink=ports, report=str(tmp_path / "r.json")))
    th.join(10.0)
    assert rep["exit_codes"] == {"plant": 0, "stack": 0, "bridge": 0}, rep["errors"]
    assert len(set(rep["pids"].values())) == 3
    assert seen.get("heartbeat") and seen.get("MIS_TAKEOFF_ALT") == pytest.approx(1.0), seen
    b = rep["bridge"]
    assert b["process"] == "bridge" and b["polls"] > 100 and b["vehicle"]["requests"] >= 1
    assert rep["stack"]["bus"]["vehicle_status"]["published"] >= 0.9 * 50 * 8.0  # 50 Hz for the streams


def test_the_bridge_alone_answers_a_command_with_a_failure_when_no_stack_serves(tmp_path) -> None:
    """``tricopter mavlink --connect EP`` with no stack: it starts, and a command gets
    MAV_RESULT_FAILED with the reason at once (no hang); SIGTERM ends it cleanly."""
    from pymavlink import mavutil

    from sim.harness.mavlink_testing import free_udp_port

    listen = free_udp_port()
    ports = ["--gcs-port", str(free_udp_port()), "--api-port", "0", "--gcs-listen", str(listen)]
    proc = subprocess.Popen([*CLI, "mavlink", "--connect", free_endpoint(), *ports, "--report",
                             str(tmp_path / "b.json")])
    try:
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{listen}", source_system=255, dialect="common")
        ack, text, t0 = None, [], time.monotonic()
        while ack is None and time.monotonic() - t0 < 60.0:
            m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
            sent = time.monotonic()
            while time.monotonic() - sent < 1.0:
                r = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
                if r is not None and r.get_type() == "STATUSTEXT":
                    text.append(r.text)
                elif r is not None:
                    ack, latency = r, time.monotonic() - sent
                    break
        assert ack is not None and ack.command == 400 and ack.result == 4 and latency < 0.5  # FAILED, at once
        time.sleep(0.3)
        while (r := m.recv_match(type="STATUSTEXT", blocking=False)) is not None:
            text.append(r.text)
        assert any("flight stack" in t for t in text), text
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(20)
    assert rc == 0 and json.loads((tmp_path / "b.json").read_text())["counters"]["commands"] >= 1


def test_the_stack_alone_starts_its_bridge_as_a_child_and_stops_it(tmp_path) -> None:
    """``tricopter stack`` (plant apart, as on two machines) starts its MAVLink bridge as a child
    process: a ground station hears the vehicle; SIGTERM to the stack stops its bridge too (by pid)."""
    import os

    import gcs

    ports, gcs_port = _mavlink_ports()
    ep = free_endpoint()
    plant, _ = _start(["sim", "--listen", ep, "--speed", "1", "--duration", "600"], tmp_path, "plant")
    stack, stack_rep = _start(["stack", "--connect", ep, "--hover", "1.0", "--log-dir", "", *ports], tmp_path,
                              "stack")
    try:
        v = gcs.Vehicle(f"udpin:127.0.0.1:{gcs_port}")
        try:
            v.wait_heartbeat(240.0)
        finally:
            v.close()
        stack.send_signal(signal.SIGTERM)
        stack.wait(60)
    finally:
        for p in (stack, plant):
            if p.poll() is None:
                p.kill()
                p.wait(10)
    rep = json.loads(open(stack_rep).read())
    b = rep["bridge"]
    assert b["exit_code"] == 0 and b["process"] == "bridge" and b["polls"] > 0
    with pytest.raises(ProcessLookupError):
        os.kill(b["pid"], 0)  # gone, not orphaned
    assert rep["startup"]["bridge"]["failed"] is None


@pytest.mark.parametrize("seed", [1, 2])
def test_the_timeline_of_an_exchange_is_in_order_on_one_clock(tmp_path, seed: int) -> None:
    """``tricopter sitl --timeline DIR``: the plant's and the stack's timestamps of each exchange,
    joined by index, come in the order of the exchange (publish, stack handler, estimator, vectoring,
    output begun, plant wake, applied) on the host's one clock, and the plant's own sample-to-answer
    latency lies inside the timeline's sample-to-applied."""
    report = tmp_path / "r.json"
    proc = subprocess.Popen([*CLI, "sitl", "--speed", "max", "--hover", "0.5", "--duration", "2",
                             "--seed", str(seed), *QUIET, "--report", str(report),
                             "--timeline", str(tmp_path / "stamps")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=240)
    finally:
        stop(proc, 5.0, group=True)  # the launcher and the processes it started, by its own id
    assert proc.returncode == 0, err[-2000:]
    assert "| sample -> applied |" in out
    rep = json.loads(report.read_text())
    tl = rep["timeline"]
    assert tl["samples"] > 0.8 * 4000  # the compiled call answered nearly all (not the estimator's start)
    for name in ("publish -> stack handler", "handler -> estimator done", "estimator -> vectoring done",
                 "vectoring -> output begun", "output begun -> plant wake", "plant wake -> applied",
                 "output call (begun -> returned)"):
        assert tl[name]["min_us"] >= 0.0, (name, tl[name])
    whole = tl["sample -> applied"]
    assert rep["plant"]["exchange_latency_p50_s"] * 1e6 <= whole["p50_us"] + 1.0
    latency_us = rep["plant"]["exchange_latency_p50_s"] * 1e6
    assert whole["p50_us"] <= latency_us + tl["plant wake -> applied"]["p99_us"]
