"""The control chain's packed state and its compiled vectoring step.

``ControlChain`` keeps everything its vectoring rate group touches (Section 5.1.2's filter, the q_d
shaper, the delay compensation's predictor, the hat parameters and gains of Eq. (28a), the Eq. (46)
limits, the outputs) as views of one workspace (flightstack.workspace); ``vectoring_step`` runs
the group over it in one compiled call, which the flight stack's 2 kHz step composes with the
estimator's (flightstack.runtime.fastpath). Only the command history of the predictor (its length
follows the compensated delay), the saturation flags (bool) and the faults (int) are arrays of
their own.
"""

from __future__ import annotations

import enum

import numpy as np
from numba import njit

from flightstack.butterworth import Butterworth2, _bw_reset, _bw_step
from flightstack.control.allocation import allocate, allocation_matrix, allocation_saturated
from flightstack.control.filters import SHAPER_LAYOUT, _set_target, _shaper_step
from flightstack.control.pose import POSE_LAYOUT, pose_update
from flightstack.control.prediction import PREDICTOR_LAYOUT, acting_command, predict_ta_states
from flightstack.control.vectoring import vectoring_law
from flightstack.model import saturate
from flightstack.workspace import Layout

__all__ = ["C", "CHAIN_LAYOUT", "pose_step", "vectoring_step", "acting_into", "_vectoring_group",
           "_spin_signs"]


class C(enum.IntEnum):
    """Indices of the chain workspace's scalars ``sc`` (an IntEnum: numba compiles them in)."""

    K = 0  # vectoring periods since the last reset
    HAVE_PREV = 1  # a previous gyro sample for w0_dot
    SAMPLES = 2
    SATURATION_COUNT = 3  # periods with a saturated command
    ALLOC_SATURATED = 4  # the allocation (or a later command) saturated since the last pose update
    DT = 5
    M = 6
    B_T = 7
    B_M = 8
    G = 9
    K_Q = 10
    K_W = 11
    GAMMA = 12
    XV_STARTED = 13  # the pose group's [x0, v0] filter started (its first sample after a reset)
    F_MAX = 14  # [N] a TA's thrust above which the allocation counts as saturated (anti-windup)
    HOLD_STEPS = 15  # vectoring periods the shaper's first-order hold spans (one pose period)
    HOLD_INTEGRAL = 16  # the integral action may only unwind (on the ground)
    POSE_DT = 17  # [s] the pose period


N_SC = 18

CHAIN_LAYOUT = Layout(
    ("sc", N_SC), ("gyro_prev", 3), ("gE3", 3), ("sig_x", 9), ("sig_bw", Butterworth2.state_size(9)),
    ("shaper", SHAPER_LAYOUT.size), ("predictor", PREDICTOR_LAYOUT.size), ("q_d", (3, 3)), ("W_d", (3, 3)),
    ("dW_d", (3, 3)), ("J", (3, 3)), ("p", 3), ("r", (3, 3)), ("lim", 3), ("u", (3, 3)), ("u_raw", (3, 3)),
    ("psi", 3),
    # the pose group's: the pose controller's own workspace, the [x0, v0] Butterworth at the pose rate,
    # the allocation's previous pointing (kept for a TA with no thrust) and its latest output
    ("pose", POSE_LAYOUT.size), ("xv_bw", Butterworth2.state_size(6)), ("xv", 6), ("q_prev", (3, 3)),
    ("q_a", (3, 3)), ("spin_a", 3),
)
(_SC, _GP, _GE3, _SX, _BW, _SH, _PR, _QD, _WD, _DWD, _J, _P, _R, _LIM, _U, _URAW, _PSI, _PO, _XB, _XV, _QP,
 _QA, _SA) = (CHAIN_LAYOUT.offset(n) for n in CHAIN_LAYOUT.spans)
_PO_N, _PO_F0, _PO_N0 = POSE_LAYOUT.size, POSE_LAYOUT.offset("f0"), POSE_LAYOUT.offset("n0")
_SHL, _PRL = SHAPER_LAYOUT, PREDICTOR_LAYOUT
# the parts of the shaper's and the predictor's workspaces, inside the chain's
(_SH_Q, _SH_W, _SH_SPIN, _SH_SRATE, _SH_QT, _SH_WT, _SH_ST, _SH_QE, _SH_SE, _SH_LEFT, _SH_PAR) = (
    _SH + _SHL.offset(n) for n in _SHL.spans)
