"""The q_d reference shaper of the control laws (Section 5.1.2; docs/measured.md).

``QdShaper``: a critically damped 2nd-order reference model on S^2 per TA between the allocation
(500 Hz) and the vectoring law (2 kHz). The allocation's q_d is shaped, not lagged through a
filter: the shaper's own rate and acceleration are fed forward as W_d and dW_d, so the vectoring
law is asked for a smooth trajectory it can follow (each degree of pointing lag costs ~0.56 N m
of gimbal torque), and the body-attitude noise that jitters the allocation's q_d is attenuated.
The paper's Butterworth low-pass, which the estimator shares, is flightstack.butterworth.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from flightstack.workspace import Layout, ScalarField

__all__ = ["QdShaper"]


@njit(cache=True)
def _shaper_step(
    q, w, sig, dsig, q_t, w_t, sig_t, q_e, sig_e, left, w0, dw0, dt, wn, wn_s, slew, out_q, out_W, out_dW
):
    """One 2 kHz step of the three S^2 reference models; outputs at the current time, then advance.

    q (3, 3) unit, w (3, 3) angular rate perpendicular to q [rad/s], sig (3,) absolute spin, dsig
    (3,) its rate; *_t the targets, first moved towards the allocation's (q_e, sig_e) by the hold
    (``_hold_step``, left (1,) int64 steps to go); w0, dw0 (3,) body-0 rate and acceleration.
    """
    _hold_step(q_t, sig_t, q_e, sig_e, left)
    for i in range(3):
        q0, q1, q2 = q[i, 0], q[i, 1], q[i, 2]
        t0, t1, t2 = q_t[i, 0], q_t[i, 1], q_t[i, 2]
        # rotation vector e taking q to q_t (perpendicular to q)
        c0 = q1 * t2 - q2 * t1
        c1 = q2 * t0 - q0 * t2
        c2 = q0 * t1 - q1 * t0
        sn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        cs = q0 * t0 + q1 * t1 + q2 * t2
        ang = math.atan2(sn, cs)
        if sn > 1e-12:
            f = ang / sn
            e0, e1, e2 = f * c0, f * c1, f * c2
        elif cs < 0.0:
            # antipodal target: turn about a fixed axis perpendicular to q
            ax0, ax1, ax2 = (1.0, 0.0, 0.0) if abs(q0) < 0.9 else (0.0, 1.0, 0.0)
            d = ax0 * q0 + ax1 * q1 + ax2 * q2
            ax0, ax1, ax2 = ax0 - d * q0, ax1 - d * q1, ax2 - d * q2
            na = math.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
            e0, e1, e2 = math.pi * ax0 / na, math.pi * ax1 / na, math.pi * ax2 / na
        else:
            e0, e1, e2 = 0.0, 0.0, 0.0
        # target rate projected on the tangent plane at q
        d = w_t[i, 0] * q0 + w_t[i, 1] * q1 + w_t[i, 2] * q2
        v0, v1, v2 = w_t[i, 0] - d * q0, w_t[i, 1] - d * q1, w_t[i, 2] - d * q2
        # critically damped 2nd order: alpha = wn^2 e + 2 wn (w_t - w)
        a0 = wn * wn * e0 + 2.0 * wn * (v0 - w[i, 0])
        a1 = wn * wn * e1 + 2.0 * wn * (v1 - w[i, 1])
        a2 = wn * wn * e2 + 2.0 * wn * (v2 - w[i, 2])
        # spin: critically damped 2nd order with the rate limited to +-slew
        ds_dot = wn_s * wn_s * (sig_t[i] - sig[i]) - 2.0 * wn_s * dsig[i]
        # outputs at the current time: q_d, W_d = w + (sig - q.w0) q, dW_d = its derivative
        wx, wy, wz = w[i, 0], w[i, 1], w[i, 2]
        qd0 = wy * q2 - wz * q1  # q_dot = w x q
        qd1 = wz * q0 - wx * q2
        qd2 = wx * q1 - wy * q0
        qw0 = q0 * w0[0] + q1 * w0[1] + q2 * w0[2]
        rel = sig[i] - qw0  # relative spin along q, Eq. (22c)
        rel_dot = dsig[i] - (qd0 * w0[0] + qd1 * w0[1] + qd2 * w0[2])
        rel_dot -= q0 * dw0[0] + q1 * dw0[1] + q2 * dw0[2]
        out_q[i, 0], out_q[i, 1], out_q[i, 2] = q0, q1, q2
        out_W[i, 0] = wx + rel * q0
        out_W[i, 1] = wy + rel * q1
        out_W[i, 2] = wz + rel * q2
        out_dW[i, 0] = a0 + rel_dot * q0 + rel * qd0
        out_dW[i, 1] = a1 + rel_dot * q1 + rel * qd1
        out_dW[i, 2] = a2 + rel_dot * q2 + rel * qd2
        # advance: q by the midpoint rate (exact rotation), w by alpha, re-projected on the new plane
        m0 = wx + 0.5 * dt * a0
        m1 = wy + 0.5 * dt * a1
        m2 = wz + 0.5 * dt * a2
        th = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2) * dt
        if th > 1e-15:
            k0, k1, k2 = m0 * dt / th, m1 * dt / th, m2 * dt / th
            s, c = math.sin(th), math.cos(th)
            kq = k0 * q0 + k1 * q1 + k2 * q2
            x0 = q0 * c + (k1 * q2 - k2 * q1) * s + k0 * kq * (1.0 - c)
            x1 = q1 * c + (k2 * q0 - k0 * q2) * s + k1 * kq * (1.0 - c)
            x2 = q2 * c + (k0 * q1 - k1 * q0) * s + k2 * kq * (1.0 - c)
        else:
            x0, x1, x2 = q0, q1, q2
        nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
        n0, n1, n2 = wx + dt * a0, wy + dt * a1, wz + dt * a2
        d = n0 * x0 + n1 * x1 + n2 * x2
        q[i, 0], q[i, 1], q[i, 2] = x0, x1, x2
        w[i, 0], w[i, 1], w[i, 2] = n0 - d * x0, n1 - d * x1, n2 - d * x2
        nd = min(slew, max(-slew, dsig[i] + dt * ds_dot))
        sig[i] += 0.5 * dt * (dsig[i] + nd)
        dsig[i] = nd


@njit(cache=True)
def _hold_step(q_t, sig_t, q_e, sig_e, left) -> None:
    """The first-order hold between two allocations: each target turns towards the allocation's
    (q_e, sig_e) by 1 / left[0] of what remains, about their common normal (equal steps along the
    geodesic; the last one lands on q_e exactly), then left[0] -= 1. Nothing when left[0] <= 0;
    a target antipodal to q_t (no unique geodesic) is taken at once."""
    n = left[0]
    if n <= 0:
        return
    for i in range(3):
        t0, t1, t2 = q_t[i, 0], q_t[i, 1], q_t[i, 2]
        e0, e1, e2 = q_e[i, 0], q_e[i, 1], q_e[i, 2]
        c0 = t1 * e2 - t2 * e1
        c1 = t2 * e0 - t0 * e2
        c2 = t0 * e1 - t1 * e0
        sn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        cs = t0 * e0 + t1 * e1 + t2 * e2
        if n == 1 or (sn <= 1e-12 and cs < 0.0):
            q_t[i, 0], q_t[i, 1], q_t[i, 2] = e0, e1, e2
        elif sn > 1e-12:
            th = math.atan2(sn, cs) / n
            k0, k1, k2 = c0 / sn, c1 / sn, c2 / sn  # perpendicular to q_t: q_t cos + (k x q_t) sin
            s, c = math.sin(th), math.cos(th)
            x0 = t0 * c + (k1 * t2 - k2 * t1) * s
            x1 = t1 * c + (k2 * t0 - k0 * t2) * s
            x2 = t2 * c + (k0 * t1 - k1 * t0) * s
            nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            q_t[i, 0], q_t[i, 1], q_t[i, 2] = x0 / nx, x1 / nx, x2 / nx
        sig_t[i] = sig_e[i] if n == 1 else sig_t[i] + (sig_e[i] - sig_t[i]) / n
    left[0] = n - 1


@njit(cache=True)
def _set_target(q_t, spin_t, q_store, spin_store) -> bool:
    ok = True
    for i in range(3):
        n = math.sqrt(q_t[i, 0] ** 2 + q_t[i, 1] ** 2 + q_t[i, 2] ** 2)
        if np.isfinite(n) and n > 1e-9 and np.isfinite(spin_t[i]):
            for k in range(3):
                q_store[i, k] = q_t[i, k] / n
            spin_store[i] = spin_t[i]
        else:
            ok = False
    return ok


# the shaper's workspace (QdShaper's ``buf``); par = [dt, wn, wn_s, spin_slew]
SHAPER_LAYOUT = Layout(("q", (3, 3)), ("w", (3, 3)), ("spin", 3), ("spin_rate", 3), ("q_t", (3, 3)),
                       ("w_t", (3, 3)), ("spin_t", 3), ("q_e", (3, 3)), ("spin_e", 3), ("left", 1),
                       ("par", 4))


class QdShaper:
    """Per-TA critically damped 2nd-order reference model on S^2 for (q_d, W_d, dW_d).

    dt [s] the vectoring period at which ``step`` is called (1/2000 s); f_n [Hz] natural frequency
    of the pointing model (default 30 Hz); f_spin [Hz] natural frequency of the spin model
    (default 30 Hz); spin_slew [rad/s^2] limit on the shaped spin's rate (default 2000, below
    what the 0.3 N m spin motor gives, (0.3 - 0.086) / J_33 ~ 3700 rad/s^2).

    ``set_target(q_t, spin_t, w_t=None)`` at the allocation rate: q_t (3, 3) body-0 unit pointing,
    spin_t (3,) desired absolute spin [rad/s], optional w_t (3, 3) target rate in body 0 [rad/s]
    (fed forward; zero by default). ``step(w0, dw0)`` returns q_d (3, 3), W_d (3, 3) [rad/s],
    dW_d (3, 3) [rad/s^2] in body 0 at the current time, then advances by dt.

    hold_steps: the model's target reaches a new allocation over that many steps, along the geodesic
    in equal steps (a first-order hold; the chain uses its pose period, 4 vectoring periods). 1 is a
    step. A target held for a pose period and stepped at 500 Hz puts a 500 Hz sawtooth in dW_d
    (wn^2 times the step); in the spinning TA that is the 500 - 2 spin / 2 pi line beside the
    nutation line of Eq. (19) (docs/measured.md). Writing ``q_t`` directly (the arming alignment)
    must set ``left[0] = 0``.

    buf: a float64 array of ``SHAPER_LAYOUT.size`` in a module's workspace to keep the state and
    the constants (dt, wn, wn_s, spin_slew) in (flightstack.workspace); the compiled step of the
    control chain finds them there.
    """

    dt = ScalarField(0, array="par")
    wn = ScalarField(1, array="par")
    wn_s = ScalarField(2, array="par")
    spin_slew = ScalarField(3, array="par")

    def __init__(
        self,
        dt: float,
        f_n: float = 30.0,
        f_spin: float = 30.0,
        spin_slew: float = 2000.0,
        q0: np.ndarray | None = None,
        spin0: np.ndarray | float = 0.0,
        hold_steps: int = 1,
        buf: np.ndarray | None = None,
    ) -> None:
        if int(hold_steps) != hold_steps or hold_steps < 1:
            raise ValueError(f"hold_steps: must be a positive integer, got {hold_steps}")
        for name, v in (("dt", dt), ("f_n", f_n), ("f_spin", f_spin), ("spin_slew", spin_slew)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be positive and finite, got {v}")
        if 2.0 * math.pi * max(f_n, f_spin) * dt > 0.5:
            raise ValueError("f_n, f_spin: too high for dt (need 2 pi f dt <= 0.5)")
        if buf is None:
            buf = np.zeros(SHAPER_LAYOUT.size)
        for name, view in SHAPER_LAYOUT.views(buf).items():
            setattr(self, name, view)
        self.dt = float(dt)
        self.wn = 2.0 * math.pi * f_n
        self.wn_s = 2.0 * math.pi * f_spin
        self.spin_slew = float(spin_slew)
        self.q[:] = (0.0, 0.0, 1.0)
        self.w[:] = 0.0
        self.spin[:] = 0.0
        self.spin_rate[:] = 0.0
        self.q_t[:] = self.q
        self.w_t[:] = 0.0
        self.spin_t[:] = 0.0
        self.hold_steps = int(hold_steps)
        self.q_e[:] = self.q  # the allocation's target the hold moves q_t to
        self.spin_e[:] = 0.0
        self.left[0] = 0  # hold steps to go (a count, kept as float64 in the workspace)
        self._out = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)))
        self.reset(self.q if q0 is None else q0, spin0)

    def reset(self, q: np.ndarray, spin: np.ndarray | float, w: np.ndarray | None = None) -> None:
        """Start at rest on (q (3, 3), spin (3,)) with the same target: no transient."""
        q = np.array(q, dtype=float).reshape(3, 3)
        n = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(q)) or np.any(n < 1e-9):
            raise ValueError("q: rows must be finite non-zero vectors")
        self.q[:] = q / n[:, None]
        self.q_t[:] = self.q
        self.w[:] = 0.0
        if w is not None:
            w = np.asarray(w, dtype=float).reshape(3, 3)
            self.w[:] = w - np.sum(w * self.q, axis=1)[:, None] * self.q
        self.w_t[:] = self.w
        self.spin[:] = spin
        self.spin_t[:] = self.spin
        self.spin_rate[:] = 0.0
        self.q_e[:] = self.q
        self.spin_e[:] = self.spin
        self.left[0] = 0

    def set_target(self, q_t: np.ndarray, spin_t: np.ndarray, w_t: np.ndarray | None = None) -> bool:
        """New allocation output; a non-finite or zero-length row is ignored (returns False)."""
        ok = _set_target(
            np.asarray(q_t, dtype=float), np.broadcast_to(np.asarray(spin_t, dtype=float), (3,)),
            self.q_e, self.spin_e,
        )
        self.left[0] = self.hold_steps
        if w_t is not None and np.all(np.isfinite(w_t)):
            self.w_t[:] = w_t
        else:
            self.w_t[:] = 0.0
        return ok

    def step(self, w0: np.ndarray, dw0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Outputs (q_d, W_d, dW_d) at the current time, then advance by dt (w0, dw0: body 0)."""
        q_d, W_d, dW_d = (np.empty((3, 3)) for _ in range(3))
        _shaper_step(
            self.q, self.w, self.spin, self.spin_rate, self.q_t, self.w_t, self.spin_t, self.q_e,
            self.spin_e, self.left, np.asarray(w0, dtype=float), np.asarray(dw0, dtype=float),
            self.dt, self.wn, self.wn_s, self.spin_slew, q_d, W_d, dW_d,
        )
        return q_d, W_d, dW_d
