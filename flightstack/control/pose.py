"""Body-0 pose tracking law, Section 4.2, Eqs. (35)-(38) with (A11)-(A17).

Frames: x0, v0, x_d, v_d, a_d inertial [m, m/s, m/s^2]; R0 = ^I R_0 and R_d = ^I R_0^{0_d} (3, 3);
w0 = ^0 omega_0 and w_d = ^0 omega_{0_d} [rad/s], dw_d = ^0 omega_dot_{0_d} [rad/s^2], all in their
own body frames as the paper has them; R0i (3, 3, 3), w_rel (3, 3), q_d (3, 3), W_d (3, 3) as in
``flightstack.control.vectoring``. The law returns the desired wrench: ^I f_0 [N] (inertial) and
^0 n_0 [N m] (body 0):

    [f; n]_d = h_g - h_p + C diag(K_v^-1, K_Omega^-1) {-zeta z - [-K_v a_d + K_x e_v;
                K_Omega a_0 + (K_R + Psi0) e_R_dot + Psi0_dot e_R]} - C a_I                 (37a)
    z = [K_v e_v + K_x e_x; K_Omega e_w + (K_R + Psi0) e_R]                                  (38)

a_I (6,) is the integral action's acceleration correction (``flightstack.control.integral``);
a_I = 0 is the paper's law exactly. Eq. (36a), e_R, is lost from the paper's text; we use the
error vector of its reference [30] (Lee), the one consistent with E of (A13c):

    e_R = S^-1(R_d^T R0 - R0^T R_d) / (2 sqrt(1 + tr(R_d^T R0)))

Vehicle parameters enter as one packed float vector (``pack_params``), since numba takes no
dataclasses. With rho_i = r_i - ^0R_i p_i (body-0 CM to TA i's CM, body 0) the appendix terms are
Xi_i = -R0 S(rho_i) (A10c) and Theta_i ^iR_I = -S(rho_i) R0^T (A16a).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numba import njit

from flightstack.control.integral import (
    G_EN,
    G_KR,
    G_KV,
    G_KW,
    G_KX,
    G_ZETA,
    INTEGRAL_LAYOUT,
    N_GAINS,
    IntegralState,
    integral_step,
    pack_gains,
)
from flightstack.model import VehicleParams
from flightstack.tuple3 import add, cross, dot, mtv, mtv3, mv, mv3, row, scl, sub, vec
from flightstack.workspace import Layout

__all__ = [
    "pack_params",
    "spin_averaged_inertia",
    "body_terms",
    "attitude_error",
    "pose_law",
    "PoseController",
    "PoseCommand",
    "POSE_LAYOUT",
    "PS",
    "pose_update",
    "POSE_FAULT_NONE",
    "POSE_FAULT_ANTIPODAL",
    "POSE_FAULT_NONFINITE",
    "PSI0_EPS",
]

POSE_FAULT_NONE = 0
POSE_FAULT_ANTIPODAL = 1  # Psi0 >= 2 - PSI0_EPS: R_d antipodal to R0, Eq. (41) violated
POSE_FAULT_NONFINITE = 2  # a non-finite input or result
PSI0_EPS = 1e-6

# layout of the packed parameter vector
_M0, _M, _B, _BT, _BM, _G, _J0, _J, _R = 0, 1, 2, 3, 4, 5, 6, 15, 24
N_PARAMS = 33


def pack_params(P: VehicleParams, spin_average: bool = False) -> np.ndarray:
    """(33,) float vector [m0, m, b, b_T, b_m, g, J0 (9, row-major), J (9), r (9)] of ``P``;
    spin_average: the TA inertia averaged over the spin angle (``spin_averaged_inertia``)."""
    out = np.empty(N_PARAMS)
    out[:6] = [P.m0, P.m, P.b, P.b_T, P.b_m, P.g]
    out[_J0:_J] = np.asarray(P.J0, dtype=float).reshape(9)
    J = np.asarray(P.J, dtype=float)
    out[_J:_R] = (spin_averaged_inertia(J) if spin_average else J).reshape(9)
    out[_R:] = np.asarray(P.r, dtype=float).reshape(9)
    return out


def spin_averaged_inertia(J: np.ndarray) -> np.ndarray:
    """The TA inertia (3, 3, frame i) averaged over one turn of the spin angle about ^i e3:
    diag(j, j, J_33) with j = (J_11 + J_22) / 2 (the products J_12, J_13, J_23 average to 0).

    The pose law uses it (``PoseController``): with Table 1's two-blade J (J_11 = 2.9 J_22, J_12 != 0)
    the instantaneous ^0R_i J ^0R_i^T of a spinning TA turns at twice the spin, so the gyroscopic
    terms of (A15e)/(A17b) carry a 2 spin / 2 pi = 237 Hz torque of ~1e-2 N m at the body rates of a
    manoeuvre. The pose law cannot act at 237 Hz: sampled at its 500 Hz it aliased to 263 Hz in
    q_d, the 500 - 2 spin / 2 pi line beside the nutation line of Eq. (19) (docs/measured.md). The
    average keeps the part the pose rate can follow; the vectoring law keeps the true J."""
    J = np.asarray(J, dtype=float)
    j = 0.5 * (J[0, 0] + J[1, 1])
    return np.diag([j, j, J[2, 2]])


@njit(cache=True, inline="always")
def _pm(P, off, v):
    """(3, 3) matrix stored row-major at P[off:off+9] times v."""
    return (
        P[off] * v[0] + P[off + 1] * v[1] + P[off + 2] * v[2],
        P[off + 3] * v[0] + P[off + 4] * v[1] + P[off + 5] * v[2],
        P[off + 6] * v[0] + P[off + 7] * v[1] + P[off + 8] * v[2],
    )


@njit(cache=True)
def body_terms(
    R0: np.ndarray, w0: np.ndarray, R0i: np.ndarray, w_rel: np.ndarray, P: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C (6, 6) of (A17a,b), h_g (6,) of (A15c-e) and rho (3, 3), row i = r_i - ^0R_i p_i [m].

    Together they give the body-0 dynamics (C1): C [^I v0_dot; ^0 w0_dot] + h_g + d = sum_i
    [F_i; A_i F_i] with F_i the inertial thrusts and d the TA relative-acceleration and wind terms
    (C2). P is ``pack_params(...)``.
    """
    m0, m, b, g = P[_M0], P[_M], P[_B], P[_G]
    pv = (0.0, 0.0, -b)  # ^i p_i = -b ^i e3, Eq. (10)
    w0v = vec(w0)
    C = np.zeros((6, 6))
    h = np.zeros(6)
    rho = np.empty((3, 3))
    Mt = m0 + 3.0 * m
    for a in range(3):
        C[a, a] = Mt  # (A17a) top-left
    # (A15d,e): h_g1 = -g_0 - sum g_i + sum m k_i, h_g2 starts with w0 x J0 w0
    h[2] = Mt * g
    h2 = cross(w0v, _pm(P, _J0, w0v))
    for c in range(3):
        for a in range(3):
            C[3 + a, 3 + c] = P[_J0 + 3 * a + c]  # (A17b): J0
    e3_0 = (R0[2, 0], R0[2, 1], R0[2, 2])  # R0^T E3
    for i in range(3):
        wr = row(w_rel, i)
        a = mtv3(R0i, i, w0v)  # ^iR_0 w0
        rv = (P[_R + 3 * i], P[_R + 3 * i + 1], P[_R + 3 * i + 2])
        rh = sub(rv, mv3(R0i, i, pv))
        for k in range(3):
            rho[i, k] = rh[k]
        # (A11): k_i, kept in body 0 as ^0R_I k_i
        kb = cross(w0v, cross(w0v, rv))
        inner = add(cross(pv, cross(wr, a)), cross(a, cross(a, pv)))
        inner = add(inner, add(cross(a, cross(wr, pv)), cross(wr, cross(a, pv))))
        kb = sub(kb, mv3(R0i, i, inner))
        kI = mv(R0, kb)
        for k in range(3):
            h[k] += m * kI[k]  # (A15d)
        # (A15e): - Q J S(w_rel) a + S(rho) R0^T (m k + m g E3) + Q y_i, y_i of (A16b)
        Ja = _pm(P, _J, a)
        Jw = _pm(P, _J, wr)
        yi = add(add(cross(a, Ja), cross(a, Jw)), cross(wr, Ja))
        t = sub(yi, _pm(P, _J, cross(wr, a)))
        h2 = add(h2, mv3(R0i, i, t))
        h2 = add(h2, cross(rh, add(scl(m, kb), scl(m * g, e3_0))))
        # (A17a,b): C12 = sum m Xi_i = -m R0 S(rho); C21 = m S(rho) R0^T; C22 += Q J Q^T - m S(rho)^2
        Srho = np.array([[0.0, -rh[2], rh[1]], [rh[2], 0.0, -rh[0]], [-rh[1], rh[0], 0.0]])
        rr = dot(rh, rh)
        for a_ in range(3):
            for c in range(3):
                s12 = 0.0
                s21 = 0.0
                qjq = 0.0
                for k in range(3):
                    s12 += R0[a_, k] * Srho[k, c]
                    s21 += Srho[a_, k] * R0[c, k]
                    for l_ in range(3):
                        qjq += R0i[i, a_, k] * P[_J + 3 * k + l_] * R0i[i, c, l_]
                C[a_, 3 + c] -= m * s12
                C[3 + a_, c] += m * s21
                # -m S(rho)^2 = m (|rho|^2 1 - rho rho^T)
                C[3 + a_, 3 + c] += qjq - m * rh[a_] * rh[c] + (m * rr if a_ == c else 0.0)
    for k in range(3):
        h[3 + k] = h2[k]
    return C, h, rho


