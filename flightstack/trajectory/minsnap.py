"""Minimum-snap piecewise polynomials for one scalar axis (Section 5.2, ref. [37]; Richter, Bry & Roy 2013).

Between knots t_0 < t_1 < ... < t_N each segment k is a polynomial of degree 7 written in the
normalised segment time tau = (t - t_k) / T_k in [0, 1], T_k = t_{k+1} - t_k (time scaling for
conditioning):

    p_k(t) = sum_{i=0}^{7} c_{k,i} tau^i,        d^n p_k / dt^n = T_k^-n d^n p_k / dtau^n.

The unknowns are the derivatives 0..3 (value, velocity, acceleration, jerk) at every knot, shared by the
two segments that meet there, so derivatives 0..3 are continuous by construction; the 8 boundary values
of a segment fix its 8 coefficients (degree-7 Hermite interpolation). Each knot derivative is either
fixed or free. The cost is the integrated squared snap

    J = sum_k int_{t_k}^{t_k+1} (d^4 p / dt^4)^2 dt = sum_k T_k^-7 int_0^1 (d^4 p_k / dtau^4)^2 dtau,

a quadratic form d^T R d in the knot derivatives d. Richter et al.'s unconstrained closed form reorders d
into fixed d_F and free d_P and minimises over d_P:

    J = [d_F; d_P]^T [[R_FF, R_FP], [R_PF, R_PP]] [d_F; d_P]   =>   d_P* = -R_PP^-1 R_FP^T d_F.

With a free interior derivative, optimality makes the derivatives 4..6 continuous there too (the
Euler-Lagrange natural conditions), so the curve is C^6 at knots where only the value is fixed.

For conditioning the knot derivatives are scaled, y_{j,n} = d_{j,n} s_j^n with s_j the mean duration of
the segments that meet at knot j, and the cost by the median duration to the 7th power; neither changes
the minimiser.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import scipy.linalg

__all__ = ["DEGREE", "N_KNOT_DERIVS", "MinSnapSpline", "fixes_global_cubics", "solve_min_snap",
           "validate_knots"]

DEGREE = 7
N_COEF = DEGREE + 1
#: derivatives 0..3 (value, 1st, 2nd, 3rd) are the per-knot unknowns
N_KNOT_DERIVS = 4
#: highest derivative the evaluation returns (snap)
MAX_EVAL_DERIV = 4


def _falling(i: int, n: int) -> float:
    """i (i-1) ... (i-n+1): coefficient of tau^(i-n) in d^n/dtau^n tau^i (0 if n > i)."""
    return float(math.perm(i, n)) if n <= i else 0.0


def _boundary_matrix() -> np.ndarray:
    """A (8, 8): A @ c = [p(0), p'(0), p''(0), p'''(0), p(1), p'(1), p''(1), p'''(1)] in tau."""
    A = np.zeros((2 * N_KNOT_DERIVS, N_COEF))
    for n in range(N_KNOT_DERIVS):
        A[n, n] = _falling(n, n)  # at tau = 0 only tau^n survives
        for i in range(n, N_COEF):
            A[N_KNOT_DERIVS + n, i] = _falling(i, n)  # at tau = 1 every power is 1
    return A


def _snap_gram() -> np.ndarray:
    """Q (8, 8): int_0^1 (d^4 p / dtau^4)^2 dtau = c^T Q c."""
    Q = np.zeros((N_COEF, N_COEF))
    for i in range(4, N_COEF):
        for j in range(4, N_COEF):
            Q[i, j] = _falling(i, 4) * _falling(j, 4) / (i + j - 7)
    return Q


_A = _boundary_matrix()
_A_INV = np.linalg.inv(_A)
_Q = _snap_gram()
#: snap cost of a unit segment as a quadratic form in its 8 boundary derivatives (tau units)
_H_UNIT = _A_INV.T @ _Q @ _A_INV
_H_UNIT = 0.5 * (_H_UNIT + _H_UNIT.T)
_POW = np.arange(N_COEF, dtype=float)


def _derivative_coefficients(coef_tau: np.ndarray, T: np.ndarray, nmax: int) -> np.ndarray:
    """(nmax+1, N, 8) power-basis coefficients in tau of d^n p / dt^n, n = 0..nmax (physical time)."""
    out = np.zeros((nmax + 1, coef_tau.shape[0], N_COEF))
    for n in range(nmax + 1):
        scale = T ** (-n)
        for i in range(n, N_COEF):
            out[n, :, i - n] = coef_tau[:, i] * _falling(i, n) * scale
    return out


def validate_knots(t: np.ndarray) -> np.ndarray:
    """Return knot times (N+1,) as float; ValueError unless finite, 1-D, N >= 1, strictly increasing."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"need at least 2 knot times in a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("knot times must be finite")
    dt = np.diff(t)
    if np.any(dt == 0.0):
        k = int(np.flatnonzero(dt == 0.0)[0])
        raise ValueError(f"two knots at the same time t = {t[k]!r} (indices {k}, {k + 1})")
    if np.any(dt < 0.0):
        k = int(np.flatnonzero(dt < 0.0)[0])
        raise ValueError(f"knot times must increase: t[{k}] = {t[k]!r} >= t[{k + 1}] = {t[k + 1]!r}")
    return t


