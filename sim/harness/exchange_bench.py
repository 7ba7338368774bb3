"""The per-sample exchange measured: the shared-memory mailbox against zenoh, bare and in the lockstep SITL.

    python -m sim.harness.exchange_bench [-n 20000] [--duration 30] [--runs 1] [--skip-sitl]

It prints one JSON line per measurement, then a table:
- the bare round trip between two processes, ``n`` exchanges each: the mailbox with 96 doubles and no
  codec (its floor), the mailbox with the real SensorBundle and ActuatorCommand (both sides on a
  Poller, and the stack's side on the mailbox's delivery thread as the stack's default path), the
  mailbox blocking at once with each wake-up primitive (the semaphore and a FIFO), and zenoh's
  binding (both spinning on the low-latency transport, ``flightstack.bus.bench pingpong``);
- ``tricopter sitl --speed max --hover 1 --duration D --seed 1`` with ``--exchange shm`` and then
  ``--exchange zenoh``: the real-time factor and the plant's exchange latency p50 / p99, with the
  MAVLink bridge running (on free local ports) and the flight log written, as users run it.

These are figures for docs/measured.md, not assertions: the machine's load moves them.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

__all__ = ["bare", "sitl", "main"]


def _run_json(cmd: list[str]) -> dict:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bare(n: int) -> list[dict]:
    """The bare round trips (see module doc)."""
    bench = [sys.executable, "-m", "flightstack.bus.bench"]
    cases = [("shm raw 96 doubles, spin", [*bench, "shm", "--raw", "-n", str(n)]),
             ("shm messages, both on a Poller", [*bench, "shm", "-n", str(n), "--mode", "spin"]),
             ("shm messages, stack on the delivery thread",
              [*bench, "shm", "-n", str(n), "--mode", "callback"]),
             ("shm raw, no spin, semaphore", [*bench, "shm", "--raw", "-n", str(n), "--spin-us", "0"]),
             ("shm raw, no spin, fifo",
              [*bench, "shm", "--raw", "-n", str(n), "--spin-us", "0", "--wake", "fifo"]),
             ("zenoh messages, both spinning, low latency",
              [*bench, "pingpong", "--mode", "spin", "--low-latency", "-n", str(n)])]
    rows = []
    for name, cmd in cases:
        r = _run_json(cmd)
        r["case"] = name
        r["command"] = " ".join(["python", *cmd[1:]])
        print(json.dumps(r), flush=True)
        rows.append(r)
    return rows


def sitl(duration: float, exchange: str) -> dict:
    """One lockstep SITL flight over ``exchange``; its real-time factor and exchange latency."""
    from flightstack.bus.net import free_port
    from sim.harness.sitl import SitlConfig, run_sitl

    with tempfile.TemporaryDirectory(prefix="exchange-bench-") as tmp:
        # the bridge process on free local ports (another SITL on this machine may hold PX4's)
        mav = ["--gcs-listen", str(free_port()), "--api-listen", str(free_port())]
        rep = run_sitl(SitlConfig(speed=None, seed=1, hover=1.0, duration=duration, exchange=exchange,
                                  extra_stack_args=["--log-dir", tmp], mavlink=mav))
    plant = rep.get("plant") or {}
    return {"case": f"sitl --exchange {exchange}", "exchange": (rep.get("exchange") or {}).get("mode"),
            "exit_codes": rep["exit_codes"], "real_time_factor": rep.get("real_time_factor"),
            "exchange_latency_p50_s": rep.get("exchange_latency_p50_s"),
            "exchange_latency_p99_s": rep.get("exchange_latency_p99_s"),
            "commands_sha256": plant.get("commands_sha256"), "resent": plant.get("resent"),
            "command": f"tricopter sitl --speed max --hover 1 --duration {duration:g} --seed 1 "
                       f"--exchange {exchange}"}


def _us(v) -> str:
    return "-" if v is None else f"{v * 1e6:.1f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.harness.exchange_bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-n", type=int, default=20000, help="bare round trips per case")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per SITL flight")
    p.add_argument("--runs", type=int, default=1, help="SITL flights per exchange")
    p.add_argument("--skip-bare", action="store_true")
    p.add_argument("--skip-sitl", action="store_true")
    args = p.parse_args(argv)
    rows = [] if args.skip_bare else bare(args.n)
    flights = []
    if not args.skip_sitl:
        for _ in range(args.runs):
            for ex in ("shm", "zenoh"):
                r = sitl(args.duration, ex)
                print(json.dumps(r), flush=True)
                flights.append(r)
    if rows:
        print(f"\n{'bare round trip':<46}{'p50 us':>9}{'p99 us':>9}{'p99.9 us':>10}{'lost':>6}")
        for r in rows:
            print(f"{r['case']:<46}{_us(r['rtt_p50_s']):>9}{_us(r['rtt_p99_s']):>9}{_us(r['rtt_p999_s']):>10}"
                  f"{r['lost']:>6}")
    if flights:
        print(f"\n{'lockstep sitl':<26}{'rtf':>7}{'lat p50 us':>12}{'lat p99 us':>12}  commands_sha256")
        for r in flights:
            rtf = r["real_time_factor"]
            print(f"{r['case']:<26}{(rtf or 0.0):>7.2f}{_us(r['exchange_latency_p50_s']):>12}"
                  f"{_us(r['exchange_latency_p99_s']):>12}  {(r['commands_sha256'] or '')[:16]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