@njit(cache=True)
def attitude_error(R0: np.ndarray, R_d: np.ndarray, w0: np.ndarray, w_d: np.ndarray):
    """Eqs. (35), (36), (A13): (Psi0, e_R (3,), e_w (3,) [rad/s], Psi0_dot [1/s], e_R_dot (3,) [1/s]).

    Psi0 is NaN-free only for a finite, non-antipodal pair; callers check Psi0 < 2.
    """
    # Q = ^0d R_I ^I R_0 = R_d^T R0
    Q = np.empty((3, 3))
    for a in range(3):
        for c in range(3):
            Q[a, c] = R_d[0, a] * R0[0, c] + R_d[1, a] * R0[1, c] + R_d[2, a] * R0[2, c]
    tr = Q[0, 0] + Q[1, 1] + Q[2, 2]
    sq = np.sqrt(max(0.0, 1.0 + tr)) if np.isfinite(tr) else np.nan
    psi0 = 2.0 - sq  # Eq. (35)
    den = 2.0 * sq if sq > 0.0 else 1e-300
    # e_R = S^-1(Q - Q^T) / (2 sqrt(1 + tr Q))    (36a) as in ref. [30]
    eR = ((Q[2, 1] - Q[1, 2]) / den, (Q[0, 2] - Q[2, 0]) / den, (Q[1, 0] - Q[0, 1]) / den)
    # Eq. (36b): e_w = w0 - R0^T R_d w_d = w0 - Q^T w_d
    ew = sub(vec(w0), mtv(Q, vec(w_d)))
    # Eq. (A13a): Psi0_dot = e_R . e_w
    psi0_dot = dot(eR, ew)
    # Eqs. (A13b,c): e_R_dot = E e_w, E = (tr(Q) 1 - Q^T + 2 e_R e_R^T) / (2 sqrt(1 + tr Q))
    qtw = mtv(Q, ew)
    s = 2.0 * dot(eR, ew)
    eR_dot = (
        (tr * ew[0] - qtw[0] + s * eR[0]) / den,
        (tr * ew[1] - qtw[1] + s * eR[1]) / den,
        (tr * ew[2] - qtw[2] + s * eR[2]) / den,
    )
    return psi0, np.array(eR), np.array(ew), psi0_dot, np.array(eR_dot), Q


