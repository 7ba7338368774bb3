"""``tricopter sitl``: the plant process, the flight-stack process and the MAVLink bridge process,
connected by zenoh.

The launcher picks a free loopback port (unless endpoints are given), starts ``tricopter sim``
listening on it and ``tricopter stack`` connecting to it; unless ``--no-mavlink``, the stack also
listens on a second free port, where ``tricopter mavlink`` (the bridge, its UDP links to the ground
stations) connects. It waits for plant and stack, stops the bridge, and merges the three reports into
one JSON summary. Ctrl-C or SIGTERM stops them cleanly (SIGTERM to each child by its pid, then kill
after a grace period). A child that dies is reported with its last error (its traceback or the
last error it logged), here and in the report; its peer detects the loss by its timeout (the stack
says READY only once its bridge has: a bridge that cannot start fails the start).

Each child compiles what it needs of numba's kernels before it says it is ready (``flightstack.jit``,
under one lock per cache: the first compiles, the other waits and loads); the plant begins the
lockstep exchange once both are ready (``flightstack.bus.startup``). On one host the two then agree on a
shared-memory mailbox for the per-sample exchange (``--exchange auto``, the default; ``shm`` or
``zenoh`` force one), and zenoh carries everything else.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from flightstack.bus.net import free_endpoint

__all__ = ["SitlConfig", "run_sitl", "process_args", "ErrorTail"]


class ErrorTail:
    """Passes a child's stderr through to ours and keeps its end, to name its last error."""

    def __init__(self, stream, sink=None, keep: int = 400) -> None:
        self.lines: deque[str] = deque(maxlen=keep)
        self._sink = sink if sink is not None else sys.stderr
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace")
            self.lines.append(line.rstrip("\n"))
            try:
                self._sink.write(line)
                self._sink.flush()
            except (OSError, ValueError):
                pass
        stream.close()

    def join(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)

    def last_error(self) -> str | None:
        """The last traceback (from 'Traceback' to its exception line), else the last line logged at
        error level (``<process>: error: ...``), else the last line."""
        lines = list(self.lines)
        for i in range(len(lines) - 1, -1, -1):
            if lines[i].startswith("Traceback (most recent call last)"):
                end = i + 1
                while end < len(lines) and (lines[end].startswith((" ", "\t")) or not lines[end].strip()):
                    end += 1
                return "\n".join(lines[i:end + 1]).strip()
        for line in reversed(lines):
            if ": error: " in line or line.startswith("error: "):
                return line.strip()
        return lines[-1].strip() if lines else None


@dataclass
class SitlConfig:
    """See ``tricopter sitl --help``."""

    speed: float | None = 1.0
    realtime: bool = False
    seed: int = 0
    ideal: bool = False
    hover: float | None = None
    duration: float | None = None
    endpoint: str | None = None
    vehicle: str = "default"
    report: str | None = None
    paper_laws: bool = False
    spin: bool = False
    exchange: str = "auto"  # the per-sample exchange: auto (a mailbox on one host), shm or zenoh
    low_latency: bool = True
    extra_stack_args: list[str] = field(default_factory=list)
    extra_sim_args: list[str] = field(default_factory=list)
    #: the MAVLink bridge process' options (its ports: ``tricopter mavlink --help``); None, or
    #: ``--no-mavlink`` among ``extra_stack_args``: no bridge
    mavlink: list[str] | None = field(default_factory=list)
    #: the 3D view's options (``tricopter view --help``: --port, --host, --rate); None: no view
    view: list[str] | None = None
    grace_s: float = 5.0
    #: N vehicles: one world process (sim.world), N stacks, N bridges (MAVLink instance i, system id
    #: i + 1); None: the single plant process
    vehicles: int | None = None
    #: with ``vehicles``: each vehicle's start (east, north) [m]; empty: a row along east, 2 m apart
    spawn: list[tuple[float, float]] = field(default_factory=list)


def bridged(cfg: SitlConfig) -> bool:
    """Whether the SITL runs a MAVLink bridge process."""
    return cfg.mavlink is not None and "--no-mavlink" not in cfg.extra_stack_args


