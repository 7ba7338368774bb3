"""The paper's 2nd-order low-pass Butterworth (25 Hz, Section 5.1.2), shared by the estimator (w0,
w0_dot, v0_dot) and the control chain (x0, v0 before the pose law).

``Butterworth2`` streams over an array of channels; ``butter2_coefficients`` designs it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["butter2_coefficients", "Butterworth2"]


def butter2_coefficients(fc: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(b (3,), a (3,)) of the digital 2nd-order Butterworth low-pass, cutoff fc [Hz] at rate fs [Hz].

    Bilinear transform with the cutoff prewarped (K = tan(pi fc / fs)); a[0] = 1. Equal to
    ``scipy.signal.butter(2, fc / (fs / 2))``.
    """
    if not (0.0 < fc < 0.5 * fs):
        raise ValueError(f"fc: cutoff {fc} Hz must lie in (0, fs/2 = {0.5 * fs} Hz)")
    K = math.tan(math.pi * fc / fs)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * K + K * K)
    b0 = K * K * norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (K * K - 1.0) * norm, (1.0 - math.sqrt(2.0) * K + K * K) * norm])
    return b, a


@njit(cache=True)
def _bw_step(x: np.ndarray, z1: np.ndarray, z2: np.ndarray, c: np.ndarray, y: np.ndarray) -> None:
    """Direct form II transposed, in place over flat channel arrays; c = [b0, b1, b2, a1, a2]."""
    for k in range(x.size):
        yk = c[0] * x[k] + z1[k]
        z1[k] = c[1] * x[k] - c[3] * yk + z2[k]
        z2[k] = c[2] * x[k] - c[4] * yk
        y[k] = yk


@njit(cache=True)
def _bw_reset(v: np.ndarray, z1: np.ndarray, z2: np.ndarray, c: np.ndarray, y: np.ndarray) -> None:
    """The steady state at v of ``_bw_step``'s filter (its DC gain is 1)."""
    for k in range(v.size):
        z2[k] = (c[2] - c[4]) * v[k]
        z1[k] = (c[1] - c[3]) * v[k] + z2[k]
        y[k] = v[k]


class Butterworth2:
    """Streaming 2nd-order Butterworth low-pass over an array of channels.

    fs [Hz] sample rate of ``step``; fc [Hz] cutoff (default 25 Hz, Section 5.1.2); shape the
    channel array's shape; initial: value (broadcast to shape) to start from in steady state;
    buf: a flat float64 view of ``state_size(n)`` values in a module's workspace to keep the
    filter's state in, laid out [z1 (n), z2 (n), y (n), c (5)] (``_bw_step``'s arrays), so that the
    module's compiled step finds it there (flightstack.workspace).
    """

    def __init__(self, fs: float, fc: float = 25.0, shape: tuple[int, ...] | int = 3, initial=0.0,
                 buf: np.ndarray | None = None) -> None:
        self.fs = float(fs)
        self.fc = float(fc)
        self.b, self.a = butter2_coefficients(self.fc, self.fs)
        self.shape = (shape,) if isinstance(shape, int) else tuple(shape)
        n = int(np.prod(self.shape))
        if buf is None:
            buf = np.zeros(self.state_size(n))
        elif buf.shape != (self.state_size(n),) or buf.dtype != np.float64:
            raise ValueError(f"buf: expected a float64 array of {self.state_size(n)} values")
        self._z1, self._z2, self._y, self._c = buf[0:n], buf[n:2 * n], buf[2 * n:3 * n], buf[3 * n:3 * n + 5]
        self._c[:] = (self.b[0], self.b[1], self.b[2], self.a[1], self.a[2])
        self.reset(initial)

    @staticmethod
    def state_size(n: int) -> int:
        """The values the state of n channels takes in a workspace (``buf``)."""
        return 3 * n + 5

    def reset(self, value=0.0) -> None:
        """Set the filter to steady state at ``value`` (no start-up transient)."""
        v = np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), self.shape)).reshape(-1)
        _bw_reset(v, self._z1, self._z2, self._c, self._y)

    def step(self, x) -> np.ndarray:
        """Filter one sample x (shape ``shape``); returns a new array of the same shape."""
        xf = np.ascontiguousarray(x, dtype=float).reshape(-1)
        if xf.size != self._z1.size:
            raise ValueError(f"x: expected shape {self.shape}, got {np.shape(x)}")
        _bw_step(xf, self._z1, self._z2, self._c, self._y)
        return self._y.reshape(self.shape).copy()

    @property
    def value(self) -> np.ndarray:
        """The last output."""
        return self._y.reshape(self.shape).copy()
