"""Metrics of recorded flights: the paper's error functions on arrays of samples and the nutation
spectrum (pure numpy on what a scenario recorded; ``sim.harness.scenario`` and ``sim.harness.plots``
both use them)."""

from __future__ import annotations

import numpy as np

__all__ = ["psi0_many", "psi_true", "nutation_rate", "nutation_spectrum", "nutation_peak"]


def psi0_many(R0: np.ndarray, R0_d: np.ndarray) -> np.ndarray:
    """Psi_0 (N,) of Eq. (35) for (N,3,3) attitudes and desired attitudes."""
    tr = np.einsum("nij,nij->n", R0_d, R0)  # tr(R_d^T R0)
    return 2.0 - np.sqrt(np.maximum(0.0, 1.0 + tr))


def psi_true(R0: np.ndarray, R: np.ndarray, q_d: np.ndarray) -> np.ndarray:
    """Psi_i (N,3) = 1 - q_i . q_d,i with the true ^0 q_i = R0^T R_i e3, Eq. (23)."""
    q = np.einsum("nji,nkj->nki", R0, R[..., :, 2])
    return 1.0 - np.einsum("nki,nki->nk", q, q_d)


def nutation_rate(R: np.ndarray, w: np.ndarray) -> np.ndarray:
    """theta_dot (N,) of Eq. (14) for one TA: R (N,3,3) ^I R_i, w (N,3) ^i omega_i.

    313 Euler angles against E3: theta = angle(^ie3, E3), psi = atan2(R[2,0], R[2,1]);
    theta_dot = cos(psi) w_1 - sin(psi) w_2.
    """
    psi = np.arctan2(R[:, 2, 0], R[:, 2, 1])
    return np.cos(psi) * w[:, 0] - np.sin(psi) * w[:, 1]


def nutation_spectrum(t: np.ndarray, rate: np.ndarray, t_from: float) -> tuple[np.ndarray, np.ndarray]:
    """(f [Hz], PSD) of the nutation rate from t_from on (Welch, Hann, 1 s segments)."""
    from scipy.signal import welch

    sel = t >= t_from
    fs = 1.0 / (t[1] - t[0])
    return welch(rate[sel] - rate[sel].mean(), fs=fs, nperseg=min(int(fs), int(sel.sum())))


def nutation_peak(f: np.ndarray, pxx: np.ndarray, band: tuple[float, float] = (120.0, 360.0),
                  guard_hz: float = 5.0) -> tuple[float, float]:
    """(peak [Hz], ratio) of a nutation spectrum: the plain maximum of the band, refined by a parabola
    through the log PSD of the three bins around it, and the ratio of its PSD to the largest PSD of
    the band more than guard_hz from it (how far the line stands above everything else there, the
    500 - 2 spin / 2 pi line of the pose rate included)."""
    sel = (f >= band[0]) & (f <= band[1])
    idx = np.flatnonzero(sel)
    k = int(idx[np.argmax(pxx[idx])])
    peak = float(f[k])
    if 0 < k < len(f) - 1:
        y0, y1, y2 = np.log(pxx[k - 1 : k + 2])
        peak = float(f[k] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) * (f[1] - f[0]))
    rest = sel & (np.abs(f - f[k]) > guard_hz)
    ratio = float(pxx[k] / pxx[rest].max()) if np.any(rest) else float("inf")
    return peak, ratio
