"""The stack's 2 kHz path in one compiled call, composed of the modules' step kernels.

At each sensor sample ``fast_step`` runs, without the interpreter and without the GIL:
1. the estimator's IMU and encoder step and its snapshot (flightstack.estimator.packed);
2. the measurement the chain flies on, from that snapshot (``measure``);
3. the vectoring rate group: Section 5.1.2's filters, the q_d shaper, Eq. (28a) for the three TAs
   on the states predicted over the compensated delay, the Eq. (46) saturation
   (flightstack.control.step);
4. the command written into ``u_cmd``, and the torque acting until the next sample handed to the
   estimator's TA observer (``Estimator.on_command``).
Each stage is timestamped on CLOCK_MONOTONIC (flightstack.jitclock) into a ring of stage times, so
the estimator, the vectoring group and the output keep their own statistics in the report.

Whatever needs Python (the estimator's start, a motion-capture pose, the first pose update after
arming, the arming alignment) the stack runs through the modules' Python methods, which use the same
kernels on the same packed state: the flight is the same either way, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flightstack.control.step import CHAIN_LAYOUT as _CL
from flightstack.control.step import acting_into, vectoring_step
from flightstack.estimator.packed import LAYOUT as _EL
from flightstack.estimator.packed import SLOW_ENCODERS, SLOW_IMU, S, sample_step
from flightstack.geometry import psi0, rotation_angle
from flightstack.jitclock import clock_s
from flightstack.workspace import Layout

__all__ = ["MEASUREMENT_LAYOUT", "FLY", "W_REL_BUNDLE", "STAGES", "measure", "control_step", "fast_step",
           "StageRing", "accumulate_truth", "TRUTH_ACC_SIZE"]

# the measurement the chain flies on (flightstack.control.chain.Measurement's arrays are views of it)
MEASUREMENT_LAYOUT = Layout(("x0", 3), ("v0", 3), ("R0", (3, 3)), ("gyro", 3), ("accel", 3),
                            ("R0i", (3, 3, 3)), ("w_rel", (3, 3)), ("ta_gain", 3))
_M = {n: MEASUREMENT_LAYOUT.offset(n) for n in MEASUREMENT_LAYOUT.spans}
_MX, _MV, _MR, _MG, _MA, _MRI, _MW, _MK = (_M[n] for n in MEASUREMENT_LAYOUT.spans)
_E_STATE, _E_U, _E_SC = _EL.offset("state"), _EL.offset("u"), _EL.offset("sc")
_C_U = _CL.offset("u")

# mode bits of ``control_step``
FLY = 1  # armed, the chain started and aligned: the vectoring group runs (else zero torque)
W_REL_BUNDLE = 2  # fly on the bundle's ESC/servo velocity feedback instead of the estimator's w_rel

#: the stages timed in the ring, in order
STAGES = ("estimator", "vectoring", "output")


@njit(cache=True, nogil=True)
def measure(ews, mws, gyro, accel, w_rel_b, use_bundle):
    """The chain's measurement from the estimator's last snapshot: position, velocity, attitude, the
    gyro less its estimated bias, the accelerometer, the TA attitudes, their rates (the estimator's, or
    the bundle's feedback) and the TA observer's torque gains."""
    st = ews[_E_STATE:_E_STATE + 87]
    for a in range(3):
        mws[_MX + a] = st[a]
        mws[_MV + a] = st[3 + a]
        mws[_MG + a] = gyro[a] - st[24 + a]
        mws[_MA + a] = accel[a]
        mws[_MK + a] = st[84 + a]
    for k in range(9):
        mws[_MR + k] = st[6 + k]
    for k in range(27):
        mws[_MRI + k] = st[27 + k]
    if use_bundle:
        for i in range(3):
            for j in range(3):
                mws[_MW + 3 * i + j] = w_rel_b[i, j]
    else:
        for k in range(9):
            mws[_MW + k] = st[54 + k]


@njit(cache=True, nogil=True)
def control_step(ews, cws, u_hist, sat, fault, mws, t, gyro, accel, w_rel_b, mode, u_cmd):
    """Stages 2-4 of the module doc (the estimator has run): the measurement, the vectoring group when
    ``mode`` has FLY (zero torque otherwise), the command into u_cmd (3, 3), the acting torque to the
    estimator's observer."""
    measure(ews, mws, gyro, accel, w_rel_b, (mode & W_REL_BUNDLE) != 0)
    u_obs = ews[_E_U:_E_U + 9].reshape((3, 3))
    if mode & FLY:
        vectoring_step(cws, u_hist, sat, fault, mws[_MG:_MG + 3], mws[_MA:_MA + 3],
                       mws[_MR:_MR + 9].reshape((3, 3)), mws[_MRI:_MRI + 27].reshape((3, 3, 3)),
                       mws[_MW:_MW + 9].reshape((3, 3)), mws[_MK:_MK + 3], False)
        u = cws[_C_U:_C_U + 9]
        for i in range(3):
            for j in range(3):
                u_cmd[i, j] = u[3 * i + j]
        acting_into(cws, u_hist, u_obs)
    else:
        for i in range(3):
            for j in range(3):
                u_cmd[i, j] = 0.0
                u_obs[i, j] = 0.0
    ews[_E_SC + S.T_U] = t


@njit(cache=True, nogil=True)
def fast_step(ews, cws, u_hist, sat, fault, mws, t, gyro, accel, R0i, angles, w_rel_b, mode, u_cmd, ring):
    """One sensor sample through stages 1-4 (module doc). Returns the estimator's status bits: with a
    SLOW bit set the call stopped after stage 1 and the caller finishes the sample in Python. The stage
    times go into the ring's next row (``StageRing``)."""
    t0 = clock_s()
    status = sample_step(ews, t, gyro, accel, R0i, angles, True)
    t1 = clock_s()
    if status & (SLOW_IMU | SLOW_ENCODERS):
        return status
    control_step(ews, cws, u_hist, sat, fault, mws, t, gyro, accel, w_rel_b, mode, u_cmd)
    t2 = clock_s()
    k = int(ring[0, 0]) % (ring.shape[0] - 1) + 1
    ring[k, 0], ring[k, 1], ring[k, 2] = t, t1 - t0, t2 - t1
    ring[0, 0] += 1.0
    return status


class StageRing:
    """The stage times ``fast_step`` writes (row 0: the count written; then one row per sample: the
    sample's time, then the estimator's, the vectoring group's and the output's times [s]), drained
    into the stages' histograms (and the flight log's task timing) at a slow rate."""

    def __init__(self, histograms: dict, depth: int = 256) -> None:
        self.rows = np.zeros((depth + 1, 1 + len(STAGES)))
        self.histograms = histograms  # name -> LogHistogram
        self._read = 0

    def set_output(self, seconds: float) -> None:
        """The output stage's time of the latest row (the command's publication, in Python)."""
        k = int(self.rows[0, 0])
        if k:
            self.rows[(k - 1) % (self.rows.shape[0] - 1) + 1, 3] = seconds

    def latest(self) -> tuple[float, float]:
        """(estimator, vectoring) stage times [s] of the row written last."""
        k = int(self.rows[0, 0])
        row = self.rows[(k - 1) % (self.rows.shape[0] - 1) + 1]
        return float(row[1]), float(row[2])

    def drain(self, log_timing=None) -> None:
        """Move the rows written since the last drain into the histograms, and into
        ``log_timing(t (n,), stage, seconds (n,))`` when given (``FlightLogger.log_task_timing_many``;
        older rows, overwritten before a drain, are lost: drain at least once per ``depth`` samples)."""
        n = int(self.rows[0, 0])
        depth = self.rows.shape[0] - 1
        k0 = max(self._read, n - depth)
        if n > k0:
            rows = self.rows[np.arange(k0, n) % depth + 1]  # in the order they were written
            for j, name in enumerate(STAGES):
                self.histograms[name].add_many(rows[:, 1 + j].tolist())
                if log_timing is not None:
                    log_timing(rows[:, 0], name, rows[:, 1 + j])
        self._read = n


# the truth-only error sums of the stack's report (``accumulate_truth``): samples, sum of squared
# attitude and position estimate errors, samples holding, largest tracking error and Psi_0 there
TA_N, TA_ATT2, TA_POS2, TA_N_HOLD, TA_TRACK_MAX, TA_PSI0_MAX = range(6)
TRUTH_ACC_SIZE = 6


@njit(cache=True, nogil=True)
def accumulate_truth(acc, R0_est, x0_est, R0_true, x0_true, hold, x_sp, R_sp):
    """One sample's estimate errors against the plant's truth (for the report only: the stack never
    flies on truth), and while ``hold`` the tracking error from the setpoint (x_sp, R_sp)."""
    acc[TA_N] += 1.0
    acc[TA_ATT2] += rotation_angle(R0_est.T @ R0_true) ** 2
    d = 0.0
    for a in range(3):
        d += (x0_est[a] - x0_true[a]) ** 2
    acc[TA_POS2] += d
    if hold:
        acc[TA_N_HOLD] += 1.0
        e = 0.0
        for a in range(3):
            e += (x0_true[a] - x_sp[a]) ** 2
        acc[TA_TRACK_MAX] = max(acc[TA_TRACK_MAX], e ** 0.5)
        acc[TA_PSI0_MAX] = max(acc[TA_PSI0_MAX], psi0(R0_true, R_sp))
