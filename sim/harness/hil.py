"""The hardware-in-the-loop bench: ``tricopter stack --hal hardware`` options, the HAL builder, and a
launcher of the three processes (devices bridge, plant, stack) for tests and measurements.

    tricopter devices --listen EP_DEV ...              # prints the pty paths, bridges the plant
    tricopter sim --actuators servo --listen EP --connect EP_DEV  # the plant, PWM servos
    tricopter stack --connect EP --hal hardware --servo-port PTY --esc-port PTY --esc-port PTY --esc-port PTY

``run_hil`` does exactly that on free ports and merges the three reports.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from flightstack.bus.net import free_endpoint

__all__ = ["add_hal_args", "make_hal", "HilConfig", "run_hil"]


def add_hal_args(p: argparse.ArgumentParser) -> None:
    """The ``--hal`` option of ``tricopter stack`` and the hardware HAL's ports and rates."""
    g = p.add_argument_group("HAL (actuators; sensors keep coming from the plant over zenoh)")
    g.add_argument("--hal", choices=("sim", "hardware"), default="sim",
                   help="sim: commands to the plant on the bus; hardware: XL430 servos and VESC ESCs")
    g.add_argument("--servo-port", default=None, help="the XL430 bus (U2D2, UART, or a simulated pty)")
    g.add_argument("--esc-port", action="append", default=[],
                   help="a VESC UART port (three, or one with --esc-can-ids)")
    g.add_argument("--esc-can-ids", default=None,
                   help="comma-separated CAN ids per ESC behind one port ('-' for the one on the port)")
    g.add_argument("--servo-baud", type=int, default=4_500_000, help="servo bus speed [bit/s]")
    g.add_argument("--esc-baud", type=int, default=921_600, help="ESC UART speed [bit/s]")
    g.add_argument("--servo-read-every", type=int, default=2,
                   help="servo feedback every n-th servo cycle (2: 1 kHz at 2 kHz writes)")
    g.add_argument("--servo-every", type=int, default=1,
                   help="write the servos every n-th exchange (a slower servo loop; lockstep bench)")
    g.add_argument("--servo-latency-ms", type=float, default=5.0,
                   help="servo receive timeout beyond the wire time [ms]")
    g.add_argument("--esc-link-timeout", type=float, default=0.1,
                   help="an ESC without telemetry this long [wall s] is faulted (link lost)")
    g.add_argument("--esc-command-timeout", type=float, default=0.05,
                   help="armed ESCs stop when no command came this long [wall s] (driver watchdog)")
    g.add_argument("--hal-hold-max", type=float, default=2.0,
                   help="lockstep: no command this long [wall s] stops the motors (COMMAND_TIMEOUT)")
    g.add_argument("--hal-rate", type=float, default=2000.0,
                   help="real time: the I/O thread's cycle-rate cap [Hz]")


