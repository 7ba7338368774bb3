"""The 3D view's sources and the view itself: the plant's ``truth`` topic, the view's drawing state, and
the view in a real browser (headless Chromium) on a running SITL."""

from __future__ import annotations

import os
import tempfile

import numpy as np

from flightstack.bus import InProcessBus
from flightstack.msg import messages as msg
from flightstack.msg.topics import TOPICS, TRUTH, TRUTH_RATE_HZ
from sim.node import PlantNode, PlantNodeConfig
from tests.procs import stop


def test_the_plant_publishes_its_true_state_on_truth_at_its_rate_as_telemetry() -> None:
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=1))
    got: list[msg.TruthState] = []
    sub = bus.subscribe(TRUTH, got.append)
    idle = msg.ActuatorCommand(t=0.0, step=0, u=np.zeros((3, 3)), armed=False)
    bundled: dict[float, tuple[np.ndarray, ...]] = {}
    for _ in range(2000):  # one simulated second, the vehicle settling on its gear
        b = node.bundle()
        bundled[b.t] = (b.truth.x0.copy(), b.truth.R.copy(), b.truth.u_applied.copy())  # views of the state
        node.period(idle)
    sub.close()
    assert len(got) == round(TRUTH_RATE_HZ)
    assert np.allclose(np.diff([g.t for g in got]), 1.0 / TRUTH_RATE_HZ)
    # the state of the bundle at the same instant (the one the stack's logger records)
    for g in got:
        x0, R, u = bundled[g.t]
        assert np.array_equal(g.x0, x0) and np.array_equal(g.R, R) and np.array_equal(g.u_applied, u)
    assert got[0].x0[2] != got[-1].x0[2]  # it settles: the messages are not one state repeated
    # telemetry, not the lockstep exchange: zenoh drops it under congestion
    assert not TOPICS[TRUTH].lockstep


# --- the view in a real browser on a running SITL ------------------------------------------------------

BACKGROUND = (255, 255, 255)  # viser's light theme: the page behind the grid
DRAWN_MIN = 0.02  # the "drawn": at least 2 % of the 3D viewport's pixels differ from the background
COLOURED_MIN = 5e-4  # and the vehicle is there: saturated pixels (TAs, thrust, trail; the grid is grey)
#: where the browser test leaves its second screenshot
ARTEFACT = os.path.join(tempfile.gettempdir(), "tricopter-view-test.png")
MOVED_MIN = 1e-3  # "moved": more than 0.1 % of the 3D viewport's pixels changed in the second between shots


def _viewport(png: bytes) -> np.ndarray:
    """The 3D viewport of a screenshot: left of the side panel (its text changes with every frame) and
    below the renderer's 'software WebGL' notice."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return img[160:-80, : int(0.58 * img.shape[1])]


def _fractions(a: bytes, b: bytes) -> dict[str, float]:
    """Drawn and coloured fractions of each shot's viewport, and the fraction that changed between them."""
    va, vb = _viewport(a), _viewport(b)
    bg = np.array(BACKGROUND, dtype=np.int16)
    out = {}
    for k, v in (("a", va), ("b", vb)):
        out[f"drawn_{k}"] = float(np.mean(np.any(np.abs(v - bg) > 8, axis=2)))
        out[f"coloured_{k}"] = float(np.mean(v.max(axis=2) - v.min(axis=2) > 60))
    out["moved"] = float(np.mean(np.any(np.abs(va - vb) > 8, axis=2))) if va.shape == vb.shape else 1.0
    return out


def test_the_view_draws_the_climbing_vehicle_in_headless_chromium(tmp_path) -> None:
    """``tricopter sitl --view`` at speed 1 (the climb of ``--hover`` lasts about 4 s), the page loaded in
    Debian's chromium (WebGL on SwiftShader), two screenshots a second apart once the truth flows."""
    import shutil
    import subprocess
    import sys
    import time
    import urllib.request
    from pathlib import Path

    import pytest
    from browser import Chromium, chromium_path

    if chromium_path() is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed: .ci/run installs it (apt-get install chromium)")
        pytest.skip("chromium is not installed (apt-get install chromium): the browser test needs it")
    from flightstack.bus import free_port

    port = free_port()
    report = tmp_path / "view_report.json"
    cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--view", "--view-port", str(port),
           "--hover", "1", "--no-mavlink", "--seed", "1", "--duration", "14", "--speed", "1", "--log-dir", "",
           "--report", str(report)]
    sitl = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline:  # the page is served, then the exchange starts
            line = sitl.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "exchange over" in line:
                break
        assert any("tricopter view: http://127.0.0.1:" in x for x in lines), "".join(lines[-20:])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        with Chromium(1000, 700) as c:
            c.open(f"http://127.0.0.1:{port}/")
            # the first shot once the page shows the vehicle (loading the client takes a few seconds on
            # a loaded machine), the second a second later
            until = time.monotonic() + 40.0
            while True:
                a = c.screenshot()
                f = _fractions(a, a)
                shown = f["coloured_a"] >= COLOURED_MIN and f["drawn_a"] >= DRAWN_MIN
                if shown or time.monotonic() > until:
                    break
                time.sleep(0.5)
            time.sleep(1.0)
            b = c.screenshot()
        f = _fractions(a, b)
        (tmp_path / "view_1.png").write_bytes(a)
        (tmp_path / "view_2.png").write_bytes(b)
        # the artefact: the second shot, at ARTEFACT (or $VIEW_SCREENSHOT, e.g. docs/img/view.png)
        keep = Path(os.environ.get("VIEW_SCREENSHOT") or ARTEFACT)
        keep.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tmp_path / "view_2.png", keep)
        assert f["drawn_a"] >= DRAWN_MIN and f["drawn_b"] >= DRAWN_MIN, (f, tmp_path)
        assert f["coloured_a"] >= COLOURED_MIN and f["coloured_b"] >= COLOURED_MIN, (f, tmp_path)
        assert f["moved"] > MOVED_MIN, (f, tmp_path)
    finally:
        stop(sitl, 30.0, group=True)


