"""Plots of a campaign: the envelope (success rate against each varied quantity, binned, with 95 %
Wilson intervals) and the distribution of each metric with its targets."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_campaign", "binned_success", "wilson"]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def binned_success(values: list[Any], success: list[bool], bins: int = 8) -> list[dict[str, Any]]:
    """Success rate per bin of ``values``: per distinct value when there are at most ``bins`` of them
    (or they are not numbers), else per equal-width bin. Each entry: label, x, n, k, rate, lo, hi."""
    distinct = sorted({json_key(v) for v in values}, key=lambda v: (str(type(v)), v))
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    out = []
    if not numeric or len(distinct) <= bins:
        for key in distinct:
            sel = [s for v, s in zip(values, success, strict=True) if json_key(v) == key]
            out.append(_entry(str(key), key if numeric else len(out), sel))
        return out
    a = np.asarray(values, dtype=float)
    edges = np.linspace(a.min(), a.max(), bins + 1)
    idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, bins - 1)
    for b in range(bins):
        sel = [s for s, i in zip(success, idx, strict=True) if i == b]
        out.append(_entry(f"{edges[b]:.3g}..{edges[b + 1]:.3g}", 0.5 * (edges[b] + edges[b + 1]), sel))
    return out


def json_key(v: Any) -> Any:
    """A hashable stand-in for a cell value."""
    return v if isinstance(v, int | float | str | bool) or v is None else str(v)


def _entry(label: str, x: Any, sel: list[bool]) -> dict[str, Any]:
    n, k = len(sel), int(sum(bool(s) for s in sel))
    lo, hi = wilson(k, n)
    return {"label": label, "x": x, "n": n, "k": k, "rate": k / n if n else math.nan, "lo": lo, "hi": hi}


def plot_campaign(scenario: str, rows: list[dict[str, Any]], varied: list[str], out: Path) -> list[Path]:
    """Write ``out/envelope.png`` and ``out/distributions.png``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.harness.campaign_log import BOOK_COLUMNS, TIMING_COLUMNS
    from sim.harness.campaign_summary import TARGETS, _condition_cols

    out = Path(out)
    paths = []
    finished = rows
    ok = [r for r in rows if r.get("status") == "ok"]

    # envelope: success rate against each varied quantity
    n = max(1, len(varied))
    cols = min(3, n)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.4 * nrows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    if not varied:
        ax = axes[0, 0]
        paper = sum(bool(r.get("success")) for r in finished)
        beyond = sum(bool(r.get("success_beyond")) for r in finished)
        ax.axis("off")
        ax.text(0.5, 0.5, f"{scenario}: no quantity varies (noise seeds only)\n"
                f"paper's targets met: {paper}/{len(finished)}\nbeyond targets met: {beyond}/{len(finished)}",
                ha="center", va="center", transform=ax.transAxes)
    for ax, q in zip(axes.flat, varied, strict=False):
        values = [r.get(q) for r in finished]
        for key, style, label in (("success", "o-", "paper's targets"), ("success_beyond", "s--", "beyond")):
            b = binned_success(values, [bool(r.get(key)) for r in finished])
            x = [e["x"] for e in b]
            rate = np.array([e["rate"] for e in b])
            err = np.array([[e["rate"] - e["lo"] for e in b], [e["hi"] - e["rate"] for e in b]])
            err = np.clip(np.nan_to_num(err), 0.0, None)  # rounding at rate 0 or 1; empty bins
            ax.errorbar(x, rate, yerr=err, fmt=style, capsize=3, label=label)
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            ax.set_xticks(range(len(b)), [e["label"] for e in b])
        for e in b:
            ax.annotate(f"n={e['n']}", (e["x"], 1.02), ha="center", fontsize=7, annotation_clip=False)
        ax.set_ylim(-0.05, 1.1)
        ax.set_xlabel(q)
        ax.set_ylabel("success rate")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"campaign {scenario}: success rate against each varied quantity "
                 f"({len(finished)} runs, 95 % Wilson intervals)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12 / nrows, top=1.0 - 0.16 / nrows, hspace=0.45,
                        wspace=0.3)
    p = out / "envelope.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)

    # distributions of every numeric metric, targets marked
    if ok:
        cond = set(_condition_cols(ok[0]))
        metrics = [c for c in ok[0] if c not in BOOK_COLUMNS and c not in cond and c not in TIMING_COLUMNS
                   and all(isinstance(r.get(c), int | float) and not isinstance(r.get(c), bool) for r in ok)
                   and len({r[c] for r in ok}) > 1]  # constant metrics: in summary.json only
        bounds: dict[str, list[tuple[float, str, str]]] = {}
        t = TARGETS[scenario]
        for kind in ("paper", "beyond"):
            for m, bnd in t[kind]:
                if m.startswith("1/"):  # "1/m < b" is "m > 1/b"
                    bounds.setdefault(m[2:], []).append((1.0 / bnd, kind, ">"))
                else:
                    bounds.setdefault(m.removeprefix("abs(").removesuffix(")"), []).append((bnd, kind, "<"))
        metrics.sort(key=lambda c: (c not in bounds, c))
        cols = 4
        nrows = max(1, math.ceil(len(metrics) / cols))
        fig, axes = plt.subplots(nrows, cols, figsize=(4.0 * cols, 2.7 * nrows), squeeze=False)
        for ax in axes.flat[len(metrics):]:
            ax.set_visible(False)
        for ax, c in zip(axes.flat, metrics, strict=False):
            a = np.asarray([r[c] for r in ok], dtype=float)
            fin = a[np.isfinite(a)]
            if fin.size:
                ax.hist(fin, bins=min(30, max(5, fin.size // 3)), color="tab:blue", alpha=0.8)
            for bnd, kind, op in bounds.get(c, []):
                ax.axvline(bnd, color="tab:red" if kind == "paper" else "tab:green", ls="--", lw=1.2,
                           label=f"{kind} {op} {bnd:g}")
                if c == "nutation_deviation_pct":
                    ax.axvline(-bnd, color="tab:red", ls="--", lw=1.2)
            if c in bounds:
                ax.legend(fontsize=7)
            nan = a.size - fin.size
            med = f"median {np.median(fin):.3g}" if fin.size else "all NaN"
            ax.set_title(f"{c} ({med}" + (f", {nan} NaN)" if nan else ")"), fontsize=9)
            ax.tick_params(labelsize=7)
            ax.locator_params(axis="x", nbins=4)
        fig.suptitle(f"campaign {scenario}: metric distributions over {len(ok)} completed runs "
                     "(constant metrics omitted)")
        fig.subplots_adjust(left=0.05, right=0.98, bottom=0.1 / nrows, top=1.0 - 0.25 / nrows, hspace=0.6,
                            wspace=0.3)
        p = out / "distributions.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    return paths
