"""Robustness campaigns: many flights of one scenario over sampled conditions, on Dask.

``tricopter campaign SCENARIO --runs N --out DIR [--seed S] [--vary FILE] [--scheduler ADDRESS]
[--workers K] [--duration D] [--keep-runs]`` (the whole story: ``sim.harness.campaign_cli``).

One concern per module, each readable on its own:

- ``campaign_dist``: the distributions of a spec (``Dist``, ``parse_dist``, ``SpecError``);
- ``campaign_spec``: the spec file (``CampaignSpec``, ``load_spec``, ``spec_from_dict``) and the seeds and
  sampling of each run's conditions (``run_seed``, ``sample_conditions``);
- ``campaign_run``: the execution on Dask (``run_task``, ``run_campaign``, ``replay``);
- ``campaign_log``: the run log ``DIR/runs.csv`` (``RunsLog``, ``read_runs``);
- ``campaign_summary``: the targets and ``DIR/summary.json`` (``TARGETS``, ``evaluate_targets``,
  ``summarize``);
- ``campaign_plots``: ``DIR/envelope.png`` and ``DIR/distributions.png``;
- ``campaign_cli``: ``tricopter campaign`` and ``tricopter scenario --replay``.

This module gathers their public names, so ``from sim.harness.campaign import ...`` keeps working.
"""

from __future__ import annotations

from sim.harness.campaign_cli import add_parser, main, replay_main
from sim.harness.campaign_dist import Dist, SpecError, parse_dist
from sim.harness.campaign_log import BOOK_COLUMNS, STRING_COLUMNS, TIMING_COLUMNS, RunsLog, read_runs
from sim.harness.campaign_run import (
    MAX_ATTEMPTS,
    QUIET_SCHEDULER,
    config_from_row,
    replay,
    run_campaign,
    run_task,
    warm_here,
)
from sim.harness.campaign_spec import (
    CAMPAIGNS_DIR,
    DEFAULT_SPEC,
    ERROR_PARAMS,
    SCENARIO_NAMES,
    CampaignSpec,
    load_spec,
    run_seed,
    sample_conditions,
    spec_from_dict,
)
from sim.harness.campaign_summary import TARGETS, evaluate_targets, summarize, target_names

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
    # also importable from here, as before the split
    "CAMPAIGNS_DIR",
    "SCENARIO_NAMES",
    "MAX_ATTEMPTS",
    "QUIET_SCHEDULER",
    "BOOK_COLUMNS",
    "STRING_COLUMNS",
    "TIMING_COLUMNS",
    "RunsLog",
    "parse_dist",
    "target_names",
    "warm_here",
]
