"""A campaign spec (YAML or TOML; ``campaigns/default.yaml`` by default) and the sampling of each run's
conditions from it.

The spec says how each run's conditions are drawn: the stack's parameter errors relative to the
plant's truth (Section 5.1.5: ``b_T``, ``b_m``, ``m0``, ``m``, ``J``, ``J0``), the wind profile and its
scale, the sensor-noise seed, gain overrides and the laws flown (``paper_laws``) or the actuator option
(``gimbal``); each quantity is a number (fixed) or a distribution (``sim.harness.campaign_dist``).

Seeds: run K's seed is ``SeedSequence(S, spawn_key=(K,))``'s first 32-bit word; each quantity is drawn
from its own stream ``SeedSequence(S, spawn_key=(K, crc32(column)))``, so a run's conditions depend
only on (S, K, the spec), never on N, the order of completion or the other quantities.
"""

from __future__ import annotations

import math
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.harness.campaign_dist import Dist, SpecError, parse_dist

__all__ = ["CAMPAIGNS_DIR", "DEFAULT_SPEC", "ERROR_PARAMS", "SCENARIO_NAMES", "SpecError", "CampaignSpec",
           "spec_from_dict", "load_spec", "run_seed", "sample_conditions"]


CAMPAIGNS_DIR = Path(__file__).resolve().parent / "campaigns"
DEFAULT_SPEC = CAMPAIGNS_DIR / "default.yaml"
ERROR_PARAMS = ("b_T", "b_m", "m0", "m", "J", "J0")
SCENARIO_NAMES = ("step30", "pitch90", "figure-r", "hover")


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
    wind scale >= 0, wind profiles that load, gains that flightstack.control.gains accepts)."""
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
