"""Integral action for the pose law (beyond the paper), switchable: a disturbance estimate.

The paper's laws have no integral action, so a constant model error (b_m_hat = 0.68 b_m, m0_hat
= 0.9 m0, ...) or a steady wind leaves a steady pose offset. A plain integral of e_x and e_R
winds up during every large step (a 0.5 m / 30 deg step overshot by 0.1 m / 6 deg in the
idealised loop), so the integrators here act on the part of the error the closed-loop model does
not predict. Under (37) the composite errors of (38),

    z = [K_v e_v + K_x e_x;  K_Omega e_w + (K_R + Psi0) e_R],

obey z_dot = -zeta z + K (delta - a_I) exactly when the model is exact, where K = diag(K_v 1,
K_Omega 1), delta (6,) is the unknown acceleration disturbance [m/s^2; rad/s^2] (model errors,
wind) and a_I the correction applied through the wrench as -C a_I. An observer

    z_hat_dot   = -zeta z_hat + K (delta_hat - a_I) + l_1 (z - z_hat)
    delta_hat_dot = l_2 (z - z_hat),              a_I = delta_hat

has the error dynamics s^2 + (zeta + l_1) s + K l_2, independent of the commanded manoeuvre;
l_1 = 2 lambda - zeta and l_2 = lambda^2 / K place a double pole at -lambda. The integrator on
z - z_hat gives zero steady e_x and e_R under a constant disturbance (z -> 0 forces e_x -> 0 and
e_R -> 0), which is integral action on e_x and e_R that a step command does not wind up.

Anti-windup: each component of delta_hat is clamped (a_max, alpha_max) and, while the caller
reports a saturated allocation or actuator (``saturated``), a component only moves towards zero
(conditional integration). ``enabled = False`` gives a_I = 0 exactly: the paper's law. The first
update after a reset only primes z_hat = z (no start-up transient).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from flightstack.params import INT32, REAL32, ParamDef, params_dataclass
from flightstack.workspace import Layout

__all__ = ["PARAMS", "IntegralGains", "IntegralState", "INTEGRAL_LAYOUT", "pack_gains", "integral_step",
           "integral_update", "integral_accel"]

PARAMS: list[ParamDef] = [
    # It integrates the part of z (38) that the closed loop z_dot = -zeta z does not predict, so steady
    # offsets vanish (e_x, e_R -> 0 under constant model errors or wind) while a step command does not
    # wind it up (a plain integral of e_x, e_R overshot a 0.5 m / 30 deg step by 0.1 m / 6 deg).
    # Off = the paper's law.
    ParamDef("TRI_INT_EN", INT32, 1, 0, 1, "", "Integral action (disturbance estimate) on",
             group="integral", field="enabled"),
    # Observer double poles: s^2 + (zeta + l_1) s + K l_2 = (s + lambda)^2. 3 rad/s is just above the
    # zeta = 2 rad/s tracking pole (offsets removed in ~2 s) and far below the vectoring and filter
    # bandwidths, so TA tracking errors and noise average out.
    ParamDef("TRI_INT_LX", REAL32, 3.0, 0.1, 50.0, "rad/s", "Disturbance observer pole, translation",
             group="integral", field="lambda_x"),
    ParamDef("TRI_INT_LR", REAL32, 3.0, 0.1, 50.0, "rad/s", "Disturbance observer pole, rotation",
             group="integral", field="lambda_R"),
    # Anti-windup clamps of each estimate component. 2 m/s^2 is 20 % of g (the paper's m0_hat = 0.9 m0
    # needs ~1 m/s^2); 4 rad/s^2 is ~0.5 N m in yaw, 6x the b_m_hat = 0.68 b_m shortfall.
    ParamDef("TRI_INT_AMAX", REAL32, 2.0, 0.01, 9.8, "m/s^2", "Clamp of the translational estimate",
             group="integral", field="a_max"),
    ParamDef("TRI_INT_ALMAX", REAL32, 4.0, 0.01, 100.0, "rad/s^2", "Clamp of the rotational estimate",
             group="integral", field="alpha_max"),
]

IntegralGains = params_dataclass("IntegralGains", PARAMS, """Disturbance-estimate (integral) gains and limits.

    enabled     switch; False = the paper's laws exactly
    lambda_x    [rad/s]   observer double pole of the translational channel (>= zeta / 2)
    lambda_R    [rad/s]   observer double pole of the rotational channel (>= zeta / 2)
    a_max       [m/s^2]   clamp of each component of the translational estimate
    alpha_max   [rad/s^2] clamp of each component of the rotational estimate
    """, __name__)


@dataclass(frozen=True)
class IntegralState:
    """z_hat (6,) predicted composite error; d_hat (6,) disturbance estimate [m/s^2; rad/s^2]
    (translation inertial, rotation body 0); primed: False until the first update after a reset."""

    z_hat: np.ndarray
    d_hat: np.ndarray
    primed: bool = False

    @classmethod
    def zero(cls) -> IntegralState:
        """The reset state."""
        return cls(np.zeros(6), np.zeros(6), False)

    def packed(self) -> np.ndarray:
        """This state as ``integral_step``'s packed array (a copy)."""
        iw = np.zeros(INTEGRAL_LAYOUT.size)
        iw[_Z:_Z + 6], iw[_D:_D + 6], iw[_PRIMED] = self.z_hat, self.d_hat, float(self.primed)
        return iw

    @classmethod
    def from_packed(cls, iw: np.ndarray) -> IntegralState:
        """The state held in a packed array (copied)."""
        return cls(iw[_Z:_Z + 6].copy(), iw[_D:_D + 6].copy(), bool(iw[_PRIMED]))


