"""Robustness campaigns: many flights of one scenario over sampled conditions, on Dask.

``tricopter campaign SCENARIO --runs N --out DIR [--seed S] [--vary FILE] [--scheduler ADDRESS]
[--workers K] [--duration D] [--keep-runs]``

The spec (YAML or TOML, ``--vary``; default ``campaigns/default.yaml``) says how each run's conditions
are drawn: the stack's parameter errors relative to the plant's truth (Section 5.1.5: ``b_T``, ``b_m``,
``m0``, ``m``, ``J``, ``J0``), the wind profile and its scale, the sensor-noise seed, gain overrides
and the laws flown (``paper_laws``) or the actuator option (``gimbal``). Each quantity is a number
(fixed) or a distribution::

    {dist: fixed, value: V}            {dist: uniform, low: A, high: B}
    {dist: normal, mean: M, sd: S [, low: A] [, high: B]}   (truncated by redrawing)
    {dist: loguniform, low: A, high: B}                     {dist: choice, values: [...]}

Seeds: run K's seed is ``SeedSequence(S, spawn_key=(K,))``'s first 32-bit word; each quantity is drawn
from its own stream ``SeedSequence(S, spawn_key=(K, crc32(column)))``, so a run's conditions depend
only on (S, K, the spec), never on N, the order of completion or the other quantities. The sensor
noise seed is the run's seed (``noise: {seed: per-run}``) or one fixed seed for every run.

Each run is one Dask task (``run_task``) that returns its metrics; errors inside a run come back as
results. ``DIR/runs.csv`` gets one row per run K as results arrive (the run's seed, its sampled
conditions, status, attempts, error and metrics, floats written exactly), so ``tricopter scenario NAME
--replay DIR/runs.csv --run K --out RUNDIR`` flies run K alone again with identical metrics (on the
same machine type: numba compiles for the host CPU). ``DIR/campaign.json`` holds the resolved spec:
rerunning the same command skips the runs already in runs.csv, and a different spec, seed, scenario or
duration in the same DIR is refused. A run whose task is lost (its worker died) or fails is resubmitted
once by the campaign itself, whatever Dask's own retry settings; a run failing twice is recorded as
failed with its error. At the end ``DIR/summary.json`` (counts, success rates against the paper's and
the beyond-the-paper targets, per-metric percentiles, timing) and the plots ``DIR/envelope.png``
(success rate against each varied quantity) and ``DIR/distributions.png`` are written; each session's
timing (runs per minute, worker start-up, scheduling and in-task overheads) is appended to
``DIR/sessions.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import sys

from sim.harness.campaign_run import replay, run_campaign
from sim.harness.campaign_spec import DEFAULT_SPEC, SCENARIO_NAMES, SpecError, load_spec

__all__ = ["add_parser", "main", "replay_main"]


# --- command line ---------------------------------------------------------------------------------------


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``campaign`` subcommand."""
    p = sub.add_parser("campaign", help="many flights of one scenario over sampled conditions (Dask)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", choices=SCENARIO_NAMES)
    p.add_argument("--runs", type=int, required=True, help="number of runs N (K = 0 .. N-1)")
    p.add_argument("--out", required=True, help="campaign directory (runs.csv, summary.json, plots)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed S (run K's seed derives from S and K)")
    p.add_argument("--vary", default=None, help=f"spec file, YAML or TOML (default {DEFAULT_SPEC.name})")
    p.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a running Dask scheduler")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--duration", type=float, default=None, help="override the scenario length [s]")
    p.add_argument("--keep-runs", action="store_true",
                   help="also write each run's metrics, timeseries and plots under DIR/runs/K")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(args: argparse.Namespace) -> int:
    """``tricopter campaign``: prints the summary's headline as one JSON line."""
    if args.scheduler and args.workers:
        print("tricopter campaign: --workers sizes the LocalCluster; with --scheduler the cluster's own "
              "workers run the campaign", file=sys.stderr)
        return 2
    try:
        spec = load_spec(args.vary)
        summary = run_campaign(args.scenario, args.runs, args.out, seed=args.seed, spec=spec,
                               scheduler=args.scheduler, workers=args.workers, duration=args.duration,
                               keep_runs=args.keep_runs, progress=not args.no_progress)
    except SpecError as exc:
        print(f"tricopter campaign: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tricopter campaign: interrupted; the finished runs are in {args.out}/runs.csv; "
              "rerun the same command to resume", file=sys.stderr)
        return 130
    head = {k: summary[k] for k in ("scenario", "runs", "completed", "failed", "pending", "success_rate",
                                    "success_rate_beyond", "skipped_already_done")}
    head["timing"] = summary.get("timing")
    print(json.dumps(head))
    return 0


def replay_main(args: argparse.Namespace) -> int:
    """``tricopter scenario NAME --replay DIR/runs.csv --run K --out RUNDIR``."""
    clash = [f"--{n.replace('_', '-')}" for n in ("seed", "ideal", "paper_laws", "gimbal", "duration")
             if getattr(args, n, None) not in (None, False, 0)]
    if clash or args.run is None:
        msg = ("--replay needs --run K" if args.run is None
               else f"--replay takes the run's conditions, not {', '.join(clash)}")
        print(f"tricopter scenario: {msg}", file=sys.stderr)
        return 2
    try:
        metrics, row, mismatches = replay(args.replay, args.run, out_dir=args.out, progress=True,
                                          name=args.name)
    except SpecError as exc:
        print(f"tricopter scenario: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(metrics))
    if row["status"] != "ok":
        print(f"replay of run {args.run}: the campaign recorded it as failed ({row.get('error')})",
              file=sys.stderr)
        return 0
    if mismatches:
        print(f"replay of run {args.run}: {len(mismatches)} metrics differ from {args.replay}: "
              + json.dumps({k: list(v) for k, v in mismatches.items()}), file=sys.stderr)
        return 1
    print(f"replay of run {args.run}: every metric equals runs.csv's", file=sys.stderr)
    return 0
