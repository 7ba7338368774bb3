"""The world process of a multi-vehicle SITL: N plants on one clock in one wind field.

PX4's multi-vehicle SITL runs one simulator for every vehicle; so does ``tricopter world``. Each
vehicle keeps its own plant node (``sim.node.PlantNode``: its plant, sensors, seed, messages and
fingerprints), its own bus on the keys ``tricopter/<vehicle>/...`` and its own per-sample exchange
with its flight stack (a shared-memory mailbox negotiated over zenoh, or zenoh). What the world adds
is the one clock: exchange k is published to every stack, the world waits for all N answers, and only
then integrates the N plants over the same period, so every vehicle sees the same simulated time
and no vehicle runs ahead of another (PX4's lockstep with several vehicles). The wind is one model
evaluated at that common time for every plant (the wind models are functions of time: one model
shared is one wind field).

The loop is the plant node's lockstep (``sim.node``), with N answers to a period instead of one: a
lost exchange is sent again after ``RESEND_S``, and a stack silent for ``peer_timeout`` is reported
lost and stops the world (every vehicle's clock is the same, so one stalled stack stalls all).
``speed`` paces the common clock against the wall clock. Real time (a wall clock per vehicle) is not
offered: lockstep is what makes N vehicles share a clock.
"""

from __future__ import annotations

import logging
import resource
import threading
import time
from dataclasses import replace

from flightstack.heap import freeze_gc
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS
from sim.node import FIRST_ANSWER_S, RESEND_S, PlantNode, PlantNodeConfig
from sim.wind import wind_from_spec

log = logging.getLogger("sim.world")

__all__ = ["World", "row_spawns"]

#: [m] vehicles start in a row this far apart (east) unless their spawn points are given
ROW_SPACING_M = 2.0


def row_spawns(n: int, spacing: float = ROW_SPACING_M) -> list[tuple[float, float]]:
    """(east, north) [m] of n vehicles in a row along east, ``spacing`` apart, the first at the origin."""
    return [(spacing * i, 0.0) for i in range(n)]


