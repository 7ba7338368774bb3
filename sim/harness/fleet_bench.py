"""N vehicles in one lockstep SITL: the common clock's real-time factor and the memory per vehicle.

``python -m sim.harness.fleet_bench [--vehicles 1 2 3 5] [--duration S] [--seed K]`` runs, for each N,
``tricopter sitl --vehicles N --speed max --hover 1 --duration S --seed K --log-dir ''`` (the world
process, N stacks and N bridges, every default on) on a free block of PX4's multi-instance ports, and
prints one row per N: the real-time factor of the one clock all plants share, the wall time, the
largest hover error of any vehicle, and memory: the proportional set size (Pss, shared library pages
divided among the processes that map them) per vehicle (its stack and bridge and 1/N of the world),
the peak resident set of a stack and of a bridge, and the world's. With one clock, the slowest
vehicle's exchange paces them all, so on 2 cores the factor falls about as 1/N.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from flightstack.mavlink.bridge import instance_ports


def free_base_port(n: int, rng: random.Random | None = None) -> int:
    """A base port whose multi-instance table for n vehicles (``instance_ports``) is free on loopback."""
    rng = rng or random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - 4100)
        ports = {p for i in range(n) for p in instance_ports(i, base).values()}
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports")


def fly(n: int, duration: float, seed: int) -> dict:
    """One run of the N-vehicle SITL; its merged report."""
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        report = Path(tmp) / "sitl.json"
        cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--vehicles", str(n), "--speed", "max",
               "--hover", "1", "--duration", str(duration), "--seed", str(seed), "--log-dir", "",
               "--base-port", str(free_base_port(n)), "--report", str(report)]
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           timeout=600 + 60 * n * duration)
        if not report.exists():
            raise SystemExit(f"sitl --vehicles {n} wrote no report (exit {p.returncode}):\n"
                             f"{p.stdout[-2000:]}")
        return json.loads(report.read_text())


def row(n: int, rep: dict) -> dict:
    mem = rep["memory_mb"]
    hwm = mem["peak_rss"]
    stacks = [v for k, v in hwm.items() if k.startswith("stack.")]
    bridges = [v for k, v in hwm.items() if k.startswith("bridge.")]
    errs = [v["position_error_max_m"] for v in rep["vehicles"].values()
            if v["position_error_max_m"] is not None]
    return {
        "vehicles": n, "real_time_factor": rep["real_time_factor"], "wall_s": rep["wall_seconds"],
        "hover_error_max_m": max(errs) if len(errs) == n else None,
        "pss_per_vehicle_mb": mem["pss_per_vehicle"],
        "stack_peak_rss_mb": max(stacks) if stacks else None,
        "bridge_peak_rss_mb": max(bridges) if bridges else None,
        "world_peak_rss_mb": hwm.get("world"), "errors": rep["errors"],
    }


def _f(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.harness.fleet_bench", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 3, 5])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args(argv)
    print(f"load average at start: {os.getloadavg()[0]:.1f}; {os.cpu_count()} cores")
    print("| N | real-time factor | wall [s] | hover error max [m] | Pss per vehicle [MB] | "
          "stack peak RSS [MB] | bridge peak RSS [MB] | world peak RSS [MB] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for n in a.vehicles:
        r = row(n, fly(n, a.duration, a.seed))
        rows.append(r)
        print(f"| {n} | {_f(r['real_time_factor'], '.2f')} | {_f(r['wall_s'], '.1f')} | "
              f"{_f(r['hover_error_max_m'], '.3f')} | {_f(r['pss_per_vehicle_mb'], '.0f')} | "
              f"{_f(r['stack_peak_rss_mb'], '.0f')} | {_f(r['bridge_peak_rss_mb'], '.0f')} | "
              f"{_f(r['world_peak_rss_mb'], '.0f')} |" + (f" errors: {r['errors']}" if r["errors"] else ""),
              flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
