"""A campaign's targets and its summary: each run's success against the paper's and the
beyond-the-paper targets (``evaluate_targets``), and the counts, success rates and per-metric
percentiles of summary.json (``summarize``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim.harness.campaign_log import BOOK_COLUMNS
from sim.harness.campaign_spec import CampaignSpec

__all__ = ["TARGETS", "target_names", "evaluate_targets", "summarize"]


# The scenario issue's targets: (metric, "<" bound; a metric m also as "abs(m)" or "1/m"). "paper": the
# paper's own results; "beyond": the stack's beyond-the-paper targets, which include the paper's (hover has
# none beyond the paper's).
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
        # Eq. (19) within 1 %, and the line at least twice the band's largest PSD 5 Hz or more from it
        "paper": [("abs(nutation_deviation_pct)", 1.0), ("1/nutation_peak_ratio", 0.5)],
        "beyond": [("position_error_max_m", 0.1), ("attitude_error_final_deg", 5.0),
                   ("u_gimbal_p99_after_1s_nm", 0.5)],
    },
    "hover": {
        "paper": [("position_error_max_m", 0.05)],
        "beyond": [],
    },
}


# --- targets and summary --------------------------------------------------------------------------------


def _metric_value(metrics: dict[str, Any], name: str) -> float:
    if name.startswith("abs(") and name.endswith(")"):
        return abs(_metric_value(metrics, name[4:-1]))
    if name.startswith("1/"):  # a lower bound as an upper bound on the reciprocal
        v = _metric_value(metrics, name[2:])
        return 1.0 / v if v > 0.0 else math.nan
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
