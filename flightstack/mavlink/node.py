"""The MAVLink bridge as its own process (``tricopter mavlink``): a zenoh node.

:class:`BridgeNode` binds the bridge's UDP links (its own state: sockets, peers, parsers) to a
:class:`~flightstack.mavlink.busvehicle.BusVehicle` on the bus. Its loop (this process' main thread)
polls the bridge whenever the stack's telemetry arrives (vehicle_status, 50 Hz): the streams, the
queued requests and the offboard setpoint go out at the stack's rate, and a stack that stops also
stops the streams (the heartbeat included), as PX4's mavlink module does when its vehicle stalls. In
between, every ``period_s``, it serves the queued requests alone, so a request to a silent stack is
answered with a failure at once rather than waiting for telemetry that may never come.

A second thread, once per second, asks the stack for MAV_SIGN_CFG (the signing policy follows the
parameter within a second of a change, however it was set) and publishes the bridge's state on
``mavlink/status`` (traffic, signing, refusals: ``tricopter status`` shows it).
"""

from __future__ import annotations

import logging
import threading
import time

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from flightstack.mavlink.busvehicle import BusVehicle
from flightstack.mavlink.signing import SIGN_CFG
from flightstack.mavlink.vehicle import VehicleUnavailableError
from flightstack.msg import messages as m
from flightstack.msg.topics import MAVLINK_STATUS

__all__ = ["BridgeNode"]

log = logging.getLogger("flightstack.mavlink")


class BridgeNode:
    """The bridge process' bridge and bus vehicle (see the module doc); ``run()`` until ``stop_event``."""

    def __init__(self, bus, cfg: BridgeConfig | None = None, period_s: float = 0.01,
                 status_period_s: float = 1.0) -> None:
        self.bus = bus
        self.vehicle = BusVehicle(bus)
        self.bridge = Bridge(self.vehicle, cfg)
        self.period_s = period_s
        self.status_period_s = status_period_s
        self.stop_event = threading.Event()
        self.polls = 0
        self._wall0 = time.monotonic()

    def status(self) -> m.MavlinkStatus:
        B = self.bridge
        c, s = B.stats(), B.signing.status()
        return m.MavlinkStatus(t=time.monotonic() - self._wall0, system_id=B.cfg.system_id, rx=c["rx"],
                               tx=c["tx"], parse_errors=c["parse_errors"], signing_key=s["key"],
                               sign_cfg=s["cfg"], signing_enforced=s["enforced"],
                               refused_unsigned=s["refused_unsigned"],
                               refused_bad_signature=s["refused_bad_signature"],
                               accepted_signed=s["accepted_signed"], accepted_unsigned=s["accepted_unsigned"],
                               key_file=s["key_file"])

    def _housekeeping(self) -> None:
        """The second thread (see the module doc)."""
        while not self.stop_event.wait(self.status_period_s):
            if self.vehicle.silent_for() <= 1.0:
                try:
                    self.bridge.signing.set_cfg(int(self.vehicle.params.get(SIGN_CFG)))
                except (VehicleUnavailableError, KeyError):
                    pass  # asked again next period; the policy in force stays
            try:
                self.bus.publish(MAVLINK_STATUS, self.status())
            except Exception:  # noqa: BLE001 - a closing bus at the stop
                log.debug("mavlink status not published", exc_info=True)

    @property
    def ports(self) -> dict[str, int]:
        return self.bridge.ports

    def run(self) -> dict:
        wall0 = time.perf_counter()
        B, V = self.bridge, self.vehicle
        B.start()
        keeper = threading.Thread(target=self._housekeeping, name="mavlink-status", daemon=True)
        keeper.start()
        try:
            while not self.stop_event.is_set():
                if V.new_telemetry.wait(self.period_s):
                    V.new_telemetry.clear()
                    B.poll()
                    self.polls += 1
                else:
                    B.serve_actions()
        finally:
            self.stop_event.set()
            keeper.join(timeout=2.0)
            B.stop()
            V.close()
        return {"process": "bridge", "system_id": B.cfg.system_id,
                "wall_seconds": time.perf_counter() - wall0, "ports": self.ports,
                "polls": self.polls, "counters": B.stats(), "signing": B.signing.status(),
                "logs": dict(B.logs.counters), "vehicle": dict(V.counters),
                "bus": self.bus.stats.snapshot()}
