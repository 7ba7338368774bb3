"""One drawable sample of a vehicle, from whatever topics or log records are at hand (pure computation).

The true pose comes from the plant's ``truth`` in SITL; without it (a stack on hardware, a log) the
estimate stands in. TA orientations: ^I R_i = ^I R_0 ^0 R_i. Thrust: f_i = b_T w_i^2 along ^I R_i e3
(Eq. 2). Psi_0 (Eq. 35) is shown in % of its maximum 2, as the stack's report does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightstack.model import ActuatorLimits, VehicleParams

__all__ = ["ViewSample", "psi0", "ta_positions", "thrust", "ViewHistory"]


def psi0(R0: np.ndarray, R_d: np.ndarray) -> float:
    """Psi_0 = 2 - sqrt(1 + tr(R_d^T R0)) (Eq. 35); NaN when either is unknown."""
    tr = float(np.trace(R_d.T @ R0))
    return 2.0 - math.sqrt(max(0.0, 1.0 + tr)) if math.isfinite(tr) else math.nan


def ta_positions(x0: np.ndarray, R0: np.ndarray, R_ta: np.ndarray, params: VehicleParams) -> np.ndarray:
    """(3, 3) the TA centres, ENU [m]: the leg extremity x0 + R0 r_i, minus ^I R_i ^i p_i = -b ^I R_i e3."""
    return x0[None, :] + (R0 @ params.r.T).T + params.b * R_ta[:, :, 2]


def thrust(spin: np.ndarray, params: VehicleParams) -> np.ndarray:
    """(3,) thrust f_i = b_T w_i^2 [N] (Eq. 2)."""
    return params.b_T * np.square(np.asarray(spin, dtype=float))


_NAN3 = np.full(3, math.nan)


@dataclass
class ViewSample:
    """What the view draws of one vehicle at one instant (ENU, SI units; NaN: not known).

    t: time [s] (stack or simulated clock); x0, R0: the pose drawn (true when ``true_pose``);
    R_ta (3, 3, 3): ^I R_i; spin (3,) [rad/s]; u (3, 3) ^i u_i [N m] (the command, or what the plant
    applied); x_d, R_d: the desired pose (the ghost); x_est: the estimate's position; q_d (3, 3):
    ^I q_{i_d}, the desired thrust directions; psi0 [1]."""

    t: float
    x0: np.ndarray
    R0: np.ndarray
    R_ta: np.ndarray
    spin: np.ndarray
    u: np.ndarray
    true_pose: bool = False
    x_d: np.ndarray = field(default_factory=lambda: _NAN3.copy())
    R_d: np.ndarray | None = None
    x_est: np.ndarray = field(default_factory=lambda: _NAN3.copy())
    q_d: np.ndarray | None = None
    psi0: float = math.nan

    @property
    def position_error(self) -> float:
        """|x_d - x0| [m] (NaN without a setpoint)."""
        return float(np.linalg.norm(self.x_d - self.x0))

    @property
    def estimate_error(self) -> float:
        """|x_est - x0| [m] when x0 is the truth (NaN otherwise)."""
        return float(np.linalg.norm(self.x_est - self.x0)) if self.true_pose else math.nan


# time-series channels: (name, unit); the order of ViewHistory.row
CHANNELS = (("psi0_pct", "%"), ("u11", "N m"), ("u12", "N m"), ("u21", "N m"), ("u22", "N m"),
            ("u31", "N m"), ("u32", "N m"), ("u13", "N m"), ("u23", "N m"), ("u33", "N m"),
            ("spin1", "rad/s"), ("spin2", "rad/s"), ("spin3", "rad/s"), ("e_x", "m"), ("e_est", "m"))


def row(s: ViewSample) -> np.ndarray:
    """The time-series values of a sample, in CHANNELS' order."""
    u = s.u
    return np.array([50.0 * s.psi0, u[0, 0], u[0, 1], u[1, 0], u[1, 1], u[2, 0], u[2, 1], u[0, 2], u[1, 2],
                     u[2, 2], *s.spin, s.position_error, s.estimate_error])


class ViewHistory:
    """The last ``window`` seconds of a vehicle's samples: the trail and the time series (a ring)."""

    def __init__(self, window: float = 20.0, rate_hz: float = 30.0) -> None:
        self.n = max(2, round(window * rate_hz))
        self.t = np.full(self.n, math.nan)
        self.x = np.full((self.n, 3), math.nan)
        self.v = np.full((self.n, len(CHANNELS)), math.nan)
        self.k = 0  # samples so far

    def add(self, s: ViewSample) -> None:
        if self.k and s.t <= self.t[(self.k - 1) % self.n]:
            if s.t < self.t[(self.k - 1) % self.n] - 1.0:
                self.clear()  # the clock went back (a new flight): start again
            else:
                return  # the same instant again
        i = self.k % self.n
        self.t[i], self.x[i], self.v[i] = s.t, s.x0, row(s)
        self.k += 1

    def clear(self) -> None:
        self.t[:] = math.nan
        self.x[:] = math.nan
        self.v[:] = math.nan
        self.k = 0

    def ordered(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, x, values) oldest first, only the filled part."""
        if self.k <= self.n:
            sl = slice(0, self.k)
            return self.t[sl], self.x[sl], self.v[sl]
        i = self.k % self.n
        idx = np.r_[i:self.n, 0:i]
        return self.t[idx], self.x[idx], self.v[idx]


def limits_rows(lim: ActuatorLimits) -> dict[str, tuple[float, float]]:
    """The Eq. (46) bounds each plotted torque lies within: gimbal axes and spin motor."""
    return {"gimbal": (-lim.u_gimbal_max, lim.u_gimbal_max), "spin": (lim.u_spin_min, lim.u_spin_max)}
