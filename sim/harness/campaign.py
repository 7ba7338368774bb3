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
import csv
import io
import json
import math
import os
import sys
import time
import tomllib
import uuid
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_SPEC",
    "ERROR_PARAMS",
    "TARGETS",
    "SpecError",
    "Dist",
    "CampaignSpec",
    "load_spec",
    "spec_from_dict",
    "run_seed",
    "sample_conditions",
    "config_from_row",
    "run_task",
    "evaluate_targets",
    "run_campaign",
    "summarize",
    "read_runs",
    "replay",
    "add_parser",
    "main",
    "replay_main",
]

CAMPAIGNS_DIR = Path(__file__).resolve().parent / "campaigns"
DEFAULT_SPEC = CAMPAIGNS_DIR / "default.yaml"
ERROR_PARAMS = ("b_T", "b_m", "m0", "m", "J", "J0")
SCENARIO_NAMES = ("step30", "pitch90", "figure-r", "hover")
MAX_ATTEMPTS = 2
# no dashboard, and the scheduler's HTTP endpoints (health, metrics) on a free port rather than 8787
QUIET_SCHEDULER = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}

# The scenario issue's targets: (metric, "<" bound). "paper": the paper's own results; "beyond": the
# stack's beyond-the-paper targets, which include the paper's (hover has none beyond the paper's).
TARGETS: dict[str, dict[str, list[tuple[str, float]]]] = {
    "step30": {
        "paper": [("position_error_final_m", 0.05), ("psi_ta_max_pct", 0.02)],
        "beyond": [("attitude_error_final_deg", 1.0), ("psi0_final_pct", 0.1)],
    },
    "figure-r": {
        "paper": [("psi0_max_pct", 1.5), ("altitude_error_max_m", 0.0975), ("psi_ta2_max_pct", 0.04)],
        "beyond": [("altitude_error_max_m", 0.03)],
    },
    "pitch90": {
        "paper": [("abs(nutation_deviation_pct)", 1.0)],
        "beyond": [("position_error_max_m", 0.1), ("attitude_error_final_deg", 5.0),
                   ("u_gimbal_p99_after_1s_nm", 0.5)],
    },
    "hover": {
        "paper": [("position_error_max_m", 0.05)],
        "beyond": [],
    },
}

# runs.csv: the bookkeeping columns, then the conditions (spec order), then the metrics
BOOK_COLUMNS = ["run", "scenario", "seed", "noise_seed", "duration_s", "status", "attempts", "error",
                "success", "success_beyond", "worker", "task_seconds", "task_cpu_seconds"]
STRING_COLUMNS = {"scenario", "status", "error", "worker", "wind.profile"}
# metrics that echo the run's configuration (already in the conditions) are not repeated
_ECHO_KEYS = {"scenario", "seed", "ideal", "paper_laws", "actuators"}
# metrics that time the run: not part of what a replay reproduces
TIMING_COLUMNS = {"wall_seconds", "real_time_factor", "task_seconds", "task_cpu_seconds"}


class SpecError(ValueError):
    """A campaign spec is malformed; the message names the key."""


