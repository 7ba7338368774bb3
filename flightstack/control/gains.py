"""The control laws' rates and gains: each declared once, and the dataclasses built from them.

Each section of :class:`Gains` is a frozen dataclass built from its declarations (``PARAMS``: a
flightstack.params.ParamDef per gain, with its name, default, range, unit, description and the field
it fills): ``rates`` (the rate groups of flightstack.control.chain), ``pose`` (Eq. (37),
flightstack.control.pose), ``vectoring`` (Eq. (28a), flightstack.control.vectoring, and the delay
compensation of flightstack.control.prediction), ``shaper`` (flightstack.control.filters),
``filter`` (flightstack.butterworth), ``allocation`` (Eqs. (39)-(40)); ``integral`` is
flightstack.control.integral's. The stack's parameter store serves them as the TRI_ parameters
(flightstack.paramtable); docs/parameters.md lists them. "Measured" points to docs/measured.md,
where each fact has its command.

``gains_from_dict(data)``: the defaults overridden by section (``{"pose": {"K_R": 50.0}}``), each
value checked against its declared range (switches are booleans), unknown sections or keys refused
by name, and so is a vectoring rate that is not a whole multiple of the pose rate.
``load_gains(path=None)``: the defaults, or a TOML file of overrides in the same sections.
``gains_from_values({name: value})``: the same from parameter names. ``vectoring_conditions``
evaluates Eqs. (28d)-(28f) where the paper's bounds can be evaluated (see its docstring).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.control import integral
from flightstack.control.integral import IntegralGains
from flightstack.params import INT32, REAL32, ParamDef, params_dataclass

__all__ = [
    "PARAMS",
    "GAIN_PARAMS",
    "GainsError",
    "Rates",
    "PoseGains",
    "VectoringGains",
    "ShaperGains",
    "FilterGains",
    "AllocationGains",
    "Gains",
    "gains_from_dict",
    "gains_from_values",
    "load_gains",
    "seeded",
    "vectoring_conditions",
]


class GainsError(ValueError):
    """A gain is missing, unknown, malformed or out of range; the message names it."""


_RATES: list[ParamDef] = [
    # Eq. (28a) x3. The propeller turns 0.37 rad per period at hover spin; 1 kHz failed with the paper's
    # parameter errors (measured), and the loop tolerates about 0.6 ms of constant delay uncompensated
    # (measured, "What latency is enough"), so 2 kHz on the IMU sample.
    ParamDef("TRI_VEC_HZ", REAL32, 2000.0, 500.0, 10000.0, "Hz", "Vectoring loop rate, Eq. (28a) x3",
             reboot=True, group="rates", field="vectoring_hz"),
    # Eq. (37) + allocation (39)-(40). 200-1000 Hz all flew at 2 kHz vectoring (measured); 500 Hz leaves
    # the pose loop (bandwidth ~5 rad/s) a factor > 500 of separation. Must divide TRI_VEC_HZ.
    ParamDef("TRI_POSE_HZ", REAL32, 500.0, 50.0, 2000.0, "Hz", "Pose law and allocation rate, Eq. (37)",
             reboot=True, group="rates", field="pose_hz"),
]

_POSE: list[ParamDef] = [
    # Eq. (37)/(38). With z1 = K_v e_v + K_x e_x and z1_dot = -zeta z1 the position error decays at
    # K_x / K_v = 5.17 rad/s and at zeta = 2 rad/s: a soft loop, as the paper chose to avoid saturation.
    # Table 1's values (only the ratio K_x / K_v [1/s] and zeta shape the response).
    ParamDef("TRI_KX", REAL32, 106.97, 0.1, 2000.0, "1/s^2", "Position gain K_x, Eq. (37)",
             group="pose", field="K_x"),
    ParamDef("TRI_KV", REAL32, 20.68, 0.1, 500.0, "1/s", "Velocity gain K_v, Eq. (37)",
             group="pose", field="K_v"),
    # Attitude: z2 = K_Omega e_w + (K_R + Psi0) e_R; small-angle rate K_R / (2 K_Omega) = 5 rad/s, the
    # same separation as the position loop. Measured: K_R = 20 flew the 30 deg step; 40-60 flew it with
    # errors, noise and the 0.3 N m spin-motor cap, ending 3-4.5 deg off in yaw (before integral action).
    ParamDef("TRI_KR", REAL32, 40.0, 0.1, 500.0, "", "Attitude gain K_R, Eq. (37)",
             group="pose", field="K_R"),
    ParamDef("TRI_KOMEGA", REAL32, 4.0, 0.01, 100.0, "", "Body-rate gain K_Omega, Eq. (37)",
             group="pose", field="K_Omega"),
    # zeta = zeta_1 + zeta_2 (37b): decay rate of z. (43) needs zeta_2 > eps_max / sqrt(2 lambda_max(W2)),
    # which cannot be evaluated: eps_max (C10c) is not given in the paper. 2 flew (measured).
    ParamDef("TRI_ZETA", REAL32, 2.0, 0.01, 50.0, "1/s", "Composite-error decay rate zeta, Eq. (37b)",
             group="pose", field="zeta"),
]

_VECTORING: list[ParamDef] = [
    # Eq. (28a)/(28b). Large because the TA inertia is tiny and its spin high (Section 5.1.1). On the
    # sliding surface s = (k_q + Psi) e_q + k_omega e_w = 0 the pointing error decays at
    # k_q / k_omega = 400 rad/s, the order of the 425 rad/s open-loop divergence of a TA spinning about
    # its intermediate axis (measured); gamma pulls s to the surface faster still.
    ParamDef("TRI_KQ", REAL32, 40000.0, 1.0, 1e6, "", "Pointing gain k_q, Eq. (28a)",
             group="vectoring", field="k_q"),
    ParamDef("TRI_KW", REAL32, 100.0, 0.1, 1e4, "", "Pointing-rate gain k_omega, Eq. (28a)",
             group="vectoring", field="k_omega"),
    # s decays at gamma = 1000 1/s. gamma k_q / k_omega = 4e5 >= 6e4, which J_hat = 1.33 J needs
    # (measured). (28f): gamma_4 > gamma_5 Psi^2 / ((k_q + Psi)^2 - Psi^2) <= 2.5e-9 gamma_5 holds
    # trivially for k_q = 4e4. (28d)/(28e) evaluated for J_hat = 1.33 J (Delta calJ = -0.33 1,
    # lambda_J = 1.33) and |W_d| <= 800 rad/s (vectoring_conditions): gamma_5 > 198 (28d), > 298 (28e,
    # k_omega = 100), so gamma = 1000 leaves ~700 for gamma_1 + gamma_2. The bound n_d,max (B9) needs
    # disturbance and estimation-error bounds the paper does not give, so Eq. (33) cannot be evaluated.
    ParamDef("TRI_GAMMA", REAL32, 1000.0, 1.0, 1e5, "1/s", "Sliding-surface gain gamma, Eq. (28a)",
             group="vectoring", field="gamma"),
    # The command delay compensated (flightstack.control.prediction): Eq. (28a) runs on the TA states
    # predicted to the instant the command acts, integrated with the commands sent before; the TA
    # observer gets the torque that acts. 0: off (the law on the sample, bit for bit). Measured
    # in-process: uncompensated, a constant delay of 0.6 ms flies, 0.7 ms saturates and never takes off;
    # compensated exactly, 0.5-2 ms fly with no excess, and a mismatch of about +-0.5 ms is tolerated.
    # For real-time SITL (p50 0.5 ms): 6e-4.
    ParamDef("TRI_VEC_DLY", REAL32, 0.0, 0.0, 0.005, "s", "Vectoring delay compensation",
             group="vectoring", field="delay_comp"),
]

_SHAPER: list[ParamDef] = [
    # QdShaper: natural frequency of the critically damped S^2 reference model. 30 Hz is above the 25 Hz
    # signal filters and ~6x below the 2 kHz loop (2 pi f dt = 0.094); it attenuates the 0.16 deg
    # attitude noise in q_d while its rate and acceleration are fed forward, so it shapes rather than lags.
    ParamDef("TRI_SHP_FN", REAL32, 30.0, 0.5, 500.0, "Hz", "q_d shaper natural frequency",
             group="shaper", field="f_n"),
    ParamDef("TRI_SHP_FSPIN", REAL32, 30.0, 0.5, 500.0, "Hz", "Spin reference-model frequency",
             group="shaper", field="f_spin"),
    # (0.3 - 0.086) N m / J_33 = 3700 rad/s^2 is what the capped spin motor can give; 2000 keeps margin
    # and smooths the spin-up kick (measured).
    ParamDef("TRI_SHP_SLEW", REAL32, 2000.0, 10.0, 1e5, "rad/s^2", "Spin slew limit",
             group="shaper", field="spin_slew"),
]

_FILTER: list[ParamDef] = [
    # The 2nd-order Butterworth of Section 5.1.2.
    ParamDef("TRI_FLT_FC", REAL32, 25.0, 1.0, 500.0, "Hz", "Butterworth cutoff for w0, dw0, dv0",
             group="filter", field="fc"),
]

_ALLOCATION: list[ParamDef] = [
    # The integrators freeze above it: 0.3 N m / b_m = 19.5 N is where the capped spin motor can no longer
    # hold the spin against the drag.
    ParamDef("TRI_ALLOC_FMAX", REAL32, 19.0, 1.0, 100.0, "N", "Per-TA thrust counted as saturated",
             group="allocation", field="f_max"),
]

#: this module's declarations (the integral action's: flightstack.control.integral.PARAMS)
PARAMS: list[ParamDef] = [*_RATES, *_POSE, *_VECTORING, *_SHAPER, *_FILTER, *_ALLOCATION]

Rates = params_dataclass(
    "Rates", _RATES, "vectoring_hz [Hz] (Eq. (28a) x3); pose_hz [Hz] (Eq. (37) + allocation).", __name__)
PoseGains = params_dataclass(
    "PoseGains", _POSE, "Eq. (37): K_x [1/s^2 scale], K_v [1/s scale], K_R, K_Omega, zeta [1/s].", __name__)
VectoringGains = params_dataclass(
    "VectoringGains", _VECTORING, "Eq. (28a): k_q, k_omega, gamma; delay_comp [s]: the command delay "
    "compensated by predicting the TA states (flightstack.control.prediction; 0: off).", __name__)
ShaperGains = params_dataclass(
    "ShaperGains", _SHAPER, "QdShaper: f_n [Hz], f_spin [Hz], spin_slew [rad/s^2].", __name__)
FilterGains = params_dataclass(
    "FilterGains", _FILTER, "Butterworth2 cutoff fc [Hz] for w0, w0_dot, v0_dot (Section 5.1.2).", __name__)
AllocationGains = params_dataclass(
    "AllocationGains", _ALLOCATION, "f_max [N]: per-TA thrust above which the allocation counts as saturated "
    "(anti-windup).", __name__)


@dataclass(frozen=True)
class Gains:
    """All rates and gains, one field per section."""

    rates: Rates = field(default_factory=Rates)
    pose: PoseGains = field(default_factory=PoseGains)
    vectoring: VectoringGains = field(default_factory=VectoringGains)
    integral: IntegralGains = field(default_factory=IntegralGains)
    shaper: ShaperGains = field(default_factory=ShaperGains)
    filter: FilterGains = field(default_factory=FilterGains)
    allocation: AllocationGains = field(default_factory=AllocationGains)


#: every declaration a field of :class:`Gains` is built from, in the store's order
GAIN_PARAMS: list[ParamDef] = [
    *_RATES, *_POSE, *_VECTORING, *integral.PARAMS, *_SHAPER, *_FILTER, *_ALLOCATION,
]


def _build(cls, data: dict[str, Any], where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise GainsError(f"{where}.{key}: unknown key (known: {', '.join(fields)})")
        d: ParamDef = fields[key].metadata["param"]
        if fields[key].type is bool:
            if not isinstance(value, bool):
                raise GainsError(f"{where}.{key}: expected true or false, got {value!r}")
        else:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise GainsError(f"{where}.{key}: expected a number, got {value!r}")
            value = float(value)
            if not (math.isfinite(value) and d.min <= value <= d.max):
                sign = "positive and " if d.min > 0.0 else ""
                unit = f" {d.unit}" if d.unit else ""
                raise GainsError(f"{where}.{key}: must be {sign}finite, within [{d.min:g}, {d.max:g}]{unit} "
                                 f"({d.name}), got {value}")
        kwargs[key] = value
    return cls(**kwargs)


def gains_from_dict(data: dict[str, Any], source: str = "gains") -> Gains:
    """Defaults overridden by ``data`` (one table per section of :class:`Gains`), validated."""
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


def gains_from_values(values: Mapping[str, float], source: str = "parameters") -> Gains:
    """:func:`gains_from_dict` from parameter values by name (``{"TRI_KR": 50.0}``; others keep
    their defaults), validated the same way."""
    data: dict[str, dict[str, Any]] = {}
    for d in GAIN_PARAMS:
        if d.name in values:
            v = values[d.name]
            data.setdefault(d.group, {})[d.field] = float(v) if d.ptype == REAL32 else bool(v)
    return gains_from_dict(data, source=source)


def seeded(d: ParamDef, G: Gains) -> ParamDef:
    """Declaration ``d`` (one of GAIN_PARAMS) with ``G``'s value as its default."""
    v = getattr(getattr(G, d.group), d.field)
    return dataclasses.replace(d, default=int(v) if d.ptype == INT32 else float(v))


def load_gains(path: str | Path | None = None) -> Gains:
    """The declared defaults, validated; with ``path``, overridden by that TOML file (a table per
    section: ``[pose]`` ``K_R = 50.0``; keys as the dataclasses' fields)."""
    if path is None:
        return gains_from_dict({})
    path = Path(path)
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