@dataclass(frozen=True)
class MinSnapSpline:
    """Piecewise degree-7 polynomial of one scalar axis on knots t (N+1,) [s].

    ``coef`` (N, 8) are the power-basis coefficients in the normalised segment time tau in [0, 1]
    (same unit as the value). Outside [t_0, t_N] the spline is clamped to its end values with all
    derivatives zero.
    """

    t: np.ndarray
    coef: np.ndarray
    _dcoef: np.ndarray = field(init=False, repr=False, compare=False)
    _T: np.ndarray = field(init=False, repr=False, compare=False)
    _tlist: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = validate_knots(self.t)
        coef = np.asarray(self.coef, dtype=float)
        if coef.shape != (t.size - 1, N_COEF):
            raise ValueError(f"coef must have shape ({t.size - 1}, {N_COEF}), got {coef.shape}")
        T = np.diff(t)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "coef", coef)
        object.__setattr__(self, "_T", T)
        object.__setattr__(self, "_dcoef", _derivative_coefficients(coef, T, MAX_EVAL_DERIV))
        object.__setattr__(self, "_tlist", t.tolist())

    @property
    def n_segments(self) -> int:
        return self.coef.shape[0]

    @property
    def derivative_coefficients(self) -> np.ndarray:
        """(5, N, 8): coefficients in tau of d^n p/dt^n, n = 0..4, scaled to physical time."""
        return self._dcoef

    def evaluate(self, t: float | np.ndarray, nderiv: int = MAX_EVAL_DERIV) -> np.ndarray:
        """Value and derivatives 0..nderiv (nderiv <= 4) at time(s) t [s].

        Returns shape (nderiv+1,) for a scalar t, (nderiv+1, M) for t of shape (M,). Row n is
        d^n p/dt^n in value-unit / s^n. Clamped outside [t_0, t_N]: end value, zero derivatives.
        """
        if not 0 <= nderiv <= MAX_EVAL_DERIV:
            raise ValueError(f"nderiv must be in 0..{MAX_EVAL_DERIV}")
        ta = np.asarray(t, dtype=float)
        scalar = ta.ndim == 0
        ta = np.atleast_1d(ta)
        if ta.ndim != 1:
            raise ValueError(f"t must be a scalar or 1-D, got shape {ta.shape}")
        k = np.clip(np.searchsorted(self.t, ta, side="right") - 1, 0, self.n_segments - 1)
        tau = np.clip((ta - self.t[k]) / self._T[k], 0.0, 1.0)
        pw = tau[:, None] ** _POW  # (M, 8)
        out = np.einsum("nmi,mi->nm", self._dcoef[: nderiv + 1, k, :], pw)
        outside = (ta < self.t[0]) | (ta > self.t[-1])
        if nderiv > 0 and np.any(outside):
            out[1:, outside] = 0.0
        return out[:, 0] if scalar else out

    def segment_index(self, t: float) -> int:
        """Index k of the segment [t_k, t_k+1) holding scalar t (clamped to 0..N-1)."""
        return min(max(bisect.bisect_right(self._tlist, t) - 1, 0), self.n_segments - 1)

    def snap_cost(self) -> float:
        """Exact sum_k int (d^4 p/dt^4)^2 dt [value-unit^2 / s^7]."""
        return float(np.einsum("ki,ij,kj,k->", self.coef, _Q, self.coef, self._T**-7.0))


def fixes_global_cubics(t: np.ndarray, fixed: np.ndarray) -> bool:
    """True when the fixed (knot, derivative) pairs determine the minimum-snap spline uniquely.

    The snap cost vanishes exactly on the global cubics (a cubic on every segment with derivatives
    0..3 shared at the knots is one cubic), so the free derivatives are determined exactly when no
    cubic other than zero has all its fixed derivatives zero: the matrix of rows
    d^n/dt^n [1, t, t^2, t^3] at the fixed pairs has rank 4. Decided in exact rational arithmetic on the
    knot times as given (an affine change of time, e.g. normalising to [0, 1], does not change the
    rank), so the answer does not depend on a pivot tolerance or a LAPACK release.
    """
    t = validate_knots(t)
    rows = []
    for j, n in zip(*np.nonzero(np.asarray(fixed, dtype=bool)), strict=True):
        tj = Fraction(float(t[j])) - Fraction(float(t[0]))
        rows.append([Fraction(math.perm(m, int(n))) * tj ** (m - int(n)) if m >= n else Fraction(0)
                     for m in range(N_KNOT_DERIVS)])
    rank = 0
    for col in range(N_KNOT_DERIVS):  # Gaussian elimination, exact
        piv = next((i for i in range(rank, len(rows)) if rows[i][col] != 0), None)
        if piv is None:
            continue
        rows[rank], rows[piv] = rows[piv], rows[rank]
        for i in range(rank + 1, len(rows)):
            if rows[i][col] != 0:
                f = rows[i][col] / rows[rank][col]
                rows[i] = [a - f * b for a, b in zip(rows[i], rows[rank], strict=True)]
        rank += 1
    return rank == N_KNOT_DERIVS


