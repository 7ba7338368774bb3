"""Vehicle model shared by the plant (truth) and the flight stack (estimates, the paper's hats).

``VehicleParams`` holds Table 1 of the paper in its nomenclature; beside it are the actuator models
both sides use (docs/architecture.md, "The plant's defaults"): Eq. (46)'s command limits, the spin-motor
limit, the Dynamixel XL430-W250T torque-speed envelope and the optional two-axis gimbal geometry.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

__all__ = [
    "VehicleParams",
    "ParamError",
    "ActuatorLimits",
    "XL430",
    "saturate",
    "gimbal_axes",
    "gimbal_basis",
    "PAPER_ERRORS",
]


class ParamError(ValueError):
    """A vehicle parameter is missing, malformed or physically impossible; the message names it."""


def _table1_J0() -> np.ndarray:
    return np.diag([0.04899, 0.049804, 0.10461])


def _table1_J() -> np.ndarray:
    return np.array([[7.8460, -0.76200, 0.0], [-0.76200, 2.7490, 0.0], [0.0, 0.0, 5.7700]]) * 1e-5


def _table1_r() -> np.ndarray:
    return np.array([[0.3352, -0.1935, 0.0], [-0.3352, -0.1935, 0.0], [0.0, 0.3870, 0.0]])


_MATRIX_SHAPES = {"J0": (3, 3), "J": (3, 3), "r": (3, 3)}
_SCALARS = ("m0", "m", "b", "b_T", "b_m", "g")


@dataclass
class VehicleParams:
    """Physical parameters of the four-body tricopter (Table 1), SI units.

    m0   body-0 mass [kg] (frame, electronics, gimbals, motor stators)
    m    rotating mass of one thrusting assembly (TA) [kg]
    J0   (3, 3) body-0 inertia about its CM, body-0 frame [kg m^2]
    J    (3, 3) one TA's inertia about its CM, TA frame (e3 = propeller axis) [kg m^2]
    r    (3, 3) row i is ^0 r_i, body-0 CM to the extremity of leg i, body-0 frame [m]
    b    distance from a TA's CM to its leg extremity, ^i p_i = -b ^i e3 [m]
    b_T  thrust coefficient, f = b_T w^2 [N s^2 rad^-2]
    b_m  propeller torque-to-thrust ratio, n = -b_m sgn(w) f [m]
    g    gravity [m s^-2]
    """

    m0: float = 1.5679
    m: float = 0.049
    J0: np.ndarray = field(default_factory=_table1_J0)
    J: np.ndarray = field(default_factory=_table1_J)
    r: np.ndarray = field(default_factory=_table1_r)
    b: float = 0.0
    b_T: float = 1.0122e-5
    b_m: float = 0.0154
    g: float = 9.8

    def __post_init__(self) -> None:
        for name in _SCALARS:
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ParamError(f"{name}: expected a number, got {value!r}") from None
            if not math.isfinite(value):
                raise ParamError(f"{name}: must be finite, got {value}")
            setattr(self, name, value)
        for name, shape in _MATRIX_SHAPES.items():
            raw = getattr(self, name)
            try:
                arr = np.array(raw, dtype=float)
            except (TypeError, ValueError):
                raise ParamError(f"{name}: expected a {shape[0]}x{shape[1]} array of numbers") from None
            if arr.shape != shape:
                raise ParamError(f"{name}: expected shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ParamError(f"{name}: must be finite")
            setattr(self, name, arr)
        if self.m0 <= 0.0:
            raise ParamError(f"m0: mass must be positive, got {self.m0}")
        if self.m <= 0.0:
            raise ParamError(f"m: mass must be positive, got {self.m}")
        if self.b < 0.0:
            raise ParamError(f"b: distance must be non-negative, got {self.b}")
        if self.b_T < 0.0 or self.b_m < 0.0 or self.g < 0.0:
            bad = next(n for n in ("b_T", "b_m", "g") if getattr(self, n) < 0.0)
            raise ParamError(f"{bad}: must be non-negative, got {getattr(self, bad)}")
        for name in ("J0", "J"):
            M = getattr(self, name)
            if not np.allclose(M, M.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(M).max())):
                raise ParamError(f"{name}: inertia must be symmetric")
            eig = np.linalg.eigvalsh(M)
            if eig.min() <= 0.0:
                raise ParamError(f"{name}: inertia must be positive definite (eigenvalues {eig})")
            # No triangle-inequality check: Table 1's J0 (0.049 + 0.0498 < 0.1046) violates it.
        if np.any(np.linalg.norm(self.r, axis=1) == 0.0):
            raise ParamError("r: every leg vector must be non-zero")

    # --- derived quantities -------------------------------------------------------------------
    @property
    def p(self) -> np.ndarray:
        """^i p_i = -b ^i e3 (3,), TA CM to its leg extremity, TA frame [m] (Eq. (10))."""
        return np.array([0.0, 0.0, -self.b])

    @property
    def mass_total(self) -> float:
        """m0 + 3 m [kg]."""
        return self.m0 + 3.0 * self.m

    def hover_spin(self) -> float:
        """Spin at which three vertical thrusts carry the weight: sqrt((m0 + 3m) g / (3 b_T)) [rad/s]."""
        return math.sqrt(self.mass_total * self.g / (3.0 * self.b_T))

    def replace(self, **changes: Any) -> VehicleParams:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def with_errors(self, errors: dict[str, float]) -> VehicleParams:
        """The stack's estimate: each named field scaled by (1 + relative error), Section 5.1.5."""
        changes = {}
        for name, rel in errors.items():
            if name not in _SCALARS and name not in _MATRIX_SHAPES:
                raise ParamError(f"{name}: not a vehicle parameter")
            changes[name] = getattr(self, name) * (1.0 + float(rel))
        return self.replace(**changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (lists for arrays), as a TOML file would hold it."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "parameters") -> VehicleParams:
        """Table 1 overridden by ``data``; unknown keys are refused by name."""
        known = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key not in known:
                raise ParamError(f"{key}: unknown vehicle parameter in {source}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> VehicleParams:
        """Load a TOML file (keys at top level or under [vehicle]) then apply ``overrides``."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ParamError(f"{path}: not valid TOML: {exc}") from None
        if "vehicle" in data and isinstance(data["vehicle"], dict):
            data = data["vehicle"]
        data = {**data, **overrides}
        return cls.from_dict(data, source=str(path))


# Section 5.1.5: the flight stack's estimates relative to truth.
PAPER_ERRORS: dict[str, float] = {"b_T": -0.10, "b_m": -0.32, "m0": -0.10, "m": 0.034, "J": 0.33}


@dataclass(frozen=True)
class ActuatorLimits:
    """Command limits of one TA, frame i (Eq. (46a) and the spin-motor limit, docs/architecture.md).

    u_gimbal_max   |u_i1|, |u_i2| <= u_gimbal_max [N m]             (Eq. (46a))
    u_spin_min/max u_spin_min <= u_i3 <= u_spin_max [N m]           (Eq. (46b) cut off; docs/architecture.md)
    """

    u_gimbal_max: float = 0.8
    u_spin_min: float = 0.0
    u_spin_max: float = 0.3

    def as_array(self) -> np.ndarray:
        """(3,) [u_gimbal_max, u_spin_min, u_spin_max], the form compiled kernels take."""
        return np.array([self.u_gimbal_max, self.u_spin_min, self.u_spin_max])


@njit(cache=True)
def saturate(u: np.ndarray, lim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip u (3, 3) (row i = ^i u_i) to Eq. (46); returns (u_sat, saturated (3, 3) bool).

    ``lim`` is ``ActuatorLimits.as_array()``.
    """
    out = u.copy()
    sat = np.zeros((3, 3), dtype=np.bool_)
    for i in range(3):
        for j in range(2):
            if out[i, j] > lim[0]:
                out[i, j] = lim[0]
                sat[i, j] = True
            elif out[i, j] < -lim[0]:
                out[i, j] = -lim[0]
                sat[i, j] = True
        if out[i, 2] > lim[2]:
            out[i, 2] = lim[2]
            sat[i, 2] = True
        elif out[i, 2] < lim[1]:
            out[i, 2] = lim[1]
            sat[i, 2] = True
    return out, sat


@dataclass(frozen=True)
class XL430:
    """Dynamixel XL430-W250T torque-speed envelope (ROBOTIS e-manual, specifications table).

    At the recommended 11.1 V (3-cell Li-ion): stall torque 1.4 N m (1.3 A), no-load speed
    57 rev/min; at 12.0 V: 1.5 N m, 61 rev/min; at 9.0 V: 1.0 N m, 47 rev/min. The envelope is
    the DC-motor line through the two points: |tau| <= tau_stall (1 - |omega| / omega_0).
    """

    supply_voltage: float = 11.1
    _TABLE = {9.0: (1.0, 47.0), 11.1: (1.4, 57.0), 12.0: (1.5, 61.0)}

    @property
    def stall_torque(self) -> float:
        """Stall torque [N m] at the supply voltage (linear between datasheet points)."""
        return self._interp(0)

    @property
    def no_load_speed(self) -> float:
        """No-load speed [rad/s] at the supply voltage."""
        return self._interp(1) * 2.0 * math.pi / 60.0

    def _interp(self, k: int) -> float:
        volts = sorted(self._TABLE)
        v = self.supply_voltage
        if not volts[0] <= v <= volts[-1]:
            raise ParamError(f"supply_voltage: {v} V outside the datasheet's {volts[0]}-{volts[-1]} V")
        return float(np.interp(v, volts, [self._TABLE[x][k] for x in volts]))

    def max_torque(self, speed: np.ndarray | float) -> np.ndarray:
        """Largest torque magnitude [N m] the servo produces at |speed| [rad/s] (0 past no-load)."""
        s = np.abs(np.asarray(speed, dtype=float))
        return np.clip(self.stall_torque * (1.0 - s / self.no_load_speed), 0.0, None)

    def within(self, torque: np.ndarray | float, speed: np.ndarray | float) -> np.ndarray:
        """True where (|torque|, |speed|) lies inside the envelope."""
        return np.abs(np.asarray(torque, dtype=float)) <= self.max_torque(speed) + 1e-12

    def envelope_line(self, n: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """(speed [rad/s], torque [N m]) points of the characteristic line, for Fig. 7d."""
        s = np.linspace(0.0, self.no_load_speed, n)
        return s, self.max_torque(s)


@njit(cache=True)
def gimbal_axes(r_leg: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Axes of the two-axis gimbal of one TA, body-0 frame (docs/architecture.md, option ``gimbal``).

    r_leg (3,) ^0 r_i; q (3,) ^0 q_i, the propeller axis. Returns (a_outer, a_inner, s) with the
    outer axis fixed along the leg, the inner axis perpendicular to it and to q, and
    s = |a_outer x q| (0 at the gimbal lock, where the propeller axis meets the outer axis).
    """
    a_o = r_leg / np.linalg.norm(r_leg)
    c = np.cross(q, a_o)
    s = np.linalg.norm(c)
    if s < 1e-12:
        # at the lock any perpendicular serves; pick one deterministically
        t = np.array([0.0, 0.0, 1.0]) if abs(a_o[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        c = np.cross(t, a_o)
        s_ret = 0.0
        return a_o, c / np.linalg.norm(c), s_ret
    return a_o, c / s, s


@njit(cache=True)
def gimbal_basis(r_leg: np.ndarray, q: np.ndarray) -> np.ndarray:
    """B (3, 3) with columns [a_outer, a_inner, q], body-0 frame.

    Relative angular velocity w_rel = B @ [rate_outer, rate_inner, rate_spin]; a torque n (body 0
    frame) applied to the TA does power n . w_rel, so the axis torques are tau = B^T n and the
    torque produced by axis torques tau is n = B^-T tau.
    """
    a_o, a_i, _ = gimbal_axes(r_leg, q)
    B = np.empty((3, 3))
    B[:, 0] = a_o
    B[:, 1] = a_i
    B[:, 2] = q
    return B


# --- gimbal-angle parametrisation of ^0 R_i (shared schema: the encoders and the gimbal option) -----
#
# For leg i let a_o = ^0 r_i / |^0 r_i| (the outer gimbal axis, fixed in body 0), a_in0 = e3 x a_o
# (the inner axis at zero outer angle) and G_i = [a_o, a_in0, a_o x a_in0] (columns; a right-handed
# orthonormal frame, the third column is ^0 e3 for Table 1's planar legs). Then
#     ^0 R_i = G_i Rx(theta_outer) Ry(theta_inner) Rz(psi_spin) G_i^T,
# i.e. a rotation about a_o, then about the carried inner axis, then about the propeller axis: the
# XYZ Euler angles of G_i^T ^0 R_i G_i. theta_inner = +-pi/2 is the gimbal lock (propeller axis along
# the outer axis); there the split between theta_outer and psi_spin is arbitrary and theta_outer = 0
# is returned.


@njit(cache=True)
def gimbal_frame(r_leg: np.ndarray) -> np.ndarray:
    """G (3, 3) = [a_o, a_in0, a_o x a_in0] (columns, body-0 frame) of the gimbal on leg ``r_leg`` (3,) [m].

    a_o is the leg direction (outer axis), a_in0 = normalise(e3 x a_o) the inner axis at zero outer
    angle. The leg must not be parallel to ^0 e3.
    """
    a_o = r_leg / np.sqrt(r_leg[0] * r_leg[0] + r_leg[1] * r_leg[1] + r_leg[2] * r_leg[2])
    a_i = np.array([-a_o[1], a_o[0], 0.0])  # e3 x a_o
    a_i = a_i / np.sqrt(a_i[0] * a_i[0] + a_i[1] * a_i[1])
    G = np.empty((3, 3))
    G[:, 0] = a_o
    G[:, 1] = a_i
    G[0, 2] = a_o[1] * a_i[2] - a_o[2] * a_i[1]  # a_o x a_i
    G[1, 2] = a_o[2] * a_i[0] - a_o[0] * a_i[2]
    G[2, 2] = a_o[0] * a_i[1] - a_o[1] * a_i[0]
    return G


@njit(cache=True)
def gimbal_angles(r_leg: np.ndarray, R0i: np.ndarray) -> np.ndarray:
    """Gimbal angles (3,) [theta_outer, theta_inner, psi_spin] [rad] of ^0 R_i ``R0i`` (3, 3).

    XYZ Euler angles of G^T ^0R_i G (``gimbal_frame``): theta_outer and psi_spin in (-pi, pi],
    theta_inner in [-pi/2, pi/2]. ``gimbal_rotation`` inverts it (away from the gimbal lock
    |theta_inner| = pi/2, where theta_outer = 0 is returned and psi_spin absorbs the rest).
    """
    return gimbal_angles_in_frame(gimbal_frame(r_leg), R0i)


@njit(cache=True)
def gimbal_angles_in_frame(G: np.ndarray, R0i: np.ndarray) -> np.ndarray:
    """``gimbal_angles`` with the gimbal frame G (3, 3) (``gimbal_frame``) precomputed."""
    M = _conj_T(G, R0i)
    # M = Rx(a) Ry(b) Rz(c): M[0] = [cb cc, -cb sc, sb], M[1, 2] = -sa cb, M[2, 2] = ca cb
    cb = np.sqrt(M[0, 0] * M[0, 0] + M[0, 1] * M[0, 1])
    out = np.empty(3)
    out[1] = np.arctan2(M[0, 2], cb)
    if cb > 1e-12:
        out[0] = np.arctan2(-M[1, 2], M[2, 2])
        out[2] = np.arctan2(-M[0, 1], M[0, 0])
    else:
        # gimbal lock: M[1, 0] = sin(c +- a), M[1, 1] = cos(c +- a); take a = 0
        out[0] = 0.0
        out[2] = np.arctan2(M[1, 0], M[1, 1])
    return out


@njit(cache=True)
def gimbal_rotation(r_leg: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """^0 R_i (3, 3) = G Rx(theta_outer) Ry(theta_inner) Rz(psi_spin) G^T for ``angles`` (3,) [rad]."""
    return gimbal_rotation_in_frame(gimbal_frame(r_leg), angles)


@njit(cache=True)
def gimbal_rotation_in_frame(G: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``gimbal_rotation`` with the gimbal frame G (3, 3) (``gimbal_frame``) precomputed."""
    ca, sa = np.cos(angles[0]), np.sin(angles[0])
    cb, sb = np.cos(angles[1]), np.sin(angles[1])
    cc, sc = np.cos(angles[2]), np.sin(angles[2])
    M = np.empty((3, 3))
    M[0, 0] = cb * cc
    M[0, 1] = -cb * sc
    M[0, 2] = sb
    M[1, 0] = ca * sc + sa * sb * cc
    M[1, 1] = ca * cc - sa * sb * sc
    M[1, 2] = -sa * cb
    M[2, 0] = sa * sc - ca * sb * cc
    M[2, 1] = sa * cc + ca * sb * sc
    M[2, 2] = ca * cb
    return _conj(G, M)


@njit(cache=True)
def _conj_T(G: np.ndarray, A: np.ndarray) -> np.ndarray:
    """G^T A G for (3, 3) arrays, in scalar loops (numba's small matmuls cost more: docs/measured.md)."""
    T = np.zeros((3, 3))
    for j in range(3):
        for b in range(3):
            T[j, b] = A[j, 0] * G[0, b] + A[j, 1] * G[1, b] + A[j, 2] * G[2, b]
    out = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            out[a, b] = G[0, a] * T[0, b] + G[1, a] * T[1, b] + G[2, a] * T[2, b]
    return out


@njit(cache=True)
def _conj(G: np.ndarray, A: np.ndarray) -> np.ndarray:
    """G A G^T for (3, 3) arrays, in scalar loops."""
    T = np.empty((3, 3))
    for j in range(3):
        for b in range(3):
            T[j, b] = A[j, 0] * G[b, 0] + A[j, 1] * G[b, 1] + A[j, 2] * G[b, 2]
    out = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            out[a, b] = G[a, 0] * T[0, b] + G[a, 1] * T[1, b] + G[a, 2] * T[2, b]
    return out


__all__ += [
    "gimbal_frame",
    "gimbal_angles",
    "gimbal_rotation",
    "gimbal_angles_in_frame",
    "gimbal_rotation_in_frame",
]


# --- gimbal-axis maps of all three TAs (the hardware HAL and the bench's simulated devices) ---------
@njit(cache=True)
def _gimbal_inverse_rows(r_leg: np.ndarray, R0i: np.ndarray, s_min: float) -> tuple[np.ndarray, np.ndarray]:
    """(B (3, 3), rows of B^-1 (3, 3)) of one TA; |det B| = |a_outer x q| held at >= ``s_min``."""
    q = np.empty(3)
    q[0], q[1], q[2] = R0i[0, 2], R0i[1, 2], R0i[2, 2]
    B = gimbal_basis(r_leg, q)
    a, b, c = B[:, 0], B[:, 1], B[:, 2]
    rows = np.empty((3, 3))
    rows[0] = np.cross(b, c)
    rows[1] = np.cross(c, a)
    rows[2] = np.cross(a, b)
    det = a[0] * rows[0, 0] + a[1] * rows[0, 1] + a[2] * rows[0, 2]
    if abs(det) < s_min:
        det = s_min if det >= 0.0 else -s_min
    return B, rows / det


@njit(cache=True)
def gimbal_axis_torques(legs: np.ndarray, R0i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(3, 3) row i = [outer, inner, spin] axis torques [N m] of TA i for ^i u_i = ``u[i]`` [N m]:
    tau_i = B_i^T ^0R_i ^i u_i (``gimbal_basis``; legs (3, 3) rows ^0 r_i, R0i (3, 3, 3) ^0 R_i)."""
    out = np.empty((3, 3))
    for i in range(3):
        q = np.empty(3)
        q[0], q[1], q[2] = R0i[i, 0, 2], R0i[i, 1, 2], R0i[i, 2, 2]
        B = gimbal_basis(legs[i], q)
        n = R0i[i] @ u[i]
        out[i] = B.T @ n
    return out


@njit(cache=True)
def gimbal_ta_torques(legs: np.ndarray, R0i: np.ndarray, tau: np.ndarray, s_min: float = 1e-3) -> np.ndarray:
    """Inverse of ``gimbal_axis_torques``: ^i u_i (3, 3) [N m] = ^0R_i^T B_i^-T tau_i."""
    out = np.empty((3, 3))
    for i in range(3):
        _, Binv = _gimbal_inverse_rows(legs[i], R0i[i], s_min)
        n = Binv.T @ tau[i]
        out[i] = R0i[i].T @ n
    return out


@njit(cache=True)
def gimbal_axis_rates(legs: np.ndarray, R0i: np.ndarray, w_rel: np.ndarray,
                      s_min: float = 0.05) -> np.ndarray:
    """(3, 3) row i = [outer, inner, spin] coordinate rates [rad/s] of TA i from ^i w_{i/0} =
    ``w_rel[i]`` [rad/s]: B_i^-1 ^0R_i ^i w_{i/0}, |det B_i| held at >= ``s_min`` near the lock."""
    out = np.empty((3, 3))
    for i in range(3):
        _, Binv = _gimbal_inverse_rows(legs[i], R0i[i], s_min)
        w = np.zeros(3)
        for a in range(3):
            for b in range(3):
                w[a] += R0i[i, a, b] * w_rel[i, b]
        for a in range(3):
            out[i, a] = Binv[a, 0] * w[0] + Binv[a, 1] * w[1] + Binv[a, 2] * w[2]
    return out


__all__ += ["gimbal_axis_torques", "gimbal_ta_torques", "gimbal_axis_rates"]