# --- distributions ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dist:
    """One quantity of the spec: ``kind`` in fixed, uniform, normal, loguniform, choice, with its
    parameters (``value``; ``low``/``high``; ``mean``/``sd`` and optional ``low``/``high``; ``values``)."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def varies(self) -> bool:
        """True when two runs can draw different values."""
        p = self.params
        if self.kind == "fixed":
            return False
        if self.kind == "choice":
            return len({json.dumps(v) for v in p["values"]}) > 1
        if self.kind == "normal":
            return p["sd"] > 0.0
        return p["high"] > p["low"]

    def sample(self, rng: np.random.Generator) -> Any:
        """One draw (Python scalar)."""
        p = self.params
        if self.kind == "fixed":
            return p["value"]
        if self.kind == "uniform":
            return float(rng.uniform(p["low"], p["high"]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]))))
        if self.kind == "normal":
            lo, hi = p.get("low", -math.inf), p.get("high", math.inf)
            for _ in range(10000):
                x = float(rng.normal(p["mean"], p["sd"]))
                if lo <= x <= hi:
                    return x
            raise SpecError(f"normal({p['mean']}, {p['sd']}) almost never falls in [{lo}, {hi}]")
        if self.kind == "choice":
            return p["values"][int(rng.integers(len(p["values"])))]
        raise AssertionError(self.kind)

    def bounds(self) -> list[Any]:
        """Values that bound what the distribution can draw (for validating the spec up front)."""
        p = self.params
        if self.kind == "fixed":
            return [p["value"]]
        if self.kind == "choice":
            return list(p["values"])
        if self.kind == "normal":
            return [p[k] for k in ("mean", "low", "high") if k in p]
        return [p["low"], p["high"]]

    def to_json(self) -> Any:
        """The spec form (a bare value when fixed)."""
        if self.kind == "fixed":
            return self.params["value"]
        return {"dist": self.kind, **self.params}


_DIST_KEYS = {
    "fixed": ({"value"}, set()),
    "uniform": ({"low", "high"}, set()),
    "loguniform": ({"low", "high"}, set()),
    "normal": ({"mean", "sd"}, {"low", "high"}),
    "choice": ({"values"}, set()),
}


def _check_scalar(value: Any, kind: str, key: str) -> Any:
    if kind == "bool":
        if not isinstance(value, bool):
            raise SpecError(f"{key}: expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str) or not value.strip():
            raise SpecError(f"{key}: expected a non-empty string, got {value!r}")
        return value.strip()
    if kind == "number_or_bool" and isinstance(value, bool):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(f"{key}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise SpecError(f"{key}: must be finite, got {value}")
    return value


def parse_dist(value: Any, key: str, kind: str = "number") -> Dist:
    """A ``Dist`` from the spec's form at ``key``; ``kind`` is number, bool, str or number_or_bool."""
    if not isinstance(value, dict):
        return Dist("fixed", {"value": _check_scalar(value, kind, key)})
    if "dist" not in value:
        raise SpecError(f"{key}: a table needs 'dist' (one of {', '.join(_DIST_KEYS)})")
    dist = value["dist"]
    if dist not in _DIST_KEYS:
        raise SpecError(f"{key}.dist: expected one of {', '.join(_DIST_KEYS)}, got {dist!r}")
    required, optional = _DIST_KEYS[dist]
    for k in value:
        if k != "dist" and k not in required | optional:
            raise SpecError(f"{key}.{k}: unknown key for dist {dist} "
                            f"(expected {', '.join(sorted(required | optional))})")
    for k in sorted(required):
        if k not in value:
            raise SpecError(f"{key}.{k}: missing (dist {dist} needs {', '.join(sorted(required))})")
    if dist == "fixed":
        return Dist("fixed", {"value": _check_scalar(value["value"], kind, f"{key}.value")})
    if dist == "choice":
        vals = value["values"]
        if not isinstance(vals, list) or not vals:
            raise SpecError(f"{key}.values: expected a non-empty list")
        return Dist("choice", {"values": [_check_scalar(v, kind, f"{key}.values[{i}]")
                                          for i, v in enumerate(vals)]})
    if kind not in ("number", "number_or_bool"):
        raise SpecError(f"{key}.dist: {dist} draws numbers; {key} takes fixed or choice")
    params = {k: _check_scalar(value[k], "number", f"{key}.{k}") for k in value if k != "dist"}
    if dist in ("uniform", "loguniform") and not params["high"] >= params["low"]:
        raise SpecError(f"{key}.high: must be >= low ({params['low']}), got {params['high']}")
    if dist == "loguniform" and params["low"] <= 0.0:
        raise SpecError(f"{key}.low: loguniform needs low > 0, got {params['low']}")
    if dist == "normal":
        if params["sd"] < 0.0:
            raise SpecError(f"{key}.sd: must be >= 0, got {params['sd']}")
        if "low" in params and "high" in params and not params["high"] > params["low"]:
            raise SpecError(f"{key}.high: must be > low ({params['low']}), got {params['high']}")
    return Dist(dist, params)