def solve_min_snap(t: np.ndarray, values: np.ndarray, fixed: np.ndarray) -> MinSnapSpline:
    """Minimum-snap spline of one scalar axis by Richter, Bry & Roy's unconstrained closed form.

    Parameters
    ----------
    t : (N+1,) knot times [s], strictly increasing, finite.
    values : (N+1, 4) knot derivatives [value, d/dt, d^2/dt^2, d^3/dt^3] (units u, u/s, u/s^2, u/s^3);
        only entries with ``fixed`` True are read (others may be NaN).
    fixed : (N+1, 4) bool, True where the knot derivative is prescribed, False where it is free.

    Returns the spline minimising the integrated squared snap subject to the fixed derivatives.
    Raises ValueError on bad shapes, non-finite fixed values, or when the free derivatives are not
    determined (``fixes_global_cubics`` is False, e.g. a free value with no fixed value anywhere).
    """
    t = validate_knots(t)
    n_knots = t.size
    values = np.asarray(values, dtype=float)
    fixed = np.asarray(fixed)
    if values.shape != (n_knots, N_KNOT_DERIVS) or fixed.shape != (n_knots, N_KNOT_DERIVS):
        raise ValueError(
            f"values and fixed must have shape ({n_knots}, {N_KNOT_DERIVS}), "
            f"got {values.shape} and {fixed.shape}"
        )
    if fixed.dtype != bool:
        raise ValueError("fixed must be a boolean array")
    if not np.all(np.isfinite(values[fixed])):
        raise ValueError("fixed knot derivatives must be finite")

    if not fixes_global_cubics(t, fixed):
        raise ValueError("free knot derivatives are undetermined: the fixed derivatives leave a global cubic "
                         "free (fix at least four independent knot derivatives, e.g. a value at two knots "
                         "and the velocity at both ends)")

    T = np.diff(t)
    n_seg = T.size
    # knot scale s_j: mean duration of the adjacent segments; y_{j,n} = d_{j,n} s_j^n
    s = np.empty(n_knots)
    s[0], s[-1] = T[0], T[-1]
    s[1:-1] = 0.5 * (T[:-1] + T[1:])
    n = np.arange(N_KNOT_DERIVS)
    to_scaled = s[:, None] ** n  # (N+1, 4)
    T_ref = float(np.median(T))

    # tau-derivatives of segment k from the scaled knot unknowns: b = diag(D_k) y_local
    D = np.empty((n_seg, 2 * N_KNOT_DERIVS))
    D[:, :N_KNOT_DERIVS] = (T[:, None] / s[:-1, None]) ** n
    D[:, N_KNOT_DERIVS:] = (T[:, None] / s[1:, None]) ** n

    y = np.where(fixed, values, 0.0) * to_scaled  # (N+1, 4)
    flat_fixed = fixed.ravel()
    n_free = int(np.count_nonzero(~flat_fixed))
    if n_free:
        # assemble R (scaled): J = sum_k (T_ref/T_k)^7 b_k^T H_unit b_k, local index block 4k .. 4k+7
        n_var = N_KNOT_DERIVS * n_knots
        R = np.zeros((n_var, n_var))
        w = (T_ref / T) ** 7
        for k in range(n_seg):
            Hk = w[k] * (D[k][:, None] * _H_UNIT * D[k][None, :])
            sl = slice(N_KNOT_DERIVS * k, N_KNOT_DERIVS * (k + 2))
            R[sl, sl] += Hk
        free_idx = np.flatnonzero(~flat_fixed)
        fix_idx = np.flatnonzero(flat_fixed)
        R_PP = R[np.ix_(free_idx, free_idx)]
        R_FP = R[np.ix_(fix_idx, free_idx)]
        rhs = -R_FP.T @ y.ravel()[fix_idx]
        # symmetric diagonal (Jacobi) equilibration, then Cholesky: d_P* = -R_PP^-1 R_FP^T d_F. R_PP is
        # positive definite here (determinacy was decided above, from the structure); a Cholesky that
        # still fails is a numerical breakdown, solved by least squares instead
        diag = np.diag(R_PP)
        g = 1.0 / np.sqrt(diag)
        R_eq = g[:, None] * R_PP * g[None, :]
        try:
            z = scipy.linalg.cho_solve(scipy.linalg.cho_factor(R_eq), g * rhs)
        except np.linalg.LinAlgError:
            z = scipy.linalg.lstsq(R_eq, g * rhs)[0]
        d_P = g * z
        yf = y.ravel().copy()
        yf[free_idx] = d_P
        y = yf.reshape(n_knots, N_KNOT_DERIVS)

    # per segment: boundary derivatives in tau units, then Hermite coefficients c = A^-1 b
    b = np.concatenate([y[:-1], y[1:]], axis=1) * D  # (N, 8)
    coef = b @ _A_INV.T
    return MinSnapSpline(t=t, coef=coef)
