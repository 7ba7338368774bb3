"""Command delay of the plant side: when an actuator command reaches the actuators.

``CommandDelay`` models the sample-to-applied latency of one exchange (sensor sample at the period's
start, command applied ``delay`` seconds later), as measured in real-time SITL (docs/measured.md: p50
about 0.5 ms, p99 about 1.8 ms, ~10 % of samples never answered): a constant delay (``p99`` None),
or a lognormal one with the given median and 99th percentile; each exchange is left unanswered with
probability ``skip`` (the previous command stays). Commands arrive in the order they were sent (one stream).

``CommandDelay.from_spec``: "0.5ms" (constant), "lognormal:p50=0.5ms,p99=1.8ms,skip=0.1"; numbers in s
unless suffixed "ms". The plant applies a command from the first 1e-4 s step at or after its arrival.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CommandDelay"]

Z99 = 2.3263478740408408  # standard normal 99th percentile


def _seconds(text: str) -> float:
    text = text.strip()
    if text.endswith("ms"):
        return float(text[:-2]) * 1e-3
    return float(text.removesuffix("s"))


@dataclass(frozen=True)
class CommandDelay:
    """p50 [s] median (the constant delay when p99 is None); p99 [s] 99th percentile of a lognormal
    delay; skip: probability that an exchange is not answered."""

    p50: float
    p99: float | None = None
    skip: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.p50) and self.p50 >= 0.0):
            raise ValueError(f"command delay p50 must be finite and >= 0, got {self.p50}")
        if self.p99 is not None and not (math.isfinite(self.p99) and self.p99 >= self.p50 > 0.0):
            raise ValueError(f"command delay p99 must be finite and >= p50 > 0, got {self.p99}")
        if not 0.0 <= self.skip < 1.0:
            raise ValueError(f"command delay skip must be in [0, 1), got {self.skip}")

    @classmethod
    def from_spec(cls, spec: str) -> CommandDelay:
        """Parse "0.5ms" or "lognormal:p50=0.5ms,p99=1.8ms,skip=0.1" (see module doc)."""
        kind, _, rest = spec.partition(":")
        if not rest:
            return cls(_seconds(kind))
        if kind.strip() != "lognormal":
            raise ValueError(f"unknown command delay model {kind!r} (constant or lognormal)")
        kw: dict[str, float] = {}
        for item in rest.split(","):
            key, _, value = item.partition("=")
            key = key.strip()
            if key not in ("p50", "p99", "skip"):
                raise ValueError(f"unknown command delay field {key!r} (p50, p99, skip)")
            kw[key] = float(value) if key == "skip" else _seconds(value)
        return cls(**kw)

    def sampler(self, seed: int, dt: float):
        """A function () -> delay in plant steps of dt [s] (int >= 0), or None for an unanswered
        exchange, drawing from its own random stream (seeded by ``seed``)."""
        rng = np.random.default_rng([seed, 0x0DE1A7])
        sigma = 0.0 if self.p99 is None else math.log(self.p99 / self.p50) / Z99
        p50, skip = self.p50, self.skip

        def draw() -> int | None:
            if skip and rng.random() < skip:
                return None
            d = p50 * math.exp(sigma * rng.standard_normal()) if sigma else p50
            return math.ceil(d / dt - 1e-9)

        return draw