@njit(cache=True)
def pose_law(
    x0: np.ndarray,
    v0: np.ndarray,
    R0: np.ndarray,
    w0: np.ndarray,
    x_d: np.ndarray,
    v_d: np.ndarray,
    a_d: np.ndarray,
    R_d: np.ndarray,
    w_d: np.ndarray,
    dw_d: np.ndarray,
    R0i: np.ndarray,
    w_rel: np.ndarray,
    q_d: np.ndarray,
    W_d: np.ndarray,
    P: np.ndarray,
    K_x: float,
    K_v: float,
    K_R: float,
    K_Omega: float,
    zeta: float,
    a_I: np.ndarray,
):
    """Eq. (37): the desired body-0 wrench.

    Inputs as in the module docstring; P (33,) from ``pack_params`` (the hat parameters);
    a_I (6,) integral acceleration correction [m/s^2; rad/s^2] (zeros: the paper's law).

    Returns (f0_d (3,) ^I f_0 [N], n0_d (3,) ^0 n_0 [N m], psi0, e_x (3,) [m], e_v (3,) [m/s],
    e_R (3,), e_w (3,) [rad/s], fault). On a fault (antipodal or non-finite attitude command or
    state, Eq. (41)) the wrench is the hover wrench [(m0 + 3 m) g E3; 0] and ``PoseController``
    holds its last valid command instead.
    """
    b_T, b_m = P[_BT], P[_BM]
    e_x = x0 - x_d
    e_v = v0 - v_d
    psi0, eR, ew, psi0_dot, eR_dot, Q = attitude_error(R0, R_d, w0, w_d)
    fault = POSE_FAULT_NONE
    if not (np.isfinite(psi0) and np.all(np.isfinite(x0)) and np.all(np.isfinite(x_d))):
        fault = POSE_FAULT_NONFINITE
    elif psi0 >= 2.0 - PSI0_EPS:
        fault = POSE_FAULT_ANTIPODAL
    # Eq. (A14): a_0 = S(w0) R0^T R_d w_d - R0^T R_d dw_d
    a0 = sub(cross(vec(w0), mtv(Q, vec(w_d))), mtv(Q, vec(dw_d)))
    kr = K_R + psi0
    y = np.empty(6)
    for k in range(3):
        # Eq. (38): z
        z1 = K_v * e_v[k] + K_x * e_x[k]
        z2 = K_Omega * ew[k] + kr * eR[k]
        # Eq. (37a): braces, scaled by diag(K_v^-1, K_Omega^-1), minus the integral correction
        y[k] = (-zeta * z1 - (-K_v * a_d[k] + K_x * e_v[k])) / K_v - a_I[k]
        y[3 + k] = (-zeta * z2 - (K_Omega * a0[k] + kr * eR_dot[k] + psi0_dot * eR[k])) / K_Omega - a_I[3 + k]
    C, hg, rho = body_terms(R0, w0, R0i, w_rel, P)
    # Eqs. (A15a,b): h_p = b_T sum [R0 hp_i; (S(rho_i) - sgn b_m 1) hp_i]
    hp = np.zeros(6)
    w0v = vec(w0)
    for i in range(3):
        q = (R0i[i, 0, 2], R0i[i, 1, 2], R0i[i, 2, 2])
        qd = row(q_d, i)
        a3 = dot(q, w0v)  # (^iR_0 w0) . e3
        ad3 = dot(qd, w0v)  # (^iR_0^{i_d} w0) . e3
        wr3 = w_rel[i, 2]
        wd3 = dot(row(W_d, i), qd)  # ^i omega_{i_d/0} . e3
        hpi = sub(scl(2.0 * wr3 * a3 + a3 * a3, q), scl(2.0 * wd3 * ad3 + ad3 * ad3, qd))
        om3 = wr3 + a3
        sb = b_m if om3 > 0.0 else (-b_m if om3 < 0.0 else 0.0)
        rh = row(rho, i)
        hpI = mv(R0, hpi)
        tq = sub(cross(rh, hpi), scl(sb, hpi))
        for k in range(3):
            hp[k] += b_T * hpI[k]
            hp[3 + k] += b_T * tq[k]
    # Eq. (37a): h_g - h_p + C y
    W = np.empty(6)
    for a in range(6):
        s = hg[a] - hp[a]
        for c in range(6):
            s += C[a, c] * y[c]
        W[a] = s
    f0 = W[:3].copy()
    n0 = W[3:].copy()
    if fault == POSE_FAULT_NONE:
        for k in range(6):
            if not np.isfinite(W[k]):
                fault = POSE_FAULT_NONFINITE
    if fault != POSE_FAULT_NONE:
        f0[:] = 0.0
        f0[2] = (P[_M0] + 3.0 * P[_M]) * P[_G]
        n0[:] = 0.0
    return f0, n0, psi0, e_x, e_v, eR, ew, fault


