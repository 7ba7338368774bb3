"""``tricopter flows``: the PX4 user flows over seeds and repetitions, and the table of their results.

Each flight starts its own two-process SITL (every default on) on free ports, flies its ground-station
client, and is checked against the flow targets (sim.harness.flows.flights). The table gives, per flow
and over every run, the time to reach the target (median and worst), the peak attitude error (true
attitude against the shaped desired one), the peak saturated fraction and the peak XL430 envelope
use; then every missed target. The JSON of every run goes to ``--out``.
"""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from pathlib import Path

from sim.harness.flows.flights import FLIGHTS, Flight, Flow, fmt


def add_parser(sub) -> None:
    p = sub.add_parser("flows", help="the PX4 user flows against the SITL, over seeds and repetitions")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--repeat", type=int, default=3, help="flights per seed and flight")
    p.add_argument("--flight", choices=sorted(FLIGHTS), action="append", default=None,
                   help="only this flight (repeatable; default all)")
    p.add_argument("--out", default=None, help="folder for the runs' SITL logs and results.json")
    p.add_argument("--table", metavar="DIR", default=None,
                   help="fly nothing: the table of the flights recorded under DIR (results.json of this "
                        "command, flight.json of the tests)")


def table(flights: list[Flight]) -> str:
    rows: dict[str, list] = {}
    for fl in flights:
        for f in fl.flows:
            rows.setdefault(f.name, []).append(f)
    lines = ["| flow | runs | reached [s] median / worst | peak attitude error [deg] | "
             "peak saturated [%] | peak XL430 use |", "| --- | --- | --- | --- | --- | --- |"]
    for name, fs in rows.items():
        reach = [f.reached_s for f in fs if f.reached_s is not None]
        missing = sum(1 for f in fs if f.has_target and f.reached_s is None)
        worst = fmt(max(reach)) if reach and not missing else ("never" if missing else "-")
        lines.append(f"| {name} | {len(fs)} | {fmt(statistics.median(reach)) if reach else '-'} / {worst} | "
                     f"{max(f.metrics['att_err_max_deg'] for f in fs):.2f} | "
                     f"{100 * max(f.metrics['saturated_fraction'] for f in fs):.2f} | "
                     f"{max(f.metrics['envelope_use_max'] for f in fs):.2f} |")
    return "\n".join(lines)


def recorded(folder: Path) -> list[Flight]:
    """The flights recorded under ``folder``: this command's results.json, the tests' flight.json."""
    summaries: list[dict] = []
    for f in sorted(folder.rglob("results.json")):
        summaries += json.loads(f.read_text())
    for f in sorted(folder.rglob("flight.json")):
        summaries.append(json.loads(f.read_text()))
    flights = []
    for s in summaries:
        fl = Flight(s["flight"], s["seed"], failures=list(s["failures"]),
                    report={"real_time_factor": s.get("real_time_factor")})
        for x in s["flows"]:
            metrics = {k: x[k] for k in ("att_err_max_deg", "att_err_est_max_deg", "saturated_fraction",
                                         "envelope_use_max")}
            fl.flows.append(Flow(x["flow"], math.nan, math.nan, x["reached_s"], metrics,
                                 x.get("has_target", True)))
        flights.append(fl)
    return flights


def main(args) -> int:
    if args.table:
        flights = recorded(Path(args.table))
        print(table(flights))
        failed = [fl for fl in flights if fl.failures]
        print(f"\n{len(flights) - len(failed)} of {len(flights)} flights passed "
              f"(seeds {sorted({fl.seed for fl in flights})})")
        return 1 if failed else 0
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="flows-"))
    names = args.flight or list(FLIGHTS)
    flights: list[Flight] = []
    for seed in args.seeds:
        for rep in range(args.repeat):
            for name in names:
                t0 = time.monotonic()
                fl = FLIGHTS[name](out / f"{name}-seed{seed}-rep{rep}", seed)
                flights.append(fl)
                state = "passed" if not fl.failures else f"FAILED ({len(fl.failures)} targets)"
                wall = time.monotonic() - t0
                print(f"{name} seed {seed} repetition {rep + 1}: {state} in {wall:.0f} s wall "
                      f"(real-time factor {fmt(fl.report.get('real_time_factor'), '.2f')})", flush=True)
                (out / "results.json").write_text(json.dumps([f.summary() for f in flights], indent=1) + "\n")
    print()
    print(table(flights))
    failed = [fl for fl in flights if fl.failures]
    passed = len(flights) - len(failed)
    print(f"\n{passed} of {len(flights)} flights passed; results in {out / 'results.json'}")
    for fl in failed:
        print(f"- {fl.name} seed {fl.seed} ({fl.folder}):")
        for f in fl.failures:
            print(f"    {f[:400]}")
    return 1 if failed else 0