class World:
    """N plant nodes, one per (bus, seed, spawn), stepped together (see the module doc).

    buses: each vehicle's bus (its ``ExchangeBus``); cfg: the plants' common configuration (its seed
    is vehicle 0's); seeds, spawns: per vehicle."""

    def __init__(self, buses: list, cfg: PlantNodeConfig, seeds: list[int],
                 spawns: list[tuple[float, float]]) -> None:
        if not (len(buses) == len(seeds) == len(spawns)) or not buses:
            raise ValueError("one bus, one seed and one spawn point per vehicle")
        if cfg.realtime:
            raise ValueError("the world runs in lockstep only: one clock for every vehicle")
        if cfg.command_delay is not None:
            raise ValueError("the world has no command delay model")
        self.cfg = cfg
        self.wind = None if cfg.ideal and cfg.wind == "default" else wind_from_spec(cfg.wind)
        self.nodes = [PlantNode(bus, replace(cfg, seed=s, spawn=tuple(p)), wind=self.wind)
                      for bus, s, p in zip(buses, seeds, spawns, strict=True)]
        self.stop_event = threading.Event()
        #: [s] a wait for a stack's answer over its mailbox busy-waits this long, then blocks: with N
        #: stacks and the world on fewer cores, a spin takes the CPU a stack needs to answer
        self.spin_s = 0.0 if len(buses) > 1 else None
        self.stack_lost: list[bool] = [False] * len(buses)
        self.waits_ns: list[int] = []  # per period: publishing to the last answer (the slowest stack)
        self.first_exchange_unix_s: float | None = None
        self.gc_config: dict | None = None

    @property
    def t(self) -> float:
        return self.nodes[0].plant.t

    def _done(self) -> bool:
        d = self.cfg.duration
        return self.stop_event.is_set() or (d is not None and self.t >= d - 1e-12)

    def run(self) -> dict:
        """Run until the duration, a stop request or a lost stack; the report."""
        cfg = self.cfg
        for i, node in enumerate(self.nodes):
            if not node.bus.wait_subscribed(SENSORS, timeout=cfg.startup_timeout):
                log.error("vehicle %r: no flight stack subscribed to %r within %.0f s", node.bus.vehicle,
                          SENSORS, cfg.startup_timeout)
                self.stack_lost[i] = True
                return self.report(0.0)
        self.gc_config = freeze_gc()
        pollers = [node.bus.poller(ACTUATOR_COMMAND, depth=64) for node in self.nodes]
        wall0 = time.perf_counter()
        try:
            self._lockstep(pollers, wall0)
        finally:
            for p in pollers:
                p.close()
        return self.report(time.perf_counter() - wall0)

    def _lockstep(self, pollers: list, wall0: float) -> None:
        nodes, cfg = self.nodes, self.cfg
        period = 1.0 / cfg.vectoring_hz
        speed = cfg.speed
        n = len(nodes)
        cmds: list = [None] * n
        bundles: list = [None] * n
        while not self._done():
            k = nodes[0].k
            t_pub = time.perf_counter_ns()
            if self.first_exchange_unix_s is None:
                self.first_exchange_unix_s = time.time()
            for i, node in enumerate(nodes):
                bundles[i] = b = node.bundle()
                node.bus.publish(SENSORS, b)
            for i, node in enumerate(nodes):
                cmds[i] = self._answer(i, node, pollers[i], bundles[i], k)
                if cmds[i] is None:
                    return  # stopped, or this vehicle's stack is lost: the common clock stops
                node.latency_ns.append(time.perf_counter_ns() - t_pub)
            self.waits_ns.append(time.perf_counter_ns() - t_pub)
            for node, cmd in zip(nodes, cmds, strict=True):
                node.period(cmd)  # the same period for every plant: one clock
            if speed is not None:
                ahead = (nodes[0].k * period) / speed - (time.perf_counter() - wall0)
                if ahead > 0.002:
                    time.sleep(ahead - 0.001)

    def _answer(self, i: int, node: PlantNode, poller, bundle, k: int):
        """Vehicle i's command answering exchange k, resending the sample while it is lost; None when
        stopped or when its stack stays silent (then reported lost)."""
        last = time.perf_counter()
        if k > 0:
            limit = self.cfg.peer_timeout
        else:  # the first answer may wait for zenoh's routes to the new subscriptions
            limit = FIRST_ANSWER_S if node.peer_ready else self.cfg.startup_timeout
        wait = getattr(poller, "wait", None)  # a mailbox's: block at once (see the class doc)
        while True:
            if self.stop_event.is_set():
                return None
            if wait is not None:
                cmd = None
                deadline = time.perf_counter() + RESEND_S
                while cmd is None and (left := deadline - time.perf_counter()) > 0.0:
                    if wait(left, self.spin_s):
                        while (c := poller.poll()) is not None:
                            if c.step == k:
                                cmd = c
                                break
            else:
                cmd = poller.spin_for(lambda c: c.step == k, RESEND_S)
            if cmd is not None:
                return cmd
            if time.perf_counter() - last > limit:
                log.error("vehicle %r: flight stack lost: no command for exchange %d within %.1f s",
                          node.bus.vehicle, k, limit)
                self.stack_lost[i] = node.stack_lost = True
                return None
            node.resent += 1  # a lost exchange (e.g. the first, before the subscriptions met)
            node.bus.publish(SENSORS, bundle)

    def report(self, wall: float) -> dict:
        """The world's report: the common clock's real-time factor, the slowest answer's wait, and each
        vehicle's plant report (its fingerprints, final position, exchange latencies)."""
        import numpy as np

        waits = np.array(self.waits_ns, dtype=float) * 1e-9
        vehicles = {}
        for node in self.nodes:
            r = node.report(wall)
            r.pop("peak_rss_mb", None)  # the process' (below), not the vehicle's
            r["seed"] = node.cfg.seed
            r["spawn_m"] = list(node.cfg.spawn)
            vehicles[node.bus.vehicle] = r
        return {
            "process": "world",
            "vehicles": vehicles,
            "sim_seconds": self.t,
            "wall_seconds": wall,
            "real_time_factor": self.t / wall if wall > 0 else 0.0,
            "exchanges": self.nodes[0].k,
            "answer_wait_p50_s": float(np.percentile(waits, 50)) if waits.size else None,
            "answer_wait_p99_s": float(np.percentile(waits, 99)) if waits.size else None,
            "stack_lost": any(self.stack_lost),
            "first_exchange_unix_s": self.first_exchange_unix_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "gc": self.gc_config,
            "wind": None if self.wind is None else type(self.wind).__name__,
        }
