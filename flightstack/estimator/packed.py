"""The estimator's packed state and its 2 kHz step kernel.

Every array and scalar ``Estimator.on_imu`` and ``Estimator.on_encoders`` touch lives in one flat
float64 workspace (flightstack.workspace): the ``Estimator`` holds views of its parts, and
``sample_step`` runs both inputs of one sensor instant, and the snapshot ``Estimator.state`` takes,
in one compiled call over it. The kernel flies the steady state only; whatever needs the
estimator's Python (its start, the first samples after a restart, the TA observer's start, a
motion-capture pose waiting for its IMU sample) it hands back, before changing anything, as a
status bit, and the caller runs the Python method instead (the same arithmetic: the kernels of
flightstack.estimator._kernels). A refused input is counted by the caller from the status.
"""

from __future__ import annotations

import enum

import numpy as np
from numba import njit

from flightstack.butterworth import Butterworth2, _bw_reset, _bw_step
from flightstack.estimator import _kernels as kn
from flightstack.estimator.health import Fault
from flightstack.workspace import Layout, ScalarField

__all__ = ["LAYOUT", "S", "N_SC", "SC_OFFSET", "ScalarField", "history_size", "bind_history", "sample_step",
           "pack_into", "SLOW_IMU", "SLOW_ENCODERS", "IMU_REFUSED", "ENCODERS_REFUSED"]


class S(enum.IntEnum):
    """Indices of the workspace's scalars ``sc``: the state first, then constants set at start (an
    IntEnum: numba compiles its members in as constants)."""

    NOW = 0
    T_IMU = 1
    T = 2
    FLAGS = 3
    LATCHED = 4
    SLOT = 5
    BW_SEEDED = 6
    ENC_MODE = 7
    T_ENC = 8
    T_U = 9
    OBS_ON = 10
    INITIALISED = 11
    N_PENDING = 12
    T_RESET = 13
    T_MOCAP = 14
    FAULTS = 15
    N_HIST = 16
    K_DT_NOMINAL = 17
    K_ATT_VAR_MAX = 18
    K_POS_VAR_MAX = 19
    K_TA_MODEL = 20
    K_COMMAND_TIMEOUT = 21
    K_BMBT = 22
    K_ENCODER_R = 23
    K_TA_SUBSTEPS = 24
    K_KAP_MIN = 25
    K_KAP_MAX = 26
    K_IMU_TIMEOUT = 27
    K_ENCODER_TIMEOUT = 28
    K_MOCAP_TIMEOUT = 29


N_SC = 30
# flightstack.estimator._kernels.pack_state_into's snapshot
STATE_SIZE = kn.STATE_SIZE

LAYOUT = Layout(
    ("sc", N_SC), ("R", (3, 3)), ("b", 3), ("P", (kn.N_ERR, kn.N_ERR)), ("nav", (3, 3)), ("prev", 7),
    ("out", 11), ("sig", (3, 3)), ("trk", (3, 3, 3)), ("w_rel", (3, 3)), ("w_rel_kin", (3, 3)),
    ("R0i", (3, 3, 3)), ("obs_R", (3, 3, 3)), ("obs_x", (3, 5)), ("obs_P", (3, 8, 8)), ("obs_res", 3),
    ("obs_w0", 3), ("u", (3, 3)), ("par", 8), ("G", (3, 3, 3)), ("enc_gains", (3, 3)), ("J", (3, 3)),
    ("Ji", (3, 3)), ("q_ta", 3), ("bw_state", Butterworth2.state_size(9)), ("state", STATE_SIZE),
)
SC_OFFSET = LAYOUT.offset("sc")
(_SC, _R, _B, _P, _NAV, _PREV, _OUT, _SIG, _TRK, _WREL, _WRELK, _R0I, _OBSR, _OBSX, _OBSP, _OBSRES, _OBSW0,
 _U, _PAR, _G, _EG, _J, _JI, _QTA, _BW, _STATE) = (LAYOUT.offset(n) for n in LAYOUT.spans)
_HIST = LAYOUT.size

# status bits of ``sample_step``
SLOW_IMU = 1  # nothing changed: run Estimator.on_imu and on_encoders
SLOW_ENCODERS = 2  # the IMU sample is in: run Estimator.on_encoders
IMU_REFUSED = 4
ENCODERS_REFUSED = 8