@dataclass
class PoseCommand:
    """One output of ``PoseController.update``.

    f0_d (3,) ^I f_0 [N]; n0_d (3,) ^0 n_0 [N m]; psi0, e_x (3,) [m], e_v (3,) [m/s], e_R (3,),
    e_w (3,) [rad/s] of this call; fault (POSE_FAULT_*); held: True when the wrench is the last
    valid one because this call's command was refused.
    """

    f0_d: np.ndarray
    n0_d: np.ndarray
    psi0: float
    e_x: np.ndarray
    e_v: np.ndarray
    e_R: np.ndarray
    e_w: np.ndarray
    fault: int
    held: bool


# the pose controller's packed state (``pose_update``): scalars, the hat parameters (``pack_params``),
# the gains (flightstack.control.integral.pack_gains), the integral state, the last valid wrench, this
# call's wrench and errors
class PS(enum.IntEnum):
    """Indices of the pose controller's scalars (an IntEnum: numba compiles them in)."""

    PSI0 = 0
    FAULT = 1
    HELD = 2  # this call's wrench is the last valid one (its own command refused)
    HAVE_LAST = 3


POSE_LAYOUT = Layout(("sc", 4), ("P", N_PARAMS), ("gains", N_GAINS), ("integral", INTEGRAL_LAYOUT.size),
                     ("last", 6), ("f0", 3), ("n0", 3), ("e_x", 3), ("e_v", 3), ("e_R", 3), ("e_w", 3))
