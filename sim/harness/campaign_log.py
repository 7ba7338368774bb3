"""A campaign's run log, ``DIR/runs.csv``: one row per run K as results arrive (the run's seed, its
sampled conditions, status, attempts, error and metrics, floats written exactly so that a replay
compares equal), written by ``RunsLog`` and read back by ``read_runs``.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["BOOK_COLUMNS", "STRING_COLUMNS", "TIMING_COLUMNS", "RunsLog", "read_runs"]


# runs.csv: the bookkeeping columns, then the conditions (spec order), then the metrics
BOOK_COLUMNS = ["run", "scenario", "seed", "noise_seed", "duration_s", "status", "attempts", "error",
                "success", "success_beyond", "worker", "task_seconds", "task_cpu_seconds"]
STRING_COLUMNS = {"scenario", "status", "error", "worker", "wind.profile"}


# metrics that time the run: not part of what a replay reproduces
TIMING_COLUMNS = {"wall_seconds", "real_time_factor", "task_seconds", "task_cpu_seconds"}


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
