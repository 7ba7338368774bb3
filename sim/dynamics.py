"""Four-body dynamics of the holonomic tricopter, Eqs. (1)-(8) with (A1)-(A9), for any b.

Body 0 (frame, electronics, gimbals) and three thrusting assemblies (TAs) joined at the leg
extremities by spherical joints through which the gimbal and motor torques ``u`` act. The
constraint forces ^i f_c,i are eliminated: with x_i = x0 + R0 r_i - R_i p_i (Section 2.2)

    F_c,i = m a_i - m g - F_p,i - F_w,i,     a_i = a0 - R0 S(r_i) dw0 + R_i S(p_i) dw_i + c_i   (3), (A2b)

which turns (1c) into dw_i = K^-1 (tau_i + L_i a0 - N_i dw0) with K = J - m S(p)^2 (A4d), and
(6b), (6c) into a 6x6 system in (a0, dw0): the block form of Eq. (8) after a Schur complement
on the TA blocks. The same kernel serves b = 0 and b != 0 (no branch).

State layout of the compiled kernels (flat float64 vector, length 54):
    y[0:3] x0, y[3:6] v0, y[6:15] R0 (row-major), y[15:18] w0,
    y[18+9i:27+9i] R[i] = ^I R_i, y[45+3i:48+3i] w[i] = ^i omega_i.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from flightstack.model import VehicleParams
from flightstack.tuple3 import (
    m_add,
    m_mul,
    m_skew,
    m_sub,
    m_vec,
    mt_mul,
    mt_vec,
    solve6,
    v_add,
    v_cross,
    v_scale,
    v_sub,
)

__all__ = [
    "PlantState",
    "pack_params",
    "accelerations",
    "kinetic_energy",
    "angular_momentum",
    "linear_momentum",
    "ta_positions",
    "w_rel_from_state",
    "N_STATE",
]

N_STATE = 54
I_X0, I_V0, I_R0, I_W0, I_R, I_W = 0, 3, 6, 15, 18, 45

# packed-parameter layout
P_M0, P_M, P_BT, P_BM, P_G = 0, 1, 2, 3, 4
P_J0, P_J, P_KINV, P_R, P_P, P_W = 5, 14, 23, 32, 41, 44
N_PARAMS = 53


def pack_params(params: VehicleParams) -> np.ndarray:
    """Flat float64 vector (53,) of the parameters the compiled kernels read."""
    mp = np.zeros(N_PARAMS)
    mp[P_M0], mp[P_M], mp[P_BT], mp[P_BM], mp[P_G] = params.m0, params.m, params.b_T, params.b_m, params.g
    mp[P_J0 : P_J0 + 9] = params.J0.ravel()
    mp[P_J : P_J + 9] = params.J.ravel()
    Sp = np.array([[0.0, params.b, 0.0], [-params.b, 0.0, 0.0], [0.0, 0.0, 0.0]])  # S(p), p = -b e3
    K = params.J - params.m * Sp @ Sp  # Eq. (A4d) / (A10a)
    mp[P_KINV : P_KINV + 9] = np.linalg.inv(K).ravel()
    mp[P_R : P_R + 9] = params.r.ravel()
    mp[P_P : P_P + 3] = params.p
    mp[P_W : P_W + 9] = (params.m**2 * Sp @ np.linalg.inv(K) @ Sp).ravel()  # W = m^2 S(p) K^-1 S(p)
    return mp


@dataclass
class PlantState:
    """True state of the four bodies, the paper's frames.

    x0 (3,) ^I x_0 [m]; v0 (3,) ^I v_0 [m/s]; R0 (3,3) ^I R_0; w0 (3,) ^0 omega_0 [rad/s];
    R (3,3,3) R[i] = ^I R_i; w (3,3) w[i] = ^i omega_i [rad/s] (TA i, its own frame).
    """

    x0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R0: np.ndarray = field(default_factory=lambda: np.eye(3))
    w0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R: np.ndarray = field(default_factory=lambda: np.stack([np.eye(3)] * 3))
    w: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def __post_init__(self) -> None:
        for name, shape in (("x0", (3,)), ("v0", (3,)), ("R0", (3, 3)), ("w0", (3,)), ("R", (3, 3, 3)),
                            ("w", (3, 3))):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"PlantState.{name}: expected shape {shape}, got {arr.shape}")
            setattr(self, name, arr)

    def to_vector(self) -> np.ndarray:
        """Flat (54,) form used by the kernels."""
        y = np.empty(N_STATE)
        y[I_X0 : I_X0 + 3] = self.x0
        y[I_V0 : I_V0 + 3] = self.v0
        y[I_R0 : I_R0 + 9] = self.R0.ravel()
        y[I_W0 : I_W0 + 3] = self.w0
        y[I_R : I_R + 27] = self.R.ravel()
        y[I_W : I_W + 9] = self.w.ravel()
        return y

    @classmethod
    def from_vector(cls, y: np.ndarray) -> PlantState:
        """Inverse of ``to_vector`` (copies)."""
        return cls(
            x0=y[I_X0 : I_X0 + 3].copy(),
            v0=y[I_V0 : I_V0 + 3].copy(),
            R0=y[I_R0 : I_R0 + 9].reshape(3, 3).copy(),
            w0=y[I_W0 : I_W0 + 3].copy(),
            R=y[I_R : I_R + 27].reshape(3, 3, 3).copy(),
            w=y[I_W : I_W + 9].reshape(3, 3).copy(),
        )

    def copy(self) -> PlantState:
        return PlantState.from_vector(self.to_vector())

    @property
    def R0i(self) -> np.ndarray:
        """(3,3,3) ^0 R_i = R0^T R_i."""
        return np.einsum("ji,njk->nik", self.R0, self.R)

    @property
    def w_rel(self) -> np.ndarray:
        """(3,3) ^i omega_{i/0} = omega_i - ^iR_0 omega_0, Eq. (20c)."""
        return self.w - np.einsum("nji,j->ni", self.R0i, self.w0)


# _nrt=False on the kernels of the step that allocate nothing: numba then keeps no reference counts
# of their array arguments, which cost a third of the step (docs/measured.md, the plant's speed).
@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _vec3(a, k):
    return (a[k], a[k + 1], a[k + 2])


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _mat3(a, k):
    return (a[k], a[k + 1], a[k + 2], a[k + 3], a[k + 4], a[k + 5], a[k + 6], a[k + 7], a[k + 8])


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def accel_kernel(mp, y, u, f_ext, n_ext, out, M6, b6, tw):
    """Accelerations of the four bodies, Eqs. (1), (3), (5), (6) solved for the unknowns.

    mp (53,) packed parameters; y (54,) state; u (3,3) row i = ^i u_i [N m] as applied;
    f_ext (4,3) inertial forces on bodies 0..3 at their CMs [N]; n_ext (4,3) moments about each
    CM, row j in body j's frame [N m]. Writes out (15,) = [^I v0_dot (3), ^0 w0_dot (3),
    ^i w_i_dot (3x3)]. M6 (6,6), b6 (6,), tw (3,12) are scratch.

    Worked in body 0: with a = ^0R_I ^I v0_dot and ^0R_i = R0^T R_i, the force body 0 exerts on
    TA i is F_i = X_i (a - S(r_i) dw0) + z_i with X_i = m 1 + ^0R_i W ^0R_i^T,
    W = m^2 S(p) K^-1 S(p) (zero for b = 0) and z_i = d_i + m ^0R_i S(p) K^-1 tau_i.
    """
    m0 = mp[P_M0]
    m = mp[P_M]
    b_T = mp[P_BT]
    b_m = mp[P_BM]
    g = mp[P_G]
    J0 = _mat3(mp, P_J0)
    J = _mat3(mp, P_J)
    Kinv = _mat3(mp, P_KINV)
    W = _mat3(mp, P_W)
    p = _vec3(mp, P_P)

    R0 = _mat3(y, I_R0)
    w0 = _vec3(y, I_W0)
    gb = (-g * R0[6], -g * R0[7], -g * R0[8])  # ^0R_I (-g E3)

    # [A11 A12; A21 A22] [a; dw0] = [b1; b2], Eqs. (6b), (6c) in body 0
    A11 = (m0, 0.0, 0.0, 0.0, m0, 0.0, 0.0, 0.0, m0)
    A12 = (0.0,) * 9
    A21 = (0.0,) * 9
    A22 = J0
    b1 = v_add(v_scale(m0, gb), mt_vec(R0, _vec3(f_ext[0], 0)))
    b2 = v_sub(_vec3(n_ext[0], 0), v_cross(w0, m_vec(J0, w0)))
    for i in range(3):
        R0i = mt_mul(R0, _mat3(y, I_R + 9 * i))
        wi = _vec3(y, I_W + 3 * i)
        ri = _vec3(mp, P_R + 3 * i)
        ui = _vec3(u[i], 0)
        # d_i: the state-only part of F_i = m a_i - m g - F_p - F_w, Eq. (3) with (A2b)
        Om = m_vec(R0i, wi)
        c = v_sub(v_cross(w0, v_cross(w0, ri)), v_cross(Om, v_cross(Om, m_vec(R0i, p))))
        w3 = wi[2]
        fp = b_T * w3 * w3  # Eq. (2)
        Fp = (fp * R0i[2], fp * R0i[5], fp * R0i[8])
        d = v_sub(v_sub(v_scale(m, v_sub(c, gb)), Fp), mt_vec(R0, _vec3(f_ext[i + 1], 0)))
        sgn = 1.0 if w3 > 0.0 else (-1.0 if w3 < 0.0 else 0.0)
        # tau_i: Eq. (1c) right-hand side with F_i's state-only part
        tau = v_add(v_add(ui, _vec3(n_ext[i + 1], 0)),
                    v_sub(m_vec(_skew_p(p), mt_vec(R0i, d)), v_cross(wi, m_vec(J, wi))))
        tau = (tau[0], tau[1], tau[2] - b_m * sgn * fp)
        for k in range(9):
            tw[i, k] = R0i[k]
        tw[i, 9], tw[i, 10], tw[i, 11] = tau[0], tau[1], tau[2]
        X = m_add((m, 0.0, 0.0, 0.0, m, 0.0, 0.0, 0.0, m), m_mul(R0i, mt_mul_left(W, R0i)))
        z = v_add(d, v_scale(m, m_vec(R0i, m_vec(_skew_p(p), m_vec(Kinv, tau)))))
        SX = m_mul(m_skew(ri), X)
        A11 = m_add(A11, X)
        A12 = m_sub(A12, m_mul(X, m_skew(ri)))
        A21 = m_add(A21, SX)
        A22 = m_sub(A22, m_mul(SX, m_skew(ri)))
        b1 = v_sub(b1, z)
        b2 = v_sub(v_sub(b2, v_cross(ri, z)), m_vec(R0i, ui))
    for rr in range(3):
        for cc in range(3):
            M6[rr, cc] = A11[3 * rr + cc]
            M6[rr, cc + 3] = A12[3 * rr + cc]
            M6[rr + 3, cc] = A21[3 * rr + cc]
            M6[rr + 3, cc + 3] = A22[3 * rr + cc]
        b6[rr] = b1[rr]
        b6[rr + 3] = b2[rr]
    solve6(M6, b6)
    a = (b6[0], b6[1], b6[2])
    dw0 = (b6[3], b6[4], b6[5])
    a_in = m_vec(R0, a)
    for k in range(3):
        out[k] = a_in[k]
        out[3 + k] = dw0[k]
    # TA accelerations, Eq. (1c): K dw_i = tau_i + m S(p) ^0R_i^T (a - S(r_i) dw0)
    Sp = _skew_p(p)
    for i in range(3):
        R0i = (tw[i, 0], tw[i, 1], tw[i, 2], tw[i, 3], tw[i, 4], tw[i, 5], tw[i, 6], tw[i, 7], tw[i, 8])
        tau = (tw[i, 9], tw[i, 10], tw[i, 11])
        ri = _vec3(mp, P_R + 3 * i)
        acc_joint = v_sub(a, v_cross(ri, dw0))  # a - S(r_i) dw0
        dwi = m_vec(Kinv, v_add(tau, v_scale(m, m_vec(Sp, mt_vec(R0i, acc_joint)))))
        out[6 + 3 * i] = dwi[0]
        out[7 + 3 * i] = dwi[1]
        out[8 + 3 * i] = dwi[2]


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def _skew_p(p):
    return m_skew(p)


@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def mt_mul_left(A, B):
    """A @ B^T."""
    return (
        A[0] * B[0] + A[1] * B[1] + A[2] * B[2], A[0] * B[3] + A[1] * B[4] + A[2] * B[5],
        A[0] * B[6] + A[1] * B[7] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[1] + A[5] * B[2], A[3] * B[3] + A[4] * B[4] + A[5] * B[5],
        A[3] * B[6] + A[4] * B[7] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[1] + A[8] * B[2], A[6] * B[3] + A[7] * B[4] + A[8] * B[5],
        A[6] * B[6] + A[7] * B[7] + A[8] * B[8],
    )


@njit(cache=True)
def w_rel_from_state(y: np.ndarray, out: np.ndarray) -> None:
    """out (3,3) <- ^i omega_{i/0} = omega_i - ^iR_I ^IR_0 omega_0 (Eq. (20c)) from the plant state y."""
    W = np.empty(3)
    for a in range(3):
        W[a] = y[6 + 3 * a] * y[15] + y[7 + 3 * a] * y[16] + y[8 + 3 * a] * y[17]  # R0 w0, inertial
    for i in range(3):
        base = 18 + 9 * i
        for a in range(3):
            wi = y[base + a] * W[0] + y[base + 3 + a] * W[1] + y[base + 6 + a] * W[2]  # R_i^T (R0 w0)
            out[i, a] = y[45 + 3 * i + a] - wi


def accelerations(
    params: VehicleParams,
    state: PlantState,
    u: np.ndarray,
    f_wind: np.ndarray | None = None,
    n_wind: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Accelerations (dv0 (3,) inertial, dw0 (3,) body 0, dw (3,3) row i in TA frame i).

    u (3,3) row i = ^i u_i, the torque as applied (no limits here, no ground); f_wind (4,3)
    inertial forces on bodies 0..3; n_wind (4,3) moments, row j in body j's own frame.
    """
    u = np.ascontiguousarray(u, dtype=float).reshape(3, 3)
    f = np.zeros((4, 3)) if f_wind is None else np.ascontiguousarray(f_wind, dtype=float).reshape(4, 3)
    n = np.zeros((4, 3)) if n_wind is None else np.ascontiguousarray(n_wind, dtype=float).reshape(4, 3)
    out = np.empty(15)
    accel_kernel(pack_params(params), state.to_vector(), u, f, n, out, np.empty((6, 6)), np.empty(6),
                 np.empty((3, 12)))
    return out[0:3].copy(), out[3:6].copy(), out[6:15].reshape(3, 3).copy()


