"""Wind profiles and the drag model of Section 5.1.4.

Frames (docs/frames.md): the inertial frame is East-North-Up (E1 east, E2 north, E3 up);
wind velocities are inertial [m/s], the velocity of the air mass (wind "towards +E1" is +E1).

Drag (Section 5.1.4, "the drag equation"): each body j = 0..3 feels, in its own frame,

    f_j = -1/2 rho |v_rel,j| (C_D,j A_D,j) ^j v_rel,j,        n_j = (arm_j ^j e3) x f_j,

with ^j v_rel,j = ^I R_j^T (velocity of its application point - wind) and the application point at
0.03 ^0 e3 [m] on body 0 and 0.01 ^i e3 [m] on each thrusting assembly (TA). The plant computes this
inside its integrator from ``AeroParams.as_arrays()``; ``drag_wrench`` is the plain numpy reference
it is tested against. No air at all (``wind_from_spec(None)`` returns ``None``) is the plant's
``wind=None``, used by the conservation tests; ``ZeroWind`` is still air (drag from the vehicle's own
motion).

Default profile (``DefaultGust``; the paper's Fig. 5 is lost, docs/architecture.md's default wind is binding):
with the ramp s(t) = clip((t - 1 s) / 2 s, 0, 1) and g(t) = 0.5 sum_f sin(2 pi f t) [m/s],
f in {0.1, 0.37, 1.3} Hz,

    w(t) = scale * clip_2.5( s(t) [1.5 + g(t), g(t), 0.15 sin(2 pi 0.23 t)] )   [m/s],

where clip_2.5 scales the vector down to norm 2.5 m/s if it is longer. That definition leaves open whether
the gusts start with the mean; here the same 0..1 ramp multiplies the mean, the horizontal gusts and
the vertical gust, so the air is still before t = 1 s and the full profile holds from t = 3 s.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "AeroParams",
    "AeroArrays",
    "drag_wrench",
    "WindProfile",
    "ConstantWind",
    "ZeroWind",
    "DefaultGust",
    "gust_into",
    "CsvWind",
    "wind_from_spec",
]


# --- drag -------------------------------------------------------------------------------------------


class AeroArrays(NamedTuple):
    """Plain arrays of ``AeroParams`` for compiled kernels.

    cda  (4, 3) diagonal of C_D A_D [m^2] of body 0 (row 0) and of each TA (rows 1..3, equal),
         in each body's own frame
    arm  (4,) distance [m] of the application point along the body's e3: [0.03, 0.01, 0.01, 0.01]
    rho  air density [kg m^-3]
    """

    cda: np.ndarray
    arm: np.ndarray
    rho: float


@dataclass(frozen=True)
class AeroParams:
    """Drag coefficients and reference areas of Section 5.1.4 (diagonals of the 3x3 matrices).

    rho    air density [kg m^-3] (docs/architecture.md: 1.225)
    C_D0   diagonal of C_D,0, body 0, body-0 frame [-]
    A_D0   diagonal of A_D,0 [m^2]
    C_Di   diagonal of C_D,i, each TA, TA frame [-]
    A_Di   diagonal of A_D,i [m^2]
    arm0   application point of body 0's drag: arm0 ^0 e3 from its CM [m]
    arm_i  application point of each TA's drag: arm_i ^i e3 from its CM [m]
    """

    rho: float = 1.225
    C_D0: tuple[float, float, float] = (0.4, 0.43, 0.64)
    A_D0: tuple[float, float, float] = (0.1966, 0.1966, 0.83)
    C_Di: tuple[float, float, float] = (0.4, 0.40, 0.61)
    A_Di: tuple[float, float, float] = (0.092778, 0.092778, 0.19635)
    arm0: float = 0.03
    arm_i: float = 0.01

    def __post_init__(self) -> None:
        for name in ("C_D0", "A_D0", "C_Di", "A_Di"):
            value = tuple(float(x) for x in getattr(self, name))
            if len(value) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in value):
                raise ValueError(f"{name}: expected 3 finite non-negative numbers, got {value}")
            object.__setattr__(self, name, value)
        for name in ("rho", "arm0", "arm_i"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.rho < 0.0:
            raise ValueError(f"rho: must be non-negative, got {self.rho}")

    def as_arrays(self) -> AeroArrays:
        """(cda (4, 3), arm (4,), rho) as plain float arrays, the form a numba kernel takes."""
        cda = np.empty((4, 3))
        cda[0] = np.multiply(self.C_D0, self.A_D0)
        cda[1:] = np.multiply(self.C_Di, self.A_Di)
        arm = np.array([self.arm0, self.arm_i, self.arm_i, self.arm_i])
        return AeroArrays(cda, arm, self.rho)


def drag_wrench(
    aero: AeroParams,
    R0: np.ndarray,
    w0: np.ndarray,
    v0: np.ndarray,
    R: np.ndarray,
    w: np.ndarray,
    wind_velocity: np.ndarray,
    r: np.ndarray,
    b: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Drag wrench on the four bodies (Section 5.1.4), the numpy reference for the plant's kernel.

    Parameters
    ----------
    aero : AeroParams
    R0 : (3, 3) ^I R_0.
    w0 : (3,) ^0 omega_0, body-0 frame [rad/s].
    v0 : (3,) ^I v_0, body-0 CM velocity, inertial [m/s].
    R : (3, 3, 3) R[i] = ^I R_i of TA i.
    w : (3, 3) w[i] = ^i omega_i, TA frame [rad/s].
    wind_velocity : (3,) inertial air velocity [m/s].
    r : (3, 3) r[i] = ^0 r_i, body-0 CM to leg extremity, body-0 frame [m].
    b : TA CM to leg extremity, ^i p_i = -b ^i e3 [m] (Table 1: 0).

    Returns
    -------
    f_wind : (4, 3) ^I f_w,j, inertial drag forces on body 0 (row 0) and TA 1..3 [N].
    n_wind : (4, 3) ^j n_w,j, drag moments about each body's CM in that body's own frame [N m].

    Notes
    -----
    TA i's CM moves with ^I v_i = ^I v_0 + R0 (w0 x ^0 r_i) - R_i (w_i x ^i p_i) (derivative of
    Eq. (1)'s ^I x_i = ^I x_0 + R0 ^0 r_i - R_i ^i p_i); the application point c_j = arm_j e3 adds
    R_j (w_j x c_j). With ^j v_rel = R_j^T (v_app - wind):
    f_body = -1/2 rho |v_rel| diag(C_D A_D) ^j v_rel, ^I f_w,j = R_j f_body, ^j n_w,j = c_j x f_body.
    """
    cda, arm, rho = aero.as_arrays()
    R0 = np.asarray(R0, dtype=float)
    w0 = np.asarray(w0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    R = np.asarray(R, dtype=float)
    w = np.asarray(w, dtype=float)
    r = np.asarray(r, dtype=float)
    wind = np.asarray(wind_velocity, dtype=float)
    e3 = np.array([0.0, 0.0, 1.0])
    p = -b * e3
    rots = [R0, R[0], R[1], R[2]]
    rates = [w0, w[0], w[1], w[2]]
    cm_vel = [v0] + [v0 + R0 @ np.cross(w0, r[i]) - R[i] @ np.cross(w[i], p) for i in range(3)]
    f_wind = np.empty((4, 3))
    n_wind = np.empty((4, 3))
    for j in range(4):
        c = arm[j] * e3
        v_app = cm_vel[j] + rots[j] @ np.cross(rates[j], c)
        v_rel = rots[j].T @ (v_app - wind)
        f_body = -0.5 * rho * np.linalg.norm(v_rel) * cda[j] * v_rel
        f_wind[j] = rots[j] @ f_body
        n_wind[j] = np.cross(c, f_body)
    return f_wind, n_wind


# --- wind profiles ------------------------------------------------------------------------------------


class WindProfile(ABC):
    """Inertial (ENU) air velocity as a function of time."""

    @abstractmethod
    def velocity(self, t: float) -> np.ndarray:
        """Wind (3,) [m/s], inertial ENU, at time ``t`` [s]."""

    def velocity_array(self, t: np.ndarray) -> np.ndarray:
        """Wind (n, 3) [m/s] at the times ``t`` (n,) [s] (for tables a compiled plant interpolates)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.array([self.velocity(float(x)) for x in t]).reshape(len(t), 3)


class ConstantWind(WindProfile):
    """A steady wind ``v`` (3,) [m/s], inertial ENU."""

    def __init__(self, v: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        arr = np.array(v, dtype=float).reshape(-1)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"constant wind: expected 3 finite numbers, got {v!r}")
        self._v = arr

    def velocity(self, t: float) -> np.ndarray:
        """Wind (3,) [m/s]; the same at every ``t``."""
        return self._v.copy()

    def velocity_array(self, t: np.ndarray) -> np.ndarray:
        """Wind (n, 3) [m/s] at the times ``t`` (n,)."""
        n = np.atleast_1d(np.asarray(t)).shape[0]
        return np.tile(self._v, (n, 1))

    def __repr__(self) -> str:
        return f"ConstantWind({self._v.tolist()})"


def ZeroWind() -> ConstantWind:
    """Still air: drag only from the vehicle's own motion (not the plant's ``wind=None``)."""
    return ConstantWind((0.0, 0.0, 0.0))


@dataclass(frozen=True)
class DefaultGust(WindProfile):
    """The default wind of docs/architecture.md (the paper's Fig. 5 is lost); see the module docstring.

    w(t) = scale * clip_{max_speed}( s(t) [mean + g(t), g(t), vertical_amplitude sin(2 pi f_v t)] ),
    s(t) = clip((t - ramp_start) / ramp_duration, 0, 1), g(t) = gust_amplitude sum_f sin(2 pi f t).
    The ramp multiplies the gusts as well as the mean, so the air is still before ``ramp_start``.
    ``scale`` multiplies everything, the clip too (campaigns: ``scale=2`` is twice this wind).
    """

    scale: float = 1.0
    mean: float = 1.5
    ramp_start: float = 1.0
    ramp_duration: float = 2.0
    gust_amplitude: float = 0.5
    gust_frequencies: tuple[float, ...] = (0.1, 0.37, 1.3)
    vertical_amplitude: float = 0.15
    vertical_frequency: float = 0.23
    max_speed: float = 2.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            raise ValueError(f"scale: must be finite and non-negative, got {self.scale}")
        if not self.ramp_duration > 0.0:
            raise ValueError(f"ramp_duration: must be positive, got {self.ramp_duration}")
        if not self.max_speed > 0.0:
            raise ValueError(f"max_speed: must be positive, got {self.max_speed}")

    def velocity(self, t: float) -> np.ndarray:
        """Wind (3,) [m/s], inertial ENU, at time ``t`` [s]."""
        s = min(1.0, max(0.0, (t - self.ramp_start) / self.ramp_duration))
        if s == 0.0 or self.scale == 0.0:
            return np.zeros(3)
        two_pi_t = 2.0 * math.pi * t
        g = self.gust_amplitude * sum(math.sin(two_pi_t * f) for f in self.gust_frequencies)
        x = s * (self.mean + g)
        y = s * g
        z = s * self.vertical_amplitude * math.sin(two_pi_t * self.vertical_frequency)
        norm = math.sqrt(x * x + y * y + z * z)
        k = self.scale * (self.max_speed / norm if norm > self.max_speed else 1.0)
        return np.array([k * x, k * y, k * z])

    def as_array(self) -> np.ndarray:
        """(GUST_LEN,) [scale, mean, ramp_start, ramp_duration, gust_amplitude, vertical_amplitude,
        vertical_frequency, max_speed, number of gust frequencies, the frequencies (zero-padded)],
        the form ``gust_into`` takes; ValueError beyond GUST_MAX_FREQUENCIES frequencies."""
        nf = len(self.gust_frequencies)
        if nf > GUST_MAX_FREQUENCIES:
            raise ValueError(f"gust_frequencies: at most {GUST_MAX_FREQUENCIES} when compiled, got {nf}")
        gp = np.zeros(GUST_LEN)
        gp[:9] = (self.scale, self.mean, self.ramp_start, self.ramp_duration, self.gust_amplitude,
                  self.vertical_amplitude, self.vertical_frequency, self.max_speed, nf)
        gp[9 : 9 + nf] = self.gust_frequencies
        return gp

    def velocity_array(self, t: np.ndarray) -> np.ndarray:
        """Wind (n, 3) [m/s] at the times ``t`` (n,) [s], vectorised."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s = np.clip((t - self.ramp_start) / self.ramp_duration, 0.0, 1.0)
        two_pi_t = 2.0 * np.pi * t
        g = self.gust_amplitude * sum(np.sin(two_pi_t * f) for f in self.gust_frequencies)
        v = np.empty((len(t), 3))
        v[:, 0] = s * (self.mean + g)
        v[:, 1] = s * g
        v[:, 2] = s * self.vertical_amplitude * np.sin(two_pi_t * self.vertical_frequency)
        norm = np.linalg.norm(v, axis=1)
        k = np.where(norm > self.max_speed, self.max_speed / np.maximum(norm, 1e-300), 1.0)
        return v * (self.scale * k)[:, None]


GUST_MAX_FREQUENCIES = 8
GUST_LEN = 9 + GUST_MAX_FREQUENCIES


@njit(cache=True)
def gust_into(gp, t, out):
    """``DefaultGust.velocity(t)`` into out (3,) from gp = ``DefaultGust.as_array()``, for the plant's
    kernel: the same operations in the same order (IEEE, no fastmath), so the same bits."""
    v = (t - gp[2]) / gp[3]
    s = v if v > 0.0 else 0.0  # min(1.0, max(0.0, v)) as Python evaluates it
    s = s if s < 1.0 else 1.0
    if s == 0.0 or gp[0] == 0.0:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0
        return
    two_pi_t = 2.0 * math.pi * t
    acc = 0.0
    for k in range(int(gp[8])):
        acc = acc + math.sin(two_pi_t * gp[9 + k])
    g = gp[4] * acc
    x = s * (gp[1] + g)
    y = s * g
    z = s * gp[5] * math.sin(two_pi_t * gp[6])
    norm = math.sqrt(x * x + y * y + z * z)
    k = gp[0] * (gp[7] / norm if norm > gp[7] else 1.0)
    out[0] = k * x
    out[1] = k * y
    out[2] = k * z


class CsvWind(WindProfile):
    """Wind read from a CSV file: columns time [s], wind E1, E2, E3 [m/s] (inertial ENU).

    Comma-separated; blank lines and lines starting with ``#`` are skipped; the first content line
    may be a header (a line none of whose fields is a number). Times must increase strictly.
    Linear interpolation between rows, the first/last row held outside the range. Any malformed
    line raises ``ValueError`` naming the file and its 1-based line number.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            text = self.path.read_text()
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot read wind file: {exc.strerror}") from None
        rows: list[tuple[float, float, float, float]] = []
        lines = text.splitlines()
        seen_content = False
        for lineno, raw in enumerate(lines, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = [f.strip() for f in line.split(",")]
            values = [_to_float(f) for f in fields]
            if not seen_content and all(v is None for v in values):
                seen_content = True  # header line
                continue
            seen_content = True
            where = f"{self.path}, line {lineno}"
            if len(fields) != 4:
                raise ValueError(
                    f"{where}: expected 4 columns (time, wind E1, E2, E3), got {len(fields)}: {raw!r}"
                )
            for name, f, v in zip(("time", "wind E1", "wind E2", "wind E3"), fields, values, strict=True):
                if v is None:
                    raise ValueError(f"{where}: {name} is not a number: {f!r}")
                if not math.isfinite(v):
                    raise ValueError(f"{where}: {name} must be finite, got {f!r}")
            if rows and values[0] <= rows[-1][0]:
                raise ValueError(
                    f"{where}: time must increase strictly ({values[0]} after {rows[-1][0]})"
                )
            rows.append((values[0], values[1], values[2], values[3]))
        if not rows:
            raise ValueError(
                f"{self.path}, line {len(lines) + 1}: no data rows (expected time, wind E1, E2, E3)"
            )
        data = np.array(rows)
        self.t = data[:, 0].copy()
        self.v = data[:, 1:].copy()

    def velocity(self, t: float) -> np.ndarray:
        """Wind (3,) [m/s] at time ``t`` [s], linearly interpolated, held outside the table."""
        tt, vv = self.t, self.v
        if t <= tt[0]:
            return vv[0].copy()
        if t >= tt[-1]:
            return vv[-1].copy()
        k = int(np.searchsorted(tt, t, side="right")) - 1
        a = (t - tt[k]) / (tt[k + 1] - tt[k])
        return (1.0 - a) * vv[k] + a * vv[k + 1]

    def velocity_array(self, t: np.ndarray) -> np.ndarray:
        """Wind (n, 3) [m/s] at the times ``t`` (n,) [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.stack([np.interp(t, self.t, self.v[:, k]) for k in range(3)], axis=1)

    def __repr__(self) -> str:
        return f"CsvWind({str(self.path)!r})"


def _to_float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def wind_from_spec(spec: str | Path | WindProfile | None) -> WindProfile | None:
    """A wind profile from a command-line style spec.

    ``None`` or ``"none"``: no air at all (returns ``None``: the plant's ``wind=None``);
    ``"still"`` or ``"zero"``: still air (``ZeroWind``); ``"default"`` or ``"default:SCALE"``:
    ``DefaultGust(scale)``; ``"constant:vx,vy,vz"``: ``ConstantWind`` [m/s, ENU]; anything else is a
    CSV path (``CsvWind``). A ``WindProfile`` is returned as is.
    """
    if spec is None or isinstance(spec, WindProfile):
        return spec
    if isinstance(spec, Path):
        return CsvWind(spec)
    text = str(spec).strip()
    low = text.lower()
    if low == "none":
        return None
    if low in ("still", "zero"):
        return ZeroWind()
    if low == "default" or low.startswith("default:"):
        if low == "default":
            return DefaultGust()
        arg = text.split(":", 1)[1]
        scale = _to_float(arg)
        if scale is None or not math.isfinite(scale) or scale < 0.0:
            raise ValueError(f"wind spec {text!r}: scale must be a non-negative number")
        return DefaultGust(scale=scale)
    if low.startswith("constant:"):
        parts = text.split(":", 1)[1].split(",")
        values = [_to_float(p.strip()) for p in parts]
        if len(values) != 3 or any(v is None for v in values):
            raise ValueError(f"wind spec {text!r}: expected constant:vx,vy,vz with three numbers")
        return ConstantWind(values)
    path = Path(text)
    if not path.is_file():
        raise ValueError(
            f"wind spec {text!r}: not none, still, default[:scale], constant:vx,vy,vz or a CSV file"
        )
    return CsvWind(path)