# --- spec -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignSpec:
    """A resolved campaign spec: one ``Dist`` per runs.csv condition column (``quantities``) and the
    noise-seed rule (``noise_seed`` None: each run's own seed)."""

    quantities: dict[str, Dist]
    noise_seed: int | None = None
    description: str = ""
    source: str = "spec"

    @property
    def varied(self) -> list[str]:
        """The condition columns that vary between runs."""
        return [k for k, d in self.quantities.items() if d.varies]

    def to_json(self) -> dict[str, Any]:
        """The spec as plain data (what campaign.json records)."""
        return {
            "description": self.description,
            "quantities": {k: d.to_json() for k, d in self.quantities.items()},
            "noise_seed": "per-run" if self.noise_seed is None else self.noise_seed,
        }


_TOP_KEYS = ("description", "paper_laws", "gimbal", "errors", "wind", "noise", "gains")


def _table(data: Any, key: str) -> dict[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SpecError(f"{key}: expected a table, got {data!r}")
    return data


def spec_from_dict(data: dict[str, Any], source: str = "spec") -> CampaignSpec:
    """Validate a spec (the parsed YAML/TOML); a malformed one raises SpecError naming the key.

    Every bound of every distribution is checked against what a run accepts (relative errors > -1,
    wind scale >= 0, wind profiles that load, gains that gains.toml's loader accepts)."""
    from flightstack.control.gains import GainsError
    from sim.wind import wind_from_spec

    def fail(msg: str) -> SpecError:
        return SpecError(f"{source}: {msg}")

    if not isinstance(data, dict):
        raise fail("expected a table at the top level")
    for k in data:
        if k not in _TOP_KEYS:
            raise fail(f"{k}: unknown key (known: {', '.join(_TOP_KEYS)})")
    try:
        q: dict[str, Dist] = {}
        description = data.get("description", "")
        if not isinstance(description, str):
            raise SpecError(f"description: expected a string, got {description!r}")
        q["paper_laws"] = parse_dist(data.get("paper_laws", False), "paper_laws", "bool")
        q["gimbal"] = parse_dist(data.get("gimbal", False), "gimbal", "bool")

        wind = _table(data.get("wind"), "wind")
        for k in wind:
            if k not in ("profile", "scale"):
                raise SpecError(f"wind.{k}: unknown key (known: profile, scale)")
        q["wind.profile"] = parse_dist(wind.get("profile", "default"), "wind.profile", "str")
        q["wind.scale"] = parse_dist(wind.get("scale", 1.0), "wind.scale")
        for v in q["wind.profile"].bounds():
            try:
                wind_from_spec(v)
            except (ValueError, OSError) as exc:
                raise SpecError(f"wind.profile: {exc}") from None
        if any(v < 0.0 for v in q["wind.scale"].bounds()) or (
            q["wind.scale"].kind == "normal" and q["wind.scale"].params.get("low", -1.0) < 0.0
        ):
            raise SpecError("wind.scale: must be >= 0 (a normal needs low: 0 or more)")
        non_default = [p for p in q["wind.profile"].bounds() if p.lower() != "default"]
        if non_default and q["wind.scale"].to_json() != 1.0:
            raise SpecError(f"wind.scale: scales the default profile only, not {non_default[0]!r} "
                            "(use default:SCALE or a scaled CSV)")

        errors = _table(data.get("errors"), "errors")
        for name in errors:
            if name not in ERROR_PARAMS:
                raise SpecError(f"errors.{name}: unknown parameter (known: {', '.join(ERROR_PARAMS)})")
        for name in ERROR_PARAMS:
            if name in errors:
                d = parse_dist(errors[name], f"errors.{name}")
                low_ok = d.kind != "normal" or d.params.get("low", -math.inf) > -1.0
                if not low_ok or any(v <= -1.0 for v in d.bounds()):
                    raise SpecError(f"errors.{name}: relative errors must be > -1 (a normal needs low > -1)")
                q[f"err.{name}"] = d

        gains = _table(data.get("gains"), "gains")
        flat: dict[str, Any] = {}
        for k, v in gains.items():
            if "." in k:
                flat[k] = v
            elif isinstance(v, dict) and "dist" not in v:
                for kk, vv in v.items():
                    flat[f"{k}.{kk}"] = vv
            else:
                raise SpecError(f"gains.{k}: expected section.key (e.g. pose.K_R) or a section table")
        from sim.harness.scenario import gains_with_overrides

        for k, v in flat.items():
            d = parse_dist(v, f"gains.{k}", "number_or_bool")
            for b in d.bounds():
                try:
                    gains_with_overrides({k: b})
                except GainsError as exc:
                    raise SpecError(f"gains.{k}: {exc}") from None
            q[f"gain.{k}"] = d

        noise = _table(data.get("noise"), "noise")
        for k in noise:
            if k != "seed":
                raise SpecError(f"noise.{k}: unknown key (known: seed)")
        seed = noise.get("seed", "per-run")
        if seed == "per-run":
            noise_seed = None
        elif isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0:
            noise_seed = int(seed)
        else:
            raise SpecError(f"noise.seed: expected 'per-run' or a non-negative integer, got {seed!r}")
    except SpecError as exc:
        raise fail(str(exc)) from None
    return CampaignSpec(q, noise_seed, description, source)


def load_spec(path: str | Path | None = None) -> CampaignSpec:
    """Load and validate a spec file (YAML, or TOML by its .toml suffix); default ``DEFAULT_SPEC``."""
    path = DEFAULT_SPEC if path is None else Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"{path}: cannot read the spec: {exc.strerror}") from None
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # yaml.YAMLError, tomllib.TOMLDecodeError
        fmt = "TOML" if path.suffix.lower() == ".toml" else "YAML"
        raise SpecError(f"{path}: not valid {fmt}: {exc}") from None
    return spec_from_dict(data if data is not None else {}, source=str(path))