def ta_positions(params: VehicleParams, state: PlantState) -> tuple[np.ndarray, np.ndarray]:
    """(x (3,3), v (3,3)): inertial position and velocity of each TA's CM, Section 2.2 and (A2a)."""
    p = params.p
    x = state.x0 + params.r @ state.R0.T - np.einsum("nij,j->ni", state.R, p)
    v = (
        state.v0
        + np.cross(state.w0, params.r) @ state.R0.T
        - np.einsum("nij,nj->ni", state.R, np.cross(state.w, p))
    )
    return x, v


def kinetic_energy(params: VehicleParams, state: PlantState) -> float:
    """Total kinetic energy of the four bodies [J]."""
    _, v = ta_positions(params, state)
    e = 0.5 * params.m0 * state.v0 @ state.v0 + 0.5 * state.w0 @ params.J0 @ state.w0
    e += 0.5 * params.m * np.sum(v * v) + 0.5 * np.einsum("ni,ij,nj->", state.w, params.J, state.w)
    return float(e)


def linear_momentum(params: VehicleParams, state: PlantState) -> np.ndarray:
    """Total linear momentum (3,) [kg m/s], inertial."""
    _, v = ta_positions(params, state)
    return params.m0 * state.v0 + params.m * v.sum(axis=0)


def angular_momentum(params: VehicleParams, state: PlantState) -> np.ndarray:
    """Total angular momentum (3,) about the inertial origin [kg m^2/s], inertial frame."""
    x, v = ta_positions(params, state)
    L = params.m0 * np.cross(state.x0, state.v0) + state.R0 @ params.J0 @ state.w0
    L += params.m * np.cross(x, v).sum(axis=0)
    L += np.einsum("nij,jk,nk->i", state.R, params.J, state.w)
    return L
