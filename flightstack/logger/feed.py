"""What a flight log carries besides the topics: the parameters, the mission, the simulation's truth.

- Parameters (:func:`store_params`): every parameter of the stack's store (flightstack.params) at
  the logger's start, with its default; :class:`StackLogFeed` records each change as PX4 does (a
  PARAMETER message in the data section, at the time of the change).
- Mission: each accepted upload (``mission_item``) and each planned run (``mission_waypoint``),
  noticed by :meth:`StackLogFeed.poll` in the logger task (a change of the store's plan id, a new run
  of the navigator).
- Truth (:func:`sim_info_entries`): the plant's SimInfo (seed, true vehicle parameters, wind) as
  ``sim_*`` INFO messages. In the two-process SITL the plant publishes it on topic ``sim_info``
  (flightstack.msg.topics) and only this feed subscribes: the stack's flight code never sees it.
  INFO, not parameters: the stack does not fly on these values, and a campaign's seeds do not fit
  an int32 parameter (``sim_seed`` is a uint64_t info). The errors of the stack's vehicle
  parameters (``sim_err_*``) are computed here, from the stack's own values and the truth.

Info keys: ``sim_seed`` (uint64_t), ``sim_ideal`` (bool), ``sim_wind`` (the profile's repr, 'none'),
``sim_true_<field>`` (Table 1: double for scalars, a JSON string for the 3x3 matrices J0, J, r),
``sim_err_<field>`` (double, relative error of the stack's value: least-squares scale
(hat . true) / (true . true) - 1, i.e. Section 5.1.5's error for a scaled field; 0 where equal),
``sim_<key>`` for each further condition of the SimInfo's ``extra``, and ``sim_info_t`` [s] (when
the SimInfo was received, stack clock).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["store_params", "sim_info_entries", "StackLogFeed"]

_log = logging.getLogger("flightstack.logger")


def _typed(value: float, ptype: str) -> int | float:
    return int(value) if ptype == "INT32" else float(value)


def store_params(store: Any) -> tuple[dict[str, int | float], dict[str, int | float]]:
    """(values, defaults) of every parameter of a flightstack.params.ParamStore, in its order:
    int for INT32, float for REAL32 (ULog's int32_t and float)."""
    values: dict[str, int | float] = {}
    defaults: dict[str, int | float] = {}
    for name, value in store.items():
        d = store.definition(name)
        values[name] = _typed(value, d.ptype)
        defaults[name] = _typed(d.default, d.ptype)
    return values, defaults


def _rel_error(hat: Any, true: Any) -> float:
    h = np.asarray(hat, dtype=float).ravel()
    x = np.asarray(true, dtype=float).ravel()
    xx = float(x @ x)
    if xx == 0.0:
        return 0.0 if float(h @ h) == 0.0 else math.nan
    return float(h @ x) / xx - 1.0


def sim_info_entries(info: Any, hat: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``sim_*`` INFO entries ('type key' -> value) of a SimInfo message; ``hat`` the stack's
    vehicle parameters (VehicleParams.to_dict()) for the ``sim_err_*`` entries."""
    out: dict[str, Any] = {"uint64_t sim_seed": int(info.seed), "bool sim_ideal": bool(info.ideal),
                           "sim_wind": str(info.wind)}
    truth = json.loads(info.truth) if info.truth else {}
    for name, value in truth.items():
        if isinstance(value, list):
            out[f"sim_true_{name}"] = json.dumps(value)
        else:
            out[f"double sim_true_{name}"] = float(value)
    if hat is not None:
        for name, value in truth.items():
            if name in hat:
                out[f"double sim_err_{name}"] = _rel_error(hat[name], value)
    extra = json.loads(info.extra) if info.extra else {}
    for key, value in extra.items():
        if isinstance(value, bool):
            out[f"bool sim_{key}"] = value
        elif isinstance(value, int) and value >= 0:
            out[f"uint64_t sim_{key}"] = value
        elif isinstance(value, float):
            out[f"double sim_{key}"] = value
        else:
            out[f"sim_{key}"] = value if isinstance(value, str) else json.dumps(value)
    return out


class StackLogFeed:
    """Feeds a flight logger from a running stack (see the module doc).

    logger: the FlightLogger (or DisabledLogger); params: the ParamStore (its changes are logged);
    mission_store / navigator: read in :meth:`poll` (``plan_id`` and ``items``; ``progress.plan``);
    bus: subscribed to ``sim_info`` (None: no truth in the log); hat: the stack's vehicle parameters
    (a VehicleParams, for ``sim_err_*``); now: the stack's clock (for ``sim_info_t``).
    """

    def __init__(self, logger: Any, *, params: Any = None, mission_store: Any = None, navigator: Any = None,
                 bus: Any = None, hat: Any = None, now: Any = None) -> None:
        self.logger = logger
        self.mission_store = mission_store
        self.navigator = navigator
        self._hat = hat.to_dict() if hat is not None else None
        self._now = now
        self._plan_id = 0
        self._progress = None
        self.runs = 0
        self.sim_info_received = False
        self._sub = None
        if params is not None:
            params.on_change(self._on_param)
        if bus is not None:
            from flightstack.msg.topics import SIM_INFO

            self._sub = bus.subscribe(SIM_INFO, self.on_sim_info)

    def _on_param(self, name: str, old: float, value: float) -> None:
        self.logger.param(name, value)

    def on_sim_info(self, info: Any) -> None:
        """Write a SimInfo's entries (the first one only; the plant repeats it)."""
        if self.sim_info_received:
            return
        self.sim_info_received = True
        try:
            entries = sim_info_entries(info, self._hat)
            if self._now is not None:
                entries["double sim_info_t"] = float(self._now())
        except Exception as e:  # noqa: BLE001 - a bad message must not stop the flight
            _log.error("flight log: cannot read the plant's SimInfo (%s)", e)
            return
        for key, value in entries.items():
            self.logger.info(key, value)

    def poll(self, t: float) -> None:
        """Log a new accepted mission upload and a new planned run (call it from the logger task)."""
        ms = self.mission_store
        if ms is not None:
            pid = ms.plan_id
            if pid != self._plan_id:
                self._plan_id = pid
                if pid:
                    self.logger.log_mission_items(t, ms.items, pid)
        nav = self.navigator
        if nav is not None:
            prog = getattr(nav, "progress", None)
            if prog is not None and prog is not self._progress:
                self._progress = prog
                plan = prog.plan
                self.runs += 1
                self.logger.log_mission_waypoints(t, plan.waypoints, plan.knot_seq, self.runs)

    def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.close()
            except Exception:  # noqa: BLE001
                pass
            self._sub = None
