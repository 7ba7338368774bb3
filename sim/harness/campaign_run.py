"""A campaign's execution on Dask: each run is one task (``run_task``) that returns its metrics (an
error inside a run comes back as a result); ``run_campaign`` starts or joins the cluster, warms each
worker's kernels, submits the runs not yet in runs.csv, resubmits a lost or failed run once, and
writes runs.csv, summary.json, the plots and sessions.jsonl; ``replay`` flies one recorded run again.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sim.harness.campaign_log import BOOK_COLUMNS, TIMING_COLUMNS, RunsLog, read_runs
from sim.harness.campaign_spec import SCENARIO_NAMES, CampaignSpec, SpecError, load_spec, sample_conditions
from sim.harness.campaign_summary import evaluate_targets, summarize

__all__ = ["MAX_ATTEMPTS", "QUIET_SCHEDULER", "config_from_row", "run_task", "warm_here", "run_campaign",
           "replay"]


MAX_ATTEMPTS = 2
# no dashboard, and the scheduler's HTTP endpoints (health, metrics) on a free port rather than 8787
QUIET_SCHEDULER = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}


# metrics that echo the run's configuration (already in the conditions) are not repeated
_ECHO_KEYS = {"scenario", "seed", "ideal", "paper_laws", "actuators"}


def config_from_row(row: dict[str, Any]):
    """The RunConfig that flies a runs.csv row (or a freshly sampled one)."""
    from sim.harness.scenario import RunConfig

    errors = {c[4:]: float(row[c]) for c in row if c.startswith("err.")}
    gains = {c[5:]: row[c] for c in row if c.startswith("gain.")}
    profile = str(row.get("wind.profile", "default"))
    scale = float(row.get("wind.scale", 1.0))
    default = profile.lower() == "default"
    return RunConfig(
        seed=int(row["noise_seed"]),
        paper_laws=bool(row.get("paper_laws", False)),
        gimbal=bool(row.get("gimbal", False)),
        duration=None if row.get("duration_s") in (None, "") else float(row["duration_s"]),
        errors=errors,
        wind=None if default else profile,
        wind_scale=scale if default else 1.0,
        gains_overrides=gains or None,
        # the kept run's flight.ulg names the campaign run (its seed is there as sim_seed)
        log_info={"campaign_run": int(row["run"])} if row.get("run") not in (None, "") else None,
    )


# --- the task -------------------------------------------------------------------------------------------


def _flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Scalar metrics (lists become name[i]); the configuration echoes are dropped."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if k in _ECHO_KEYS:
            continue
        if isinstance(v, list | tuple):
            for i, x in enumerate(v):
                out[f"{k}[{i}]"] = x
        else:
            out[k] = v
    return out


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """One campaign run, on a worker: fly ``task["scenario"]`` with the conditions of ``task["row"]``.

    Returns ``{"ok": True, "metrics": {...}}`` or ``{"ok": False, "error": "..."}`` (an exception in the
    run is a result, not a task failure), with ``task_seconds`` and the ``worker`` that ran it."""
    t0, c0 = time.perf_counter(), time.process_time()
    worker = f"{os.uname().nodename}:{os.getpid()}"
    try:
        from sim.harness.scenario import run_scenario

        metrics = run_scenario(task["scenario"], config_from_row(task["row"]), out_dir=task.get("out_dir"))
        return {"ok": True, "metrics": _flatten_metrics(metrics), "task_seconds": time.perf_counter() - t0,
                "task_cpu_seconds": time.process_time() - c0, "worker": worker}
    except Exception as exc:  # recorded with the run, not raised
        import traceback

        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}{where}",
                "task_seconds": time.perf_counter() - t0, "worker": worker}


def _noop(x: int) -> int:
    return x


def warm_here(scenario: str) -> dict[str, float]:
    """Load every kernel the scenario uses in this process (numba's cache): a 10 ms hover and the
    scenario's setpoint at t = 0. Returns the seconds spent importing (``import_s``) and loading or
    compiling the kernels (``kernels_s``)."""
    t0 = time.perf_counter()
    from sim.harness.scenario import RunConfig, make_scenario, run_scenario

    t1 = time.perf_counter()
    run_scenario("hover", RunConfig(seed=0, duration=0.01))
    make_scenario(scenario).setpoint(0.0)
    return {"import_s": t1 - t0, "kernels_s": time.perf_counter() - t1}


def _worker_warm_seconds(dask_worker=None) -> dict[str, float] | None:
    return getattr(dask_worker, "_tricopter_warm_s", None)


def _make_warm_plugin(scenario: str):
    from distributed.diagnostics.plugin import WorkerPlugin

    class WarmPlugin(WorkerPlugin):
        """Loads the compiled kernels when a worker starts (restarted workers too)."""

        name = "tricopter-warm"

        def __init__(self, scenario: str) -> None:
            self.scenario = scenario

        def setup(self, worker) -> None:
            worker._tricopter_warm_s = warm_here(self.scenario)

    return WarmPlugin(scenario)


# --- the campaign ---------------------------------------------------------------------------------------


def _git_commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _check_meta(out: Path, meta: dict[str, Any]) -> None:
    path = out / "campaign.json"
    if path.exists():
        old = json.loads(path.read_text())
        for k in ("scenario", "seed", "duration_s", "spec"):
            if old.get(k) != meta[k]:
                raise SpecError(f"{out}: holds a campaign with another {k} ({old.get(k)!r}); "
                                "use another --out to start a new one")
    else:
        path.write_text(json.dumps({**meta, "git": _git_commit()}, indent=2) + "\n")


def _start_cluster(scheduler: str | None, workers: int | None):
    """(client, cluster or None): the cluster at ``scheduler``, or a LocalCluster with one single-threaded
    worker process per core (``workers``)."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, scheduler_kwargs=QUIET_SCHEDULER)
    return Client(cluster), cluster


def _measure_scheduling(client, n: int = 100) -> dict[str, float]:
    """Round-trip latency of one no-op task and the per-task cost of n no-op tasks in flight [ms]."""
    lat = []
    for i in range(5):
        t0 = time.perf_counter()
        client.submit(_noop, i, pure=False).result()
        lat.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return {"noop_round_trip_ms": 1e3 * float(np.median(lat)),
            "noop_per_task_ms": 1e3 * (time.perf_counter() - t0) / n}


def run_campaign(
    scenario: str,
    runs: int,
    out: str | Path,
    seed: int = 0,
    spec: CampaignSpec | str | Path | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    duration: float | None = None,
    keep_runs: bool = False,
    progress: bool = True,
    client=None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    plots: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a campaign and return its summary (also written to ``out/summary.json``).

    ``client``: an existing ``distributed.Client`` to use (then ``scheduler`` and ``workers`` are
    ignored and the cluster is left running); ``on_result(row)`` is called after each row is written.
    A KeyboardInterrupt cancels the runs in flight, writes the summary of what finished and re-raises."""
    if scenario not in SCENARIO_NAMES:
        raise SpecError(f"scenario: expected one of {', '.join(SCENARIO_NAMES)}, got {scenario!r}")
    if runs < 0:
        raise SpecError(f"--runs: must be >= 0, got {runs}")
    if seed < 0:
        raise SpecError(f"--seed: must be >= 0, got {seed}")
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        raise SpecError(f"--duration: must be positive, got {duration}")
    if not isinstance(spec, CampaignSpec):
        spec = load_spec(spec)
    # every run's conditions are drawn (and checked) before anything starts
    conditions = {k: sample_conditions(spec, seed, k) for k in range(runs)}
    from sim.harness.scenario import gains_with_overrides

    for k, c in conditions.items():
        gains = {col[5:]: v for col, v in c.items() if col.startswith("gain.")}
        if gains:
            try:
                gains_with_overrides(gains)
            except ValueError as exc:
                raise SpecError(f"{spec.source}: gains: run {k} drew {gains}: {exc}") from None

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads(json.dumps({"scenario": scenario, "seed": seed, "duration_s": duration,
                                  "spec": spec.to_json()}))
    _check_meta(out, meta)
    log = RunsLog(out / "runs.csv")
    todo = [k for k in range(runs) if k not in log.done]
    timing: dict[str, Any] = {}
    if todo:
        _execute(scenario, todo, conditions, out, duration, keep_runs, progress, log, runs, spec, scheduler,
                 workers, client, on_result, timing)
    sessions = _read_sessions(out)
    summary = summarize(scenario, log.rows, runs, spec, timing or (sessions[-1] if sessions else None))
    summary["sessions"] = len(sessions)
    summary["seed"] = seed
    summary["duration_s"] = duration
    summary["skipped_already_done"] = runs - len(todo)
    _write_summary(out, summary, log.rows, spec, scenario, plots)
    return summary


def _read_sessions(out: Path) -> list[dict[str, Any]]:
    """The timing of every session that ran something (DIR/sessions.jsonl, one JSON line each)."""
    path = out / "sessions.jsonl"
    if not path.exists():
        return []
    out_: list[dict[str, Any]] = []
    for line in path.read_text().splitlines():
        try:
            out_.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out_


def _write_summary(out: Path, summary: dict[str, Any], rows: list[dict[str, Any]], spec: CampaignSpec,
                   scenario: str, plots: bool) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    if plots and rows:
        from sim.harness.campaign_plots import plot_campaign

        try:
            plot_campaign(scenario, [r for r in rows if int(r["run"]) < summary["runs"]], spec.varied, out)
        except Exception as exc:  # the results are safe in runs.csv and summary.json either way
            print(f"tricopter campaign: plotting failed: {type(exc).__name__}: {exc}", file=sys.stderr)


def _execute(scenario, todo, conditions, out, duration, keep_runs, progress, log, runs, spec, scheduler,
             workers, client, on_result, timing) -> None:
    from distributed import as_completed

    own = client is None
    cluster = None
    t_start = time.perf_counter()
    from sim.harness.warm import warm

    warm()  # compile or load numba's cache here, once, before any worker needs it
    warm_here(scenario)
    timing["local_warm_s"] = time.perf_counter() - t_start
    t0 = time.perf_counter()
    if own:
        client, cluster = _start_cluster(scheduler, workers)
    try:
        client.register_plugin(_make_warm_plugin(scenario))
        n_workers = len(client.scheduler_info()["workers"])
        timing["workers"] = n_workers
        timing["cluster_start_and_warm_s"] = time.perf_counter() - t0
        warm_s = [v for v in client.run(_worker_warm_seconds).values() if v is not None]
        timing["worker_import_s"] = sorted(v["import_s"] for v in warm_s)
        timing["worker_numba_load_s"] = sorted(v["kernels_s"] for v in warm_s)
        timing.update(_measure_scheduling(client))

        token = uuid.uuid4().hex[:8]
        inflight: dict[str, tuple[int, int, Any]] = {}
        ac = as_completed()

        def submit(k: int, attempt: int) -> None:
            row = {"run": k, "scenario": scenario, "duration_s": duration, **conditions[k]}
            task = {"scenario": scenario, "row": row,
                    "out_dir": str((out / "runs" / f"{k:05d}").resolve()) if keep_runs else None}
            fut = client.submit(run_task, task, key=f"tricopter-{scenario}-run{k}-try{attempt}-{token}",
                                pure=False, retries=0)
            inflight[fut.key] = (k, attempt, fut)
            ac.add(fut)

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=runs, initial=runs - len(todo), desc=f"campaign {scenario}", unit="run",
                       mininterval=0.5, file=sys.stderr)
        t_first = time.perf_counter()
        for k in todo:
            submit(k, 1)
        n_done = n_failed = 0
        task_s: list[float] = []
        cpu_s: list[float] = []
        loop_s: list[float] = []
        try:
            for fut in ac:
                k, attempt, _ = inflight.pop(fut.key)
                try:
                    res = fut.result()
                except Exception as exc:  # the task was lost (worker died, KilledWorker) or cancelled
                    res = {"ok": False, "error": f"task lost: {type(exc).__name__}: {exc}", "worker": None,
                           "task_seconds": None}
                fut.release()
                if not res["ok"] and attempt < MAX_ATTEMPTS:
                    submit(k, attempt + 1)
                    continue
                row = {"run": k, "scenario": scenario, "duration_s": duration, **conditions[k],
                       "status": "ok" if res["ok"] else "failed", "attempts": attempt,
                       "error": res.get("error"), "worker": res.get("worker"),
                       "task_seconds": res.get("task_seconds"),
                       "task_cpu_seconds": res.get("task_cpu_seconds")}
                if res["ok"]:
                    m = res["metrics"]
                    row["success"], row["success_beyond"], _ = evaluate_targets(scenario, m)
                    row.update(m)
                    task_s.append(res["task_seconds"])
                    cpu_s.append(res["task_cpu_seconds"])
                    loop_s.append(float(m.get("wall_seconds", math.nan)))
                else:
                    row["success"] = row["success_beyond"] = False
                    n_failed += 1
                row = {c: row.get(c) for c in BOOK_COLUMNS} | row
                log.append(row)
                n_done += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(failed=n_failed, refresh=False)
                if on_result is not None:
                    on_result(row)
        except KeyboardInterrupt:
            client.cancel([f for _, _, f in inflight.values()])
            raise
        finally:
            if bar is not None:
                bar.close()
            elapsed = time.perf_counter() - t_first
            timing["session_runs"] = n_done
            timing["session_elapsed_s"] = elapsed
            if n_done:
                timing["runs_per_minute"] = 60.0 * n_done / elapsed
            if task_s:
                mt, ml = float(np.mean(task_s)), float(np.nanmean(loop_s))
                timing["task_seconds_mean"] = mt
                timing["sim_loop_seconds_mean"] = ml
                timing["in_task_setup_seconds_mean"] = mt - ml
                timing["overhead_per_task_s"] = elapsed * n_workers / n_done - mt
                # CPU seconds per run: what an unshared core would take; cpu / wall < 1 means contention
                timing["task_cpu_seconds_mean"] = float(np.mean(cpu_s))
                timing["cpu_over_wall"] = float(np.mean(cpu_s)) / mt
                timing["load_average_1min"] = os.getloadavg()[0]
            timing["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            with open(out / "sessions.jsonl", "a") as fh:
                fh.write(json.dumps(timing) + "\n")
            if n_done < len(todo):
                summary = summarize(scenario, log.rows, runs, spec, timing)
                _write_summary(out, summary, log.rows, spec, scenario, plots=False)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


# --- replay ---------------------------------------------------------------------------------------------


def replay(csv_path: str | Path, k: int, out_dir: str | Path | None = None, progress: bool = False,
           name: str | None = None) -> tuple[dict[str, Any], dict[str, Any], dict[str, tuple[Any, Any]]]:
    """Fly run k of a campaign alone again: (metrics, the run's row, mismatches {metric: (row, replay)}).

    Timing metrics are not compared; NaN equals NaN."""
    from sim.harness.scenario import run_scenario

    _, rows = read_runs(csv_path)
    found = [r for r in rows if int(r["run"]) == k]
    if not found:
        raise SpecError(f"{csv_path}: no run {k} (runs {min((int(r['run']) for r in rows), default='-')}"
                        f"..{max((int(r['run']) for r in rows), default='-')})")
    row = found[-1]
    if name is not None and name != row["scenario"]:
        raise SpecError(f"{csv_path}: run {k} flew {row['scenario']}, not {name}")
    cfg = config_from_row(row)
    cfg.progress = progress
    metrics = run_scenario(row["scenario"], cfg, out_dir=out_dir)
    flat = _flatten_metrics(metrics)
    mismatches = {}
    if row["status"] == "ok":
        for c, v in flat.items():
            if c in TIMING_COLUMNS:
                continue
            a = row.get(c)
            both_nan = isinstance(a, float) and isinstance(v, float) and math.isnan(a) and math.isnan(v)
            if not (a == v or both_nan):
                mismatches[c] = (a, v)
    return metrics, row, mismatches
