"""A SITL's start-up as a newcomer meets it: a cold numba cache (NUMBA_CACHE_DIR an empty folder), either
start order, a peer that dies while it starts, and a process' error reaching the launcher's user.

Every process here is a real ``tricopter`` process on free ports, stopped by its own pid."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from flightstack.bus import free_endpoint

# wall-clock tests: not beside the in-process device tests (tests/test_vesc.py)
pytestmark = pytest.mark.xdist_group("wall_clock")

CLI = [sys.executable, "-m", "sim.harness.cli"]
QUIET = ["--no-mavlink", "--log-dir", ""]


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(p: subprocess.Popen, grace: float = 20.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


class _Lines:
    """A child's stderr, kept (and waited on) line by line."""

    def __init__(self, p: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._pump, args=(p.stderr,), daemon=True).start()

    def _pump(self, stream) -> None:
        for raw in iter(stream.readline, b""):
            with self._cond:
                self.lines.append(raw.decode(errors="replace").rstrip())
                self._cond.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not any(text in ln for ln in self.lines):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def text(self) -> str:
        with self._cond:
            return "\n".join(self.lines)


MISSION = """frame: ENU
waypoints:
  - {t: 0, x: 0, y: 0, z: 0.0965, yaw: 0, pitch: 0, roll: 0}
  - {t: 6, x: 0.3, y: 0, z: 1.0, yaw: -30, pitch: -10, roll: 0}
  - {t: 12, x: 0.3, y: 0.3, z: 1.0, yaw: -60, pitch: 0, roll: 0}
"""


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_cold_cache_sitl_waits_for_the_stack_and_compiles_nothing_after_ready(tmp_path) -> None:
    """The real cold start: an empty numba cache. Both processes compile before they say ready (the
    second waits for the first's lock), the plant's first exchange comes after the stack's READY (itself
    after its MAVLink bridge's), and a flight with arming, a mission upload and a landing over MAVLink
    (through the bridge process) compiles nothing afterwards."""
    from gcs.missionfile import load_mission
    from gcs.vehicle import GcsTimeoutError, Vehicle

    cache = tmp_path / "numba-cache"
    cache.mkdir()
    (tmp_path / "m.yaml").write_text(MISSION)
    items = load_mission(tmp_path / "m.yaml")
    gcs, api, gl, al = (_free_udp() for _ in range(4))
    report = tmp_path / "sitl.json"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    p = subprocess.Popen([*CLI, "sitl", "--speed", "max", "--seed", "4", "--log-dir", str(tmp_path / "logs"),
                          "--report", str(report), "--gcs-port", str(gcs), "--api-port", str(api),
                          "--gcs-listen", str(gl), "--api-listen", str(al)], env=env, stderr=subprocess.PIPE)
    err = _Lines(p)
    reached: list[int] = []
    try:
        with Vehicle(f"udpin:127.0.0.1:{gcs}", progress=False) as v:
            t0 = time.monotonic()
            while True:
                try:
                    v.wait_heartbeat(timeout=10)
                    break
                except GcsTimeoutError:
                    assert p.poll() is None, err.text()
                    assert time.monotonic() - t0 < 600, "no vehicle after 600 s:\n" + err.text()
            v.upload_mission(items)
            v.arm()
            reached = v.fly_mission(len(items), timeout=300)
            v.land()
            v.wait_landed(timeout=120)
    finally:
        _stop(p)
    assert reached == list(range(len(items))), err.text()
    text = err.text()
    assert "compiling flight kernels (first run only) 1/" in text
    rep = json.loads(report.read_text())
    assert rep["exit_codes"] == {"plant": 0, "stack": 0, "bridge": 0}, rep["errors"]
    st, pl = rep["startup"]["stack"], rep["startup"]["plant"]
    # the third process, the MAVLink bridge: the stack waited for its READY before its own
    assert st["bridge"]["failed"] is None and rep["bridge"]["vehicle"]["requests"] > 0
    assert st["warm_up"]["compiled"] + pl["warm_up"]["compiled"] > 100  # the cache really was cold
    # one compiled while the other waited for the cache's lock: never both at once
    waits = sorted((st["warm_up"]["waited_for_lock_s"], pl["warm_up"]["waited_for_lock_s"]))
    assert waits[0] < 1.0 < waits[1]
    # the lockstep exchange began only after the stack was ready
    assert rep["plant"]["first_exchange_unix_s"] >= st["jit"]["ready_unix_s"]
    # nothing compiled after ready, in either process, through arming, the upload and the landing
    for side in (st, pl):
        assert side["jit"]["compiled_after_ready"] == 0, side["jit"]["kernels_compiled_after_ready"]
    assert "Armed" in rep["stack"]["messages"] and rep["stack"]["armed"] is False


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("first", ["sim", "stack"])
def test_either_start_order_flies(tmp_path, first) -> None:
    """On two machines either side may start first: the first waits for the other's READY (no
    dead-peer timeout while it waits), then they fly."""
    ep = free_endpoint()
    cmds = {"sim": [*CLI, "sim", "--listen", ep, "--speed", "max", "--duration", "4", "--seed", "2",
                    "--report", str(tmp_path / "sim.json")],
            "stack": [*CLI, "stack", "--connect", ep, "--hover", "1.0", "--duration", "4", "--seed", "2",
                      *QUIET, "--report", str(tmp_path / "stack.json")]}
    second = "stack" if first == "sim" else "sim"
    procs = {first: subprocess.Popen(cmds[first], stderr=subprocess.PIPE)}
    err = _Lines(procs[first])
    try:
        assert err.wait_for("ready; waiting for the", 120), err.text()
        time.sleep(3.0)  # ready and waiting for longer than the 2 s dead-peer timeout
        assert procs[first].poll() is None, err.text()
        procs[second] = subprocess.Popen(cmds[second])
        rcs = {k: p.wait(timeout=240) for k, p in procs.items()}
    finally:
        for p in procs.values():
            _stop(p)
    assert rcs == {"sim": 0, "stack": 0}
    sim, stack = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("sim", "stack"))
    assert sim["exchanges"] == 8000 and not sim["stack_lost"] and not stack["plant_lost"]
    waited = {"sim": sim, "stack": stack}[first]["startup"]["peer_wait_s"]
    assert waited > 2.5  # it waited for its peer beyond the dead-peer timeout


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_peer_silent_during_its_start_is_reported_with_its_stage(tmp_path) -> None:
    """The stack starts on a cold cache and is frozen (SIGSTOP) while it compiles: the plant, ready and
    waiting, reports it failed 10 s after its last starting heartbeat, naming the stage it was in."""
    ep = free_endpoint()
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    sim = subprocess.Popen([*CLI, "sim", "--listen", ep, "--speed", "max",
                            "--report", str(tmp_path / "sim.json")], stderr=subprocess.PIPE)
    sim_err = _Lines(sim)
    stack = subprocess.Popen([*CLI, "stack", "--connect", ep, *QUIET], stderr=subprocess.PIPE,
                             env=dict(os.environ, NUMBA_CACHE_DIR=str(cache)))
    stack_err = _Lines(stack)
    try:
        assert stack_err.wait_for("compiling flight kernels (first run only) 2/", 240), stack_err.text()
        assert sim_err.wait_for("waiting for the stack", 60), sim_err.text()
        time.sleep(1.0)  # a heartbeat naming stage 2 has gone out
        stack.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        rc = sim.wait(timeout=60)
        took = time.monotonic() - t0
    finally:
        stack.send_signal(signal.SIGCONT)
        stack.kill()
        stack.wait(10)
        _stop(sim)
    assert rc == 1
    assert 9.0 < took < 20.0
    rep = json.loads((tmp_path / "sim.json").read_text())
    why = rep["startup"]["peer_failed"]
    assert "no starting heartbeat for 10 s" in why and "2/6 estimator and control chain" in why, why
    assert rep["exchanges"] == 0 and rep["stack_lost"] is True


