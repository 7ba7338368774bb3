"""Delay compensation of the vectoring loop: the TA states predicted to the instant the command acts.

A command computed from the sensor sample at t_k reaches the actuators tau later (the sample-to-applied
latency of the exchange, docs/measured.md; 0.5 ms is a whole vectoring period and the propeller turns 0.37 rad
in it, so a torque computed for frame i at t_k would act in a frame turned that much). ``DelayPredictor``
integrates the TA dynamics from t_k to t_k + tau with the commands already sent that act in that
interval, and Eq. (28a) then runs on the predicted ^0 R_i and ^i omega_{i/0} (a Smith-predictor-like
state prediction; body 0 is held: its rates change ~1e3 times slower than the TAs').

Command timeline: u_{k-j} (sent j periods of T ago) acts on [t_k + tau - j T, t_k + tau - (j - 1) T), so
[t_k, t_k + tau] is covered by u_{k-n} .. u_{k-1}, n = ceil(tau / T).

The TA model is the estimator's model-aided observer's (b = 0, Eq. (1c); ``ta_observer_predict``):
J_hat om_dot = kap (u + n_p(om_3)) - om x J_hat om, d/dt ^0R_i = ^0R_i S(om) - S(w0) ^0R_i, with
om = ^i omega_i = w_rel + ^iR_0 w0 (Eq. (4)) and the observer's torque gain kap = J_hat / J per TA.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from flightstack.estimator._kernels import ta_observer_predict
from flightstack.model import VehicleParams
from flightstack.workspace import Layout, ScalarField

__all__ = ["DelayPredictor", "PREDICTOR_LAYOUT", "acting_command", "predict_ta_states"]

H_MAX = 2.5e-4  # [s] longest RK4 substep (the observer's: 2 per 0.5 ms period, 0.19 rad of spin each)


@njit(cache=True)
def predict_ta_states(
    R0i: np.ndarray, w_rel: np.ndarray, w0: np.ndarray, kap: np.ndarray, u_hist: np.ndarray, head: int,
    tau: float, T: float, J: np.ndarray, Ji: np.ndarray, bmbt: float, R_p: np.ndarray, x_p: np.ndarray,
    P_s: np.ndarray, q0: np.ndarray, w_rel_p: np.ndarray,
) -> None:
    """^0 R_i and ^i omega_{i/0} at t_k + tau from their values at t_k (module doc).

    R0i (3, 3, 3) ^0 R_i; w_rel (3, 3) ^i omega_{i/0} [rad/s]; w0 (3,) ^0 omega_0 [rad/s] (held);
    kap (3,) torque gains J_hat / J; u_hist (N, 3, 3) the commands sent (row i = ^i u_i [N m]), newest
    at ``head``, N >= ceil(tau / T); tau [s] delay; T [s] vectoring period; J, Ji (3, 3) J_hat and its
    inverse; bmbt = b_m_hat b_T_hat. Outputs R_p (3, 3, 3) ^0 R_i and w_rel_p (3, 3) at t_k + tau;
    x_p (3, 5), P_s (3, 8, 8) and q0 (3,) (zeros) are the observer kernel's scratch.
    """
    N = u_hist.shape[0]
    n = int(math.ceil(tau / T - 1e-9))
    R_p[:, :, :] = R0i
    for i in range(3):
        for a in range(3):
            # om = w_rel + ^iR_0 w0, Eq. (4)
            x_p[i, a] = w_rel[i, a] + R0i[i, 0, a] * w0[0] + R0i[i, 1, a] * w0[1] + R0i[i, 2, a] * w0[2]
        x_p[i, 3] = kap[i]
        x_p[i, 4] = 0.0
    for j in range(n, 0, -1):  # oldest command first
        h = tau - (j - 1) * T - max(0.0, tau - j * T)
        if h <= 0.0:
            continue
        nsub = max(1, int(math.ceil(h / H_MAX - 1e-9)))
        ta_observer_predict(R_p, x_p, P_s, u_hist[(head - j + 1) % N], w0, w0, h, J, Ji, bmbt, q0, nsub)
    for i in range(3):
        for a in range(3):
            w_rel_p[i, a] = x_p[i, a] - (R_p[i, 0, a] * w0[0] + R_p[i, 1, a] * w0[1] + R_p[i, 2, a] * w0[2])


# the predictor's workspace (DelayPredictor's ``buf``); sc = [tau, T, head, b_m b_T]
PREDICTOR_LAYOUT = Layout(("sc", 4), ("J", (3, 3)), ("Ji", (3, 3)), ("R_p", (3, 3, 3)), ("x_p", (3, 5)),
                          ("P_s", (3, 8, 8)), ("q0", 3), ("w_rel_p", (3, 3)), ("u_mean", (3, 3)))


@njit(cache=True)
def acting_command(u_hist: np.ndarray, head: int, tau: float, T: float, u_mean: np.ndarray) -> np.ndarray:
    """(3, 3) the mean of the commands acting over the next period [t_k, t_k + T] (after the push
    of u_k at ``head``): with tau = (m + f) T, f u_{k-m-1} + (1 - f) u_{k-m} (the TA observer's torque
    input for that period; u_k itself when tau = 0), a row of u_hist or u_mean."""
    N = u_hist.shape[0]
    m = math.floor(tau / T + 1e-9)
    f = max(0.0, tau / T - m)
    if f < 1e-9:
        return u_hist[(head - m) % N]
    a, b = u_hist[(head - m) % N], u_hist[(head - m - 1) % N]
    for i in range(3):
        for j in range(3):
            u_mean[i, j] = a[i, j] * (1.0 - f) + f * b[i, j]
    return u_mean


class DelayPredictor:
    """The commands sent and the prediction of the TA states over the compensated delay tau [s].

    params_hat: the stack's VehicleParams (J_hat, b_m_hat, b_T_hat; b = 0 as the TA observer);
    T [s]: the vectoring period; buf: a float64 array of ``PREDICTOR_LAYOUT.size`` in a module's
    workspace to keep the state in (flightstack.workspace; the history ``u_hist``, whose length
    follows tau, stays an array of its own). ``predict`` returns views of reused arrays (copy what
    you keep).
    """

    tau = ScalarField(0)
    T = ScalarField(1)
    _head = ScalarField(2, int)
    _bmbt = ScalarField(3)

    def __init__(self, params_hat: VehicleParams, tau: float, T: float,
                 buf: np.ndarray | None = None) -> None:
        if buf is None:
            buf = np.zeros(PREDICTOR_LAYOUT.size)
        for name, view in PREDICTOR_LAYOUT.views(buf).items():
            setattr(self, "_" + name, view)
        self.T = float(T)
        self._J[:] = np.array(params_hat.J, dtype=float)
        self._Ji[:] = np.linalg.inv(self._J)
        self._bmbt = float(params_hat.b_m * params_hat.b_T)
        self.set_delay(tau)

    def set_delay(self, tau: float) -> None:
        """Compensate tau [s] from now on (0: off); the history restarts at zero commands."""
        self.tau = float(tau)
        self._u_hist = np.zeros((math.ceil(self.tau / self.T - 1e-9) + 1, 3, 3))
        self._head = 0
        self._u_mean[:] = 0.0

    @property
    def history(self) -> np.ndarray:
        """(N, 3, 3) the commands sent, newest at the head (the compiled step pushes into it)."""
        return self._u_hist

    def reset(self) -> None:
        """No command sent yet (all zero torque)."""
        self._u_hist[:] = 0.0

    def push(self, u: np.ndarray) -> None:
        """Record the command u (3, 3) just sent (row i = ^i u_i [N m])."""
        self._head = (self._head + 1) % self._u_hist.shape[0]
        self._u_hist[self._head] = u

    def acting(self) -> np.ndarray:
        """(3, 3) the commands acting over the next period (``acting_command``)."""
        return acting_command(self._u_hist, self._head, self.tau, self.T, self._u_mean)

    def predict(self, R0i: np.ndarray, w_rel: np.ndarray, w0: np.ndarray,
                kap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(^0 R_i (3, 3, 3), ^i omega_{i/0} (3, 3) [rad/s]) at tau after the sample of R0i, w_rel
        (body rate w0 (3,) [rad/s], torque gains kap (3,); ``predict_ta_states``)."""
        predict_ta_states(R0i, w_rel, w0, kap, self._u_hist, self._head, self.tau, self.T, self._J, self._Ji,
                          self._bmbt, self._R_p, self._x_p, self._P_s, self._q0, self._w_rel_p)
        return self._R_p, self._w_rel_p