_IMU_INVALID = int(Fault.IMU_INVALID)
_ENCODER_INVALID = int(Fault.ENCODER_INVALID)
_NONFINITE = int(Fault.NONFINITE)
_COVARIANCE = int(Fault.COVARIANCE)
_IMU_STALE = int(Fault.IMU_STALE)
_ENCODER_STALE = int(Fault.ENCODER_STALE)
_MOCAP_STALE = int(Fault.MOCAP_STALE)


def history_size(n: int) -> int:
    """The values a history of n IMU instants takes after the layout's parts."""
    return 13 * n


def bind_history(ws: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hist_R (n, 3, 3), hist_x (n, 3), hist_t (n,)) as views of the workspace's end."""
    h = ws[_HIST:_HIST + 13 * n]
    return h[:9 * n].reshape(n, 3, 3), h[9 * n:12 * n].reshape(n, 3), h[12 * n:13 * n]


@njit(cache=True)
def pack_into(ws: np.ndarray, t: float) -> None:
    """The snapshot ``Estimator.state(t)`` returns, into the workspace's ``state`` part, and the
    faults present at t (``Estimator.faults``: the stale inputs added, and latched) into sc."""
    sc = ws[_SC:_SC + N_SC]
    now = max(t, sc[S.NOW])
    f = int(sc[S.FLAGS])
    if now - max(sc[S.T_IMU], sc[S.T_RESET]) > sc[S.K_IMU_TIMEOUT]:
        f |= _IMU_STALE
    if now - max(sc[S.T_ENC], sc[S.T_RESET]) > sc[S.K_ENCODER_TIMEOUT]:
        f |= _ENCODER_STALE
    if now - max(sc[S.T_MOCAP], sc[S.T_RESET]) > sc[S.K_MOCAP_TIMEOUT]:
        f |= _MOCAP_STALE
    sc[S.LATCHED] = int(sc[S.LATCHED]) | f
    sc[S.FAULTS] = f
    kn.pack_state_into(ws[_R:_R + 9].reshape((3, 3)), ws[_B:_B + 3], ws[_NAV:_NAV + 9].reshape((3, 3)),
                       ws[_SIG:_SIG + 9].reshape((3, 3)), ws[_R0I:_R0I + 27].reshape((3, 3, 3)),
                       ws[_WREL:_WREL + 9].reshape((3, 3)), ws[_TRK:_TRK + 27].reshape((3, 3, 3)),
                       ws[_OBSX:_OBSX + 15].reshape((3, 5)), ws[_STATE:_STATE + STATE_SIZE])


