"""The control chain's pose group as first written in Python (before flightstack.control.step.pose_step
took it into one compiled call): the oracle the compiled call is checked against, bit for bit
(tests/test_pose.py). It composes the same laws (pose_law, allocation_matrix, allocate, the
Butterworth's step) with the Python glue and the integral observer's Python of that time, on the
arrays of a ``ControlChain`` it is given."""

from __future__ import annotations

import numpy as np

from flightstack.control.allocation import allocate, allocation_matrix, allocation_saturated
from flightstack.control.pose import POSE_FAULT_NONE, POSE_LAYOUT, PS, pose_law
from flightstack.control.step import _spin_signs


def _observer(z_hat, d_hat, e_x, e_v, e_R, e_w, psi0, dt, K_x, K_v, K_R, K_Omega, zeta, lam_x, lam_R,
              a_max, alpha_max, saturated):
    zn = np.empty(6)
    dn = np.empty(6)
    for j in range(6):
        if j < 3:
            z = K_v * e_v[j] + K_x * e_x[j]
            K, lam, lim = K_v, lam_x, a_max
        else:
            z = K_Omega * e_w[j - 3] + (K_R + psi0) * e_R[j - 3]
            K, lam, lim = K_Omega, lam_R, alpha_max
        l1 = max(0.0, 2.0 * lam - zeta)
        l2 = lam * lam / K
        eps = z - z_hat[j]
        zn[j] = z_hat[j] + dt * (-zeta * z_hat[j] + l1 * eps)
        c = d_hat[j] + dt * l2 * eps
        if saturated and abs(c) > abs(d_hat[j]):
            c = d_hat[j]
        if not (np.isfinite(c) and np.isfinite(zn[j])):
            c = d_hat[j]
            zn[j] = z if np.isfinite(z) else z_hat[j]
        dn[j] = min(lim, max(-lim, c))
    return zn, dn


class ReferencePoseGroup:
    """The pose group's state of its own (the integral observer, the last valid wrench, the [x0, v0]
    filter's start), taken from a chain at construction; ``run`` then does what ``pose_group`` did,
    on that chain's filter, shaper and allocation arrays."""

    def __init__(self, chain) -> None:
        ig = chain.pose.integral
        self.z_hat, self.d_hat, self.primed = ig.z_hat.copy(), ig.d_hat.copy(), ig.primed
        self.last = chain.pose.wrench if chain.pose._sc[PS.HAVE_LAST] else None
        self.xv_started = chain._xv_started
        self.wrench = None

    def run(self, ch, m, sp) -> None:
        G, P = ch.gains, ch.P
        w0_now = ch._sig_f._y[0:3]
        xv = np.concatenate((m.x0, m.v0))
        if self.xv_started:
            xv = ch._xv_f.step(xv)
        else:
            ch._xv_f.reset(xv)
            self.xv_started = True
        saturated = ch.alloc_saturated or ch.hold_integral
        a_I = self.d_hat.copy() if G.integral.enabled else np.zeros(6)
        f0, n0, psi0, e_x, e_v, e_R, e_w, fault = pose_law(
            xv[0:3], xv[3:6], m.R0, w0_now.copy(), sp.x, sp.v, sp.a, sp.R_d, sp.w_d, sp.dw_d, m.R0i, m.w_rel,
            ch._q_d, ch._W_d, POSE_LAYOUT.view(ch.pose._pw, "P"), G.pose.K_x, G.pose.K_v, G.pose.K_R,
            G.pose.K_Omega, G.pose.zeta, a_I)
        if fault == POSE_FAULT_NONE:
            self.last = (f0, n0)
            pg, ig = G.pose, G.integral
            if not ig.enabled:
                self.z_hat, self.d_hat, self.primed = np.zeros(6), np.zeros(6), False
            elif not self.primed:
                z = np.concatenate([pg.K_v * e_v + pg.K_x * e_x, pg.K_Omega * e_w + (pg.K_R + psi0) * e_R])
                self.z_hat, self.primed = (z if np.all(np.isfinite(z)) else np.zeros(6)), True
            else:
                self.z_hat, self.d_hat = _observer(
                    self.z_hat, self.d_hat, e_x, e_v, e_R, e_w, float(psi0), ch.pose_every * ch.dt, pg.K_x,
                    pg.K_v, pg.K_R, pg.K_Omega, pg.zeta, ig.lambda_x, ig.lambda_R, ig.a_max, ig.alpha_max,
                    bool(saturated))
        elif self.last is not None:
            f0, n0 = self.last[0].copy(), self.last[1].copy()
        self.wrench = (f0, n0)
        A = allocation_matrix(m.R0, m.R0i, _spin_signs(m.R0i, m.w_rel, w0_now), P.r, P.p, P.b_m)
        F_d, q_d, spin_d = allocate(f0, n0, A, m.R0, ch.q_prev, P.b_T)
        ch.alloc_saturated = bool(allocation_saturated(F_d, G.allocation.f_max))
        if ch.shaper.set_target(q_d, spin_d):
            ch.q_prev[:] = q_d