(_PR_SC, _PR_J, _PR_JI, _PR_RP, _PR_XP, _PR_PS, _PR_Q0, _PR_WP, _PR_UM) = (
    _PR + _PRL.offset(n) for n in _PRL.spans)


@njit(cache=True)
def _group(cw, sat, fault, gyro, accel, R0, R0i, w_rel, aligning):
    """``_vectoring_group`` over the chain's workspace, then the arming alignment's stopped spin."""
    sc = cw[_SC:_SC + N_SC]
    bw = cw[_BW:_BW + 32]
    par = cw[_SH_PAR:_SH_PAR + 4]
    n = _vectoring_group(
        gyro, accel, R0, R0i, w_rel, cw[_GP:_GP + 3], sc[C.HAVE_PREV] != 0.0, cw[_GE3:_GE3 + 3], sc[C.DT],
        cw[_SX:_SX + 9], bw[0:9], bw[9:18], bw[27:32], bw[18:27],
        cw[_SH_Q:_SH_Q + 9].reshape((3, 3)), cw[_SH_W:_SH_W + 9].reshape((3, 3)), cw[_SH_SPIN:_SH_SPIN + 3],
        cw[_SH_SRATE:_SH_SRATE + 3], cw[_SH_QT:_SH_QT + 9].reshape((3, 3)),
        cw[_SH_WT:_SH_WT + 9].reshape((3, 3)),
        cw[_SH_ST:_SH_ST + 3], cw[_SH_QE:_SH_QE + 9].reshape((3, 3)), cw[_SH_SE:_SH_SE + 3],
        cw[_SH_LEFT:_SH_LEFT + 1], par[1], par[2], par[3],
        cw[_QD:_QD + 9].reshape((3, 3)), cw[_WD:_WD + 9].reshape((3, 3)), cw[_DWD:_DWD + 9].reshape((3, 3)),
        cw[_J:_J + 9].reshape((3, 3)), sc[C.M], cw[_P:_P + 3], cw[_R:_R + 9].reshape((3, 3)), sc[C.B_T],
        sc[C.B_M], sc[C.G], sc[C.K_Q], sc[C.K_W], sc[C.GAMMA], cw[_LIM:_LIM + 3],
        cw[_U:_U + 9].reshape((3, 3)), cw[_URAW:_URAW + 9].reshape((3, 3)), cw[_PSI:_PSI + 3], sat, fault)
    if aligning:
        # the spin motors stay stopped while the gimbals align (no torque, not a saturation: the
        # tilting of a TA with J_11 != J_22 drifts its spin by ~1 rad/s, Euler's equation, and a
        # motor whose lower limit is 0 cannot brake it, Eq. (46b))
        u = cw[_U:_U + 9].reshape((3, 3))
        n = 0
        for i in range(3):
            u[i, 2] = 0.0
            sat[i, 2] = False
            for j in range(3):
                if sat[i, j]:
                    n += 1
    return n


