"""Lie-group Runge-Kutta integration of the plant: RKMK4 on R^24 x SO(3)^4 (compiled).

Munthe-Kaas RK4: each attitude is written R(t_n + c h) = R_n exp(S(theta)) with
theta' = dexp^-1_theta(omega) (body-frame rates, exact dexp^-1), while positions, velocities and
angular velocities take the classical RK4 stages. Every stage re-evaluates the ground contact
and, in the gimbal option, the gimbal-axis torque map (drag is held over each step from its
start), so ``u`` is held constant in the TA frame (paper) or as gimbal-axis torques (gimbal)
across the step, as docs/architecture.md defines.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flightstack.tuple3 import dexp_inv, m_exp, m_mul, m_vec, mt_mul, mt_vec, v_cross, v_dot, v_norm, v_scale
from sim.aero import drag_kernel
from sim.dynamics import I_R, I_R0, I_W, I_W0, I_X0, N_STATE, P_R, _mat3, _vec3, accel_kernel
from sim.ground import ground_kernel, update_anchors

MODE_PAPER = 0
MODE_GIMBAL = 1
MODE_SERVO = 2  # gimbal geometry; the held axis values are PWM servo drives (see gimbal_torque)
GIMBAL_S_MIN = 0.05  # sine of the smallest propeller-to-outer-axis angle the gimbal map divides by

# stats slots
ST_ENVELOPE = 0  # paper mode: commands outside the XL430 envelope (per axis and call)
ST_GIMBAL_CLIP = 1  # gimbal mode: axis torques clipped by the XL430 envelope (per axis and stage)
ST_GIMBAL_LOCK = 2  # gimbal mode: stages evaluated nearer the lock than GIMBAL_S_MIN
ST_SATURATED = 3  # paper mode: command components clipped to Eq. (46)
N_STATS = 4


# _nrt=False on the kernels of the step that allocate nothing: numba then keeps no reference counts
# of their array arguments, which cost a third of the step (docs/measured.md, the plant's speed).
@njit(cache=True, _nrt=False)
def gimbal_torque(mp, ys, tau, act, u_out, stats, pwm=False):
    """Torque on each TA (frame i) produced by gimbal-axis torques tau (3,3), XL430-limited.

    tau[i] = [outer, inner, spin] axis torques; act (4,) = [stall torque, no-load speed,
    spin min, spin max]. The outer axis is ^0 r_i / |r_i|, the inner one a_in = q x a_o / |q x a_o|.

    ``pwm`` (MODE_SERVO): tau[i, 0:2] are the drives tau_stall d of PWM-mode servos (d the applied
    duty) and each axis gives tau_stall d - (tau_stall / omega_0) rate at its present rate, the
    XL430's torque-speed line evaluated continuously (the back-EMF damping is too stiff for the
    gimbal's inertia to be held over a 0.5 ms exchange); no further clipping.
    """
    R0 = _mat3(ys, I_R0)
    w0 = _vec3(ys, I_W0)
    for i in range(3):
        Ri = _mat3(ys, I_R + 9 * i)
        wi = _vec3(ys, I_W + 3 * i)
        R0i = mt_mul(R0, Ri)
        q = (R0i[2], R0i[5], R0i[8])
        ri = _vec3(mp, P_R + 3 * i)
        a_o = v_scale(1.0 / v_norm(ri), ri)
        cq = v_cross(q, a_o)
        s = v_norm(cq)
        if s < GIMBAL_S_MIN:
            stats[ST_GIMBAL_LOCK] += 1.0
            if s < 1e-9:
                cq = v_cross((0.0, 0.0, 1.0), a_o)
                s = v_norm(cq)
            a_in = v_scale(1.0 / s, cq)
            s = GIMBAL_S_MIN
        else:
            a_in = v_scale(1.0 / s, cq)
        # rows of B^-1 (B = [a_o, a_in, q]); det B = s
        b0 = v_cross(a_in, q)
        b1 = v_cross(q, a_o)
        b2 = v_cross(a_o, a_in)
        wrel = (m_vec(R0i, wi)[0] - w0[0], m_vec(R0i, wi)[1] - w0[1], m_vec(R0i, wi)[2] - w0[2])
        t = (tau[i, 0], tau[i, 1], tau[i, 2])
        rate_o = v_dot(b0, wrel) / s
        rate_i = v_dot(b1, wrel) / s
        if pwm:
            t0 = t[0] - act[0] * rate_o / act[1]
            t1 = t[1] - act[0] * rate_i / act[1]
        else:
            lim_o = act[0] * max(0.0, 1.0 - abs(rate_o) / act[1])
            lim_i = act[0] * max(0.0, 1.0 - abs(rate_i) / act[1])
            t0 = min(lim_o, max(-lim_o, t[0]))
            t1 = min(lim_i, max(-lim_i, t[1]))
        t2 = min(act[3], max(act[2], t[2]))
        if t0 != t[0] and not pwm:
            stats[ST_GIMBAL_CLIP] += 1.0
        if t1 != t[1] and not pwm:
            stats[ST_GIMBAL_CLIP] += 1.0
        n = ((t0 * b0[0] + t1 * b1[0] + t2 * b2[0]) / s,
             (t0 * b0[1] + t1 * b1[1] + t2 * b2[1]) / s,
             (t0 * b0[2] + t1 * b1[2] + t2 * b2[2]) / s)
        ui = mt_vec(R0i, n)
        u_out[i, 0], u_out[i, 1], u_out[i, 2] = ui[0], ui[1], ui[2]


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _derivative(mp, ys, hold, mode, act, f_user, n_user, wind, cda, arm, rho, air, feet, gp, anchors,
                ground, f_buf, n_buf, u_buf, acc, M6, b6, tw, stats):
    """Accelerations at stage state ys into acc (15,)."""
    for j in range(4):
        for a in range(3):
            f_buf[j, a] = f_user[j, a]
            n_buf[j, a] = n_user[j, a]
    if air:
        drag_kernel(mp, ys, wind, cda, arm, rho, f_buf, n_buf)
    if ground:
        ground_kernel(ys, feet, gp, anchors, f_buf, n_buf)
    if mode == MODE_GIMBAL or mode == MODE_SERVO:
        gimbal_torque(mp, ys, hold, act, u_buf, stats, mode == MODE_SERVO)
    else:
        for i in range(3):
            for a in range(3):
                u_buf[i, a] = hold[i, a]
    accel_kernel(mp, ys, u_buf, f_buf, n_buf, acc, M6, b6, tw)


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _rot_index(j):
    return I_R0 if j == 0 else I_R + 9 * (j - 1)


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _rate_index(j):
    return I_W0 if j == 0 else I_W + 3 * (j - 1)


@njit(cache=True, fastmath=True, error_model="numpy")
def rkmk4_steps(mp, y, hold, mode, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet, gp,
                anchors, ground, acc_out, u_out, stats):
    """Advance y (54,) by nsteps RKMK4 steps of dt holding ``hold`` (see module doc).

    Writes the accelerations at the final state to acc_out (15,) and the torque applied at the
    final state to u_out (3,3).
    """
    # kv is zero in the rotation slots, which no stage writes
    _rkmk4_core(mp, y, hold, mode, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet, gp,
                anchors, ground, acc_out, u_out, stats, np.empty(N_STATE), np.zeros((4, N_STATE)),
                np.zeros((4, 4, 3)), np.zeros((4, 3)), np.empty(15), np.empty((4, 3)), np.empty((4, 3)),
                np.empty((6, 6)), np.empty(6), np.empty((3, 12)), np.empty((4, 3)), np.empty((4, 3)))


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _rkmk4_core(mp, y, hold, mode, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet, gp,
                anchors, ground, acc_out, u_out, stats, ys, kv, kth, th, acc, f_buf, n_buf, M6, b6, tw,
                f_step, n_step):
    """``rkmk4_steps`` on the scratch arrays it allocates."""
    cs = (0.0, 0.5, 0.5, 1.0)
    # drag is evaluated once per step at its start and held over the step (its time scale is
    # seconds, the step 1e-4 s); the ground, stiff, is re-evaluated at every stage
    for _ in range(nsteps):
        for j in range(4):
            for a in range(3):
                f_step[j, a] = f_user[j, a]
                n_step[j, a] = n_user[j, a]
        if air:
            drag_kernel(mp, y, wind, cda, arm, rho, f_step, n_step)
        for s in range(4):
            # stage state: vector part by RK4, rotations by the exponential map
            c = cs[s] * dt
            for k in range(N_STATE):
                ys[k] = y[k] + (c * kv[s - 1, k] if s > 0 else 0.0)
            for j in range(4):
                ir = _rot_index(j)
                if s > 0:
                    th[j, 0] = c * kth[s - 1, j, 0]
                    th[j, 1] = c * kth[s - 1, j, 1]
                    th[j, 2] = c * kth[s - 1, j, 2]
                    E = m_exp((th[j, 0], th[j, 1], th[j, 2]))
                    Rs = m_mul(_mat3(y, ir), E)
                    for k in range(9):
                        ys[ir + k] = Rs[k]
                else:
                    th[j, 0] = 0.0
                    th[j, 1] = 0.0
                    th[j, 2] = 0.0
            _derivative(mp, ys, hold, mode, act, f_step, n_step, wind, cda, arm, rho, False, feet, gp,
                        anchors, ground, f_buf, n_buf, u_out, acc, M6, b6, tw, stats)
            # vector derivatives
            for a in range(3):
                kv[s, I_X0 + a] = ys[3 + a]  # x0' = v0
                kv[s, 3 + a] = acc[a]  # v0' = a0
                kv[s, I_W0 + a] = acc[3 + a]
            for k in range(9):
                kv[s, I_W + k] = acc[6 + k]
            # rotation-vector derivatives, theta' = dexp^-1_theta(omega)
            for j in range(4):
                iw = _rate_index(j)
                d = dexp_inv((th[j, 0], th[j, 1], th[j, 2]), (ys[iw], ys[iw + 1], ys[iw + 2]))
                kth[s, j, 0], kth[s, j, 1], kth[s, j, 2] = d[0], d[1], d[2]
        h6 = dt / 6.0
        for k in range(N_STATE):
            y[k] += h6 * (kv[0, k] + 2.0 * kv[1, k] + 2.0 * kv[2, k] + kv[3, k])
        for j in range(4):
            ir = _rot_index(j)
            phi = (h6 * (kth[0, j, 0] + 2.0 * kth[1, j, 0] + 2.0 * kth[2, j, 0] + kth[3, j, 0]),
                   h6 * (kth[0, j, 1] + 2.0 * kth[1, j, 1] + 2.0 * kth[2, j, 1] + kth[3, j, 1]),
                   h6 * (kth[0, j, 2] + 2.0 * kth[1, j, 2] + 2.0 * kth[2, j, 2] + kth[3, j, 2]))
            # kv is zero in the rotation slots, so y still holds R_n there
            Rn1 = m_mul(_mat3(y, ir), m_exp(phi))
            for k in range(9):
                y[ir + k] = Rn1[k]
        if ground:
            update_anchors(y, feet, gp, anchors)
    _derivative(mp, y, hold, mode, act, f_user, n_user, wind, cda, arm, rho, air, feet, gp, anchors,
                ground, f_buf, n_buf, u_out, acc_out, M6, b6, tw, stats)


@njit(cache=True, _nrt=False)
def command_hold(mp, y, u, mode, lim, act, hold, stats) -> bool:
    """What the actuators hold for command u (3,3) (row i = ^i u_i [N m]); False if u is not finite.

    paper: u clipped to Eq. (46) (lim = ActuatorLimits.as_array()), clipped components counted in
    stats[ST_SATURATED] and XL430-envelope excess in stats[ST_ENVELOPE]; gimbal: the axis torques
    tau_i = B_i^T ^0R_i u_i, B_i = [a_outer, a_inner, q_i] with the gimbal geometry of now.
    """
    for i in range(3):
        for j in range(3):
            if not np.isfinite(u[i, j]):
                return False
    if mode == MODE_PAPER:
        for i in range(3):
            for j in range(2):
                hold[i, j] = min(lim[0], max(-lim[0], u[i, j]))
            hold[i, 2] = min(lim[2], max(lim[1], u[i, 2]))
            for j in range(3):
                if hold[i, j] != u[i, j]:
                    stats[ST_SATURATED] += 1.0
        stats[ST_ENVELOPE] += envelope_violations(mp, y, hold, act)
        return True
    R0 = _mat3(y, I_R0)
    for i in range(3):
        R0i = mt_mul(R0, _mat3(y, I_R + 9 * i))
        q = (R0i[2], R0i[5], R0i[8])
        ri = _vec3(mp, P_R + 3 * i)
        a_o = v_scale(1.0 / v_norm(ri), ri)
        cq = v_cross(q, a_o)
        s = v_norm(cq)
        if s < 1e-9:
            cq = v_cross((0.0, 0.0, 1.0), a_o)
            s = v_norm(cq)
        a_in = v_scale(1.0 / s, cq)
        n = m_vec(R0i, (u[i, 0], u[i, 1], u[i, 2]))
        hold[i, 0] = v_dot(a_o, n)
        hold[i, 1] = v_dot(a_in, n)
        hold[i, 2] = v_dot(q, n)
    return True


@njit(cache=True, _nrt=False)
def envelope_violations(mp, y, u, act) -> int:
    """Paper mode: count (i, j<2) with |u_ij| above the XL430 torque at |^i omega_{i/0, j}|."""
    R0 = _mat3(y, I_R0)
    w0 = _vec3(y, I_W0)
    n = 0
    for i in range(3):
        Ri = _mat3(y, I_R + 9 * i)
        wi = _vec3(y, I_W + 3 * i)
        wr = mt_vec(Ri, m_vec(R0, w0))
        for j in range(2):
            lim = act[0] * max(0.0, 1.0 - abs(wi[j] - wr[j]) / act[1])
            if abs(u[i, j]) > lim:
                n += 1
    return n
