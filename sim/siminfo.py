"""What a simulated flight is, for its flight log: the plant's noise seed, the true vehicle parameters
(Table 1) and the wind profile, as one :class:`flightstack.msg.messages.SimInfo`.

The plant process publishes it on topic ``sim_info`` (sim.node); the flight stack's logger alone
reads it and writes it as ``sim_*`` ULog info messages (flightstack.logger.feed), so the truth
reaches the log without the stack's flight code ever seeing it. The in-process scenarios hand the
same message to the same function (sim.harness.scenario).
"""

from __future__ import annotations

import json
from typing import Any

from flightstack.model import VehicleParams
from flightstack.msg.messages import SimInfo

__all__ = ["sim_info", "wind_text"]


def wind_text(wind: Any) -> str:
    """The wind profile as text: its repr (DefaultGust and ConstantWind name all their values, CsvWind
    its file), 'none' for no air at all."""
    return "none" if wind is None else repr(wind)


def sim_info(seed: int, ideal: bool, params: VehicleParams, wind: Any, t: float = 0.0,
             **extra: Any) -> SimInfo:
    """The SimInfo of a flight: ``seed`` (any non-negative int up to 2^64 - 1), ``ideal``, the true
    ``params``, the ``wind`` profile (a sim.wind.WindProfile or None) and ``extra`` conditions
    (JSON-serialisable: actuators, ground, scenario, campaign run, ...)."""
    return SimInfo(t=float(t), seed=int(seed), ideal=bool(ideal), truth=json.dumps(params.to_dict()),
                   wind=wind_text(wind), extra=json.dumps(extra, sort_keys=True, default=str))