def make_hal(args: argparse.Namespace):
    """The started HardwareActuators for ``--hal hardware`` (None for ``--hal sim``); raises
    SystemExit(2) with the reason if the ports, servos or ESCs are not there."""
    if getattr(args, "hal", "sim") != "hardware":
        return None
    from flightstack.hal.hardware import HardwareActuators, HardwareError

    if not args.servo_port or not args.esc_port:
        raise SystemExit("tricopter stack --hal hardware: --servo-port and --esc-port are required")
    can_ids = None
    if args.esc_can_ids:
        can_ids = [None if x.strip() in ("-", "") else int(x) for x in args.esc_can_ids.split(",")]
    try:
        return HardwareActuators(
            args.servo_port, args.esc_port, esc_can_ids=can_ids, servo_baud=args.servo_baud,
            esc_baud=args.esc_baud, read_every=args.servo_read_every, servo_every=args.servo_every,
            mode="periodic" if args.realtime else "command", rate_hz=args.hal_rate,
            latency_ms=args.servo_latency_ms, hold_max_s=args.hal_hold_max,
            esc_kw={"link_timeout_s": args.esc_link_timeout,
                    "command_timeout_s": args.esc_command_timeout}).start()
    except (HardwareError, ValueError) as exc:
        print(f"tricopter stack --hal hardware: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc


@dataclass
class HilConfig:
    """The bench's three processes (see module doc). ``devices_args``, ``sim_args``, ``stack_args``
    are appended to each command line; ``timeout_s`` bounds the whole run [wall s]."""

    hover: float | None = 0.5
    duration: float = 6.0
    seed: int = 0
    ideal: bool = False
    realtime: bool = False
    speed: str = "max"
    servo_every: int = 1
    injections: list[str] = field(default_factory=list)
    devices_args: list[str] = field(default_factory=list)
    sim_args: list[str] = field(default_factory=list)
    stack_args: list[str] = field(default_factory=list)
    log_dir: str = ""
    timeout_s: float = 300.0
    out_dir: str | None = None
    mavlink: bool = False  # the stack's MAVLink bridge on (free UDP ports), as users run it


def run_hil(cfg: HilConfig) -> dict:
    """Run the bench to its duration; {"devices": ..., "plant": ..., "stack": ..., "exit_codes": ...,
    "wall_seconds": ...}. Children are stopped (SIGTERM, then kill) on any exit."""
    exe = [sys.executable, "-m", "sim.harness.cli"]
    tmp = Path(cfg.out_dir or tempfile.mkdtemp(prefix="tricopter-hil-"))
    tmp.mkdir(parents=True, exist_ok=True)
    ep_plant, ep_dev = free_endpoint(), free_endpoint()
    rt = ["--realtime"] if cfg.realtime else []
    common = ["--seed", str(cfg.seed), "--duration", str(cfg.duration), *rt]
    if cfg.ideal:
        common.append("--ideal")
    procs: dict[str, subprocess.Popen] = {}
    cpu: dict[str, float] = {}
    wall0 = time.perf_counter()
    env = dict(os.environ)
    try:
        dev_cmd = [*exe, "devices", "--listen", ep_dev, "--duration", str(cfg.duration),
                   "--servo-every", str(cfg.servo_every), "--report", str(tmp / "devices.json"), *rt,
                   *[a for x in cfg.injections for a in ("--inject", x)], *cfg.devices_args]
        procs["devices"] = subprocess.Popen(dev_cmd, stdout=subprocess.PIPE, text=True, env=env)
        line = procs["devices"].stdout.readline()
        ports = json.loads(line)
        sim_cmd = [*exe, "sim", "--actuators", "servo", "--listen", ep_plant, "--connect", ep_dev,
                   "--speed", cfg.speed, *common, "--report", str(tmp / "plant.json"), *cfg.sim_args]
        procs["plant"] = subprocess.Popen(sim_cmd, env=env)
        if cfg.mavlink:
            link = ["--gcs-port", str(_free_udp_port()), "--api-port", str(_free_udp_port()),
                    "--gcs-listen", "0", "--api-listen", "0"]
        else:
            link = ["--no-mavlink"]
        stack_cmd = [*exe, "stack", "--connect", ep_plant, *common, *link,
                     "--hal", "hardware", "--servo-port", ports["servo_port"],
                     *[a for p in ports["esc_ports"] for a in ("--esc-port", p)],
                     "--servo-every", str(cfg.servo_every), "--log-dir", cfg.log_dir,
                     "--report", str(tmp / "stack.json"), *cfg.stack_args]
        if cfg.hover is not None:
            stack_cmd += ["--hover", str(cfg.hover)]
        procs["stack"] = subprocess.Popen(stack_cmd, env=env)
        deadline = time.perf_counter() + cfg.timeout_s
        while time.perf_counter() < deadline and any(p.poll() is None for p in procs.values()):
            _sample_cpu(procs, cpu)
            if procs["stack"].poll() is not None and procs["plant"].poll() is not None:
                # both done: the devices linger for the motor stop, then finish by themselves
                try:
                    procs["devices"].wait(timeout=max(1.0, deadline - time.perf_counter()))
                except subprocess.TimeoutExpired:
                    pass
                break
            time.sleep(0.1)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if "devices" in procs and procs["devices"].stdout is not None:
            procs["devices"].stdout.close()
    out: dict = {"wall_seconds": time.perf_counter() - wall0, "dir": str(tmp),
                 "exit_codes": {k: p.returncode for k, p in procs.items()}, "cpu_seconds": cpu}
    for name in ("devices", "plant", "stack"):
        try:
            out[name] = json.loads((tmp / f"{name}.json").read_text())
        except (OSError, ValueError):
            out[name] = None
    return out


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _sample_cpu(procs: dict[str, subprocess.Popen], cpu: dict[str, float]) -> None:
    """The latest user + system CPU seconds of each running child (psutil), into ``cpu``."""
    import psutil

    for name, p in procs.items():
        if p.poll() is None:
            try:
                t = psutil.Process(p.pid).cpu_times()
                cpu[name] = t.user + t.system
            except (psutil.Error, OSError):
                pass
