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

    sc = sub.add_parser("scenario", help="fly one of the paper's scenarios in one process (lockstep)")
    sc.add_argument("name", choices=("step30", "pitch90", "figure-r", "hover"))
    sc.add_argument("--out", required=True, help="output directory (metrics.json, timeseries.npz, PNGs)")
    sc.add_argument("--seed", type=int, default=0, help="noise seed")
    sc.add_argument("--ideal", action="store_true", help="no noise, wind or parameter errors")
    sc.add_argument("--paper-laws", action="store_true", help="the paper's laws alone (no integral action)")
    sc.add_argument("--gimbal", action="store_true", help="two-axis gimbal actuator option")
    sc.add_argument("--duration", type=float, default=None, help="override the scenario length [s]")
    sc.add_argument("--replay", metavar="DIR/runs.csv", default=None,
                    help="fly run --run K of a campaign alone again, with its recorded conditions")
    sc.add_argument("--run", type=int, default=None, metavar="K", help="the campaign run to replay")

    rt = sub.add_parser("router", help="a zenoh router session for set-ups across machines (until Ctrl-C)")
    rt.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                    help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)")
    rt.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="another router to connect to, repeatable")

    from sim.harness import campaign

    campaign.add_parser(sub)

    from sim.harness.flows import cli as flows_cli

    flows_cli.add_parser(sub)

    from sim.harness import processes

    processes.add_parsers(sub)
    return parser


PASSTHROUGH = ("devices", "log")  # commands whose own modules parse the rest of the line


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASSTHROUGH:
        # argparse.REMAINDER in a subparser refuses a rest that starts with an option
        # ("tricopter devices --escs 0"), so these bypass the top-level parser
        from sim.harness.processes import COMMANDS

        return COMMANDS[argv[0]](argparse.Namespace(command=argv[0], rest=argv[1:]))
    args = build_parser().parse_args(argv)
    if args.command == "bench" and args.target == "plant":
        from sim.harness.bench import main as bench_main

        return bench_main(args)
    if args.command == "scenario" and args.replay:
        from sim.harness.campaign import replay_main

        return replay_main(args)
    if args.command == "router":
        from flightstack.bus.router import main as router_main

        return router_main(args)
    if args.command == "flows":
        from sim.harness.flows.cli import main as flows_main

        return flows_main(args)
    if args.command == "campaign":
        from sim.harness.campaign import main as campaign_main

        return campaign_main(args)
    if args.command == "scenario":
        import json

        from sim.harness.scenario import RunConfig, run_scenario

        cfg = RunConfig(seed=args.seed, ideal=args.ideal, paper_laws=args.paper_laws, gimbal=args.gimbal,
                        duration=args.duration, progress=True)
        metrics = run_scenario(args.name, cfg, out_dir=args.out)
        print(json.dumps(metrics))
        return 0
    from sim.harness.processes import COMMANDS

    if args.command in COMMANDS:
        return COMMANDS[args.command](args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