# --- sampling -------------------------------------------------------------------------------------------


def run_seed(seed: int, k: int) -> int:
    """Run k's seed: the first 32-bit word of ``SeedSequence(seed, spawn_key=(k,))``."""
    return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1)[0])


def sample_conditions(spec: CampaignSpec, seed: int, k: int) -> dict[str, Any]:
    """Run k's seed, noise seed and conditions (runs.csv's condition columns)."""
    row: dict[str, Any] = {"seed": run_seed(seed, k)}
    row["noise_seed"] = row["seed"] if spec.noise_seed is None else spec.noise_seed
    for col, dist in spec.quantities.items():
        ss = np.random.SeedSequence(seed, spawn_key=(k, zlib.crc32(col.encode())))
        try:
            value = dist.sample(np.random.default_rng(ss))
        except SpecError as exc:
            raise SpecError(f"{spec.source}: {col}: {exc}") from None
        row[col] = value
    return row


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


# --- targets and summary --------------------------------------------------------------------------------


def _metric_value(metrics: dict[str, Any], name: str) -> float:
    if name.startswith("abs(") and name.endswith(")"):
        return abs(_metric_value(metrics, name[4:-1]))
    v = metrics.get(name)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def target_names(scenario: str) -> tuple[list[str], list[str]]:
    """The paper's and the beyond targets of a scenario as text ("metric < bound")."""
    t = TARGETS[scenario]
    paper = [f"{m} < {b:g}" for m, b in t["paper"]]
    return paper, paper + [f"{m} < {b:g}" for m, b in t["beyond"]]