@njit(cache=True)
def vectoring_step(cw: np.ndarray, u_hist: np.ndarray, sat: np.ndarray, fault: np.ndarray, gyro: np.ndarray,
                   accel: np.ndarray, R0: np.ndarray, R0i: np.ndarray, w_rel: np.ndarray, kap: np.ndarray,
                   aligning: bool) -> int:
    """One vectoring period (``ControlChain.vectoring_group``): Section 5.1.2's filters, the shaper,
    Eq. (28a) x3 on the TA states predicted over the compensated delay (when tau > 0,
    flightstack.control.prediction), Eq. (46); the command into the history. The shaper's target
    comes from the pose group, or while ``aligning`` from ``GimbalAlignment`` (set before). Returns
    the number of saturated command components; the command is the workspace's ``u``."""
    sc = cw[_SC:_SC + N_SC]
    ps = cw[_PR_SC:_PR_SC + 4]
    sc[C.K] += 1.0
    tau = ps[0]
    if tau > 0.0:
        R_p = cw[_PR_RP:_PR_RP + 27].reshape((3, 3, 3))
        w_rel_p = cw[_PR_WP:_PR_WP + 9].reshape((3, 3))
        predict_ta_states(R0i, w_rel, gyro, kap, u_hist, int(ps[2]), tau, ps[1],
                          cw[_PR_J:_PR_J + 9].reshape((3, 3)), cw[_PR_JI:_PR_JI + 9].reshape((3, 3)), ps[3],
                          R_p,
                          cw[_PR_XP:_PR_XP + 15].reshape((3, 5)), cw[_PR_PS:_PR_PS + 192].reshape((3, 8, 8)),
                          cw[_PR_Q0:_PR_Q0 + 3], w_rel_p)
        n = _group(cw, sat, fault, gyro, accel, R0, R_p, w_rel_p, aligning)
        head = (int(ps[2]) + 1) % u_hist.shape[0]
        ps[2] = head
        u = cw[_U:_U + 9].reshape((3, 3))
        for i in range(3):
            for j in range(3):
                u_hist[head, i, j] = u[i, j]
    else:
        n = _group(cw, sat, fault, gyro, accel, R0, R0i, w_rel, aligning)
    sc[C.HAVE_PREV] = 1.0
    sc[C.SAMPLES] += 1.0
    if n:
        sc[C.SATURATION_COUNT] += 1.0
        sc[C.ALLOC_SATURATED] = 1.0
    return n


@njit(cache=True)
def pose_step(cw: np.ndarray, x0: np.ndarray, v0: np.ndarray, R0: np.ndarray, R0i: np.ndarray,
              w_rel: np.ndarray, x_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, R_d: np.ndarray,
              w_d: np.ndarray, dw_d: np.ndarray, aligning: bool) -> bool:
    """One pose period (``ControlChain.pose_group``) over the chain's workspace: [x0, v0] through the
    pose-rate Butterworth, Eq. (37) with the integral action (flightstack.control.pose), the allocation
    of Eqs. (39)-(40) on the filtered body rate of the last vectoring period, its saturation flag, and
    the shaper's new target over the next pose period. While ``aligning`` the allocation is only left
    in ``q_a``, ``spin_a`` (the alignment's goal, set in Python). Returns False when the allocation
    gave a non-finite pointing or spin (the shaper keeps its previous target)."""
    sc = cw[_SC:_SC + N_SC]
    w0 = cw[_BW + 18:_BW + 21].copy()  # the vectoring group's filtered w0 (the Butterworth's y[0:3])
    xb = cw[_XB:_XB + 23]
    xv = cw[_XV:_XV + 6]
    for a in range(3):
        xv[a] = x0[a]
        xv[3 + a] = v0[a]
    if sc[C.XV_STARTED] != 0.0:
        _bw_step(xv, xb[0:6], xb[6:12], xb[18:23], xb[12:18])
    else:
        _bw_reset(xv, xb[0:6], xb[6:12], xb[18:23], xb[12:18])
        sc[C.XV_STARTED] = 1.0
    pw = cw[_PO:_PO + _PO_N]
    pose_update(pw, xb[12:15], xb[15:18], R0, w0, x_d, v_d, a_d, R_d, w_d, dw_d, R0i, w_rel,
                cw[_QD:_QD + 9].reshape((3, 3)), cw[_WD:_WD + 9].reshape((3, 3)), sc[C.POSE_DT],
                sc[C.ALLOC_SATURATED] != 0.0 or sc[C.HOLD_INTEGRAL] != 0.0)
    A = allocation_matrix(R0, R0i, _spin_signs(R0i, w_rel, w0), cw[_R:_R + 9].reshape((3, 3)), cw[_P:_P + 3],
                          sc[C.B_M])
    q_prev = cw[_QP:_QP + 9].reshape((3, 3))
    F_d, q_d, spin_d = allocate(pw[_PO_F0:_PO_F0 + 3], pw[_PO_N0:_PO_N0 + 3], A, R0, q_prev, sc[C.B_T])
    sc[C.ALLOC_SATURATED] = 1.0 if allocation_saturated(F_d, sc[C.F_MAX]) else 0.0
    q_a = cw[_QA:_QA + 9].reshape((3, 3))
    spin_a = cw[_SA:_SA + 3]
    finite = True
    for i in range(3):
        spin_a[i] = spin_d[i]
        finite = finite and np.isfinite(spin_d[i])
        for a in range(3):
            q_a[i, a] = q_d[i, a]
            finite = finite and np.isfinite(q_d[i, a])
    if aligning:
        return finite
    # the shaper's target: reached over the coming pose period by its first-order hold, with no
    # feed-forward rate (QdShaper.set_target)
    ok = _set_target(q_d, spin_d, cw[_SH_QE:_SH_QE + 9].reshape((3, 3)), cw[_SH_SE:_SH_SE + 3])
    cw[_SH_LEFT] = sc[C.HOLD_STEPS]
    for k in range(9):
        cw[_SH_WT + k] = 0.0
    if ok:
        for i in range(3):
            for a in range(3):
                q_prev[i, a] = q_d[i, a]
    return ok


