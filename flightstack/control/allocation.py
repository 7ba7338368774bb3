"""Minimum-norm thrust allocation, Section 4.3, Eqs. (39)-(40) with (A16a), (A16c), (A18).

The desired wrench [^I f_0; ^0 n_0]_d (inertial force [N], body-0 torque [N m]) is resolved into
three inertial thrust vectors F_d[i] = (^I R_i ^i f_{p,i})_d by the Moore-Penrose pseudoinverse
A# = A^T (A A^T)^-1 of the allocation matrix A (6, 9):

    A = [1 1 1; A_1 A_2 A_3],   A_i = -sgn(omega_i3) b_m ^0R_I - Theta_i ^iR_I             (A16c), (A18)
    Theta_i = ^0R_I ^IR_i S(^i p_i) - S(^0 r_i) ^0R_I ^IR_i                                  (A16a)

so that Theta_i ^iR_I = S(^0R_i p_i - r_i) ^0R_I: the torque arm of TA i is rho_i = r_i - ^0R_i p_i,
the vector from the body-0 CM to the TA's CM, and A_i = (S(rho_i) - sgn(omega_i3) b_m 1) ^0R_I.
Then q_d = F_d / |F_d| (Eq. (40a), returned in body 0) and spin_d = sqrt(|F_d| / b_T) (Eq. (40b)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["allocation_matrix", "allocate", "allocation_saturated", "F_ZERO"]

F_ZERO = 1e-9  # [N] below this a TA's thrust command counts as zero (end of Section 4.3)


@njit(cache=True)
def allocation_matrix(
    R0: np.ndarray,
    R0i: np.ndarray,
    w_spin_sign: np.ndarray,
    r: np.ndarray,
    p_hat: np.ndarray,
    b_m_hat: float,
) -> np.ndarray:
    """A (6, 9) of Eq. (A18) mapping the stacked inertial thrusts F (9,) to [^I f_0; ^0 n_0].

    R0 (3, 3) ^I R_0; R0i (3, 3, 3) ^0 R_i; w_spin_sign (3,) sgn(^i omega_i3) of each absolute
    spin; r (3, 3) row i = ^0 r_i [m]; p_hat (3,) ^i p_i [m]; b_m_hat [m].
    """
    A = np.zeros((6, 9))
    for i in range(3):
        # rho_i = r_i - ^0R_i p_i, so that -Theta_i ^iR_I = S(rho_i) ^0R_I   (A16a)
        rho0 = r[i, 0] - (R0i[i, 0, 0] * p_hat[0] + R0i[i, 0, 1] * p_hat[1] + R0i[i, 0, 2] * p_hat[2])
        rho1 = r[i, 1] - (R0i[i, 1, 0] * p_hat[0] + R0i[i, 1, 1] * p_hat[1] + R0i[i, 1, 2] * p_hat[2])
        rho2 = r[i, 2] - (R0i[i, 2, 0] * p_hat[0] + R0i[i, 2, 1] * p_hat[1] + R0i[i, 2, 2] * p_hat[2])
        sb = w_spin_sign[i] * b_m_hat
        # M = S(rho_i) - sgn b_m 1;  A_i = M ^0R_I = M R0^T   (A16c)
        M = np.array([[-sb, -rho2, rho1], [rho2, -sb, -rho0], [-rho1, rho0, -sb]])
        for a in range(3):
            A[a, 3 * i + a] = 1.0  # top block row of (A18)
            for c in range(3):
                A[3 + a, 3 * i + c] = M[a, 0] * R0[c, 0] + M[a, 1] * R0[c, 1] + M[a, 2] * R0[c, 2]
    return A


@njit(cache=True)
def _solve_spd6(G: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Solve G y = w for a symmetric positive definite G (6, 6) by Cholesky (no explicit inverse)."""
    L = np.zeros((6, 6))
    for j in range(6):
        s = G[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = G[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = w[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * y[k]
        y[i] = s / L[i, i]
    return y


@njit(cache=True)
def allocate(
    f0_d: np.ndarray,
    n0_d: np.ndarray,
    A: np.ndarray,
    R0: np.ndarray,
    q_prev: np.ndarray,
    b_T_hat: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eqs. (39), (40): minimum-norm thrusts and the TA commands they imply.

    f0_d (3,) desired force ^I f_0 [N] (inertial); n0_d (3,) desired torque ^0 n_0 [N m] (body 0);
    A (6, 9) from ``allocation_matrix``; R0 (3, 3) ^I R_0 (to express q_d in body 0);
    q_prev (3, 3) previous ^0 q_{i_d} (kept for a TA whose thrust command is zero); b_T_hat [N s^2].

    Returns F_d (3, 3), row i = (^I R_i ^i f_{p,i})_d [N] (inertial); q_d (3, 3), row i =
    ^0 q_{i_d} (unit, body 0); spin_d (3,) desired absolute spin sqrt(|F_d[i]| / b_T_hat) [rad/s].
    """
    w = np.empty(6)
    for k in range(3):
        w[k] = f0_d[k]
        w[3 + k] = n0_d[k]
    # Eq. (39): F = A^T (A A^T)^-1 w, solved rather than inverted
    G = np.zeros((6, 6))
    for a in range(6):
        for c in range(a, 6):
            s = 0.0
            for k in range(9):
                s += A[a, k] * A[c, k]
            G[a, c] = s
            G[c, a] = s
    y = _solve_spd6(G, w)
    F_d = np.empty((3, 3))
    q_d = np.empty((3, 3))
    spin_d = np.empty(3)
    for i in range(3):
        for a in range(3):
            s = 0.0
            for k in range(6):
                s += A[k, 3 * i + a] * y[k]
            F_d[i, a] = s
        n = np.sqrt(F_d[i, 0] ** 2 + F_d[i, 1] ** 2 + F_d[i, 2] ** 2)
        if n > F_ZERO:
            # Eq. (40a) in body 0: ^0 q_d = ^0R_I F_d / |F_d|
            for a in range(3):
                q_d[i, a] = (R0[0, a] * F_d[i, 0] + R0[1, a] * F_d[i, 1] + R0[2, a] * F_d[i, 2]) / n
        else:
            # zero thrust (e.g. free fall): keep the previous pointing (end of Section 4.3)
            for a in range(3):
                q_d[i, a] = q_prev[i, a]
        spin_d[i] = np.sqrt(n / b_T_hat)  # Eq. (40b)
    return F_d, q_d, spin_d


@njit(cache=True)
def allocation_saturated(F_d: np.ndarray, f_max: float) -> bool:
    """True when any TA's thrust command |F_d[i]| [N] exceeds f_max [N] (anti-windup signal)."""
    for i in range(3):
        if F_d[i, 0] ** 2 + F_d[i, 1] ** 2 + F_d[i, 2] ** 2 > f_max * f_max:
            return True
    return False
