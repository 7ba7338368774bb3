"""Helpers for protocol tests: free UDP ports, a stand-in vehicle behind a bridge, a lossy UDP proxy, and
the SITL as its three processes.

Test infrastructure (used by tests/test_mavlink_*.py, tests/test_gcs.py, tests/test_sitl_clients.py and
the SITL flows); the vehicle of :class:`StandInHarness` is the KINEMATIC STAND-IN (sim.harness.standin),
not the flight stack; :class:`SitlProcesses` runs the real one.
"""

from __future__ import annotations

import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from sim.harness.standin import KinematicStandIn, StandInRunner

__all__ = ["free_udp_port", "StandInHarness", "LossyUdpProxy", "SitlProcesses"]


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 now."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class StandInHarness:
    """A kinematic stand-in, its bridge (free ports) and, unless ``run=False``, its stack thread.

    ``gcs_port`` / ``api_port``: where the vehicle sends (a client listens there: "udpin:127.0.0.1:P");
    ``ports``: where the vehicle listens (a client may write there: "udpout:127.0.0.1:P").
    """

    def __init__(
        self,
        api: bool = False,
        clock: Callable[[], float] | None = None,
        run: bool = True,
        rate: float = 100.0,
        gcs_port: int | None = None,
    ) -> None:
        self.gcs_port = free_udp_port() if gcs_port is None else gcs_port
        self.api_port = free_udp_port() if api else None
        self.vehicle = KinematicStandIn(clock=clock)
        cfg = BridgeConfig(
            gcs_port=self.gcs_port, api_port=self.api_port, gcs_listen=0, api_listen=0, bind="127.0.0.1"
        )
        self.bridge = Bridge(self.vehicle, cfg).start()
        self.ports = self.bridge.ports
        self.runner = StandInRunner(self.vehicle, self.bridge, rate).start() if run else None

    def close(self) -> None:
        if self.runner is not None:
            self.runner.stop()
        self.bridge.stop()

    def __enter__(self) -> StandInHarness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LossyUdpProxy:
    """A UDP proxy between a vehicle and a client that drops ``loss`` of the datagrams each way (seeded).

    The vehicle sends to ``vehicle_side_port``; the proxy forwards to the client at 127.0.0.1:client_port
    and the client's answers (to the proxy's client-side socket, where they come from) back to the
    vehicle at the address it sends from.
    """

    def __init__(self, client_port: int, loss: float = 0.1, seed: int = 1) -> None:
        self.loss = loss
        self.rng = random.Random(seed)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.vehicle_side_port = self.a.getsockname()[1]
        self.client = ("127.0.0.1", client_port)
        self.vehicle_addr: tuple[str, int] | None = None
        self.dropped = {"to_client": 0, "to_vehicle": 0}
        self.passed = {"to_client": 0, "to_vehicle": 0}
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.a, self.b], [], [], 0.02)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                way = "to_client" if s is self.a else "to_vehicle"
                if s is self.a:
                    self.vehicle_addr = addr
                if self.rng.random() < self.loss:
                    self.dropped[way] += 1
                    continue
                self.passed[way] += 1
                if s is self.a:
                    self.b.sendto(data, self.client)
                elif self.vehicle_addr is not None:
                    self.a.sendto(data, self.vehicle_addr)

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=1.0)
        self.a.close()
        self.b.close()


class SitlProcesses:
    """``tricopter sim``, ``tricopter stack`` and ``tricopter mavlink`` as three processes (the SITL's),
    on free ports, each stopped by its own pid; logs in ``folder``.

    The bridge listens for ground stations on ``gcs_listen`` and sends its telemetry to ``gcs_port``
    (default a free port nobody reads); ``ep_bridge`` is where the stack listens for the bridge (a zenoh
    session connecting there reaches the bridge too, by zenoh's gossip). ``stack_args`` / ``bridge_args``:
    more options (``--log-dir``, ``--state-dir``, ``--hover`` ...).
    """

    def __init__(self, folder: Path, speed: str = "1", stack_args: tuple[str, ...] = ("--log-dir", ""),
                 bridge_args: tuple[str, ...] = (), gcs_port: int | None = None, seed: int = 1) -> None:
        from flightstack.bus.net import free_endpoint

        self.folder = Path(folder)
        self.ep, self.ep_bridge = free_endpoint(), free_endpoint()
        self.gcs_listen = free_udp_port()
        self.gcs_port = free_udp_port() if gcs_port is None else gcs_port
        self.bridge_args = tuple(bridge_args)
        self.procs: dict[str, subprocess.Popen] = {}
        common = ["--seed", str(seed), "--duration", "3000"]
        self._start("plant", ["sim", "--listen", self.ep, "--speed", speed, *common])
        self._start("stack", ["stack", "--connect", self.ep, "--bridge-endpoint", self.ep_bridge, *common,
                              *stack_args])
        self.start_bridge()

    def _start(self, name: str, args: list[str]) -> None:
        log = open(self.folder / f"{name}.log", "a")  # noqa: SIM115 - the child writes it
        root = Path(__file__).resolve().parents[2]
        self.procs[name] = subprocess.Popen([sys.executable, "-m", "sim.harness.cli", *args], cwd=root,
                                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            start_new_session=True)
        log.close()

    def start_bridge(self) -> None:
        self._start("bridge", ["mavlink", "--connect", self.ep_bridge, "--gcs-port", str(self.gcs_port),
                               "--api-port", "0", "--gcs-listen", str(self.gcs_listen), *self.bridge_args])

    def stop(self, name: str) -> None:
        p = self.procs.pop(name)
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)  # its own session
                p.wait(5)

    def close(self) -> None:
        for name in ("bridge", "stack", "plant"):
            if name in self.procs:
                self.stop(name)

    def log_tail(self, n: int = 1500) -> str:
        return "\n".join((self.folder / f"{k}.log").read_text()[-n:] for k in ("plant", "stack", "bridge"))