def evaluate_targets(scenario: str, metrics: dict[str, Any]) -> tuple[bool, bool, dict[str, bool]]:
    """(paper targets met, beyond targets met (they include the paper's), each target met); a NaN or
    missing metric fails."""
    t = TARGETS[scenario]
    each = {f"{m} < {b:g}": bool(_metric_value(metrics, m) < b) for m, b in t["paper"] + t["beyond"]}
    paper = all(each[f"{m} < {b:g}"] for m, b in t["paper"])
    beyond = paper and all(each[f"{m} < {b:g}"] for m, b in t["beyond"])
    return paper, beyond, each


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarize(scenario: str, rows: list[dict[str, Any]], runs: int, spec: CampaignSpec | None = None,
              timing: dict[str, Any] | None = None) -> dict[str, Any]:
    """summary.json: runs (requested), completed, failed, pending, success_rate and success_rate_beyond
    (over the runs finished, a failed run counting as unsuccessful), each target's pass rate, the
    failures, and percentiles (p0, p5, p25, p50, p75, p95, p100, mean; NaNs counted) of every metric
    over the completed runs."""
    rows = [r for r in rows if int(r["run"]) < runs]
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    finished = len(rows)
    paper_t, beyond_t = target_names(scenario)
    n_s = sum(bool(r.get("success")) for r in ok)
    n_b = sum(bool(r.get("success_beyond")) for r in ok)
    pass_rate = {}
    for name in beyond_t:
        hits = sum(evaluate_targets(scenario, r)[2][name] for r in ok)
        pass_rate[name] = hits / finished if finished else None
    metric_cols = []
    if ok:
        cond = set(_condition_cols(ok[0]))
        metric_cols = [c for c in ok[0] if c not in BOOK_COLUMNS and c not in cond]
    pct: dict[str, Any] = {}
    for c in metric_cols:
        vals = [r.get(c) for r in ok]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            continue
        a = np.asarray(vals, dtype=float)
        fin = a[np.isfinite(a)]
        entry: dict[str, Any] = {"n": int(a.size), "nan": int(a.size - fin.size)}
        if fin.size:
            levels = (0, 5, 25, 50, 75, 95, 100)
            qs = np.percentile(fin, levels)
            entry.update({f"p{p}": _finite_or_none(v) for p, v in zip(levels, qs, strict=True)})
            entry["mean"] = _finite_or_none(float(fin.mean()))
        pct[c] = entry
    out: dict[str, Any] = {
        "scenario": scenario,
        "runs": runs,
        "completed": len(ok),
        "failed": len(failed),
        "pending": runs - finished,
        "success_rate": n_s / finished if finished else None,
        "success_rate_beyond": n_b / finished if finished else None,
        "successes": n_s,
        "successes_beyond": n_b,
        "targets": {"paper": paper_t, "beyond": beyond_t},
        "target_pass_rate": pass_rate,
        "varied": spec.varied if spec is not None else [],
        "failures": [{"run": int(r["run"]), "attempts": r.get("attempts"), "error": r.get("error")}
                     for r in failed[:50]],
        "percentiles": pct,
    }
    if timing:
        out["timing"] = timing
    return out


def _condition_cols(row: dict[str, Any]) -> list[str]:
    return [c for c in row if c in ("paper_laws", "gimbal") or c.startswith(("wind.", "err.", "gain."))]


# --- runs.csv -------------------------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest repr: parses back to the same float
    if isinstance(v, np.floating):
        return repr(float(v))
    if isinstance(v, np.integer):
        return str(int(v))
    return str(v).replace("\r", " ").replace("\n", " | ")


def _parse_cell(col: str, s: str) -> Any:
    if s == "":
        return None
    if col in STRING_COLUMNS:
        return s
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s


class RunsLog:
    """runs.csv, written one complete line per finished run (flushed and fsynced); a new metric column
    rewrites the file once with the wider header (atomically)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: list[str] = []
        self.rows: list[dict[str, Any]] = []
        if path.exists():
            self.columns, self.rows = read_runs(path, repair=True)

    @property
    def done(self) -> set[int]:
        return {int(r["run"]) for r in self.rows}

    def append(self, row: dict[str, Any]) -> None:
        new = [c for c in row if c not in self.columns]
        self.rows.append(row)
        if new or not self.path.exists():
            self.columns += new
            self._rewrite()
            return
        line = io.StringIO()
        csv.writer(line, lineterminator="\n").writerow([_cell(row.get(c)) for c in self.columns])
        with open(self.path, "a") as fh:
            fh.write(line.getvalue())
            fh.flush()
            os.fsync(fh.fileno())

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow([_cell(r.get(c)) for c in self.columns])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


def read_runs(path: str | Path, repair: bool = False) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of a runs.csv, cells parsed (numbers, booleans, strings, '' as None). A last line
    cut short by a hard kill is ignored (and cut off the file when ``repair``)."""
    path = Path(path)
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        if repair:
            path.write_text(text)
    reader = csv.reader(io.StringIO(text))
    try:
        columns = next(reader)
    except StopIteration:
        return [], []
    rows = []
    for cells in reader:
        if len(cells) != len(columns):
            continue
        rows.append({c: _parse_cell(c, s) for c, s in zip(columns, cells, strict=True)})
    return columns, rows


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