_I_D, _I_N = INTEGRAL_LAYOUT.offset("d_hat"), INTEGRAL_LAYOUT.size
(_PW_SC, _PW_P, _PW_G, _PW_I, _PW_LAST, _PW_F0, _PW_N0, _PW_EX, _PW_EV, _PW_ER, _PW_EW) = (
    POSE_LAYOUT.offset(n) for n in POSE_LAYOUT.spans)


@njit(cache=True)
def pose_update(pw, x0, v0, R0, w0, x_d, v_d, a_d, R_d, w_d, dw_d, R0i, w_rel, q_d, W_d, dt,
                saturated) -> int:
    """One pose step at period dt [s] over the controller's packed state pw (``POSE_LAYOUT``): Eq. (37)
    with the integral action's correction, then the observer's step (``saturated`` lets it only
    unwind). A refused command (Eq. (41)) keeps the last valid wrench (the hover wrench before the
    first) and the integral state. The wrench and the errors go into pw; returns the fault."""
    sc = pw[_PW_SC:_PW_SC + 4]
    g = pw[_PW_G:_PW_G + N_GAINS]
    iw = pw[_PW_I:_PW_I + _I_N]
    a_I = np.zeros(6)
    if g[G_EN] != 0.0:
        for k in range(6):
            a_I[k] = iw[_I_D + k]
    f0, n0, psi0, e_x, e_v, eR, ew, fault = pose_law(
        x0, v0, R0, w0, x_d, v_d, a_d, R_d, w_d, dw_d, R0i, w_rel, q_d, W_d, pw[_PW_P:_PW_P + N_PARAMS],
        g[G_KX], g[G_KV], g[G_KR], g[G_KW], g[G_ZETA], a_I)
    last = pw[_PW_LAST:_PW_LAST + 6]
    if fault == POSE_FAULT_NONE:
        for k in range(3):
            last[k] = f0[k]
            last[3 + k] = n0[k]
        sc[PS.HAVE_LAST] = 1.0
        integral_step(iw, e_x, e_v, eR, ew, psi0, dt, g, saturated)
        sc[PS.HELD] = 0.0
    else:
        sc[PS.HELD] = 1.0
        if sc[PS.HAVE_LAST] != 0.0:
            for k in range(3):
                f0[k] = last[k]
                n0[k] = last[3 + k]
    for k in range(3):
        pw[_PW_F0 + k] = f0[k]
        pw[_PW_N0 + k] = n0[k]
        pw[_PW_EX + k] = e_x[k]
        pw[_PW_EV + k] = e_v[k]
        pw[_PW_ER + k] = eR[k]
        pw[_PW_EW + k] = ew[k]
    sc[PS.PSI0] = psi0
    sc[PS.FAULT] = fault
    return fault