# the observer's packed state (``integral_step``): z_hat (6,), d_hat (6,), primed (0 or 1)
INTEGRAL_LAYOUT = Layout(("z_hat", 6), ("d_hat", 6), ("primed", 1))
_Z, _D, _PRIMED = (INTEGRAL_LAYOUT.offset(n) for n in INTEGRAL_LAYOUT.spans)
#: the gains ``integral_step`` takes, packed by ``pack_gains``: the pose law's (38) and the observer's
(G_KX, G_KV, G_KR, G_KW, G_ZETA, G_EN, G_LX, G_LR, G_AMAX, G_ALMAX) = range(10)
N_GAINS = 10


def pack_gains(pose, gains: IntegralGains, out: np.ndarray | None = None) -> np.ndarray:
    """(10,) [K_x, K_v, K_R, K_Omega, zeta, enabled, lambda_x, lambda_R, a_max, alpha_max] of the pose
    law's ``PoseGains`` and these gains, for ``integral_step``."""
    out = np.empty(N_GAINS) if out is None else out
    out[:] = (pose.K_x, pose.K_v, pose.K_R, pose.K_Omega, pose.zeta, 1.0 if gains.enabled else 0.0,
              gains.lambda_x, gains.lambda_R, gains.a_max, gains.alpha_max)
    return out


@njit(cache=True)
def integral_step(iw, e_x, e_v, e_R, e_w, psi0, dt, g, saturated) -> None:
    """One pose step of dt [s] of the observer over its packed state iw (``INTEGRAL_LAYOUT``), in place.

    e_x (3,) [m], e_v (3,) [m/s], e_R (3,), e_w (3,) [rad/s], psi0: this step's errors (from
    ``pose_law``); g: ``pack_gains``. Disabled gains give the reset state (so re-enabling starts
    clean); the first step after a reset only primes z_hat = z."""
    K_x, K_v, K_R, K_Omega, zeta = g[G_KX], g[G_KV], g[G_KR], g[G_KW], g[G_ZETA]
    if g[G_EN] == 0.0:
        for j in range(13):
            iw[j] = 0.0
        return
    if iw[_PRIMED] == 0.0:
        z = np.empty(6)
        finite = True
        for j in range(3):
            z[j] = K_v * e_v[j] + K_x * e_x[j]  # Eq. (38)
            z[3 + j] = K_Omega * e_w[j] + (K_R + psi0) * e_R[j]
        for j in range(6):
            finite = finite and np.isfinite(z[j])
        for j in range(6):
            iw[_Z + j] = z[j] if finite else 0.0
        iw[_PRIMED] = 1.0
        return
    lam_x, lam_R, a_max, alpha_max = g[G_LX], g[G_LR], g[G_AMAX], g[G_ALMAX]
    for j in range(6):
        z_hat, d_hat = iw[_Z + j], iw[_D + j]
        if j < 3:
            z = K_v * e_v[j] + K_x * e_x[j]  # Eq. (38)
            K, lam, lim = K_v, lam_x, a_max
        else:
            z = K_Omega * e_w[j - 3] + (K_R + psi0) * e_R[j - 3]
            K, lam, lim = K_Omega, lam_R, alpha_max
        l1 = max(0.0, 2.0 * lam - zeta)
        l2 = lam * lam / K
        eps = z - z_hat
        # observer; a_I = d_hat (clamped), so K (d_hat - a_I) = 0
        zn = z_hat + dt * (-zeta * z_hat + l1 * eps)
        c = d_hat + dt * l2 * eps
        if saturated and abs(c) > abs(d_hat):
            c = d_hat  # conditional integration: only unwind while saturated
        if not (np.isfinite(c) and np.isfinite(zn)):
            c = d_hat
            zn = z if np.isfinite(z) else z_hat
        iw[_Z + j] = zn
        iw[_D + j] = min(lim, max(-lim, c))


def integral_update(
    state: IntegralState,
    e_x: np.ndarray,
    e_v: np.ndarray,
    e_R: np.ndarray,
    e_w: np.ndarray,
    psi0: float,
    dt: float,
    pose,
    gains: IntegralGains,
    saturated: bool = False,
) -> IntegralState:
    """New state after one pose step of dt [s] (``integral_step`` on a copy of ``state``).

    e_x (3,) [m], e_v (3,) [m/s], e_R (3,), e_w (3,) [rad/s], psi0: this step's errors (from
    ``pose_law``); pose: ``PoseGains`` (K_x, K_v, K_R, K_Omega, zeta). Disabled gains return the
    reset state (so re-enabling starts clean).
    """
    iw = state.packed()
    e_x, e_v, e_R, e_w = (np.asarray(a, dtype=float) for a in (e_x, e_v, e_R, e_w))
    integral_step(iw, e_x, e_v, e_R, e_w, float(psi0), float(dt), pack_gains(pose, gains), bool(saturated))
    return IntegralState.from_packed(iw)


def integral_accel(state: IntegralState, gains: IntegralGains) -> np.ndarray:
    """a_I (6,) [m/s^2; rad/s^2] for ``pose_law`` (the clamped estimate); zeros when disabled."""
    if not gains.enabled:
        return np.zeros(6)
    return state.d_hat.copy()