def process_args(cfg: SitlConfig, endpoint: str, sim_report: str, stack_report: str,
                 bridge_endpoint: str | None = None, bridge_report: str | None = None
                 ) -> tuple[list, list, list | None]:
    """The three command lines (plant, stack, and the bridge or None)."""
    exe = [sys.executable, "-m", "sim.harness.cli"]
    common = ["--vehicle", cfg.vehicle, "--seed", str(cfg.seed)]
    if cfg.ideal:
        common.append("--ideal")
    if cfg.duration is not None:
        common += ["--duration", str(cfg.duration)]
    if cfg.realtime:
        common.append("--realtime")
    common.append("--spin" if cfg.spin else "--no-spin")
    common += ["--exchange", cfg.exchange]
    if cfg.low_latency:
        common.append("--low-latency")
    sim = [*exe, "sim", *common, "--listen", endpoint, "--report", sim_report,
           "--speed", "max" if cfg.speed is None else str(cfg.speed), *cfg.extra_sim_args]
    stack = [*exe, "stack", *common, "--connect", endpoint, "--report", stack_report, *cfg.extra_stack_args]
    if cfg.hover is not None:
        stack += ["--hover", str(cfg.hover)]
    if cfg.paper_laws:
        stack.append("--paper-laws")
    bridge = None
    if bridged(cfg):
        if bridge_endpoint is None:
            raise ValueError("a SITL with a MAVLink bridge needs the bridge's endpoint")
        stack += ["--bridge-endpoint", bridge_endpoint]
        bridge = [*exe, "mavlink", "--vehicle", cfg.vehicle, "--connect", bridge_endpoint, *cfg.mavlink,
                  *(["--report", bridge_report] if bridge_report else []),
                  *(["--low-latency"] if cfg.low_latency else [])]
    return sim, stack, bridge


def fleet_args(cfg: SitlConfig, endpoint: str, folder: Path) -> list[tuple[str, list]]:
    """The N-vehicle SITL's processes, (name, command line): ``world`` (every plant, listening on
    ``endpoint``), then per vehicle i ``stack.<i>`` (connecting there; its bridge at an endpoint of its
    own, home at its spawn point) and ``bridge.<i>`` (MAVLink instance i). Reports go to ``folder``."""
    from sim.harness.processes import vehicle_names, world_spawns

    n = int(cfg.vehicles)
    if cfg.realtime:
        raise ValueError("several vehicles run in lockstep (one clock): no --realtime")
    names = vehicle_names(cfg.vehicle, n)
    spawns = world_spawns(n, cfg.spawn)
    exe = [sys.executable, "-m", "sim.harness.cli"]
    common = ["--spin" if cfg.spin else "--no-spin", "--exchange", cfg.exchange]
    if cfg.ideal:
        common.append("--ideal")
    if cfg.duration is not None:
        common += ["--duration", str(cfg.duration)]
    if cfg.low_latency:
        common.append("--low-latency")
    world = [*exe, "world", "--vehicles", str(n), "--vehicle", cfg.vehicle, "--seed", str(cfg.seed), *common,
             "--listen", endpoint, "--report", str(folder / "world.json"),
             "--speed", "max" if cfg.speed is None else str(cfg.speed), *cfg.extra_sim_args]
    for e, nn in (cfg.spawn or []):
        world += ["--spawn", f"{e},{nn}"]
    out = [("world", world)]
    for i, (name, (e, nn)) in enumerate(zip(names, spawns, strict=True)):
        stack = [*exe, "stack", "--vehicle", name, "--seed", str(cfg.seed + i), *common,
                 "--connect", endpoint, "--report", str(folder / f"stack.{i}.json"), "--home", f"{e},{nn}",
                 *cfg.extra_stack_args]
        if cfg.hover is not None:
            stack += ["--hover", str(cfg.hover)]
        if cfg.paper_laws:
            stack.append("--paper-laws")
        if bridged(cfg):
            ep = free_endpoint()
            stack += ["--bridge-endpoint", ep]
            out.append((f"stack.{i}", stack))
            out.append((f"bridge.{i}", [*exe, "mavlink", "--vehicle", name, "--connect", ep, *cfg.mavlink,
                                        "--instance", str(i), "--report", str(folder / f"bridge.{i}.json"),
                                        *(["--low-latency"] if cfg.low_latency else [])]))
        else:
            out.append((f"stack.{i}", stack))
    return out


