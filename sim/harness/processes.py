"""The process commands of ``tricopter``: ``sim`` (the plant alone), ``stack`` (the flight stack
alone: the two can run on two machines), ``sitl`` (both, over zenoh, the per-sample exchange over a
shared-memory mailbox on one host) and ``status``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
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
                        "the process' other threads (the MAVLink bridge) then wait for the GIL (default off)")


def add_parsers(sub) -> None:
    add_passthrough_parsers(sub)
    from sim.harness import demo

    demo.add_parser(sub)
    p = sub.add_parser("sim", help="the plant process alone (publishes sensors, applies commands)")
    _zenoh_args(p)
    _common(p)
    p.add_argument("--speed", type=_speed, default=1.0, help="lockstep pacing, sim s per wall s, or max")
    p.add_argument("--no-truth", action="store_true", help="do not publish the true state")
    p.add_argument("--gimbal", action="store_true", help="two-axis gimbal actuator option")
    p.add_argument("--actuators", choices=("paper", "gimbal", "servo"), default=None,
                   help="actuator model (servo: PWM-mode XL430s, for the hardware bench)")

    p = sub.add_parser("stack", help="the flight-stack process alone")
    _zenoh_args(p)
    _common(p)
    p.add_argument("--hover", type=float, default=None, help="take off to this height [m] and hold")
    p.add_argument("--paper-laws", action="store_true", help="no integral action")
    p.add_argument("--log-dir", default="logs", help="ULog folder, one file per flight ('' to disable)")
    _param_args(p)
    _mavlink_args(p)
    from sim.harness.hil import add_hal_args

    add_hal_args(p)

    p = sub.add_parser("sitl", help="plant and flight stack in two processes over zenoh (lockstep)")
    _common(p)
    p.add_argument("--speed", type=_speed, default=1.0, help="lockstep pacing, sim s per wall s, or max")
    p.add_argument("--hover", type=float, default=None, help="take off to this height [m] and hold")
    p.add_argument("--paper-laws", action="store_true", help="no integral action")
    p.add_argument("--endpoint", default=None, help="zenoh endpoint between the two (default: a free port)")
    p.add_argument("--vehicle", default="default")
    p.add_argument("--low-latency", action=argparse.BooleanOptionalAction, default=True,
                   help="zenoh's low-latency transport between the two (default on)")
    p.add_argument("--log-dir", default="logs", help="ULog folder, one file per flight ('' to disable)")
    _param_args(p)
    _mavlink_args(p)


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


def _mavlink_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("MAVLink (PX4 SITL's ports by default)")
    g.add_argument("--no-mavlink", action="store_true", help="no MAVLink bridge")
    g.add_argument("--gcs-port", type=int, default=14550, help="UDP port ground stations listen on")
    g.add_argument("--api-port", type=int, default=14540, help="UDP port of the offboard API (MAVSDK)")
    g.add_argument("--gcs-listen", type=int, default=18570, help="local UDP port of the GCS link (0: free)")
    g.add_argument("--api-listen", type=int, default=14580, help="local UDP port of the API link (0: free)")
    g.add_argument("--system-id", type=int, default=1, help="MAVLink system id")


def _mavlink_cfg(args) -> dict | None:
    if args.no_mavlink:
        return None
    return {"gcs_port": args.gcs_port or None, "api_port": args.api_port or None,
            "gcs_listen": args.gcs_listen, "api_listen": args.api_listen, "system_id": args.system_id}


def _mavlink_argv(args) -> list[str]:
    if args.no_mavlink:
        return ["--no-mavlink"]
    return ["--gcs-port", str(args.gcs_port), "--api-port", str(args.api_port), "--gcs-listen",
            str(args.gcs_listen), "--api-listen", str(args.api_listen), "--system-id", str(args.system_id)]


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
                          actuators=args.actuators or ("gimbal" if args.gimbal else "paper"))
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
            report = node.run()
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


def cmd_stack(args) -> int:
    from flightstack.jit import compile_counter
    from flightstack.runtime import FlightStack, StackConfig
    from flightstack.runtime.warmup import stack_stages
    from sim.harness.hil import make_hal
    from sim.node import install_signal_handlers

    _log_setup("stack")
    counter = compile_counter()
    cfg = StackConfig(vehicle=args.vehicle, hover=args.hover, ideal=args.ideal, paper_laws=args.paper_laws,
                      realtime=args.realtime, duration=args.duration, log_dir=args.log_dir or None,
                      mavlink=_mavlink_cfg(args), spin=bool(args.spin), params=tuple(args.param))
    from flightstack.bus.shm import ExchangeBus
    from flightstack.bus.startup import ExchangeAnswer, ExchangeError

    with _bus(args) as zbus, ExchangeBus(zbus) as bus:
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
            return 2
        if hal is not None:
            hal.attach(stack)
        counter.mark_ready()
        install_signal_handlers(stack.stop_event)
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
        report["exchange"] = _exchange_report(bus, answer.why)
        answer.close()
        beacon.close()
        watch.close()
    _write(report, args.report)
    return 1 if report["plant_lost"] else 0


def cmd_sitl(args) -> int:
    from sim.harness.sitl import SitlConfig, run_sitl

    cfg = SitlConfig(speed=args.speed, realtime=args.realtime, seed=args.seed, ideal=args.ideal,
                     hover=args.hover, duration=args.duration, endpoint=args.endpoint, vehicle=args.vehicle,
                     report=args.report, paper_laws=args.paper_laws, low_latency=args.low_latency,
                     spin=bool(args.spin), exchange=args.exchange,
                     extra_stack_args=["--log-dir", args.log_dir, *_mavlink_argv(args),
                                       *(f"--param={n}={v!r}" for n, v in args.param)])
    report = run_sitl(cfg)
    if not args.report:
        print(json.dumps({k: v for k, v in report.items() if k not in ("plant", "stack")}, indent=2))
    ok = all(rc == 0 for rc in report["exit_codes"].values())
    return 0 if ok else 1


def cmd_log(args) -> int:
    from sim.harness.logtools import main

    return main(args.rest)


def cmd_devices(args) -> int:
    from sim.devices import main

    return main(args.rest)


def cmd_status(args) -> int:
    """Print the latest SchedulerStatus (per-task timing) and CommanderStatus of a running stack."""
    from flightstack.msg.topics import COMMANDER_STATUS, SCHEDULER_STATUS

    with _bus(args) as bus:
        sch, com = bus.mailbox(SCHEDULER_STATUS), bus.mailbox(COMMANDER_STATUS)
        s = sch.wait_for(None, timeout=args.timeout)
        c = com.wait_for(None, timeout=args.timeout)
    if s is None and c is None:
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
    return 0


def cmd_demo(args) -> int:
    from sim.harness.demo import main

    return main(args)


COMMANDS = {"demo": cmd_demo, "sim": cmd_sim, "stack": cmd_stack, "sitl": cmd_sitl, "log": cmd_log,
            "devices": cmd_devices, "status": cmd_status}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(2)
