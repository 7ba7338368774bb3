"""The process commands of ``tricopter``: ``sim`` (the plant alone), ``stack`` (the flight stack
alone, which starts its MAVLink bridge as a child process unless told one runs elsewhere: the plant
and the stack can run on two machines), ``mavlink`` (the MAVLink bridge alone, a zenoh node),
``sitl`` (plant, stack and bridge, over zenoh, the per-sample exchange over a shared-memory mailbox on
one host; with ``--vehicles N`` the ``world`` process, every plant on one clock, N stacks and N
bridges) and ``status``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from pathlib import Path


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    v = float(text)
    if not v > 0.0:
        raise argparse.ArgumentTypeError("speed must be positive or 'max'")
    return v


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default="default", help="vehicle name (key tricopter/<vehicle>/...)")
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on, tcp/HOST:PORT")
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to")
    p.add_argument("--router", default=None, help="a zenoh router endpoint (multi-machine set-ups)")
    p.add_argument("--low-latency", action="store_true",
                   help="zenoh's low-latency transport (both ends must ask; no priorities, no batching)")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="noise seed (same seed, same flight)")
    p.add_argument("--ideal", action="store_true", help="noise, wind and parameter errors off")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds, then stop")
    p.add_argument("--realtime", action="store_true", help="wall clock, no lockstep")
    p.add_argument("--report", default=None, help="write a JSON report here")
    p.add_argument("--exchange", choices=("auto", "shm", "zenoh"), default="auto",
                   help="the per-sample exchange (SensorBundle, ActuatorCommand): a shared-memory mailbox "
                        "when plant and stack share a host (auto), shm (or fail) or zenoh (default auto)")
    p.add_argument("--spin", action=argparse.BooleanOptionalAction, default=False,
                   help="busy-wait for each exchange instead of blocking: a CPU at 100 %%, no idle wake-ups; "
                        "the process' other threads then wait for the GIL (default off)")
    p.add_argument("--timeline", default=None,
                   help="lockstep: record each exchange's timestamps (sim, stack: into this .npy; sitl: into "
                        "this directory, and the report gets the timeline of one exchange: "
                        "sim.harness.timeline)")


def add_parsers(sub) -> None:
    add_passthrough_parsers(sub)
    from sim.harness import demo

    demo.add_parser(sub)
    from sim.view import cli as view_cli

    view_cli.add_parser(sub)
    p = sub.add_parser("sim", help="the plant process alone (publishes sensors, applies commands)")
    _zenoh_args(p)
    _common(p)
    p.add_argument("--speed", type=_speed, default=1.0, help="lockstep pacing, sim s per wall s, or max")
    p.add_argument("--no-truth", action="store_true", help="do not publish the true state")
    p.add_argument("--gimbal", action="store_true", help="two-axis gimbal actuator option")
    p.add_argument("--actuators", choices=("paper", "gimbal", "servo"), default=None,
                   help="actuator model (servo: PWM-mode XL430s, for the hardware bench)")

    p = sub.add_parser("world", help="the plants of N vehicles in one process, one clock, one wind field "
                                     "(tricopter sitl --vehicles N starts it)")
    _zenoh_args(p)
    _common(p)
    p.add_argument("--vehicles", type=int, default=1,
                   help="how many vehicles (keys tricopter/<vehicle>_<i>/...)")
    p.add_argument("--spawn", type=_point, action="append", default=[], metavar="E,N",
                   help="vehicle i's start, east and north [m] (repeat once per vehicle; default: a row "
                        "along east, 2 m apart)")
    p.add_argument("--speed", type=_speed, default=1.0, help="lockstep pacing, sim s per wall s, or max")
    p.add_argument("--no-truth", action="store_true", help="do not publish the true states")

    p = sub.add_parser("stack", help="the flight-stack process alone")
    _zenoh_args(p)
    _common(p)
    p.add_argument("--hover", type=float, default=None, help="take off to this height [m] and hold")
    p.add_argument("--paper-laws", action="store_true", help="no integral action")
    p.add_argument("--log-dir", default="logs", help="ULog folder, one file per flight ('' to disable)")
    p.add_argument("--home", type=_point, default=None, metavar="E,N",
                   help="home at this ground point, east and north [m] of the global origin (PX4 takes home "
                        "where the vehicle stands; default the origin)")
    _param_args(p)
    _mavlink_args(p)
    p.add_argument("--bridge-endpoint", default=None, metavar="EP",
                   help="a MAVLink bridge process started elsewhere (tricopter mavlink --connect EP) "
                        "serves this stack: listen for it on this zenoh endpoint and start none (default: "
                        "the stack starts its bridge as a child process on a free loopback endpoint)")
    from sim.harness.hil import add_hal_args

    add_hal_args(p)

    p = sub.add_parser("mavlink", help="the MAVLink bridge alone: a zenoh node serving ground stations for a "
                                       "stack (tricopter mavlink --connect EP)")
    _zenoh_args(p)
    p.add_argument("--report", default=None, help="write a JSON report here")
    _mavlink_args(p, bridge=True)

    p = sub.add_parser("sitl", help="plant, flight stack and MAVLink bridge in three processes over zenoh "
                                    "(lockstep)")
    _common(p)
    p.add_argument("--speed", type=_speed, default=1.0, help="lockstep pacing, sim s per wall s, or max")
    p.add_argument("--hover", type=float, default=None, help="take off to this height [m] and hold")
    p.add_argument("--paper-laws", action="store_true", help="no integral action")
    p.add_argument("--endpoint", default=None, help="zenoh endpoint between the two (default: a free port)")
    p.add_argument("--vehicle", default="default")
    p.add_argument("--low-latency", action=argparse.BooleanOptionalAction, default=True,
                   help="zenoh's low-latency transport between the two (default on)")
    p.add_argument("--log-dir", default="logs", help="ULog folder, one file per flight ('' to disable)")
    p.add_argument("--view", action="store_true", help="start the 3D view in the browser with the flight")
    p.add_argument("--view-port", type=int, default=None, help="the view's HTTP port (default 8080)")
    p.add_argument("--vehicles", type=int, default=None, metavar="N",
                   help="N vehicles: one world process (every plant, one clock, one wind field), N stacks "
                        "and N bridges on one zenoh network; vehicle i is <vehicle>_<i> (N = 1: <vehicle>), "
                        "MAVLink instance i (default: the single plant process)")
    p.add_argument("--spawn", type=_point, action="append", default=[], metavar="E,N",
                   help="with --vehicles: vehicle i's start, east and north [m], once per vehicle "
                        "(default: a row along east, 2 m apart)")
    _param_args(p)
    _mavlink_args(p, instance=False)


def _point(text: str) -> tuple[float, float]:
    try:
        e, n = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected E,N in metres, got {text!r}") from None
    return e, n


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def _param_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start-up, as PX4's 'param set' (repeatable; e.g. "
                        "TRI_VEC_DLY=6e-4); an unknown name or a value out of range is refused")


def _mavlink_args(p: argparse.ArgumentParser, bridge: bool = False, instance: bool = True) -> None:
    g = p.add_argument_group("MAVLink (PX4 SITL's ports by default; several vehicles: PX4's multi-instance "
                             "table, docs/mavlink.md)")
    if not bridge:
        g.add_argument("--no-mavlink", action="store_true", help="no MAVLink bridge")
    if instance:
        g.add_argument("--instance", type=int, default=0,
                       help="PX4's instance number i: system id i + 1, local ports 18570 + i and 14580 + i, "
                            "the API at 14540 + i (given ports and system id are instance 0's, plus i)")
    g.add_argument("--base-port", type=int, default=14540,
                   help="move PX4's port table: instance 0's API port (default 14540; the others keep "
                        "their distance: ground stations at base + 10, local ports base + 4030 + i and "
                        "base + 40 + i)")
    g.add_argument("--gcs-port", type=int, default=None, help="UDP port ground stations listen on (14550)")
    g.add_argument("--api-port", type=int, default=None, help="UDP port of the offboard API, MAVSDK (14540)")
    g.add_argument("--gcs-listen", type=int, default=None,
                   help="local UDP port of the GCS link (18570; 0: free)")
    g.add_argument("--api-listen", type=int, default=None,
                   help="local UDP port of the API link (14580; 0: free)")
    g.add_argument("--system-id", type=int, default=None, help="MAVLink system id (1)")
    g.add_argument("--state-dir", default="", metavar="DIR",
                   help="where the MAVLink signing key and its last timestamp persist, one file per system "
                        "id (mavlink-signing-key-<id>.bin); default '': in memory only")


def _mavlink_ports(args) -> dict:
    """The ports and system id of this process' instance: PX4's table (moved by --base-port) where not
    given; the given local ports, API port and system id are instance 0's, instance i adds i (a port 0,
    a free one, stays 0); the ground stations' port is every instance's."""
    from flightstack.mavlink.bridge import instance_ports

    i = int(getattr(args, "instance", 0) or 0)
    table = instance_ports(0, args.base_port)
    out = {"gcs_port": table["gcs_port"] if args.gcs_port is None else args.gcs_port}
    for name in ("gcs_listen", "api_port", "api_listen"):
        v = getattr(args, name)
        v = table[name] if v is None else v
        out[name] = v + i if v else v
    out["system_id"] = (1 if args.system_id is None else args.system_id) + i
    if not 1 <= out["system_id"] <= 255:
        raise SystemExit(f"MAVLink system id {out['system_id']} (instance {i}): must be 1..255")
    return out


def _mavlink_cfg(args) -> dict | None:
    if getattr(args, "no_mavlink", False):
        return None
    p = _mavlink_ports(args)
    return {"gcs_port": p["gcs_port"] or None, "api_port": p["api_port"] or None,
            "gcs_listen": p["gcs_listen"], "api_listen": p["api_listen"], "system_id": p["system_id"],
            "state_dir": args.state_dir or None}


def _mavlink_argv(args) -> list[str]:
    """The bridge process' MAVLink options (this instance's, resolved)."""
    p = _mavlink_ports(args)
    return ["--gcs-port", str(p["gcs_port"]), "--api-port", str(p["api_port"]), "--gcs-listen",
            str(p["gcs_listen"]), "--api-listen", str(p["api_listen"]), "--system-id", str(p["system_id"]),
            "--state-dir", args.state_dir]


def add_passthrough_parsers(sub) -> None:
    """Commands whose own modules parse their arguments (``tricopter log ...``, ``devices ...``)."""
    for name, help_ in (("log", "look into a flight log: info FILE | plot FILE [--out DIR]"),
                        ("devices", "serve simulated XL430 servos and VESC ESCs on pseudo-terminals")):
        p = sub.add_parser(name, help=help_, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
    p = sub.add_parser("status", help="show the scheduler and commander status of a running stack")
    _zenoh_args(p)
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the status topics")


def _bus(args):
    from flightstack.bus import ZenohBus

    # zenoh default transport (its low-latency mode gave only 0.75 -> 0.67 ms here)
    return ZenohBus(args.vehicle, listen=args.listen, connect=args.connect, router=args.router,
                    low_latency=args.low_latency)


def _write(report: dict, path: str | None) -> None:
    text = json.dumps(report, indent=2)
    if path:
        Path(path).write_text(text + "\n")
    else:
        print(text)


class _ProcessFormatter(logging.Formatter):
    """``<process>: message``, with ``error:`` / ``warning:`` before the message at those levels (so a
    launcher can pick the last error out of the process' stderr)."""

    def __init__(self, process: str) -> None:
        super().__init__("%(message)s")
        self.process = process

    def format(self, record: logging.LogRecord) -> str:
        level = f"{record.levelname.lower()}: " if record.levelno >= logging.WARNING else ""
        return f"{self.process}: {level}{super().format(record)}"


def _log_setup(process: str) -> None:
    handler = logging.StreamHandler()
    handler.setFormatter(_ProcessFormatter(process))
    logging.basicConfig(level=logging.INFO, handlers=[handler])


def _start_up(bus, process: str, peer: str, stages):
    """Open this process' start-up on the bus: its heartbeat, the watch on the peer's, and the warm-up
    (``flightstack.jit``: nothing compiles after it)."""
    from flightstack.bus.startup import PeerStartup, StartupBeacon
    from flightstack.jit import compile_stages

    beacon = StartupBeacon(bus, process)
    watch = PeerStartup(bus, peer)
    try:
        warm = compile_stages(stages, who="sim" if process == "plant" else process, progress=beacon.stage)
    except BaseException as exc:
        beacon.failed(f"warm-up failed: {exc!r}"[:200])
        time.sleep(0.6)  # one more heartbeat carries the failure to the peer
        beacon.close()
        watch.close()
        raise
    return beacon, watch, warm


def _wait_for_peer(watch, beacon, never_seen_s: float, stop, who: str) -> tuple[float, str | None]:
    """Announce READY and wait for the peer's READY; (seconds waited, None) or (seconds, why it failed)."""
    from flightstack.bus.startup import PeerStartupError

    beacon.ready()
    t0 = time.monotonic()
    if watch.last is None or watch.last.state.name != "READY":
        logging.getLogger(who).info("ready; waiting for the %s (%s)", watch.peer, watch.describe())
    try:
        watch.wait_ready(never_seen_s, stop=stop)
    except PeerStartupError as exc:
        return time.monotonic() - t0, str(exc)
    return time.monotonic() - t0, None


def _startup_report(warm, counter, waited: float, why: str | None) -> dict:
    return {"warm_up": warm.as_dict(), "peer_wait_s": waited, "peer_failed": why, "jit": counter.report()}


def _exchange_report(bus, why: str | None) -> dict:
    """How the samples and commands travelled, and the mailbox's counters."""
    mb = bus.shm
    if mb is None:
        return {"mode": "zenoh", "why": why}
    return {"mode": "shm", "segment": mb.name, "wake": mb.wake, "spin_s": mb.in_ring.spin_s,
            "read_overruns": mb.in_ring.overruns, "blocked_waits": mb.in_ring.wakeups,
            "records_written": mb.out_ring.written, "stray_bus_messages": bus.stray}


def cmd_sim(args) -> int:
    from flightstack.jit import compile_counter
    from sim.node import PlantNode, PlantNodeConfig, install_signal_handlers
    from sim.warmup import plant_stages

    _log_setup("sim")
    counter = compile_counter()
    cfg = PlantNodeConfig(seed=args.seed, ideal=args.ideal, speed=args.speed, realtime=args.realtime,
                          duration=args.duration, publish_truth=not args.no_truth, spin=bool(args.spin),
                          actuators=args.actuators or ("gimbal" if args.gimbal else "paper"),
                          timeline=args.timeline)
    from flightstack.bus.shm import ExchangeBus
    from flightstack.bus.startup import ExchangeError, ExchangeOffer

    with _bus(args) as zbus, ExchangeBus(zbus) as bus:
        beacon, watch, warm = _start_up(zbus, "plant", "stack", plant_stages())
        # the servo bench's commands come from the devices bridge over zenoh, not from the stack
        offer = ExchangeOffer(zbus, args.exchange, zenoh_only="the actuator commands come from the devices "
                              "bridge" if cfg.actuators == "servo" else None)
        node = PlantNode(bus, cfg)
        counter.mark_ready()
        install_signal_handlers(node.stop_event)
        waited, why = _wait_for_peer(watch, beacon, cfg.startup_timeout, node.stop_event, "sim")
        if why is None:
            try:
                mb = offer.negotiate(stop=node.stop_event)
            except ExchangeError as exc:
                why = str(exc)
            else:
                if mb is not None:
                    bus.use(mb)
        if why is None:
            node.peer_ready = True  # the stack is ready: the dead-peer timeout holds from exchange 0
            rt = None
            if cfg.realtime:
                from flightstack.scheduler import configure_realtime

                # the loop thread (this one) as the stack's: SCHED_FIFO where permitted, no timer slack, so
                # that the machine's other work does not delay a sample or the wake-up on its command
                # (not when spinning: a SCHED_FIFO thread that busy-waits starves the process' others)
                rt = configure_realtime(priority=None if cfg.spin else 50)
            report = node.run()
            report["realtime"] = rt
        else:
            if not node.stop_event.is_set():
                logging.getLogger("sim").error("%s", why)
                node.stack_lost = True
            report = node.report(0.0)
        report["startup"] = _startup_report(warm, counter, waited, why)
        report["exchange"] = _exchange_report(bus, offer.why)
        offer.close()
        beacon.close()
        watch.close()
    _write(report, args.report)
    return 1 if report["stack_lost"] else 0


def vehicle_names(vehicle: str, n: int) -> list[str]:
    """The key chunk of each of n vehicles: ``<vehicle>`` alone, ``<vehicle>_<i>`` (as PX4's model_i)
    for several."""
    return [vehicle] if n == 1 else [f"{vehicle}_{i}" for i in range(n)]


def world_spawns(n: int, spawn: list) -> list[tuple[float, float]]:
    """The given spawn points (one per vehicle), or the row (sim.world.row_spawns)."""
    from sim.world import row_spawns

    if not spawn:
        return row_spawns(n)
    if len(spawn) != n:
        raise SystemExit(f"--spawn given {len(spawn)} times for {n} vehicles: once per vehicle")
    return [tuple(map(float, p)) for p in spawn]


def cmd_world(args) -> int:
    """The plants of N vehicles in one process (sim.world), each on its own keys on one zenoh session,
    each with its own start-up handshake and exchange with its stack."""
    if args.timeline:
        raise SystemExit("--timeline records one vehicle's exchange (tricopter sitl, sim or stack)")
    from flightstack.bus import ZenohBus
    from flightstack.bus.shm import ExchangeBus
    from flightstack.bus.startup import ExchangeError, ExchangeOffer, PeerStartup, StartupBeacon
    from flightstack.jit import compile_counter, compile_stages
    from sim.node import PlantNodeConfig, install_signal_handlers
    from sim.warmup import plant_stages
    from sim.world import World

    _log_setup("world")
    log = logging.getLogger("world")
    n = args.vehicles
    if n < 1:
        raise SystemExit("--vehicles: at least 1")
    if args.realtime:
        raise SystemExit("tricopter world runs in lockstep: one clock for every vehicle (no --realtime)")
    names = vehicle_names(args.vehicle, n)
    spawns = world_spawns(n, args.spawn)
    seeds = [args.seed + i for i in range(n)]
    counter = compile_counter()
    cfg = PlantNodeConfig(seed=args.seed, ideal=args.ideal, speed=args.speed, duration=args.duration,
                          publish_truth=not args.no_truth, spin=bool(args.spin))
    root = ZenohBus(names[0], listen=args.listen, connect=args.connect, router=args.router,
                    low_latency=args.low_latency)
    zbuses = [root, *(root.sibling(v) for v in names[1:])]
    buses = [ExchangeBus(z) for z in zbuses]
    beacons = [StartupBeacon(z, "plant") for z in zbuses]
    watches = [PeerStartup(z, "stack") for z in zbuses]
    offers: list = []
    try:
        def progress(k: int, m: int, stage: str) -> None:
            for b in beacons:
                b.stage(k, m, stage)

        try:
            warm = compile_stages(plant_stages(), who="sim", progress=progress)
        except BaseException as exc:
            for b in beacons:
                b.failed(f"warm-up failed: {exc!r}"[:200])
            time.sleep(0.6)
            raise
        offers = [ExchangeOffer(z, args.exchange) for z in zbuses]
        world = World(buses, cfg, seeds, spawns)
        counter.mark_ready()
        install_signal_handlers(world.stop_event)
        waited: list[float] = [0.0] * n
        whys: list[str | None] = [None] * n

        def start(i: int) -> None:  # each vehicle's handshake and exchange, all at once
            waited[i], whys[i] = _wait_for_peer(watches[i], beacons[i], cfg.startup_timeout, world.stop_event,
                                                "world")
            if whys[i] is None:
                try:
                    mb = offers[i].negotiate(stop=world.stop_event)
                except ExchangeError as exc:
                    whys[i] = str(exc)
                else:
                    if mb is not None:
                        buses[i].use(mb)

        threads = [threading.Thread(target=start, args=(i,), daemon=True) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        failed = {names[i]: w for i, w in enumerate(whys) if w is not None}
        if not failed:
            for node in world.nodes:
                node.peer_ready = True
            report = world.run()
        else:
            if not world.stop_event.is_set():
                for v, w in failed.items():
                    log.error("vehicle %r: %s", v, w)
                world.stack_lost = [names[i] in failed for i in range(n)]
            report = world.report(0.0)
        jit = counter.report()
        report["startup"] = {"warm_up": warm.as_dict(), "jit": jit,
                             "vehicles": {names[i]: {"peer_wait_s": waited[i], "peer_failed": whys[i]}
                                          for i in range(n)}}
        for i, v in enumerate(names):
            report["vehicles"][v]["exchange"] = _exchange_report(buses[i], offers[i].why)
    finally:
        for o in offers:
            o.close()
        for b in (*beacons, *watches):
            b.close()
        for b in reversed(buses):  # the siblings before the session's owner
            b.close()
    _write(report, args.report)
    return 1 if report["stack_lost"] else 0


#: wall seconds the stack waits for its MAVLink bridge's READY
BRIDGE_START_S = 60.0


def _bridge_command(args, endpoint: str, report: str | None) -> list[str]:
    """``tricopter mavlink`` for the stack's own bridge process, connecting to ``endpoint``."""
    cmd = [sys.executable, "-m", "sim.harness.cli", "mavlink", "--vehicle", args.vehicle, "--connect",
           endpoint, *_mavlink_argv(args)]
    if report:
        cmd += ["--report", report]
    if getattr(args, "low_latency", False):
        cmd.append("--low-latency")
    return cmd


def stop_child(proc, grace_s: float = 5.0) -> int | None:
    """SIGTERM to one child (by its pid), then SIGKILL after ``grace_s``; its exit code."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


def _wait_for_bridge(zbus, watch, stop) -> str | None:
    """The bridge's READY and its telemetry subscription seen here; None, or why not."""
    from flightstack.bus.startup import PeerStartupError
    from flightstack.msg.topics import VEHICLE_STATUS

    try:
        watch.wait_ready(BRIDGE_START_S, stop=stop)
    except PeerStartupError as exc:
        return f"MAVLink bridge: {exc}"
    if not zbus.wait_subscribed(VEHICLE_STATUS, 5.0):
        return "MAVLink bridge: ready, but its telemetry subscription never reached the stack"
    return None


def cmd_stack(args) -> int:
    import subprocess
    import tempfile

    from flightstack.bus import free_endpoint
    from flightstack.jit import compile_counter
    from flightstack.runtime import StackConfig

    _log_setup("stack")
    counter = compile_counter()
    bridge = not args.no_mavlink
    cfg = StackConfig(vehicle=args.vehicle, hover=args.hover, ideal=args.ideal, paper_laws=args.paper_laws,
                      realtime=args.realtime, duration=args.duration, log_dir=args.log_dir or None,
                      bridge=bridge, spin=bool(args.spin), params=tuple(args.param), timeline=args.timeline)
    from flightstack.bus.shm import ExchangeBus
    from flightstack.bus.startup import PeerStartup

    child = None
    bridge_report = None
    if bridge:  # the bridge process reaches the stack at an endpoint of its own
        endpoint = args.bridge_endpoint or free_endpoint()
        args.listen = [*args.listen, endpoint]
    with _bus(args) as zbus, ExchangeBus(zbus) as bus:
        bridge_watch = PeerStartup(zbus, "bridge") if bridge else None
        if bridge and not args.bridge_endpoint:
            bridge_report = str(Path(tempfile.mkdtemp(prefix="tricopter-bridge-")) / "bridge.json")
            child = subprocess.Popen(_bridge_command(args, endpoint, bridge_report))
            logging.getLogger("stack").info("MAVLink bridge: process %d on %s", child.pid, endpoint)
        try:
            rc, report = _run_stack(args, cfg, counter, zbus, bus, bridge_watch)
        finally:
            if child is not None:
                stop_child(child)
            if bridge_watch is not None:
                bridge_watch.close()
    if report is None:
        return rc
    if child is not None:
        report["bridge"] = {"pid": child.pid, "exit_code": child.returncode}
        try:
            report["bridge"].update(json.loads(Path(bridge_report).read_text()))
        except (OSError, ValueError):
            pass
    _write(report, args.report)
    return rc


def _run_stack(args, cfg, counter, zbus, bus, bridge_watch) -> tuple[int, dict | None]:
    """The stack's start-up (its warm-up, its bridge, the plant, the exchange) and its run; (exit code,
    report), the report None when it could not start."""
    from flightstack.bus.startup import ExchangeAnswer, ExchangeError
    from flightstack.runtime import FlightStack
    from flightstack.runtime.warmup import stack_stages
    from sim.harness.hil import make_hal
    from sim.node import install_signal_handlers

    beacon, watch, warm = _start_up(zbus, "stack", "plant", stack_stages())
    answer = ExchangeAnswer(zbus, args.exchange, zenoh_only="the actuator commands go to the hardware "
                            "HAL" if getattr(args, "hal", "sim") == "hardware" else None)
    hal = make_hal(args)  # None: the "sim" HAL (commands on the bus); after the warm-up (its I/O runs)
    try:
        stack = FlightStack(bus, cfg, hal=hal)
    except ValueError as exc:  # a start-up parameter refused (unknown name, out of range)
        logging.getLogger("stack").error("%s", exc)
        beacon.failed(str(exc))
        time.sleep(0.6)  # one more heartbeat carries it to the plant
        if hal is not None:
            hal.close()
        return 2, None
    if getattr(args, "home", None) is not None:  # where this vehicle stands (a multi-vehicle SITL's spawn)
        import numpy as np

        stack.mission_store.geo.set_home_enu(np.array([*args.home, 0.0]))
    if hal is not None:
        hal.attach(stack)
    counter.mark_ready()
    install_signal_handlers(stack.stop_event)
    # "ready" means ready: the stack says READY only once its MAVLink bridge does
    t_bridge = time.monotonic()
    why = _wait_for_bridge(zbus, bridge_watch, stack.stop_event) if bridge_watch is not None else None
    bridge_startup = None if bridge_watch is None else {"wait_s": time.monotonic() - t_bridge, "failed": why}
    if why is not None:
        logging.getLogger("stack").error("%s", why)
        beacon.failed(why[:200])
        time.sleep(0.6)
        waited = 0.0
    else:
        waited, why = _wait_for_peer(watch, beacon, cfg.startup_timeout, stack.stop_event, "stack")
    if why is None:
        try:
            mb = answer.negotiate(stop=stack.stop_event)
        except ExchangeError as exc:
            why = str(exc)
        else:
            if mb is not None:
                bus.use(mb)
    if why is None:
        report = stack.run()
    else:
        if not stack.stop_event.is_set():
            logging.getLogger("stack").error("%s", why)
            stack.plant_lost = True
        report = stack.close()
    if hal is not None:
        report["hal"] = hal.report()
    report["startup"] = _startup_report(warm, counter, waited, why)
    report["startup"]["bridge"] = bridge_startup  # the stack said READY only after this wait
    report["exchange"] = _exchange_report(bus, answer.why)
    answer.close()
    beacon.close()
    watch.close()
    return (1 if report["plant_lost"] else 0), report


def cmd_mavlink(args) -> int:
    """The MAVLink bridge process: its links on UDP, the stack on the bus (flightstack.mavlink.node)."""
    from flightstack.bus.startup import StartupBeacon
    from flightstack.mavlink.bridge import BridgeConfig
    from flightstack.mavlink.node import BridgeNode
    from sim.node import install_signal_handlers

    _log_setup("mavlink")
    log = logging.getLogger("mavlink")
    if not args.listen:
        # a loopback listener of its own, so a peer that reaches the stack (tricopter status) is told of
        # the bridge by zenoh's gossip and hears its topics: peers do not forward each other's
        args.listen = ["tcp/127.0.0.1:0"]
    with _bus(args) as bus:
        beacon = StartupBeacon(bus, "bridge")
        try:
            node = BridgeNode(bus, BridgeConfig(**_mavlink_cfg(args)))
        except (OSError, ValueError) as exc:  # a port taken, a broken key file
            log.error("cannot start the MAVLink bridge: %s", exc)
            beacon.failed(f"cannot start the MAVLink bridge: {exc}"[:200])
            time.sleep(0.6)  # one more heartbeat carries it to the stack
            beacon.close()
            return 2
        install_signal_handlers(node.stop_event)
        beacon.ready()
        ports = _mavlink_ports(args)
        log.info("system %d: links %s (listening), ground stations at udp %s, vehicle %r", ports["system_id"],
                 node.ports, {k: v for k, v in (("gcs", ports["gcs_port"]), ("api", ports["api_port"])) if v},
                 args.vehicle)
        report = node.run()
        beacon.close()
    _write(report, args.report)
    return 0


def cmd_sitl(args) -> int:
    from sim.harness.sitl import SitlConfig, run_sitl

    cfg = SitlConfig(speed=args.speed, realtime=args.realtime, seed=args.seed, ideal=args.ideal,
                     hover=args.hover, duration=args.duration, endpoint=args.endpoint, vehicle=args.vehicle,
                     report=args.report, paper_laws=args.paper_laws, low_latency=args.low_latency,
                     spin=bool(args.spin), exchange=args.exchange,
                     mavlink=None if args.no_mavlink else _mavlink_argv(args),
                     view=(["--port", str(args.view_port)] if args.view_port else []) if args.view else None,
                     vehicles=args.vehicles, spawn=list(args.spawn),
                     extra_stack_args=["--log-dir", args.log_dir,
                                       *(["--no-mavlink"] if args.no_mavlink else []),
                                       *(f"--param={n}={v!r}" for n, v in args.param)])
    stamps = None
    if args.timeline:
        if args.vehicles is not None or args.realtime:
            raise SystemExit("--timeline: one vehicle, in lockstep")
        Path(args.timeline).mkdir(parents=True, exist_ok=True)
        stamps = str(Path(args.timeline) / "plant.npy"), str(Path(args.timeline) / "stack.npy")
        cfg.extra_sim_args = [*cfg.extra_sim_args, "--timeline", stamps[0]]
        cfg.extra_stack_args = [*cfg.extra_stack_args, "--timeline", stamps[1]]
    if args.vehicles is not None and args.view:
        raise SystemExit("--view shows one vehicle: not with --vehicles")
    report = run_sitl(cfg)
    if stamps is not None and all(Path(f).exists() for f in stamps):
        from sim.harness.timeline import gaps, table

        report["timeline"] = gaps(*stamps)
        print(table(report["timeline"]))
        if args.report:
            _write(report, args.report)
    if not args.report:
        summary = {k: v for k, v in report.items()
                   if k not in ("plant", "stack", "bridge", "world", "vehicles")}
        print(json.dumps(summary, indent=2))
    ok = all(rc == 0 for rc in report["exit_codes"].values())
    return 0 if ok else 1


def cmd_log(args) -> int:
    from sim.harness.logtools import main

    return main(args.rest)


def cmd_devices(args) -> int:
    from sim.devices import main

    return main(args.rest)


def cmd_status(args) -> int:
    """Print the latest SchedulerStatus (per-task timing), CommanderStatus and the MAVLink bridge's
    MavlinkStatus (traffic, signing, refusals) of a running stack."""
    from flightstack.msg.topics import COMMANDER_STATUS, MAVLINK_STATUS, SCHEDULER_STATUS

    with _bus(args) as bus:
        sch, com = bus.mailbox(SCHEDULER_STATUS), bus.mailbox(COMMANDER_STATUS)
        mav = bus.mailbox(MAVLINK_STATUS)
        s = sch.wait_for(None, timeout=args.timeout)
        c = com.wait_for(None, timeout=args.timeout)
        b = mav.wait_for(None, timeout=min(args.timeout, 1.5))  # 1 Hz; no bridge: none
    if s is None and c is None and b is None:
        print(f"tricopter status: no status from vehicle {args.vehicle!r} within {args.timeout} s",
              file=sys.stderr)
        return 1
    if c is not None:
        print(f"t = {c.t:.3f} s  {c.arming_state.name}  {c.nav_state.name}  failsafe {c.failsafe!r}  "
              f"faults {c.faults!r}  {c.text}")
    if s is not None:
        print(f"scheduler on {s.clock.name}, SCHED_FIFO {'on' if s.sched_fifo else 'off'}")
        print(f"{'task':<12}{'rate Hz':>9}{'runs':>9}{'exec p50':>11}{'exec p99':>11}{'exec max':>11}"
              f"{'jit p99':>11}{'misses':>8}")
        for k in s.tasks:
            print(f"{k.name:<12}{1 / k.period_s:>9.1f}{k.runs:>9}{k.exec_p50_s * 1e6:>9.1f}us"
                  f"{k.exec_p99_s * 1e6:>9.1f}us{k.exec_max_s * 1e6:>9.1f}us{k.jitter_p99_s * 1e6:>9.1f}us"
                  f"{k.deadline_misses:>8}")
    if b is not None:
        sig = ("off (no key)" if not b.signing_key else
               f"{'on' if b.signing_enforced else 'key set, not enforced'} (MAV_SIGN_CFG {b.sign_cfg}; key "
               f"{b.key_file or 'in memory only'})")
        print(f"MAVLink system {b.system_id}: rx {b.rx}  tx {b.tx}  malformed {b.parse_errors}")
        print(f"signing {sig}: refused {b.refused_unsigned} unsigned, {b.refused_bad_signature} bad "
              f"signature (wrong key or replayed); accepted {b.accepted_signed} signed, "
              f"{b.accepted_unsigned} unsigned let through")
    return 0


def cmd_demo(args) -> int:
    from sim.harness.demo import main

    return main(args)


def cmd_view(args) -> int:
    from sim.view.cli import main

    return main(args)


COMMANDS = {"demo": cmd_demo, "sim": cmd_sim, "world": cmd_world, "stack": cmd_stack, "mavlink": cmd_mavlink,
            "sitl": cmd_sitl, "log": cmd_log, "devices": cmd_devices, "status": cmd_status, "view": cmd_view}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(2)