class MemoryWatch:
    """Each child's memory, sampled from /proc while it runs: its peak resident set (VmHWM) and its
    latest proportional set size (Pss: shared pages, numba's and LLVM's libraries among them, divided
    among the processes that map them, so the sum over processes is what they take together)."""

    def __init__(self, every_s: float = 1.0) -> None:
        self.every_s = every_s
        self.hwm_mb: dict[str, float] = {}
        self.pss_mb: dict[str, float] = {}
        self._next = 0.0

    @staticmethod
    def _field(path: str, name: str) -> float | None:
        try:
            with open(path) as f:
                for line in f:
                    if line.startswith(name):
                        return int(line.split()[1]) / 1024.0
        except OSError:
            return None
        return None

    def sample(self, procs: dict) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.every_s
        for name, p in procs.items():
            if p.poll() is not None:
                continue
            hwm = self._field(f"/proc/{p.pid}/status", "VmHWM:")
            pss = self._field(f"/proc/{p.pid}/smaps_rollup", "Pss:")
            if hwm is not None:
                self.hwm_mb[name] = max(hwm, self.hwm_mb.get(name, 0.0))
            if pss is not None:
                self.pss_mb[name] = pss


def run_sitl(cfg: SitlConfig) -> dict:
    """Run the SITL to completion (duration, Ctrl-C, SIGTERM or a dead process); the merged report."""
    if cfg.vehicles is not None:
        return run_fleet(cfg)
    endpoint = cfg.endpoint or free_endpoint()
    tmp = Path(tempfile.mkdtemp(prefix="tricopter-sitl-"))
    sim_rep, stack_rep, bridge_rep = str(tmp / "sim.json"), str(tmp / "stack.json"), str(tmp / "bridge.json")
    bridge_ep = free_endpoint() if bridged(cfg) else None
    sim_cmd, stack_cmd, bridge_cmd = process_args(cfg, endpoint, sim_rep, stack_rep, bridge_ep, bridge_rep)
    children = [("plant", sim_cmd), ("stack", stack_cmd)] + ([("bridge", bridge_cmd)] if bridge_cmd else [])
    if cfg.view is not None:
        # the view reaches the plant on its endpoint and the stack on one of its own (zenoh peers do
        # not forward between peers); it only subscribes to telemetry
        view_ep = free_endpoint()
        stack_cmd += ["--listen", view_ep]
        children.append(("view", [sys.executable, "-m", "sim.harness.cli", "view", "--connect", endpoint,
                                  "--connect", view_ep, "--vehicle", cfg.vehicle, *cfg.view]))
    procs, errors, wall = _supervise(children, cfg, ["plant", "stack"])  # the bridge serves until stopped
    report: dict = {"endpoint": endpoint, "bridge_endpoint": bridge_ep, "wall_seconds": wall,
                    "exit_codes": {k: p.returncode for k, p in procs.items()}, "errors": errors}
    reports = [("plant", sim_rep), ("stack", stack_rep)] + ([("bridge", bridge_rep)] if bridge_cmd else [])
    for name, path in reports:
        report[name] = _read(Path(path))
    plant, stack = report.get("plant") or {}, report.get("stack") or {}
    report.update({
        "real_time_factor": plant.get("real_time_factor"),
        "tasks": stack.get("tasks"),
        "attitude_estimate_error_rms_deg": stack.get("attitude_estimate_error_rms_deg"),
        "position_estimate_error_rms_m": stack.get("position_estimate_error_rms_m"),
        "position_error_max_m": stack.get("position_error_max_m"),
        "psi0_max_pct": stack.get("psi0_max_pct"),
        "exchange_latency_p50_s": plant.get("exchange_latency_p50_s"),
        "exchange_latency_p99_s": plant.get("exchange_latency_p99_s"),
        # real time: the 2 kHz deadlines end to end as the plant saw them, beside the stack's count of
        # its vectoring task's releases that finished late (which sees neither exchange's leg)
        "deadlines_2khz": None if not plant.get("deadlines") else {
            **plant["deadlines"],
            "task_release_misses": ((stack.get("tasks") or {}).get("vectoring") or {}).get(
                "deadline_misses")},
        "plant_cpu_share_pct": plant.get("cpu_share_pct"),
        "peak_rss_mb": {"plant": plant.get("peak_rss_mb"), "stack": stack.get("peak_rss_mb")},
        "stack_lost": plant.get("stack_lost"),
        "plant_lost": stack.get("plant_lost"),
        "startup": {"plant": plant.get("startup"), "stack": stack.get("startup")},
        "pids": {k: p.pid for k, p in procs.items()},
        "exchange": plant.get("exchange"),
    })
    if cfg.report:
        Path(cfg.report).write_text(json.dumps(report, indent=2) + "\n")
    return report