@njit(cache=True)
def sample_step(ws: np.ndarray, t: float, gyro: np.ndarray, accel: np.ndarray, R0i: np.ndarray,
                angles: np.ndarray, pack: bool) -> int:
    """One sensor instant at t [s]: ``Estimator.on_imu(t, gyro, accel)`` then
    ``Estimator.on_encoders(t, R0i, angles)`` in the steady state (module doc); returns the status
    bits. With ``pack`` and neither SLOW bit set the snapshot of t is packed too (``pack_into``;
    not when a motion-capture pose of the instant follows)."""
    sc = ws[_SC:_SC + N_SC]
    prev = ws[_PREV:_PREV + 7]
    # --- the IMU sample (on_imu): the steady state only, checked before anything changes
    if not (sc[S.INITIALISED] != 0.0 and prev[6] != 0.0 and sc[S.N_PENDING] == 0.0 and t - sc[S.T_IMU] > 0.0):
        return SLOW_IMU
    status = 0
    if t > sc[S.NOW]:
        sc[S.NOW] = t
    n_hist = int(sc[S.N_HIST])
    h = ws[_HIST:_HIST + 13 * n_hist]
    out = ws[_OUT:_OUT + 11]
    slot = int(sc[S.SLOT])
    code = kn.imu_step(ws[_R:_R + 9].reshape((3, 3)), ws[_B:_B + 3], ws[_P:_P + kn.N_ERR * kn.N_ERR].reshape(
        (kn.N_ERR, kn.N_ERR)), ws[_NAV:_NAV + 9].reshape((3, 3)), prev, gyro, accel, t - sc[S.T_IMU],
        ws[_PAR:_PAR + 8], out, h[:9 * n_hist].reshape((n_hist, 3, 3)),
        h[9 * n_hist:12 * n_hist].reshape((n_hist, 3)), h[12 * n_hist:13 * n_hist], slot, t)
    flags = int(sc[S.FLAGS])
    latched = int(sc[S.LATCHED])
    if code == kn.IMU_INPUT_INVALID:
        status |= IMU_REFUSED
        flags |= _IMU_INVALID
        latched |= _IMU_INVALID
    else:
        sc[S.SLOT] = slot + 1 if slot + 1 < n_hist else 0
        sc[S.T_IMU] = t
        sc[S.T] = t
        flags &= ~_IMU_INVALID
        if code == kn.IMU_STATE_NONFINITE:
            flags |= _NONFINITE
            latched |= _NONFINITE
        bw = ws[_BW:_BW + 32]
        z1, z2, y, c = bw[0:9], bw[9:18], bw[18:27], bw[27:32]
        if sc[S.BW_SEEDED] == 0.0:
            _bw_reset(out[:9], z1, z2, c, y)
            sc[S.BW_SEEDED] = 1.0
        _bw_step(out[:9], z1, z2, c, y)
        sig = ws[_SIG:_SIG + 9]
        for k in range(9):
            sig[k] = y[k]
        if not (out[9] <= sc[S.K_ATT_VAR_MAX] and 0.0 < out[10] <= sc[S.K_POS_VAR_MAX]):
            flags |= _COVARIANCE
            latched |= _COVARIANCE
        elif flags & _COVARIANCE:
            flags &= ~_COVARIANCE
    sc[S.FLAGS] = flags
    sc[S.LATCHED] = latched
    # --- the encoder sample (on_encoders): the steady state of the trackers only, and not the
    # instant the TA observer starts
    mode = int(sc[S.ENC_MODE])
    observe = (sc[S.K_TA_MODEL] != 0.0 and mode == 2 and sc[S.INITIALISED] != 0.0
               and t - sc[S.T_U] <= sc[S.K_COMMAND_TIMEOUT])
    if mode != 2 or not t - sc[S.T_ENC] > 0.0 or (observe and sc[S.OBS_ON] == 0.0):
        return status | SLOW_ENCODERS
    if t > sc[S.NOW]:
        sc[S.NOW] = t
    sc[S.OBS_ON] = 1.0 if observe else 0.0
    w0 = out[:3]
    obs_w0 = ws[_OBSW0:_OBSW0 + 3]
    ok = kn.encoder_sample(
        ws[_TRK:_TRK + 27].reshape((3, 3, 3)), ws[_EG:_EG + 9].reshape((3, 3)),
        ws[_G:_G + 27].reshape((3, 3, 3)),
        R0i, angles, t - sc[S.T_ENC], mode, ws[_WRELK:_WRELK + 9].reshape((3, 3)),
        ws[_R0I:_R0I + 27].reshape((3, 3, 3)), observe, ws[_OBSR:_OBSR + 27].reshape((3, 3, 3)),
        ws[_OBSX:_OBSX + 15].reshape((3, 5)), ws[_OBSP:_OBSP + 192].reshape((3, 8, 8)),
        ws[_U:_U + 9].reshape((3, 3)), obs_w0, w0, ws[_J:_J + 9].reshape((3, 3)),
        ws[_JI:_JI + 9].reshape((3, 3)),
        sc[S.K_BMBT], ws[_QTA:_QTA + 3], int(sc[S.K_TA_SUBSTEPS]), sc[S.K_ENCODER_R],
        ws[_WREL:_WREL + 9].reshape((3, 3)), ws[_OBSRES:_OBSRES + 3], sc[S.K_KAP_MIN], sc[S.K_KAP_MAX])
    if not ok:
        status |= ENCODERS_REFUSED
        sc[S.FLAGS] = int(sc[S.FLAGS]) | _ENCODER_INVALID
        sc[S.LATCHED] = int(sc[S.LATCHED]) | _ENCODER_INVALID
    else:
        sc[S.ENC_MODE] = 2
        for k in range(3):
            obs_w0[k] = w0[k]
        sc[S.T_ENC] = t
        sc[S.FLAGS] = int(sc[S.FLAGS]) & ~_ENCODER_INVALID
    if pack:
        pack_into(ws, t)
    return status
