"""Helpers for protocol tests: free UDP ports, a stand-in vehicle behind a bridge, a lossy UDP proxy.

Test infrastructure (used by tests/test_mavlink_*.py, tests/test_gcs.py, tests/test_sitl_clients.py and
the SITL flows); the vehicle here is the KINEMATIC STAND-IN (sim.harness.standin), not the flight stack.
"""

from __future__ import annotations

import random
import select
import socket
import threading
from collections.abc import Callable

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from sim.harness.standin import KinematicStandIn, StandInRunner

__all__ = ["free_udp_port", "StandInHarness", "LossyUdpProxy"]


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
