"""The distributions of a campaign spec: one quantity's ``{dist: ...}`` table parsed and checked
(``parse_dist``) into a ``Dist`` that samples it; ``SpecError`` names the key of a malformed spec.

    {dist: fixed, value: V}            {dist: uniform, low: A, high: B}
    {dist: normal, mean: M, sd: S [, low: A] [, high: B]}   (truncated by redrawing)
    {dist: loguniform, low: A, high: B}                     {dist: choice, values: [...]}
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["SpecError", "Dist", "parse_dist"]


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