def _supervise(children: list[tuple[str, list]], cfg: SitlConfig, main: list[str],
               memory: MemoryWatch | None = None) -> tuple[dict, dict, float]:
    """Start the children, wait for every process named in ``main`` to exit (a child that dies is
    reported with its last error), then stop the rest (bridges, view); (procs, errors, wall seconds)."""
    env = dict(os.environ)
    procs: dict[str, subprocess.Popen] = {}
    tails: dict[str, ErrorTail] = {}
    errors: dict[str, str] = {}
    stopping = {"flag": False}

    def stop(signum=None, frame=None) -> None:  # noqa: ARG001
        stopping["flag"] = True
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    wall0 = time.perf_counter()
    try:
        for name, cmd in children:
            procs[name] = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE)
            tails[name] = ErrorTail(procs[name].stderr)
        exited: dict[str, int] = {}
        while not all(m in exited for m in main):
            for name, p in procs.items():
                if name not in exited and (rc := p.poll()) is not None:
                    exited[name] = rc
                    if rc != 0 and not stopping["flag"]:
                        tails[name].join()
                        errors[name] = tails[name].last_error() or ""
                        print(f"tricopter sitl: the {name} process exited with code {rc}: {errors[name]}",
                              file=sys.stderr)
            if memory is not None:
                memory.sample(procs)
            time.sleep(0.05)
        for name, p in procs.items():
            if name not in main and p.poll() is None and not stopping["flag"]:
                p.send_signal(signal.SIGTERM)  # its stack is done (once: a second would kill its exit)
    finally:
        deadline = time.perf_counter() + cfg.grace_s
        for p in procs.values():
            while p.poll() is None and time.perf_counter() < deadline:
                time.sleep(0.05)
            if p.poll() is None:
                p.kill()
        for t in tails.values():
            t.join()
        for s, h in old.items():
            signal.signal(s, h)
    return procs, errors, time.perf_counter() - wall0


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_fleet(cfg: SitlConfig) -> dict:
    """The N-vehicle SITL (``tricopter sitl --vehicles N``): the world, N stacks and N bridges; the merged
    report: the common clock's real-time factor, each vehicle's plant, stack and bridge reports, its
    MAVLink identity, and the memory each process took."""
    from sim.harness.processes import vehicle_names

    endpoint = cfg.endpoint or free_endpoint()
    tmp = Path(tempfile.mkdtemp(prefix="tricopter-sitl-"))
    children = fleet_args(cfg, endpoint, tmp)
    n = int(cfg.vehicles)
    names = vehicle_names(cfg.vehicle, n)
    memory = MemoryWatch()
    procs, errors, wall = _supervise(children, cfg, ["world", *(f"stack.{i}" for i in range(n))], memory)
    world = _read(tmp / "world.json") or {}
    vehicles = {}
    for i, name in enumerate(names):
        stack = _read(tmp / f"stack.{i}.json") or {}
        bridge = _read(tmp / f"bridge.{i}.json") if f"bridge.{i}" in procs else None
        vehicles[name] = {
            "instance": i, "system_id": None if bridge is None else (bridge.get("system_id") or i + 1),
            "plant": (world.get("vehicles") or {}).get(name), "stack": stack, "bridge": bridge,
            "position_error_max_m": stack.get("position_error_max_m"),
            "plant_lost": stack.get("plant_lost"),
        }
    per = [f"stack.{i}" for i in range(n)] + [f"bridge.{i}" for i in range(n) if f"bridge.{i}" in procs]
    pss_total = sum(memory.pss_mb.values()) if memory.pss_mb else None
    report: dict = {
        "endpoint": endpoint, "vehicles_n": n, "wall_seconds": wall,
        "exit_codes": {k: p.returncode for k, p in procs.items()}, "errors": errors,
        "pids": {k: p.pid for k, p in procs.items()},
        "real_time_factor": world.get("real_time_factor"),
        "answer_wait_p50_s": world.get("answer_wait_p50_s"),
        "answer_wait_p99_s": world.get("answer_wait_p99_s"),
        "stack_lost": world.get("stack_lost"),
        "memory_mb": {
            "peak_rss": dict(memory.hwm_mb), "pss": dict(memory.pss_mb), "pss_total": pss_total,
            # a vehicle's share: its stack and bridge, and 1/N of the world
            "pss_per_vehicle": None if pss_total is None else pss_total / n,
            "peak_rss_per_vehicle_stack_bridge": (sum(memory.hwm_mb.get(k, 0.0) for k in per) / n
                                                  if memory.hwm_mb else None),
        },
        "world": world, "vehicles": vehicles,
    }
    if cfg.report:
        Path(cfg.report).write_text(json.dumps(report, indent=2) + "\n")
    return report