class PoseController:
    """The pose law with its state: hat parameters, gains, integral state, last valid wrench, all in one
    packed workspace that ``pose_update`` steps (``buf``: a view of POSE_LAYOUT.size values in a
    larger module's workspace, such as the control chain's).

    ``gains`` is a ``flightstack.control.gains.Gains`` (setting it packs the new gains: PX4's
    ``parameters_updated()``). A refused command (Eq. (41)) returns the last valid wrench (or the
    hover wrench before the first) with ``held = True``.
    """

    def __init__(self, params_hat: VehicleParams, gains, buf: np.ndarray | None = None) -> None:
        self.params_hat = params_hat
        self._pw = np.zeros(POSE_LAYOUT.size) if buf is None else buf
        if self._pw.shape != (POSE_LAYOUT.size,) or self._pw.dtype != np.float64:
            raise ValueError(f"buf: expected a float64 array of {POSE_LAYOUT.size} values")
        ws = POSE_LAYOUT.views(self._pw)
        self._sc, self._g, self._iw = ws["sc"], ws["gains"], ws["integral"]
        self._f0, self._n0 = ws["f0"], ws["n0"]
        self._err = (ws["e_x"], ws["e_v"], ws["e_R"], ws["e_w"])
        ws["P"][:] = pack_params(params_hat, spin_average=True)
        self.gains = gains

    @property
    def gains(self):
        return self._gains

    @gains.setter
    def gains(self, gains) -> None:
        self._gains = gains
        pack_gains(gains.pose, gains.integral, self._g)

    @property
    def integral(self) -> IntegralState:
        """The disturbance estimate's state (a copy)."""
        return IntegralState.from_packed(self._iw)

    @integral.setter
    def integral(self, state: IntegralState) -> None:
        self._iw[:] = state.packed()

    def reset(self) -> None:
        """Forget the integral state and the last valid command."""
        self._iw[:] = 0.0
        self._sc[PS.HAVE_LAST] = 0.0

    @property
    def wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """(^I f_0 (3,) [N], ^0 n_0 (3,) [N m]) of the last update (copies)."""
        return self._f0.copy(), self._n0.copy()

    @property
    def psi0(self) -> float:
        return float(self._sc[PS.PSI0])

    @property
    def fault(self) -> int:
        return int(self._sc[PS.FAULT])

    def update(
        self,
        x0, v0, R0, w0, x_d, v_d, a_d, R_d, w_d, dw_d, R0i, w_rel, q_d, W_d,
        dt: float, saturated: bool = False,
    ) -> PoseCommand:
        """One pose step at period dt [s]; ``saturated`` freezes the integrator (anti-windup)."""
        fault = pose_update(self._pw, x0, v0, R0, w0, x_d, v_d, a_d, R_d, w_d, dw_d, R0i, w_rel, q_d, W_d,
                            float(dt), bool(saturated))
        e_x, e_v, e_R, e_w = (e.copy() for e in self._err)
        return PoseCommand(self._f0.copy(), self._n0.copy(), self.psi0, e_x, e_v, e_R, e_w, int(fault),
                           bool(self._sc[PS.HELD]))