def test_a_flight_log_replays_as_view_samples_that_follow_the_flight(tmp_path) -> None:
    """A hover flown in one process (stack and plant on the in-process bus) logs its ULog; the replay's
    samples climb as the plant did, with each TA's axis, spin and command from ``ta_state``."""
    from flightstack.model import VehicleParams
    from flightstack.runtime import FlightStack, StackConfig
    from sim.view.replay import LogReplay

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=2))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=str(tmp_path)))
    for _ in range(round(6.0 * 2000)):
        node.period(stack.on_bundle(node.bundle()))
    stack.close()
    (log,) = sorted(tmp_path.rglob("*.ulg"))
    rep = LogReplay(log)
    z = np.array([s.x0[2] for s in rep.samples])
    assert z[0] < 0.2 and abs(z[-1] - node.plant.y[2]) < 0.05 and z.max() > 0.8
    last = rep.samples[-1]
    assert np.allclose(np.linalg.norm(last.R_ta[:, :, 2], axis=1), 1.0)
    assert np.all(np.abs(last.spin - VehicleParams().hover_spin()) < 0.2 * VehicleParams().hover_spin())
    assert np.all(np.isfinite(last.u)) and np.isfinite(last.psi0) and last.position_error < 0.1


def test_the_live_source_hears_every_vehicle_keeps_the_latest_and_marks_a_silent_one_stale() -> None:
    """Two vehicles publish truth over real zenoh sessions that connect to the view (``--listen``: zenoh
    peers do not forward between peers); the view's source (all vehicles) keeps only the latest sample
    of each, and a vehicle that stops publishing ages past STALE_S."""
    import time

    from flightstack.bus import ZenohBus, free_endpoint
    from sim.view.live import STALE_S, LiveSource, sample_from

    ep = free_endpoint()
    src = LiveSource((), listen=[ep])
    pubs = {"v1": ZenohBus("v1", connect=[ep]), "v2": ZenohBus("v2", connect=[ep])}
    try:
        def truth(t: float, z: float) -> msg.TruthState:
            R = np.broadcast_to(np.eye(3), (3, 3, 3)).copy()
            return msg.TruthState(t=t, x0=np.array([0.0, 0.0, z]), v0=np.zeros(3), R0=np.eye(3),
                                  w0=np.zeros(3), R=R, w=np.tile([0.0, 0.0, 700.0], (3, 1)),
                                  u_applied=np.zeros((3, 3)))

        deadline = time.monotonic() + 10.0
        k = 0
        while time.monotonic() < deadline and sorted(src.seen()) != ["v1", "v2"]:
            for name, bus in pubs.items():
                bus.publish(TRUTH, truth(0.02 * k, 0.01 * k + (1.0 if name == "v2" else 0.0)))
            k += 1
            time.sleep(0.02)
        assert sorted(src.seen()) == ["v1", "v2"]
        for j in range(20):  # v2 goes on, v1 falls silent
            pubs["v2"].publish(TRUTH, truth(0.02 * (k + j), 5.0))
            time.sleep(0.1 * STALE_S)
        time.sleep(0.2)
        m1, age1 = src.latest("v1")
        m2, age2 = src.latest("v2")
        assert age1 > STALE_S and age2 < STALE_S
        s2 = sample_from(m2)
        assert s2.true_pose and s2.x0[2] == 5.0 and s2.t == 0.02 * (k + 19)  # the latest, not a queue
        assert np.allclose(s2.spin, 700.0) and sample_from(m1).x0[2] < 1.0
        assert src.decode_errors == 0
    finally:
        src.close()
        for bus in pubs.values():
            bus.close()
