"""Compiled kernels of the estimator (numba, ``cache=True``), in one module on purpose.

numba's on-disk cache keys a function on its own file only, so helpers called from another
module's kernels would not invalidate them when edited; keeping every kernel and helper of the
package here avoids stale caches. The one exception is SO(3)'s exp and log, which come from
``flightstack.geometry`` so that the whole stack has one of each: a numeric change there must
also touch this file (tests/test_geometry.py compares these kernels with their plain-Python
bodies to catch a stale cache). Scalar loops throughout: numba's small matmuls and temporaries
cost more (docs/measured.md, Costs).

Notation (docs/frames.md): ``R`` = ^I R_0 (3, 3); one joint error state (15,)
dx = [dtheta, db_g, dp, dv, db_a] with R = R_hat exp(S(dtheta)) (dtheta in body 0, right/body-frame
error), gyro bias b_g = b_g_hat + db_g and accelerometer bias b_a = b_a_hat + db_a (body 0),
position and velocity p, v (inertial) additive; its covariance P (15, 15) (``predict_cov``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from flightstack.geometry import exp_so3_into, log_so3

# status codes of imu_step
IMU_OK = 0
IMU_FIRST = 1  # first sample after a (re)start: stored, nothing propagated
IMU_INPUT_INVALID = 2  # sample refused (non-finite or beyond the sensor's range), state untouched
IMU_STATE_NONFINITE = 3  # the state became non-finite (reported; the caller raises a fault)

TWO_PI = 2.0 * math.pi


# --- SO(3) helpers (exp and log: flightstack.geometry) ----------------------------------------------


@njit(cache=True, inline="always")
def _mul_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out (3, 3) = A B (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True, inline="always")
def _renormalise(R: np.ndarray) -> None:
    """First-order re-orthonormalisation R <- R (3 1 - R^T R) / 2, in place (round-off only)."""
    T = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            T[i, j] = -(R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j])
        T[i, i] += 3.0
    O = np.empty((3, 3))
    _mul_into(R, T, O)
    for i in range(3):
        for j in range(3):
            R[i, j] = 0.5 * O[i, j]


@njit(cache=True, inline="always")
def _inv3_sym(S: np.ndarray, out: np.ndarray) -> float:
    """out = S^-1 for a symmetric (3, 3) S by the adjugate; returns det(S)."""
    c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
    c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
    det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
    if not (det > 0.0):
        return det
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[0, 1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) * inv
    out[0, 2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) * inv
    out[1, 0] = c01 * inv
    out[1, 1] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) * inv
    out[1, 2] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) * inv
    out[2, 0] = c02 * inv
    out[2, 1] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) * inv
    out[2, 2] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) * inv
    return det


# --- the joint error state and its covariance model (shared by the kernels and ``steady_state``) -----
#
# Error state dx (15,) = [dtheta (0:3), db_g (3:6), dp (6:9), dv (9:12), db_a (12:15)]: R = R_hat
# exp(S(dtheta)) (body 0), b_g = b_g_hat + db_g (gyro bias, body 0), p = p_hat + dp, v = v_hat + dv
# (inertial), b_a = b_a_hat + db_a (accelerometer bias, body 0). With the bias-corrected specific
# force f = f_m - b_a_hat and the rate w = w_m - b_g_hat (Sola 2017, Eqs. (234)-(238), body-frame
# attitude error; Farrell, "Aided Navigation", 2008, Eq. (11.51) for the loosely coupled INS):
#     dtheta_dot = -S(w) dtheta - db_g - n_w          db_g_dot = n_bg
#     dp_dot     = dv                                  db_a_dot = n_ba
#     dv_dot     = -R_hat S(f) dtheta - R_hat db_a - R_hat n_a
# The tilt enters the velocity through A = -R_hat S(f) = -S(R_hat f) R_hat: at hover a tilt error e
# is an inertial acceleration error g e3 x (R_hat e), 1.7 mm/s^2 per 0.01 deg, the same size as the
# position fix's own information about acceleration; the joint covariance lets the 100 Hz attitude
# fixes correct velocity and position through it (and the position fixes the tilt), where a separate
# position filter has to re-learn each tilt change as an unexplained acceleration.

N_ERR = 15


@njit(cache=True, inline="always")
def _phi_apply(S: np.ndarray, D: np.ndarray, Et: np.ndarray, A: np.ndarray, M: np.ndarray, dt: float) -> None:
    """D (15, 15) = Phi S for the transition of one IMU interval dt (block rows, 3 x 3 blocks):

        Phi = [[Et,          -dt 1,          0,  0,     0          ],   dtheta
               [0,            1,             0,  0,     0          ],   db_g
               [dt^2/2 A,    -dt^3/6 A,      1,  dt 1, -dt^2/2 M   ],   dp
               [dt A,        -dt^2/2 A,      0,  1,    -dt M       ],   dv
               [0,            0,             0,  0,     1          ]]   db_a

    Et = exp(S(dtheta_k))^T (the attitude increment's transpose: exp(-S(w) dt) exactly for a constant
    rate), A = -S(R_hat f) R_hat, M = R_hat over the interval: the second-order series of exp(F dt)
    with A, M held (their change over 0.5 ms is O(|w| dt) of terms that are themselves O(dt))."""
    h2 = 0.5 * dt * dt
    h3 = dt * dt * dt / 6.0
    for j in range(N_ERR):
        t0, t1, t2 = S[0, j], S[1, j], S[2, j]
        g0, g1, g2 = S[3, j], S[4, j], S[5, j]
        a0, a1, a2 = S[12, j], S[13, j], S[14, j]
        for i in range(3):
            ath = A[i, 0] * t0 + A[i, 1] * t1 + A[i, 2] * t2
            ag = A[i, 0] * g0 + A[i, 1] * g1 + A[i, 2] * g2
            ma = M[i, 0] * a0 + M[i, 1] * a1 + M[i, 2] * a2
            D[i, j] = Et[i, 0] * t0 + Et[i, 1] * t1 + Et[i, 2] * t2 - dt * S[3 + i, j]
            D[3 + i, j] = S[3 + i, j]
            D[6 + i, j] = S[6 + i, j] + dt * S[9 + i, j] + h2 * ath - h3 * ag - h2 * ma
            D[9 + i, j] = S[9 + i, j] + dt * ath - h2 * ag - dt * ma
            D[12 + i, j] = S[12 + i, j]


@njit(cache=True)
def predict_cov(
    P: np.ndarray, Et: np.ndarray, A: np.ndarray, M: np.ndarray, dt: float, q_arw: float, q_bias: float,
    q_acc: float, q_abias: float,
) -> None:
    """P (15, 15) <- Phi P Phi^T + Q in place (``_phi_apply`` for Phi).

    Q is the exact integral over dt of the four white inputs through the chains they drive, the
    rotation of the error over dt neglected (O(|w| dt) smaller): q_arw = N^2 [rad^2/s] on dtheta,
    q_bias = sigma_b^2 [rad^2/s^3] on db_g (through -db_g into dtheta), q_acc = accelerometer noise
    density^2 [m^2/s^3] on dv (isotropic, so R_hat n_a has the same covariance), q_abias =
    accelerometer bias walk density^2 [m^2/s^5] on db_a (through -R_hat db_a into dv and dp; R_hat
    R_hat^T = 1). The tilt-coupled part of the gyro noise within one interval (O(dt^3) against
    q_acc dt) is left to Phi, which carries it from the next interval on.
    """
    T = np.empty((N_ERR, N_ERR))
    U = np.empty((N_ERR, N_ERR))
    _phi_apply(P, T, Et, A, M, dt)
    for i in range(N_ERR):
        for j in range(N_ERR):
            U[i, j] = T[j, i]
    _phi_apply(U, P, Et, A, M, dt)  # Phi (Phi P)^T = Phi P Phi^T
    for i in range(N_ERR):
        for j in range(i + 1, N_ERR):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s
    d2 = dt * dt
    d3 = d2 * dt
    d4 = d3 * dt
    d5 = d4 * dt
    a = q_arw * dt + q_bias * d3 / 3.0
    c = -q_bias * d2 / 2.0
    pp = q_acc * d3 / 3.0 + q_abias * d5 / 20.0
    pv = q_acc * d2 / 2.0 + q_abias * d4 / 8.0
    vv = q_acc * dt + q_abias * d3 / 3.0
    for k in range(3):
        P[k, k] += a
        P[k, 3 + k] += c
        P[3 + k, k] += c
        P[3 + k, 3 + k] += q_bias * dt
        P[6 + k, 6 + k] += pp
        P[6 + k, 9 + k] += pv
        P[9 + k, 6 + k] += pv
        P[9 + k, 9 + k] += vv
        P[12 + k, 12 + k] += q_abias * dt
        for m in range(3):
            qpa = -q_abias * d3 / 6.0 * M[k, m]  # E[dp db_a^T] = -M q dt^3 / 6
            qva = -q_abias * d2 / 2.0 * M[k, m]
            P[6 + k, 12 + m] += qpa
            P[12 + m, 6 + k] += qpa
            P[9 + k, 12 + m] += qva
            P[12 + m, 9 + k] += qva


@njit(cache=True, inline="always")
def tilt_coupling(R: np.ndarray, F0: float, F1: float, F2: float, A: np.ndarray) -> None:
    """A (3, 3) = -S(F) R: d(R_hat exp(S(e)) f)/de at e = 0, F = R_hat f the inertial specific force."""
    for j in range(3):
        r0, r1, r2 = R[0, j], R[1, j], R[2, j]
        A[0, j] = -(F1 * r2 - F2 * r1)
        A[1, j] = -(F2 * r0 - F0 * r2)
        A[2, j] = -(F0 * r1 - F1 * r0)


# --- the 2 kHz IMU step ------------------------------------------------------------------------------


@njit(cache=True)
def imu_step(
    R: np.ndarray,
    b: np.ndarray,
    P: np.ndarray,
    nav: np.ndarray,
    prev: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    dt: float,
    par: np.ndarray,
    out: np.ndarray,
    hist_R: np.ndarray,
    hist_x: np.ndarray,
    hist_t: np.ndarray,
    slot: int,
    t: float,
) -> int:
    """Propagate attitude, gyro bias, position, velocity, accelerometer bias and their joint
    covariance from the previous IMU sample to this one.

    R (3, 3) ^I R_0; b (3,) gyro bias [rad/s]; P (15, 15) joint error covariance; nav (3, 3): column
    0 p [m], 1 v [m/s] (row = inertial axis), 2 accelerometer bias b_a [m/s^2] (row = body axis);
    prev (7,) [gyro (3), specific force (3), valid] of the previous sample (raw, body 0); gyro (3,)
    [rad/s], accel (3,) specific force [m/s^2], body 0; dt [s] since the previous sample; par (8,)
    [N^2, sigma_b^2, accel density^2, accel-bias density^2, g, renormalise, gyro range [rad/s],
    accelerometer range [m/s^2]] (a sample beyond a range is refused); out (11,) <- [w (3) = gyro -
    b_hat, gyro difference / dt (3), a (3) = R_hat (accel - b_a_hat) - g E3, trace P_theta, mean
    per-axis position variance trace(P_p) / 3]. The attitude and position after the step are
    stored in the history slot ``slot`` (hist_R (n, 3, 3), hist_x (n, 3), hist_t (n,)) with time t.

    Attitude: R_hat <- R_hat exp(S(dtheta)) with the two-sample rate algorithm
    dtheta = dt (w_{k-1} + w_k) / 2 + dt^2 / 12 w_{k-1} x w_k (trapezoid plus the second-order
    coning term; Savage, "Strapdown Inertial Navigation Integration Algorithm Design Part 1",
    JGCD 21(1), 1998, Eq. (57) for a linearly varying rate). Navigation: trapezoid of the two
    inertial accelerations R_hat (f - b_a_hat) - g E3 (docs/frames.md: gravity -g E3), the earlier one
    with the attitude and bias as they stand now (after any pose correction since that sample).
    Covariance: ``predict_cov`` with the interval's mean inertial specific force. Returns a status
    code.
    """
    for k in range(3):
        if not (abs(gyro[k]) <= par[6] and abs(accel[k]) <= par[7]):  # also refuses NaN
            return IMU_INPUT_INVALID
    g = par[4]
    w0 = gyro[0] - b[0]
    w1 = gyro[1] - b[1]
    w2 = gyro[2] - b[2]
    ba0, ba1, ba2 = nav[0, 2], nav[1, 2], nav[2, 2]
    status = IMU_OK
    if prev[6] == 0.0:
        status = IMU_FIRST
        out[3], out[4], out[5] = 0.0, 0.0, 0.0
    else:
        # the previous sample's inertial specific force, with the attitude it had (R now)
        q0, q1, q2 = prev[3] - ba0, prev[4] - ba1, prev[5] - ba2
        e0 = R[0, 0] * q0 + R[0, 1] * q1 + R[0, 2] * q2
        e1 = R[1, 0] * q0 + R[1, 1] * q1 + R[1, 2] * q2
        e2 = R[2, 0] * q0 + R[2, 1] * q1 + R[2, 2] * q2
        u0 = prev[0] - b[0]
        u1 = prev[1] - b[1]
        u2 = prev[2] - b[2]
        h = 0.5 * dt
        c12 = dt * dt / 12.0
        d0 = h * (u0 + w0) + c12 * (u1 * w2 - u2 * w1)
        d1 = h * (u1 + w1) + c12 * (u2 * w0 - u0 * w2)
        d2 = h * (u2 + w2) + c12 * (u0 * w1 - u1 * w0)
        E = np.empty((3, 3))
        exp_so3_into(d0, d1, d2, E)
        Rn = np.empty((3, 3))
        _mul_into(R, E, Rn)
        R[:, :] = Rn
        if par[5] != 0.0:
            _renormalise(R)
    # inertial specific force with the attitude at this sample
    a0, a1, a2 = accel[0] - ba0, accel[1] - ba1, accel[2] - ba2
    f0 = R[0, 0] * a0 + R[0, 1] * a1 + R[0, 2] * a2
    f1 = R[1, 0] * a0 + R[1, 1] * a1 + R[1, 2] * a2
    f2 = R[2, 0] * a0 + R[2, 1] * a1 + R[2, 2] * a2
    if status == IMU_OK:
        fm0, fm1, fm2 = 0.5 * (e0 + f0), 0.5 * (e1 + f1), 0.5 * (e2 + f2)
        am = (fm0, fm1, fm2 - g)
        for k in range(3):
            nav[k, 0] += nav[k, 1] * dt + 0.5 * am[k] * dt * dt
            nav[k, 1] += am[k] * dt
        Et = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                Et[i, j] = E[j, i]
        A = np.empty((3, 3))
        tilt_coupling(R, fm0, fm1, fm2, A)
        predict_cov(P, Et, A, R, dt, par[0], par[1], par[2], par[3])
        inv = 1.0 / dt
        out[3] = (gyro[0] - prev[0]) * inv
        out[4] = (gyro[1] - prev[1]) * inv
        out[5] = (gyro[2] - prev[2]) * inv
    prev[0], prev[1], prev[2] = gyro[0], gyro[1], gyro[2]
    prev[3], prev[4], prev[5] = accel[0], accel[1], accel[2]
    prev[6] = 1.0
    out[0], out[1], out[2] = w0, w1, w2
    out[6] = f0
    out[7] = f1
    out[8] = f2 - g
    out[9] = P[0, 0] + P[1, 1] + P[2, 2]
    out[10] = (P[6, 6] + P[7, 7] + P[8, 8]) / 3.0
    hist_R[slot] = R
    hist_x[slot, 0], hist_x[slot, 1], hist_x[slot, 2] = nav[0, 0], nav[1, 0], nav[2, 0]
    hist_t[slot] = t
    ok = True
    for i in range(3):
        ok = ok and math.isfinite(b[i]) and math.isfinite(nav[i, 0] + nav[i, 1] + nav[i, 2])
        ok = ok and math.isfinite(R[i, 0] + R[i, 1] + R[i, 2])
    for i in range(N_ERR):
        ok = ok and math.isfinite(P[i, i])
    if not ok:
        return IMU_STATE_NONFINITE
    return status


# --- motion-capture updates (100 Hz) -----------------------------------------------------------------


@njit(cache=True)
def block_update(
    R: np.ndarray, b: np.ndarray, nav: np.ndarray, P: np.ndarray, r: np.ndarray, idx: int, var: float,
    gate: float, force: bool, res: np.ndarray,
) -> bool:
    """Kalman update of the joint error state with a 3-vector residual r of the block idx (0: the
    attitude error, 6: the position), H = [0 .. 1 .. 0] selecting that block, noise var 1 [var].

    S = P_bb + var 1, gate on the NIS r^T S^-1 r <= gate (unless ``force``), K = P H^T S^-1 (15, 3),
    Joseph form P <- (1 - K H) P (1 - K H)^T + var K K^T, then the correction dx = K r goes into
    every nominal state: R_hat <- R_hat exp(S(dtheta)) with the reset P <- G P G^T,
    G = blockdiag(1 - S(dtheta) / 2, 1) (Markley 2003; Sola 2017, Eq. (287)), the others added.
    res[0] <- NIS; returns True when the update was applied.
    """
    S = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            S[i, j] = P[idx + i, idx + j]
        S[i, i] += var
    Si = np.empty((3, 3))
    det = _inv3_sym(S, Si)
    if not (det > 0.0 and math.isfinite(det)):
        res[0] = np.inf
        return False
    nis = 0.0
    for i in range(3):
        for j in range(3):
            nis += r[i] * Si[i, j] * r[j]
    res[0] = nis
    if not (nis <= gate) and not force:
        return False
    K = np.empty((N_ERR, 3))
    for i in range(N_ERR):
        for j in range(3):
            K[i, j] = P[i, idx] * Si[0, j] + P[i, idx + 1] * Si[1, j] + P[i, idx + 2] * Si[2, j]
    dx = np.empty(N_ERR)
    for i in range(N_ERR):
        dx[i] = K[i, 0] * r[0] + K[i, 1] * r[1] + K[i, 2] * r[2]
    # Joseph: T = (1 - K H) P = P - K P[idx:idx+3, :]; P = T - T[:, idx:idx+3] K^T + var K K^T
    T = np.empty((N_ERR, N_ERR))
    for i in range(N_ERR):
        for j in range(N_ERR):
            T[i, j] = P[i, j] - (K[i, 0] * P[idx, j] + K[i, 1] * P[idx + 1, j] + K[i, 2] * P[idx + 2, j])
    for i in range(N_ERR):
        for j in range(i, N_ERR):
            s = (T[i, j] - (T[i, idx] * K[j, 0] + T[i, idx + 1] * K[j, 1] + T[i, idx + 2] * K[j, 2])
                 + var * (K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1] + K[i, 2] * K[j, 2]))
            if j > i:  # (T - T H^T K^T) is symmetric only up to round-off: average the two
                s2 = (T[j, i] - (T[j, idx] * K[i, 0] + T[j, idx + 1] * K[i, 1] + T[j, idx + 2] * K[i, 2])
                      + var * (K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1] + K[i, 2] * K[j, 2]))
                s = 0.5 * (s + s2)
            P[i, j] = s
            P[j, i] = s
    # correction of the nominal state
    E = np.empty((3, 3))
    exp_so3_into(dx[0], dx[1], dx[2], E)
    Rn = np.empty((3, 3))
    _mul_into(R, E, Rn)
    R[:, :] = Rn
    for k in range(3):
        b[k] += dx[3 + k]
        nav[k, 0] += dx[6 + k]
        nav[k, 1] += dx[9 + k]
        nav[k, 2] += dx[12 + k]
    # reset: rows and columns of dtheta through G = 1 - S(dtheta / 2)
    h0, h1, h2 = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
    G = ((1.0, h2, -h1), (-h2, 1.0, h0), (h1, -h0, 1.0))
    for j in range(N_ERR):
        c0, c1, c2 = P[0, j], P[1, j], P[2, j]
        for i in range(3):
            T[i, j] = G[i][0] * c0 + G[i][1] * c1 + G[i][2] * c2
    for i in range(3):
        for j in range(3, N_ERR):
            P[i, j] = T[i, j]
            P[j, i] = T[i, j]
    for i in range(3):
        for j in range(3):
            P[i, j] = T[i, 0] * G[j][0] + T[i, 1] * G[j][1] + T[i, 2] * G[j][2]
    return True


@njit(cache=True)
def attitude_update(
    R: np.ndarray, b: np.ndarray, nav: np.ndarray, P: np.ndarray, R_meas: np.ndarray, R_ref: np.ndarray,
    var: float, gate: float, force: bool, res: np.ndarray,
) -> bool:
    """Multiplicative EKF update with an attitude measurement R_meas (3, 3) of ^I R_0.

    Residual r = log(R_ref^T R_meas) (3,) body 0, R_ref the estimate at the measurement's instant
    (R itself without latency). Measurement model R_meas = exp(S(n t)) R (Eq. (45)): the noise
    rotation vector n t has covariance sigma^2 / 3 1 about a uniform axis, and in body 0 the same
    (isotropic), so H selects dtheta and R_n = var 1 with var = sigma^2 / 3 (Markley, "Attitude
    error representations for Kalman filtering", JGCD 26(2), 2003). ``block_update`` with idx 0:
    through the joint covariance it also corrects velocity and position (the tilt they carry).

    res (4,) <- [NIS, r (3)]; returns True when the update was applied.
    """
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = R_ref[0, i] * R_meas[0, j] + R_ref[1, i] * R_meas[1, j] + R_ref[2, i] * R_meas[2, j]
    r = log_so3(M)
    res[1], res[2], res[3] = r[0], r[1], r[2]
    return block_update(R, b, nav, P, r, 0, var, gate, force, res)


@njit(cache=True)
def position_update(
    R: np.ndarray, b: np.ndarray, nav: np.ndarray, P: np.ndarray, z: np.ndarray, x_ref: np.ndarray,
    var: float, gate: float, force: bool, res: np.ndarray,
) -> bool:
    """Update with a position fix z (3,) [m], per-axis noise var [m^2]: residual y = z - x_ref
    (x_ref: the position estimate at the measurement's instant), ``block_update`` with idx 6; the
    gate is on the NIS y^T S^-1 y (chi-square, 3 dof). res (4,) <- [NIS, y (3)]; returns True when
    applied."""
    r = np.empty(3)
    for k in range(3):
        r[k] = z[k] - x_ref[k]
    res[1], res[2], res[3] = r[0], r[1], r[2]
    return block_update(R, b, nav, P, r, 6, var, gate, force, res)


# --- TA encoders: angle trackers and relative rates --------------------------------------------------


@njit(cache=True)
def encoder_step(
    trk: np.ndarray, gains: np.ndarray, G: np.ndarray, z: np.ndarray, dt: float, mode: int,
    w_rel: np.ndarray,
) -> bool:
    """Track the nine gimbal angles and map their rates to ^i omega_{i/0}.

    trk (3, 3, 3): TA i, angle j (outer, inner, spin), [angle (unwrapped) [rad], rate [rad/s],
    acceleration [rad/s^2]]; gains (3, 3): row j = steady-state Kalman gain of angle j's
    tracker (``flightstack.estimator.encoders.tracker_gain``; K[2] = 0: order 2); G (3, 3, 3)
    gimbal frames; z (3, 3) measured angles [rad] (``flightstack.model.gimbal_angles``); dt [s] since
    the previous sample; mode 0: first sample (angles stored, rates zero), 1: second (two-point
    rates), 2: track, -1: first sample with the rates already set (angles stored, rates kept).
    w_rel (3, 3) <- ^i omega_{i/0} [rad/s] (row i, frame i).

    Tracker (per angle, a posteriori): predict th + dt w + dt^2/2 a, w + dt a, a; innovation
    wrapped to (-pi, pi] (which unwraps the spin); x <- x_pred + K innovation.
    Rates -> w_rel: ^0R_i = G M G^T, M = Rx(a) Ry(b) Rz(c) (flightstack.model), so
    ^0R_i^T d/dt ^0R_i = G (M^T M_dot) G^T = S(G w_M) with the XYZ body rates
    w_M = [cb cc a_dot + sc b_dot, -cb sc a_dot + cc b_dot, sb a_dot + c_dot]  (``rate_jacobian``).
    Returns False (nothing changed) on a non-finite input.
    """
    for i in range(3):
        for j in range(3):
            if not math.isfinite(z[i, j]):
                return False
    for i in range(3):
        for j in range(3):
            zz = z[i, j]
            if mode <= 0:
                trk[i, j, 0] = zz
                if mode == 0:
                    trk[i, j, 1] = 0.0
                trk[i, j, 2] = 0.0
                continue
            th = trk[i, j, 0]
            y = zz - th
            y -= TWO_PI * math.floor(y / TWO_PI + 0.5)
            if mode == 1:
                trk[i, j, 0] = th + y
                trk[i, j, 1] = y / dt
                trk[i, j, 2] = 0.0
                continue
            w = trk[i, j, 1]
            a = trk[i, j, 2]
            thp = th + dt * w + 0.5 * dt * dt * a
            wp = w + dt * a
            y = zz - thp
            y -= TWO_PI * math.floor(y / TWO_PI + 0.5)
            trk[i, j, 0] = thp + gains[j, 0] * y
            trk[i, j, 1] = wp + gains[j, 1] * y
            trk[i, j, 2] = a + gains[j, 2] * y
        # ^i omega_{i/0} = G w_M
        ca = trk[i, 1, 0]
        cb, sb = math.cos(ca), math.sin(ca)
        cc, sc = math.cos(trk[i, 2, 0]), math.sin(trk[i, 2, 0])
        ad, bd, cd = trk[i, 0, 1], trk[i, 1, 1], trk[i, 2, 1]
        m0 = cb * cc * ad + sc * bd
        m1 = -cb * sc * ad + cc * bd
        m2 = sb * ad + cd
        for k in range(3):
            w_rel[i, k] = G[i, k, 0] * m0 + G[i, k, 1] * m1 + G[i, k, 2] * m2
    return True


# --- model-aided TA observer (b = 0) -----------------------------------------------------------------
#
# Per TA i, nominal state: Rr = ^0R_i (3, 3), om = ^i omega_i (3,) (absolute rate, frame i), kap (torque
# gain J_hat / J: J_true = J_hat / kap) and d3 (torque about ^i e3 that the
# propeller model misses, [N m]). Error state (8,): [dtheta (Rr = Rr_hat exp(S(dtheta))), dom, dkap, dd3].
# Dynamics with b = 0 (Eq. (1c); the joint force passes through the TA's CM, wind torque omitted):
#     J_hat om_dot = kap (u + n_p(om_3) + d3 e3) - om x J_hat om,   n_p = -sgn(om_3) b_m b_T om_3^2 e3
#     d/dt ^0R_i = ^0R_i S(om) - S(w0) ^0R_i                       (w_rel = om - ^iR_0 w0, Eq. (4))
# A uniform inertia error (J_hat = 1.33 J, Section 5.1.5) is exactly a torque gain: the gyroscopic
# term J^-1 (om x J om) does not change when J is scaled.

OBS_N = 8


@njit(cache=True, inline="always")
def _om_dot(om0, om1, om2, u0, u1, u2, kap, d3, J, Ji, bmbt, out):
    """out (3,) <- J^-1 (kap (u + n_p + d3 e3) - om x J om)."""
    h0 = J[0, 0] * om0 + J[0, 1] * om1 + J[0, 2] * om2
    h1 = J[1, 0] * om0 + J[1, 1] * om1 + J[1, 2] * om2
    h2 = J[2, 0] * om0 + J[2, 1] * om1 + J[2, 2] * om2
    sg = 1.0 if om2 > 0.0 else (-1.0 if om2 < 0.0 else 0.0)
    t0 = kap * u0 - (om1 * h2 - om2 * h1)
    t1 = kap * u1 - (om2 * h0 - om0 * h2)
    t2 = kap * (u2 - sg * bmbt * om2 * om2 + d3) - (om0 * h1 - om1 * h0)
    for k in range(3):
        out[k] = Ji[k, 0] * t0 + Ji[k, 1] * t1 + Ji[k, 2] * t2


@njit(cache=True)
def ta_observer_predict(
    Rr: np.ndarray, x: np.ndarray, Pt: np.ndarray, u: np.ndarray, w0a: np.ndarray, w0b: np.ndarray,
    dt: float, J: np.ndarray, Ji: np.ndarray, bmbt: float, q: np.ndarray, nsub: int,
) -> None:
    """Propagate the three TA observers over dt [s] with the torques u (3, 3) held in frame i.

    Rr (3, 3, 3) ^0R_i; x (3, 5) [om (3) [rad/s], kap, d3 [N m]]; Pt (3, 8, 8); w0a, w0b (3,) body
    rate at the start and end [rad/s]; J, Ji (3, 3) J_hat and its inverse; bmbt = b_m_hat b_T_hat;
    q (3,) [torque noise density^2 [N^2 m^2 s], kap walk density^2 [1/s], d3 walk density^2
    [N^2 m^2/s]]. Nominal: nsub RK4 substeps for om and exact exponential steps for Rr at the
    substep's midpoint rates, R <- exp(-S(w0) h) R exp(S(om) h) (exact for constant rates).
    Covariance: one step Phi = 1 + F dt + (F dt)^2 / 2 with F at the start (|om_3| dt = 0.37 at
    hover spin: the truncation is ~1 % of a term that only shapes the gains). A non-finite command
    counts as zero torque.
    """
    h = dt / nsub
    k1 = np.empty(3)
    k2 = np.empty(3)
    k3 = np.empty(3)
    k4 = np.empty(3)
    E = np.empty((3, 3))
    T = np.empty((3, 3))
    M = np.empty((3, 3))
    F = np.zeros((OBS_N, OBS_N))
    Phi = np.empty((OBS_N, OBS_N))
    TP = np.empty((OBS_N, OBS_N))
    JJ = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            JJ[a, b] = Ji[a, 0] * Ji[b, 0] + Ji[a, 1] * Ji[b, 1] + Ji[a, 2] * Ji[b, 2]
    for i in range(3):
        u0, u1, u2 = u[i, 0], u[i, 1], u[i, 2]
        if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)):
            u0, u1, u2 = 0.0, 0.0, 0.0
        om0, om1, om2 = x[i, 0], x[i, 1], x[i, 2]
        kap, d3 = x[i, 3], x[i, 4]
        # --- covariance (Jacobians at the start) ---
        # dtheta_dot = -S(om) dtheta + dom
        F[0, 1], F[0, 2] = om2, -om1
        F[1, 0], F[1, 2] = -om2, om0
        F[2, 0], F[2, 1] = om1, -om0
        F[0, 3], F[1, 4], F[2, 5] = 1.0, 1.0, 1.0
        # dom_dot = Ji (S(J om) - S(om) J + kap dn_p/dom) dom + Ji tau dkap + kap Ji e3 dd3
        h0 = J[0, 0] * om0 + J[0, 1] * om1 + J[0, 2] * om2
        h1 = J[1, 0] * om0 + J[1, 1] * om1 + J[1, 2] * om2
        h2 = J[2, 0] * om0 + J[2, 1] * om1 + J[2, 2] * om2
        Sh = ((0.0, -h2, h1), (h2, 0.0, -h0), (-h1, h0, 0.0))
        So = ((0.0, -om2, om1), (om2, 0.0, -om0), (-om1, om0, 0.0))
        for a in range(3):
            for b in range(3):
                M[a, b] = Sh[a][b] - (So[a][0] * J[0, b] + So[a][1] * J[1, b] + So[a][2] * J[2, b])
        M[2, 2] -= kap * 2.0 * bmbt * abs(om2)
        sg = 1.0 if om2 > 0.0 else (-1.0 if om2 < 0.0 else 0.0)
        tau2 = u2 - sg * bmbt * om2 * om2 + d3
        for a in range(3):
            for b in range(3):
                F[3 + a, 3 + b] = Ji[a, 0] * M[0, b] + Ji[a, 1] * M[1, b] + Ji[a, 2] * M[2, b]
            F[3 + a, 6] = Ji[a, 0] * u0 + Ji[a, 1] * u1 + Ji[a, 2] * tau2
            F[3 + a, 7] = kap * Ji[a, 2]
        # Phi = 1 + F dt + (F dt)^2 / 2; rows 6, 7 of F are zero (Phi's are identity rows)
        for a in range(6):
            for b in range(OBS_N):
                acc = 0.0
                for c in range(6):
                    acc += F[a, c] * F[c, b]
                Phi[a, b] = F[a, b] * dt + 0.5 * dt * dt * acc
            Phi[a, a] += 1.0
        for a in range(6, OBS_N):
            for b in range(OBS_N):
                Phi[a, b] = 1.0 if a == b else 0.0
        for a in range(6):
            for b in range(OBS_N):
                acc = 0.0
                for c in range(OBS_N):
                    acc += Phi[a, c] * Pt[i, c, b]
                TP[a, b] = acc
        for a in range(6, OBS_N):
            for b in range(OBS_N):
                TP[a, b] = Pt[i, a, b]
        for a in range(OBS_N):
            for b in range(a, OBS_N):
                if b < 6:
                    acc = 0.0
                    for c in range(OBS_N):
                        acc += TP[a, c] * Phi[b, c]
                else:
                    acc = TP[a, b]
                Pt[i, a, b] = acc
        # process noise: torque (through J^-1), kap and d3 walks
        for a in range(3):
            for b in range(a, 3):
                Pt[i, 3 + a, 3 + b] += q[0] * dt * JJ[a, b]
        Pt[i, 6, 6] += q[1] * dt
        Pt[i, 7, 7] += q[2] * dt
        for a in range(OBS_N):
            for b in range(a + 1, OBS_N):
                Pt[i, b, a] = Pt[i, a, b]
        # --- nominal: RK4 on om, exponential steps on Rr ---
        for s in range(nsub):
            om0, om1, om2 = x[i, 0], x[i, 1], x[i, 2]
            _om_dot(om0, om1, om2, u0, u1, u2, kap, d3, J, Ji, bmbt, k1)
            _om_dot(om0 + 0.5 * h * k1[0], om1 + 0.5 * h * k1[1], om2 + 0.5 * h * k1[2],
                    u0, u1, u2, kap, d3, J, Ji, bmbt, k2)
            _om_dot(om0 + 0.5 * h * k2[0], om1 + 0.5 * h * k2[1], om2 + 0.5 * h * k2[2],
                    u0, u1, u2, kap, d3, J, Ji, bmbt, k3)
            _om_dot(om0 + h * k3[0], om1 + h * k3[1], om2 + h * k3[2], u0, u1, u2, kap, d3, J, Ji, bmbt, k4)
            n0 = om0 + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            n1 = om1 + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            n2 = om2 + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            # R <- exp(-S(w0) h) R exp(S(om) h), midpoint rates with the coning term
            fa = (s + 0.5) / nsub
            c12 = h * h / 12.0
            p0 = 0.5 * h * (om0 + n0) + c12 * (om1 * n2 - om2 * n1)
            p1 = 0.5 * h * (om1 + n1) + c12 * (om2 * n0 - om0 * n2)
            p2 = 0.5 * h * (om2 + n2) + c12 * (om0 * n1 - om1 * n0)
            exp_so3_into(p0, p1, p2, E)
            _mul_into(Rr[i], E, T)
            w00 = w0a[0] + fa * (w0b[0] - w0a[0])
            w01 = w0a[1] + fa * (w0b[1] - w0a[1])
            w02 = w0a[2] + fa * (w0b[2] - w0a[2])
            exp_so3_into(-h * w00, -h * w01, -h * w02, E)
            _mul_into(E, T, Rr[i])
            x[i, 0], x[i, 1], x[i, 2] = n0, n1, n2
        _renormalise(Rr[i])


@njit(cache=True)
def ta_observer_update(
    Rr: np.ndarray, x: np.ndarray, Pt: np.ndarray, R_meas: np.ndarray, angles: np.ndarray,
    G: np.ndarray, var_q: float, w0: np.ndarray, w_rel: np.ndarray, res: np.ndarray,
    kap_min: float, kap_max: float,
) -> None:
    """Update the three TA observers with the encoders' ^0R_i R_meas (3, 3, 3) and angles (3, 3).

    Residual log(Rr_hat^T R_meas) (frame i); its noise is the quantisation of the three angles
    mapped to frame i: Sigma = var_q (G Je)(G Je)^T, Je the rate Jacobian at the measured angles
    (R(ang + da) = R(ang) exp(S(G Je da))). Then w_rel (3, 3) <- om - ^iR_0 w0 (w0 (3,) body rate
    now). res (3,) <- the NIS per TA. The torque gain is kept in [kap_min, kap_max].
    """
    Mm = np.empty((3, 3))
    S = np.empty((3, 3))
    Si = np.empty((3, 3))
    K = np.empty((OBS_N, 3))
    A = np.empty((OBS_N, OBS_N))
    T = np.empty((OBS_N, OBS_N))
    E = np.empty((3, 3))
    Rn = np.empty((3, 3))
    GJ = np.empty((3, 3))
    dx = np.empty(OBS_N)
    for i in range(3):
        for a in range(3):
            for b in range(3):
                Mm[a, b] = (Rr[i, 0, a] * R_meas[i, 0, b] + Rr[i, 1, a] * R_meas[i, 1, b]
                            + Rr[i, 2, a] * R_meas[i, 2, b])
        r = log_so3(Mm)
        cb, sb = math.cos(angles[i, 1]), math.sin(angles[i, 1])
        cc, sc = math.cos(angles[i, 2]), math.sin(angles[i, 2])
        Je = ((cb * cc, sc, 0.0), (-cb * sc, cc, 0.0), (sb, 0.0, 1.0))
        for a in range(3):
            for b in range(3):
                GJ[a, b] = G[i, a, 0] * Je[0][b] + G[i, a, 1] * Je[1][b] + G[i, a, 2] * Je[2][b]
        for a in range(3):
            for b in range(3):
                gg = GJ[a, 0] * GJ[b, 0] + GJ[a, 1] * GJ[b, 1] + GJ[a, 2] * GJ[b, 2]
                S[a, b] = Pt[i, a, b] + var_q * gg
        det = _inv3_sym(S, Si)
        if not (det > 0.0 and math.isfinite(det)):
            res[i] = np.inf
            continue
        nis = 0.0
        for a in range(3):
            for b in range(3):
                nis += r[a] * Si[a, b] * r[b]
        res[i] = nis
        for a in range(OBS_N):
            for b in range(3):
                K[a, b] = Pt[i, a, 0] * Si[0, b] + Pt[i, a, 1] * Si[1, b] + Pt[i, a, 2] * Si[2, b]
        for a in range(OBS_N):
            dx[a] = K[a, 0] * r[0] + K[a, 1] * r[1] + K[a, 2] * r[2]
        # P <- (1 - K H) P (1 - K H)^T + K Sigma K^T with Sigma = S - P_thth (simple form here:
        # P <- (1 - K H) P, symmetrised; the gain is optimal, so the two agree)
        for a in range(OBS_N):
            for b in range(OBS_N):
                kp = K[a, 0] * Pt[i, 0, b] + K[a, 1] * Pt[i, 1, b] + K[a, 2] * Pt[i, 2, b]
                A[a, b] = Pt[i, a, b] - kp
        for a in range(OBS_N):
            for b in range(a, OBS_N):
                v = 0.5 * (A[a, b] + A[b, a])
                T[a, b] = v
                T[b, a] = v
        for a in range(OBS_N):
            for b in range(OBS_N):
                Pt[i, a, b] = T[a, b]
        exp_so3_into(dx[0], dx[1], dx[2], E)
        _mul_into(Rr[i], E, Rn)
        Rr[i] = Rn
        for k in range(5):
            x[i, k] += dx[3 + k]
        x[i, 3] = min(kap_max, max(kap_min, x[i, 3]))
        # w_rel = om - ^iR_0 w0
        for k in range(3):
            w_rel[i, k] = x[i, k] - (Rr[i, 0, k] * w0[0] + Rr[i, 1, k] * w0[1] + Rr[i, 2, k] * w0[2])


# --- the per-sample encoder step and the state snapshot ---------------------------------------------


@njit(cache=True)
def encoder_sample(
    trk: np.ndarray, gains: np.ndarray, G: np.ndarray, R0i: np.ndarray, angles: np.ndarray, dt: float,
    mode: int, w_rel_kin: np.ndarray, R0i_store: np.ndarray, observe: bool, obs_R: np.ndarray,
    obs_x: np.ndarray, obs_P: np.ndarray, u: np.ndarray, w0a: np.ndarray, w0b: np.ndarray,
    J: np.ndarray, Ji: np.ndarray, bmbt: float, q: np.ndarray, nsub: int, var_q: float,
    w_rel: np.ndarray, res: np.ndarray, kap_min: float, kap_max: float,
) -> bool:
    """One encoder sample: the trackers (``encoder_step``), then either the TA observers
    (``ta_observer_predict`` over dt with u, ``ta_observer_update``; observe = True) or w_rel from
    the trackers. R0i (3, 3, 3) is stored in R0i_store. Returns False (nothing changed) on a
    non-finite input."""
    for i in range(3):
        for a in range(3):
            for b in range(3):
                if not math.isfinite(R0i[i, a, b]):
                    return False
    if not encoder_step(trk, gains, G, angles, dt, mode, w_rel_kin):
        return False
    R0i_store[:, :, :] = R0i
    if observe:
        ta_observer_predict(obs_R, obs_x, obs_P, u, w0a, w0b, dt, J, Ji, bmbt, q, nsub)
        ta_observer_update(obs_R, obs_x, obs_P, R0i, angles, G, var_q, w0b, w_rel, res, kap_min, kap_max)
    else:
        w_rel[:, :] = w_rel_kin
    return True


STATE_SIZE = 87


@njit(cache=True)
def pack_state_into(
    R: np.ndarray, b: np.ndarray, nav: np.ndarray, sig: np.ndarray, R0i: np.ndarray, w_rel: np.ndarray,
    trk: np.ndarray, obs_x: np.ndarray, out: np.ndarray,
) -> None:
    """The flat snapshot (87,) of the estimate into out: x0, v0 (3 each), R0 (9), w0, dw0, dv0, gyro bias
    (3 each), R0i (27), w_rel (9), accelerometer bias (3, body 0), gimbal angles (9), gimbal rates (9),
    TA torque gains (3)."""
    for k in range(3):
        out[k] = nav[k, 0]
        out[3 + k] = nav[k, 1]
        out[24 + k] = b[k]
        out[63 + k] = nav[k, 2]
        out[84 + k] = obs_x[k, 3]
        for j in range(3):
            out[6 + 3 * k + j] = R[k, j]
            out[15 + 3 * k + j] = sig[k, j]
            out[54 + 3 * k + j] = w_rel[k, j]
            out[66 + 3 * k + j] = trk[k, j, 0]
            out[75 + 3 * k + j] = trk[k, j, 1]
            for m in range(3):
                out[27 + 9 * k + 3 * j + m] = R0i[k, j, m]
