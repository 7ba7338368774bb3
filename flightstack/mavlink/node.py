"""The MAVLink bridge as its own process (``tricopter mavlink``): a zenoh node.

:class:`BridgeNode` binds the bridge's UDP links (its own state: sockets, peers, parsers) to a
:class:`~flightstack.mavlink.busvehicle.BusVehicle` on the bus. Its loop (this process' main thread)
polls the bridge whenever the stack's telemetry arrives (vehicle_status, 50 Hz): the streams, the
queued requests and the offboard setpoint go out at the stack's rate, and a stack that stops also
stops the streams (the heartbeat included), as PX4's mavlink module does when its vehicle stalls. In
between, every ``period_s``, it serves the queued requests alone, so a request to a silent stack is
answered with a failure at once rather than waiting for telemetry that may never come.
"""

from __future__ import annotations

import logging
import threading
import time

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from flightstack.mavlink.busvehicle import BusVehicle

__all__ = ["BridgeNode"]

log = logging.getLogger("flightstack.mavlink")


class BridgeNode:
    """The bridge process' bridge and bus vehicle (see the module doc); ``run()`` until ``stop_event``."""

    def __init__(self, bus, cfg: BridgeConfig | None = None, period_s: float = 0.01) -> None:
        self.bus = bus
        self.vehicle = BusVehicle(bus)
        self.bridge = Bridge(self.vehicle, cfg)
        self.period_s = period_s
        self.stop_event = threading.Event()
        self.polls = 0

    @property
    def ports(self) -> dict[str, int]:
        return self.bridge.ports

    def run(self) -> dict:
        wall0 = time.perf_counter()
        B, V = self.bridge, self.vehicle
        B.start()
        try:
            while not self.stop_event.is_set():
                if V.new_telemetry.wait(self.period_s):
                    V.new_telemetry.clear()
                    B.poll()
                    self.polls += 1
                else:
                    B.serve_actions()
        finally:
            B.stop()
            V.close()
        return {"process": "bridge", "wall_seconds": time.perf_counter() - wall0, "ports": self.ports,
                "polls": self.polls, "counters": B.stats(), "vehicle": dict(V.counters),
                "bus": self.bus.stats.snapshot()}