@njit(cache=True)
def acting_into(cw: np.ndarray, u_hist: np.ndarray, out: np.ndarray) -> None:
    """The torque acting on the TAs over the coming period into out (3, 3) (``ControlChain.u_acting``):
    the last command, or with a compensated delay the mean of the commands sent earlier that act then."""
    ps = cw[_PR_SC:_PR_SC + 4]
    if ps[0] <= 0.0:
        src = cw[_U:_U + 9].reshape((3, 3))
    else:
        src = acting_command(u_hist, int(ps[2]), ps[0], ps[1], cw[_PR_UM:_PR_UM + 9].reshape((3, 3)))
    for i in range(3):
        for j in range(3):
            out[i, j] = src[i, j]


@njit(cache=True)
def _vectoring_group(gyro, accel, R0, R0i, w_rel, gyro_prev, have_prev, gE3, dt, x, z1, z2, c, y,
                     sq, sw, ssig, sdsig, sq_t, sw_t, ssig_t, sq_e, ssig_e, sleft, wn, wn_s, slew, q_d, W_d,
                     dW_d, J, m, p, r, b_T, b_m, g, k_q, k_w, gamma, lim, u, u_raw, psi, sat, fault):
    """The vectoring rate group in one compiled call: Section 5.1.2's Butterworth on
    [w0, w0_dot, v0_dot], the q_d shaper, Eq. (28a) for the three TAs and Eq. (46).

    Writes u, u_raw (3,3), psi (3,), sat (3,3) bool, fault (3,) in place; returns the number of
    saturated command components."""
    for a in range(3):
        x[a] = gyro[a]
        x[3 + a] = (gyro[a] - gyro_prev[a]) / dt if have_prev else 0.0
        x[6 + a] = R0[a, 0] * accel[0] + R0[a, 1] * accel[1] + R0[a, 2] * accel[2] - gE3[a]
        gyro_prev[a] = gyro[a]
    _bw_step(x, z1, z2, c, y)
    w0 = y[0:3].copy()
    dw0 = y[3:6].copy()
    dv0 = y[6:9].copy()
    _shaper_step(sq, sw, ssig, sdsig, sq_t, sw_t, ssig_t, sq_e, ssig_e, sleft, w0, dw0, dt, wn, wn_s, slew,
                 q_d, W_d, dW_d)
    ur, ps, _, _, fl = vectoring_law(R0, w0, dw0, dv0, R0i, w_rel, q_d, W_d, dW_d, J, m, p, r,
                                     b_T, b_m, g, k_q, k_w, gamma)
    us, st = saturate(ur, lim)
    n = 0
    for i in range(3):
        psi[i] = ps[i]
        fault[i] = fl[i]
        for j in range(3):
            u_raw[i, j] = ur[i, j]
            u[i, j] = us[i, j]
            sat[i, j] = st[i, j]
            if st[i, j]:
                n += 1
    return n


@njit(cache=True)
def _spin_signs(R0i, w_rel, w0):
    """(3,) sgn(^i omega_i3), the absolute spin of each TA: w_rel[i, 2] + (^iR_0 w0)_3."""
    out = np.empty(3)
    for i in range(3):
        s = w_rel[i, 2] + R0i[i, 0, 2] * w0[0] + R0i[i, 1, 2] * w0[1] + R0i[i, 2, 2] * w0[2]
        out[i] = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    return out