def test_a_failing_process_reports_its_error_through_the_launcher(tmp_path) -> None:
    """``tricopter sitl`` names a child's own error (here the stack refuses an unknown parameter), in
    its output and in its report, not only the exit code."""
    report = tmp_path / "r.json"
    r = subprocess.run([*CLI, "sitl", "--speed", "max", "--duration", "2", *QUIET, "--param", "NOT_A_PARAM=1",
                        "--report", str(report)], capture_output=True, text=True, timeout=240)
    assert r.returncode != 0
    assert "the stack process exited with code 2: " in r.stderr and "NOT_A_PARAM" in r.stderr, r.stderr
    rep = json.loads(report.read_text())
    assert "NOT_A_PARAM" in rep["errors"]["stack"]
    assert Path(report).exists()


KERNEL_PKG = '''
from numba import njit


@njit(cache=True)
def g(x):
    return x + 1.0


@njit(cache=True)
def f(x):
    return g(x) * 2.0
'''

WARM = '''
import sys
from flightstack.jit import Stage, compile_stages
import kpkg.k as k
rep = compile_stages([Stage("kpkg", lambda: k.f(1.0))], who="test")
print("RESULT", k.f(1.0), rep.compiled)
'''


def test_a_cached_kernel_numba_cannot_load_is_dropped_and_compiled_again(tmp_path) -> None:
    """numba raises (instead of compiling again) when a cache entry cannot be loaded: a damaged file, or
    one an older version of the code wrote. The warm-up drops that entry, says so, and compiles it."""
    pkg = tmp_path / "kpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "k.py").write_text(KERNEL_PKG)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(Path(__file__).parents[1])]),
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", WARM], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)

    first = run()
    assert first.returncode == 0 and "RESULT 4.0" in first.stdout, first.stderr[-2000:]
    # in the cache folder of this version of the sources (flightstack.kernel_cache)
    data = sorted((tmp_path / "cache").rglob("k.f-*.nbc"))
    assert data, list((tmp_path / "cache").rglob("*"))
    for d in data:
        d.write_bytes(b"damaged\n")
    # numba alone fails on it
    bare = subprocess.run([sys.executable, "-c", "import flightstack, kpkg.k as k; k.f(1.0)"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert bare.returncode != 0
    second = run()
    assert second.returncode == 0 and "RESULT 4.0" in second.stdout, second.stderr[-2000:]
    assert "could not be loaded" in second.stderr and "compiling it again" in second.stderr, second.stderr
    third = run()  # the new entry loads: nothing to compile, nothing dropped
    assert third.returncode == 0 and third.stdout.split()[-1] == "0", third.stdout + third.stderr
    assert "could not be loaded" not in third.stderr


def test_the_kernel_cache_is_one_folder_per_version_of_the_sources(tmp_path) -> None:
    """numba checks a cached kernel against its own file only; a kernel that compiled in another module's
    constants must not load after that module changed. The cache folder is named after every source of
    flightstack and sim (flightstack.kernel_cache): a changed source gives another folder, the same
    sources the same one, and a child process keeps its parent's folder (no folder inside it)."""
    from flightstack import kernel_cache

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    code = "import os, flightstack, numba; print(os.environ['NUMBA_CACHE_DIR'], numba.config.CACHE_DIR)"

    def folder(e) -> list[str]:
        out = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=120,
                             cwd=Path(__file__).parents[1])
        assert out.returncode == 0, out.stderr
        return out.stdout.split()

    digest = kernel_cache.source_hash()
    first = folder(env)
    assert first == [str(tmp_path / "cache" / digest)] * 2
    assert folder({**env, "NUMBA_CACHE_DIR": first[0]}) == first  # a child: the same folder
    # another version of the sources (one file changed, in a copy of the tree): another folder
    tree = tmp_path / "tree"
    for pkg in ("flightstack", "sim"):
        shutil.copytree(Path(__file__).parents[1] / pkg, tree / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    (tree / "flightstack" / "control" / "step.py").write_text(
        (tree / "flightstack" / "control" / "step.py").read_text() + "\n# changed\n")
    other = subprocess.run([sys.executable, "-c", code], env={**env, "PYTHONPATH": str(tree)}, cwd=tree,
                           capture_output=True, text=True, timeout=120)
    assert other.returncode == 0, other.stderr
    changed = other.stdout.split()[0]
    assert Path(changed).parent == tmp_path / "cache" and Path(changed).name != digest
