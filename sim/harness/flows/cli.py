"""``tricopter flows``: the PX4 user flows over seeds and repetitions, and the table of their results.

Each flight starts its own two-process SITL (every default on) on free ports, flies its ground-station
client, and is checked against the flow targets (sim.harness.flows.flights). The table gives, per flow
and over every run, the time to reach the target (median and worst), the peak attitude error (true
attitude against the shaped desired one), the peak saturated fraction and the peak XL430 envelope
use; then every missed target. The JSON of every run goes to ``--out``.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from sim.harness.flows.flights import FLIGHTS, Flight, fmt


def add_parser(sub) -> None:
    p = sub.add_parser("flows", help="the PX4 user flows against the SITL, over seeds and repetitions")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--repeat", type=int, default=3, help="flights per seed and flight")
    p.add_argument("--flight", choices=sorted(FLIGHTS), action="append", default=None,
                   help="only this flight (repeatable; default all)")
    p.add_argument("--out", default=None, help="folder for the runs' SITL logs and results.json")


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


def main(args) -> int:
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
