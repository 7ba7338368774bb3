"""The ``tricopter`` console script: one entry point for benchmarks, scenarios and the SITL."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tricopter", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    bench = sub.add_parser("bench", help="benchmarks that print one JSON line")
    bench_sub = bench.add_subparsers(dest="target", required=True)
    bp = bench_sub.add_parser("plant", help="plant alone: steps per second, real-time factor")
    bp.add_argument("--seconds", type=float, default=5.0, help="simulated seconds to time")
    bp.add_argument("--b", type=float, default=0.0, help="TA CM offset b [m] (general path either way)")
    bp.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench" and args.target == "plant":
        from sim.harness.bench import main as bench_main

        return bench_main(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
