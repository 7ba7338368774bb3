"""Loader of ``flightstack/params/gains.toml``: rates and gains of the control laws.

``load_gains(path=None) -> Gains`` (frozen dataclasses). Every number must be finite and positive
(switches are booleans; a field with a "min" in its metadata may go down to that, e.g. delay_comp
= 0); unknown sections or keys are refused by name, and so is a vectoring rate
that is not a whole multiple of the pose rate. ``vectoring_conditions`` evaluates Eqs. (28d)-(28f)
where the paper's bounds can be evaluated (see its docstring).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.control.integral import IntegralGains

__all__ = [
    "GainsError",
    "Rates",
    "PoseGains",
    "VectoringGains",
    "ShaperGains",
    "FilterGains",
    "AllocationGains",
    "Gains",
    "load_gains",
    "vectoring_conditions",
    "DEFAULT_PATH",
]

DEFAULT_PATH = Path(__file__).resolve().parent.parent / "params" / "gains.toml"


class GainsError(ValueError):
    """A gain is missing, unknown, malformed or out of range; the message names it."""


@dataclass(frozen=True)
class Rates:
    """vectoring_hz [Hz] (Eq. (28a) x3); pose_hz [Hz] (Eq. (37) + allocation)."""

    vectoring_hz: float = 2000.0
    pose_hz: float = 500.0


@dataclass(frozen=True)
class PoseGains:
    """Eq. (37): K_x [1/s^2 scale], K_v [1/s scale], K_R, K_Omega, zeta [1/s]."""

    K_x: float = 106.97
    K_v: float = 20.68
    K_R: float = 40.0
    K_Omega: float = 4.0
    zeta: float = 2.0


@dataclass(frozen=True)
class VectoringGains:
    """Eq. (28a): k_q, k_omega, gamma; delay_comp [s]: the command delay compensated by predicting
    the TA states (flightstack.control.prediction; 0: off)."""

    k_q: float = 40000.0
    k_omega: float = 100.0
    gamma: float = 1000.0
    delay_comp: float = field(default=0.0, metadata={"min": 0.0})


@dataclass(frozen=True)
class ShaperGains:
    """QdShaper: f_n [Hz], f_spin [Hz], spin_slew [rad/s^2]."""

    f_n: float = 30.0
    f_spin: float = 30.0
    spin_slew: float = 2000.0


@dataclass(frozen=True)
class FilterGains:
    """Butterworth2 cutoff fc [Hz] for w0, w0_dot, v0_dot (Section 5.1.2)."""

    fc: float = 25.0


@dataclass(frozen=True)
class AllocationGains:
    """f_max [N]: per-TA thrust above which the allocation counts as saturated (anti-windup)."""

    f_max: float = 19.0


@dataclass(frozen=True)
class Gains:
    """All rates and gains (sections of gains.toml)."""

    rates: Rates = field(default_factory=Rates)
    pose: PoseGains = field(default_factory=PoseGains)
    vectoring: VectoringGains = field(default_factory=VectoringGains)
    integral: IntegralGains = field(default_factory=IntegralGains)
    shaper: ShaperGains = field(default_factory=ShaperGains)
    filter: FilterGains = field(default_factory=FilterGains)
    allocation: AllocationGains = field(default_factory=AllocationGains)


def _build(cls, data: dict[str, Any], where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise GainsError(f"{where}.{key}: unknown key (known: {', '.join(fields)})")
        default = fields[key].default
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise GainsError(f"{where}.{key}: expected true or false, got {value!r}")
        else:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise GainsError(f"{where}.{key}: expected a number, got {value!r}")
            value = float(value)
            lo = fields[key].metadata.get("min")
            if lo is not None and not (math.isfinite(value) and value >= lo):
                raise GainsError(f"{where}.{key}: must be finite and >= {lo:g}, got {value}")
            if lo is None and (not math.isfinite(value) or value <= 0.0):
                raise GainsError(f"{where}.{key}: must be positive and finite, got {value}")
        kwargs[key] = value
    return cls(**kwargs)


def gains_from_dict(data: dict[str, Any], source: str = "gains") -> Gains:
    """Defaults overridden by ``data`` (sections as in gains.toml), validated."""
    sections = {f.name: f for f in dataclasses.fields(Gains)}
    built = {}
    for name, value in data.items():
        if name not in sections:
            raise GainsError(f"{source}: [{name}]: unknown section (known: {', '.join(sections)})")
        if not isinstance(value, dict):
            raise GainsError(f"{source}: [{name}]: expected a table")
        built[name] = _build(sections[name].default_factory, value, name)
    G = Gains(**built)
    ratio = G.rates.vectoring_hz / G.rates.pose_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise GainsError(
            f"rates.vectoring_hz: {G.rates.vectoring_hz} Hz must be a whole multiple of rates.pose_hz "
            f"({G.rates.pose_hz} Hz)"
        )
    if G.filter.fc >= 0.5 * G.rates.pose_hz:
        raise GainsError(f"filter.fc: {G.filter.fc} Hz must be below half the pose rate")
    if 2.0 * math.pi * max(G.shaper.f_n, G.shaper.f_spin) / G.rates.vectoring_hz > 0.5:
        raise GainsError("shaper.f_n, shaper.f_spin: too high for the vectoring rate (2 pi f / rate <= 0.5)")
    return G


def load_gains(path: str | Path | None = None) -> Gains:
    """Load and validate a gains file (default: flightstack/params/gains.toml)."""
    path = DEFAULT_PATH if path is None else Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise GainsError(f"{path}: not valid TOML: {exc}") from None
    return gains_from_dict(data, source=str(path))


def vectoring_conditions(
    k_q: float, k_omega: float, gamma: float, dJ: float = 0.33, W_max: float = 800.0
) -> dict[str, float]:
    """Evaluate (28d)-(28f) for J_hat = (1 + dJ) J (so Delta calJ = -dJ 1, lambda_J = 1 + dJ, (28g)).

    N_omega,max = dJ W_max (B8b: |Delta calJ S(^iR_0 W_d)| with |W_d| <= W_max [rad/s], spin
    dominated); N_n,max = dJ max(|e_q e_q^T| + (k_q + Psi) |E|) over Psi in [0, 2) (B8a) (|E| <= 1).
    Returns the smallest gamma_5 satisfying (28d) and (28e) together, the (28f) factor
    gamma_4 / gamma_5 > max Psi^2 / ((k_q + Psi)^2 - Psi^2), and gamma_min = gamma_4 + gamma_5 (the
    margin left for gamma_1 + gamma_2, which need gamma > gamma_min). The bounds n_d,max of (B9)
    (disturbances, estimation errors) and eps_max of (43) are not given in the paper: Eq. (33) and
    (43) cannot be evaluated.
    """
    lam = 1.0 + dJ
    n_w = dJ * W_max
    th = np.linspace(0.0, math.pi * 0.999, 2001)
    psi = 1.0 - np.cos(th)
    e3 = np.array([0.0, 0.0, 1.0])
    # |E| = |q_d.q 1 - q_d q^T| (27a) at the angle t between q and q_d
    E_norm = np.array(
        [np.linalg.norm(np.cos(t) * np.eye(3) - np.outer(e3, [math.sin(t), 0.0, math.cos(t)]), 2) for t in th]
    )
    n_n = float(np.max(dJ * (np.sin(th) ** 2 + (k_q + psi) * E_norm)))
    g5_28d = n_w / lam
    g5_28e = (n_n / k_omega + n_w) / lam  # (28e) solved for gamma_5
    g5 = max(g5_28d, g5_28e)
    f28 = float(np.max(psi**2 / ((k_q + psi) ** 2 - psi**2)))
    return {
        "lambda_J": lam,
        "N_omega_max": n_w,
        "N_n_max": n_n,
        "gamma5_min_28d": g5_28d,
        "gamma5_min_28e": g5_28e,
        "gamma4_over_gamma5_28f": f28,
        "gamma_min": g5 * (1.0 + f28),
        "gamma": gamma,
    }
