"""Vectoring controller of the three thrusting assemblies (TAs), Section 4.1, Eq. (28a).

Frames and names (docs/frames.md): ``R0`` = ^I R_0 (3, 3); ``w0`` = ^0 omega_0 (3,) [rad/s];
``R0i`` (3, 3, 3) with ``R0i[i]`` = ^0 R_i; ``w_rel`` (3, 3) with ``w_rel[i]`` = ^i omega_{i/0}
[rad/s] (TA i relative to body 0, frame i); ``u[i]`` = ^i u_i [N m], the torque on TA i in frame i.
The desired TA states are given in the body-0 frame:

    q_d[i]  = ^0 q_{i_d}                     unit pointing of TA i
    W_d[i]  = ^0 R_{i_d} ^i omega_{i_d/0}    desired relative angular velocity [rad/s]
                                             (perpendicular part q_d x q_d_dot plus the relative
                                             spin along q_d, spin_d - q_d . w0, Eq. (22c))
    dW_d[i] = d/dt W_d[i] in body 0          [rad/s^2] (= ^0 R_{i_d} ^i omega_dot_{i_d/0})

Relative dynamics, Eq. (9a) (derived from (1c), (3), (5), (A2b); wind omitted):

    calJ dw_rel = S(p) m R_i^T dv0 + Z dw0 + n_r + u,     calJ = J - m S(p)^2         (A10a)
    Z dw0 = m S(p) R_i^T Xi dw0 - J ^iR_0 dw0,            Xi = R_i S(p) ^iR_0 - R_0 S(r)  (A10b,c)
    n_r   = J S(w_rel) ^iR_0 w0 - S(om) J om + S(p) R_i^T (m (k - R_i S(w_rel)^2 p) + m g E3)
            + (-sgn(om_3) b_m 1 - S(p)) f_p,              f_p = b_T om_3^2 e3         (A10d, A11)

with om = ^i omega_i = w_rel + ^iR_0 w0 and R_i = R_0 ^0R_i. With b = 0 this is
J dw_rel = u + n_p - S(om) J om - J ^iR_0 dw0 + J S(w_rel) ^iR_0 w0.

Failsafe of the compiled law (no exceptions inside numba): a TA whose q_d is non-finite or of
zero length, whose q_d is antipodal to its pointing (Psi_i >= 2 - PSI_EPS, Eq. (31) violated), or
whose state / result is non-finite gets u_i = [0, 0, u_hold] with u_hold = sgn(om_3) b_m_hat
b_T_hat om_3^2, the torque that holds its present spin against the propeller drag (0 if the spin
itself is non-finite), and a non-zero fault code. ``vectoring_law_checked`` raises instead.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flightstack.tuple3 import (
    add,
    cross,
    dot,
    finite3,
    mtv,
    mtv3,
    mv,
    mv3,
    row,
    scl,
    sub,
    vec,
)

__all__ = [
    "vectoring_law",
    "vectoring_law_checked",
    "relative_dynamics",
    "VectoringFaultError",
    "FAULT_NONE",
    "FAULT_QD_INVALID",
    "FAULT_ANTIPODAL",
    "FAULT_NONFINITE",
    "PSI_EPS",
]

FAULT_NONE = 0
FAULT_QD_INVALID = 1  # q_d non-finite or of (near) zero length
FAULT_ANTIPODAL = 2  # Psi_i >= 2 - PSI_EPS: q_d antipodal to q, Eq. (31) violated
FAULT_NONFINITE = 4  # a state input or the computed torque is non-finite
PSI_EPS = 1e-6


class VectoringFaultError(ValueError):
    """A desired TA state is refused (antipodal or non-finite); the message names the TA."""


@njit(cache=True)
def _calJ(J: np.ndarray, m: float, p: np.ndarray) -> np.ndarray:
    """calJ = J - m S(p)^2 = J + m (|p|^2 1 - p p^T), Eq. (A10a)."""
    out = np.empty((3, 3))
    pp = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    for a in range(3):
        for c in range(3):
            out[a, c] = J[a, c] - m * p[a] * p[c]
        out[a, a] += m * pp
    return out


@njit(cache=True)
def _drift(i, R0, w0, dw0, dv0, R0i, w_rel, J, m, p, r, b_T, b_m, g):
    """Right side of Eq. (9a) without u: S(p) m ^i v0_dot + Z dw0 + n_r, frame i (tuple).

    Also returns om_3 (absolute spin, the sign used by n_p).
    """
    pv = vec(p)
    wr = row(w_rel, i)
    a = mtv3(R0i, i, vec(w0))  # ^iR_0 ^0 w0, Eq. (4)
    om = add(wr, a)  # ^i omega_i, Eq. (4)
    om3 = om[2]
    # Eq. (A10d), first line: J S(w_rel) ^iR_0 w0 - S(om) J om
    n_r = sub(mv(J, cross(wr, a)), cross(om, mv(J, om)))
    # Eq. (A10d), second line with (A11): S(p) R_i^T (m (k - R_i S(w_rel)^2 p) - g_i), g_i = -m g E3;
    # R_i^T (k - R_i S(w_rel)^2 p) = ^iR_0 (w0 x (w0 x r)) - p x (w_rel x a) - om x (om x p)
    rv = row(r, i)
    w0v = vec(w0)
    e3_0 = (R0[2, 0], R0[2, 1], R0[2, 2])  # ^0R_I E3 = R0^T E3
    kin = mtv3(R0i, i, cross(w0v, cross(w0v, rv)))
    kin = sub(kin, cross(pv, cross(wr, a)))
    kin = sub(kin, cross(om, cross(om, pv)))
    grav = mtv3(R0i, i, e3_0)  # R_i^T E3
    n_r = add(n_r, cross(pv, add(scl(m, kin), scl(m * g, grav))))
    # Eq. (A10d), third line: (-sgn(om_3) b_m 1 - S(p)) f_p, f_p = b_T om_3^2 e3  (Eqs. (2a,b))
    fp = b_T * om3 * om3
    sgn = 1.0 if om3 > 0.0 else (-1.0 if om3 < 0.0 else 0.0)
    n_r = add(n_r, (-pv[1] * fp, pv[0] * fp, -sgn * b_m * fp))
    # S(p) m ^i v0_dot with ^i v0_dot = R_i^T dv0
    dvi = mtv3(R0i, i, mtv(R0, vec(dv0)))
    acc = scl(m, cross(pv, dvi))
    # Z dw0, Eq. (A10b,c): m S(p) (S(p) ^iR_0 dw0 - ^iR_0 S(r) dw0) - J ^iR_0 dw0
    bw = mtv3(R0i, i, vec(dw0))
    brw = mtv3(R0i, i, cross(rv, vec(dw0)))
    zdw = sub(scl(m, cross(pv, sub(cross(pv, bw), brw))), mv(J, bw))
    return add(add(acc, zdw), n_r), om3


@njit(cache=True)
def vectoring_law(
    R0: np.ndarray,
    w0: np.ndarray,
    dw0: np.ndarray,
    dv0: np.ndarray,
    R0i: np.ndarray,
    w_rel: np.ndarray,
    q_d: np.ndarray,
    W_d: np.ndarray,
    dW_d: np.ndarray,
    J_hat: np.ndarray,
    m_hat: float,
    p_hat: np.ndarray,
    r: np.ndarray,
    b_T_hat: float,
    b_m_hat: float,
    g: float,
    k_q: float,
    k_w: float,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (28a) for the three TAs.

    Inputs: R0 (3, 3) ^I R_0; w0 (3,) ^0 omega_0 [rad/s]; dw0 (3,) estimated ^0 omega_dot_0
    [rad/s^2]; dv0 (3,) estimated ^I v_dot_0 [m/s^2] (inertial); R0i (3, 3, 3) ^0 R_i; w_rel (3, 3)
    ^i omega_{i/0} [rad/s]; q_d, W_d, dW_d (3, 3) desired TA states in body 0 (module docstring);
    J_hat (3, 3) TA inertia, frame i [kg m^2]; m_hat [kg]; p_hat (3,) ^i p_i = -b e3 [m];
    r (3, 3) row i = ^0 r_i [m]; b_T_hat [N s^2]; b_m_hat [m]; g [m/s^2]; gains k_q, k_w, gamma.

    Returns u (3, 3) row i = ^i u_i [N m]; psi (3,) Psi_i, Eq. (23); e_q (3, 3) ^i e_{q,i}, Eq. (24a);
    e_w (3, 3) ^i e_{omega,i} [rad/s], Eq. (24b); fault (3,) int64 codes (module docstring).
    """
    u = np.zeros((3, 3))
    psi = np.empty(3)
    e_q = np.empty((3, 3))
    e_w = np.empty((3, 3))
    fault = np.zeros(3, dtype=np.int64)
    calJ = _calJ(J_hat, m_hat, p_hat)  # Eq. (A10a) with hat quantities
    inv_kw = 1.0 / k_w
    for i in range(3):
        qd = row(q_d, i)
        nq = np.sqrt(dot(qd, qd))
        if not (np.isfinite(nq) and nq > 1e-9):
            fault[i] = FAULT_QD_INVALID
            qd = (0.0, 0.0, 1.0)
        else:
            qd = scl(1.0 / nq, qd)
        q = (R0i[i, 0, 2], R0i[i, 1, 2], R0i[i, 2, 2])  # ^0 q_i = ^0R_i ^i e3, Eq. (20a)
        # Eq. (23): Psi_i = 1 - q . q_d
        ps = 1.0 - dot(q, qd)
        psi[i] = ps
        if fault[i] == 0 and not ps < 2.0 - PSI_EPS:
            fault[i] = FAULT_ANTIPODAL if np.isfinite(ps) else FAULT_NONFINITE
        # Eq. (24a): e_q = ^iR_0 S(q_d) q
        eq = mtv3(R0i, i, cross(qd, q))
        # Eq. (24b): e_w = w_rel - ^iR_0 W_d
        Wdi = mtv3(R0i, i, row(W_d, i))
        ew = sub(row(w_rel, i), Wdi)
        # Eq. (27c): a_i = -S(^iR_0 W_d) e_w - ^iR_0 dW_d
        ai = sub(scl(-1.0, cross(Wdi, ew)), mtv3(R0i, i, row(dW_d, i)))
        # Eqs. (26b), (27a): e_q_dot = E e_w, E = ^iR_0 (q_d.q 1 - q_d q^T) ^0R_i
        x = mv3(R0i, i, ew)
        eq_dot = mtv3(R0i, i, sub(scl(dot(qd, q), x), scl(dot(q, x), qd)))
        # Eqs. (26a), (29): Psi_dot = e_q . e_w
        ps_dot = dot(eq, ew)
        # Eq. (28b): s = (k_q + Psi) e_q + k_w e_w
        kq = k_q + ps
        s = add(scl(kq, eq), scl(k_w, ew))
        # Eq. (28a), last group: calJ_hat k_w^-1 (-k_w a - (k_q + Psi) e_q_dot - Psi_dot e_q - gamma s)
        v = sub(sub(scl(-k_w, ai), scl(kq, eq_dot)), add(scl(ps_dot, eq), scl(gamma, s)))
        fb = scl(inv_kw, mv(calJ, v))
        # Eq. (28a), feedback-linearising terms: -n_r_hat - S(p) m v0_dot_hat - Z_hat w0_dot_hat
        drift, om3 = _drift(i, R0, w0, dw0, dv0, R0i, w_rel, J_hat, m_hat, p_hat, r, b_T_hat, b_m_hat, g)
        ui = sub(fb, drift)
        if fault[i] == 0 and not finite3(ui):
            fault[i] = FAULT_NONFINITE
        for k in range(3):
            e_q[i, k] = eq[k]
            e_w[i, k] = ew[k]
        if fault[i] == 0:
            u[i, 0] = ui[0]
            u[i, 1] = ui[1]
            u[i, 2] = ui[2]
        elif np.isfinite(om3):
            # failsafe: zero gimbal torque, hold the present spin against the propeller drag
            sgn = 1.0 if om3 > 0.0 else (-1.0 if om3 < 0.0 else 0.0)
            u[i, 2] = sgn * b_m_hat * b_T_hat * om3 * om3
    return u, psi, e_q, e_w, fault


