"""TA pointing and relative rates from the encoders: the gimbal-angle rate map and the trackers.

The encoders report, per TA i, the angles [theta_outer, theta_inner, psi_spin] of the shared
parametrisation (``flightstack.model``)

    ^0 R_i = G_i Rx(a) Ry(b) Rz(c) G_i^T,       (a, b, c) = (outer, inner, spin),

quantised to 2 pi / 4096 (plus a constant homing offset), and ^0 R_i recomposed from them. The
relative angular velocity ^i omega_{i/0} (frame i, [rad/s]) follows from the angle rates by

    S(^i omega_{i/0}) = ^0R_i^T d/dt ^0R_i = G (M^T M_dot) G^T = S(G w_M),
    w_M = J(a, b, c) [a_dot, b_dot, c_dot],
    J = [[cb cc, sc, 0], [-cb sc, cc, 0], [sb, 0, 1]]       (XYZ Euler body rates)

(G is a rotation, so G S(w) G^T = S(G w)). J is regular away from the gimbal lock cb = 0, and only
the forward map is needed, so w_rel itself has no singularity (the angles do: at the lock a and c
are split arbitrarily, docs/architecture.md, option ``gimbal``).

Rates from the quantised angles: per angle a constant-acceleration Kalman tracker (an
alpha-beta-gamma filter at its steady-state gain; Kalata, "The tracking index", IEEE T-AES 20(2),
1984) with the measurement noise of a mid-tread quantiser, q^2 / 12 (q one count), and white jerk
of density ``q_jerk``; the spin is unwrapped through the wrapped innovation. The rate estimate of a
type-3 tracker has no lag at DC (it follows ramps and parabolas without error); its group delay
and noise at the design point are given by ``rate_response`` and ``rate_noise`` and are quoted in
``EncoderConfig``'s docstring.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

__all__ = ["rate_jacobian", "relative_rate", "tracker_gain", "rate_response", "rate_noise", "quantum"]


def quantum(counts_per_rev: int) -> float:
    """One encoder count [rad] (2 pi / counts_per_rev)."""
    return 2.0 * math.pi / counts_per_rev


def rate_jacobian(angles: np.ndarray) -> np.ndarray:
    """J (3, 3) with w_M = J [a_dot, b_dot, c_dot] for angles (3,) = (a, b, c) [rad] (module docstring)."""
    a, b, c = (float(x) for x in angles)
    del a
    cb, sb, cc, sc = math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    return np.array([[cb * cc, sc, 0.0], [-cb * sc, cc, 0.0], [sb, 0.0, 1.0]])


def relative_rate(G: np.ndarray, angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """^i omega_{i/0} (3,) [rad/s] = G J(angles) rates, G (3, 3) the gimbal frame, rates (3,) [rad/s]."""
    return G @ (rate_jacobian(angles) @ np.asarray(rates, dtype=float))


def _tracker_model(dt: float, q: float, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) (3, 3) of the tracker: order 3 constant acceleration (white jerk of density q
    [rad^2/s^5]), order 2 constant velocity (white acceleration of density q [rad^2/s^3]; the third
    state stays zero)."""
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    if order == 3:
        Q = q * np.array([
            [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
            [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
            [dt**3 / 6.0, dt**2 / 2.0, dt],
        ])
    elif order == 2:
        F[:, 2] = 0.0
        F[2, 2] = 0.0
        Q = q * np.array([[dt**3 / 3.0, dt**2 / 2.0, 0.0], [dt**2 / 2.0, dt, 0.0], [0.0, 0.0, 0.0]])
    else:
        raise ValueError(f"order: 2 or 3, got {order}")
    return F, Q


def tracker_gain(dt: float, q: float, r: float, order: int = 3) -> np.ndarray:
    """Steady-state (a posteriori) Kalman gain K (3,) of the angle tracker.

    dt [s] sample period; q white-jerk (order 3, [rad^2/s^5]) or white-acceleration (order 2,
    [rad^2/s^3]) density; r [rad^2] measurement variance (q^2 / 12 for a quantiser of step q).
    From the discrete algebraic Riccati equation; order 2 returns K[2] = 0.
    """
    if not (dt > 0.0 and q > 0.0 and r > 0.0):
        raise ValueError("dt, q, r: must be positive")
    F, Q = _tracker_model(dt, q, order)
    n = order
    H = np.array([[1.0] + [0.0] * (n - 1)])
    P = scipy.linalg.solve_discrete_are(F[:n, :n].T, H.T, Q[:n, :n], np.array([[r]]))  # a priori
    K = np.zeros(3)
    K[:n] = (P @ H.T / (P[0, 0] + r))[:, 0]
    return K


def _closed_loop(dt: float, K: np.ndarray) -> np.ndarray:
    F, _ = _tracker_model(dt, 1.0)
    if K[2] == 0.0:
        F[:, 2] = 0.0
    return (np.eye(3) - np.outer(K, [1.0, 0.0, 0.0])) @ F


def rate_response(dt: float, K: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Complex ratio (estimated rate / true rate) of the tracker at frequencies f [Hz] (array).

    The a posteriori tracker is x_k = A x_{k-1} + K z_k, A = (1 - K H) F; the true rate of
    z = exp(j w t) is j w z. The group delay is -angle / w, the gain abs.
    """
    A = _closed_loop(dt, K)
    out = np.empty(np.shape(f), dtype=complex)
    for n, fi in enumerate(np.atleast_1d(f)):
        z = np.exp(1j * 2.0 * math.pi * fi * dt)
        x = np.linalg.solve(z * np.eye(3) - A, K * z)
        out.flat[n] = x[1] / (1j * 2.0 * math.pi * fi)
    return out


def rate_noise(dt: float, K: np.ndarray, r: float) -> float:
    """RMS rate error [rad/s] of the tracker for white measurement noise of variance r [rad^2]."""
    A = _closed_loop(dt, K)
    # stationary covariance X = A X A^T + r K K^T
    n = 3 if K[2] != 0.0 else 2
    X = scipy.linalg.solve_discrete_lyapunov(A[:n, :n], r * np.outer(K[:n], K[:n]), method="bilinear")
    return float(math.sqrt(X[1, 1]))
