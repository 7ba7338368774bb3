"""Simulated actuator devices on pseudo-terminals: the gimbal servos' Dynamixel bus
(``xl430_bus``) and the spin motors' VESC ESCs (``vesc_esc``), speaking the real protocols byte
for byte, with their own dynamics and fault injection. ``serve_devices`` starts them in threads;
``main`` (``python -m sim.devices``, later ``tricopter devices``) prints the pty paths as one JSON
line and serves until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from sim.devices.vesc_esc import SimVesc, SimVescPort
from sim.devices.xl430_bus import DEFAULT_IDS, SimXL430, SimXL430Bus

__all__ = ["DevicesHandle", "serve_devices", "main", "SimXL430", "SimXL430Bus", "SimVesc",
           "SimVescPort", "DEFAULT_IDS"]


@dataclass
class DevicesHandle:
    """Running simulated devices.

    servo_port   pty path of the XL430 bus (None without servos)
    esc_ports    pty paths of the ESC ports (one per ESC, or one with CAN forwarding)
    esc_can_ids  per ESC: None for the ESC on its port, else its CAN controller id
    bus          the ``SimXL430Bus`` (``bus.servo(id)`` for fault injection)
    esc_links    the ``SimVescPort`` objects; ``escs`` the ``SimVesc`` list in ESC order
    """

    servo_port: str | None
    esc_ports: list[str]
    esc_can_ids: list[int | None]
    bus: SimXL430Bus | None
    esc_links: list[SimVescPort]
    escs: list[SimVesc] = field(default_factory=list)

    def advance(self, dt: float) -> None:
        """Step every device by ``dt`` [s] (for ``realtime=False`` lockstep use)."""
        if self.bus is not None:
            self.bus.advance(dt)
        for link in self.esc_links:
            link.advance(dt)

    def errors(self) -> list[BaseException]:
        """Exceptions that ended a serving thread (empty while healthy)."""
        errs = [] if self.bus is None or self.bus.error is None else [self.bus.error]
        return errs + [lk.error for lk in self.esc_links if lk.error is not None]

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        for link in self.esc_links:
            link.close()

    def __enter__(self) -> DevicesHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_devices(n_servos: int = 6, n_escs: int = 3, *, servo_ids: Sequence[int] | None = None,
                  esc_can: bool = False, realtime: bool = True, esc_timeout_s: float = 1.0,
                  servo_kw: dict | None = None, esc_kw: dict | None = None) -> DevicesHandle:
    """Start a simulated XL430 bus of ``n_servos`` servos (IDs ``servo_ids``, default 11, 12, 21,
    22, 31, 32) and ``n_escs`` VESC ESCs (each on its own pty, or with ``esc_can`` all on one pty,
    the first on the UART and the others behind COMM_FORWARD_CAN with controller ids 1, 2, ...).

    ``realtime=False``: the devices only move with ``handle.advance(dt)``. ``servo_kw``/``esc_kw``
    go to every ``SimXL430``/``SimVesc``; ``esc_timeout_s`` is the ESCs' command timeout.
    """
    ids = list(servo_ids) if servo_ids is not None else list(DEFAULT_IDS[:n_servos])
    if servo_ids is None and n_servos > len(DEFAULT_IDS):
        ids = list(range(1, n_servos + 1))
    if len(ids) != n_servos:
        raise ValueError(f"servo_ids: expected {n_servos} IDs, got {ids}")
    bus = SimXL430Bus(ids, realtime=realtime, **(servo_kw or {})).start() if n_servos else None
    esc_kw = dict(esc_kw or {})
    esc_kw.setdefault("timeout_s", esc_timeout_s)
    escs = [SimVesc(controller_id=k, **esc_kw) for k in range(n_escs)]
    if esc_can and escs:
        links = [SimVescPort(escs, realtime=realtime).start()]
        can_ids: list[int | None] = [None] + [e.controller_id for e in escs[1:]]
    else:
        links = [SimVescPort([e], realtime=realtime).start() for e in escs]
        can_ids = [None] * n_escs
    return DevicesHandle(bus.path if bus else None, [lk.path for lk in links], can_ids, bus, links, escs)


def main(argv: Sequence[str] | None = None) -> int:
    """``tricopter devices``: serve simulated devices, print their pty paths as one JSON line
    ({"servo_port": ..., "esc_ports": [...], "esc_can_ids": [...]}), run until SIGINT/SIGTERM.

    With a zenoh endpoint (``--connect``/``--listen``/``--router``) the devices also bridge the
    plant and a stack on its hardware HAL (``sim.devices.bridge``): driven by the plant's
    ``sensors`` bundles, they answer each with the torque they produce as its ActuatorCommand."""
    ap = argparse.ArgumentParser(prog="tricopter devices", description=main.__doc__)
    ap.add_argument("--servos", type=int, default=6, help="number of XL430 servos (default 6)")
    ap.add_argument("--servo-ids", type=lambda s: [int(x) for x in s.split(",")], default=None,
                    help="comma-separated servo IDs (default 11,12,21,22,31,32)")
    ap.add_argument("--escs", type=int, default=3, help="number of VESC ESCs (default 3)")
    ap.add_argument("--esc-can", action="store_true", help="one ESC port, the others by CAN forwarding")
    ap.add_argument("--esc-timeout", type=float, default=1.0, help="ESC command timeout [s]")
    g = ap.add_argument_group("bench: bridge the plant over zenoh (hardware in the loop)")
    g.add_argument("--vehicle", default="default", help="vehicle name (key tricopter/<vehicle>/...)")
    g.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on")
    g.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to")
    g.add_argument("--router", default=None, help="a zenoh router endpoint")
    g.add_argument("--realtime", action="store_true",
                   help="devices on the wall clock, answer at once (the plant and stack with --realtime)")
    g.add_argument("--lockstep-timeout", type=float, default=0.5,
                   help="lockstep: wall seconds to wait for the stack's serial writes of an exchange")
    g.add_argument("--servo-every", type=int, default=1,
                   help="servo writes expected every n-th exchange (the stack's --servo-every)")
    g.add_argument("--delay-exchanges", type=int, default=0,
                   help="lockstep: apply the drives of n exchanges ago (a command-to-torque latency)")
    g.add_argument("--duration", type=float, default=None, help="simulated seconds, then finish")
    g.add_argument("--linger", type=float, default=3.0,
                   help="wall seconds to keep serving after the last bundle (the stack's motor stop)")
    g.add_argument("--idle-exit", type=float, default=10.0,
                   help="finish when no bundle came for this many wall seconds after the first")
    g.add_argument("--inject", action="append", default=[], metavar="KIND:TARGET[:VALUE]@T",
                   help="fault at simulated time T: silent:ID, overheat:ID[:C], brownout:ID[:V], "
                        "hwerror:ID[:BITS], esc-silent:N, esc-fault:N[:CODE], esc-undervoltage:N[:V]")
    g.add_argument("--report", default=None, help="write the bench's JSON report here")
    args = ap.parse_args(list(argv) if argv is not None else None)
    bench = bool(args.connect or args.listen or args.router)
    injections = []
    if bench:
        from sim.devices.bridge import parse_injection

        try:
            injections = [parse_injection(x) for x in args.inject]
        except ValueError as exc:
            ap.error(str(exc))
    n_servos = len(args.servo_ids) if args.servo_ids else args.servos
    handle = serve_devices(n_servos, args.escs, servo_ids=args.servo_ids, esc_can=args.esc_can,
                           esc_timeout_s=args.esc_timeout, realtime=not bench or args.realtime)
    done = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        done.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(json.dumps({"servo_port": handle.servo_port, "esc_ports": handle.esc_ports,
                      "esc_can_ids": handle.esc_can_ids}), flush=True)
    try:
        if bench:
            return _bench(args, handle, injections, done)
        while not done.wait(0.5):
            if handle.errors():
                print(f"device thread failed: {handle.errors()[0]!r}", file=sys.stderr)
                return 1
    finally:
        handle.close()
    return 0


def _bench(args: argparse.Namespace, handle: DevicesHandle, injections: list, done: threading.Event) -> int:
    import logging

    from flightstack.bus import ZenohBus
    from sim.devices.bridge import BridgeConfig, DevicesBridge

    logging.basicConfig(level=logging.INFO, format="devices: %(message)s")
    cfg = BridgeConfig(realtime=args.realtime, lockstep_timeout_s=args.lockstep_timeout,
                       servo_every=args.servo_every, duration=args.duration, linger_s=args.linger,
                       idle_exit_s=args.idle_exit, injections=injections,
                       delay_exchanges=args.delay_exchanges)
    # zenoh's default transport: with the low-latency one on this end too, the plant (which
    # connects here) received none of the answers in a three-peer set-up
    with ZenohBus(args.vehicle, listen=args.listen, connect=args.connect, router=args.router) as bus:
        bridge = DevicesBridge(bus, handle, cfg)
        watcher = threading.Thread(target=lambda: (done.wait(), bridge.stop_event.set()), daemon=True)
        watcher.start()
        report = bridge.run()
    text = json.dumps(report, indent=2)
    if args.report:
        with open(args.report, "w") as f:
            f.write(text + "\n")
    else:
        print(text, flush=True)
    return 1 if report["errors"] else 0