def vectoring_law_checked(*args, **kwargs):
    """``vectoring_law`` that raises ``VectoringFaultError`` instead of returning the failsafe.

    Same arguments; returns (u, psi, e_q, e_w).
    """
    u, psi, e_q, e_w, fault = vectoring_law(*args, **kwargs)
    for i, f in enumerate(fault):
        if f == FAULT_QD_INVALID:
            raise VectoringFaultError(f"TA {i + 1}: q_d is non-finite or of zero length")
        if f == FAULT_ANTIPODAL:
            raise VectoringFaultError(f"TA {i + 1}: q_d antipodal to the pointing (Psi = {psi[i]:.9f})")
        if f == FAULT_NONFINITE:
            raise VectoringFaultError(f"TA {i + 1}: non-finite state or torque")
    return u, psi, e_q, e_w


@njit(cache=True)
def relative_dynamics(
    R0: np.ndarray,
    w0: np.ndarray,
    dw0: np.ndarray,
    dv0: np.ndarray,
    R0i: np.ndarray,
    w_rel: np.ndarray,
    u: np.ndarray,
    J: np.ndarray,
    m: float,
    p: np.ndarray,
    r: np.ndarray,
    b_T: float,
    b_m: float,
    g: float,
) -> np.ndarray:
    """dw_rel (3, 3), row i = ^i omega_dot_{i/0} [rad/s^2], from Eq. (9a) (no wind).

    Given the body-0 accelerations dv0 (3,) ^I v_dot_0 [m/s^2] and dw0 (3,) ^0 omega_dot_0
    [rad/s^2], the TA torques u (3, 3) and the (true) parameters; other arguments as
    ``vectoring_law``.
    """
    calJ = _calJ(J, m, p)
    out = np.empty((3, 3))
    rhs = np.empty(3)
    for i in range(3):
        drift, _ = _drift(i, R0, w0, dw0, dv0, R0i, w_rel, J, m, p, r, b_T, b_m, g)
        for k in range(3):
            rhs[k] = drift[k] + u[i, k]
        out[i] = np.linalg.solve(calJ, rhs)
    return out
