"""The in-process lockstep loop's vectoring periods in one compiled call.

Between two pose updates (every 4th vectoring period) nothing needs Python: per period the
sensor models sample the plant (``sim.sensors._suite_kernel``), the chain's vectoring rate group
runs over its packed state (``flightstack.control.step.vectoring_step``, the kernel the flight
stack's 2 kHz call runs), and the plant integrates its 5 steps (``sim.plant.plant_steps``, the
kernel ``Plant.step`` runs): the kernels the object API calls one at a time, composed here over
the modules' packed state (the plant's workspace, the chain's, the measurement's) without the
interpreter in between. The sensor normals are drawn beforehand from the suite's own streams, so
a run is bit for bit the one the object API would fly.
"""

from __future__ import annotations

from numba import njit

from flightstack.control.step import CHAIN_LAYOUT, vectoring_step
from flightstack.runtime.fastpath import MEASUREMENT_LAYOUT
from sim.dynamics import w_rel_from_state
from sim.plant import plant_acc, plant_steps, plant_u_applied, set_wind
from sim.sensors import _suite_kernel

__all__ = ["run_periods"]

_QD, _U = CHAIN_LAYOUT.offset("q_d"), CHAIN_LAYOUT.offset("u")
_MX, _MV, _MR, _MG, _MA, _MRI, _MW, _MK = (MEASUREMENT_LAYOUT.offset(n) for n in MEASUREMENT_LAYOUT.spans)


@njit(cache=True)
def run_periods(nper, ws, m33, m43, y, n0, steps, winds, wind_given, z_imu, z_att, sensors, noise,
                cw, u_hist, sat, fault, mws, rec_y, rec_u, rec_qd, rec_sat):
    """nper vectoring periods (see module doc) from plant step n0, starting from the measurement
    already in the measurement workspace mws; every period after the first samples its own, and the
    sample of the period after the last is left in mws (for the pose update that precedes it).
    ws, m33, m43, y: the plant's packed state (``Plant.workspace``), stepped ``steps`` a period;
    winds (nper, 3): each period's wind, written when ``wind_given`` (a wind the plant's kernel does
    not evaluate). z_imu, z_att, noise hold one row per sample taken: max(nper, 1) (nper = 0 only
    samples); sensors: ``SensorSuite.kernel_args()``. cw, u_hist, sat, fault: ``ControlChain.workspace()``.
    Returns (periods with a saturated command, ok); ok is False if a command was not finite (the loop
    stops there)."""
    sp, bias, Gs, offsets = sensors
    acc, u_applied = plant_acc(ws), plant_u_applied(m33)
    q_d, u = cw[_QD:_QD + 9].reshape((3, 3)), cw[_U:_U + 9].reshape((3, 3))
    n_sat_periods = 0
    for j in range(nper):
        if j > 0:
            _measure(y, acc, z_imu[j - 1], z_att[j - 1], noise[j - 1], sp, bias, Gs, offsets, mws)
        n = vectoring_step(cw, u_hist, sat, fault, mws[_MG:_MG + 3], mws[_MA:_MA + 3],
                           mws[_MR:_MR + 9].reshape((3, 3)), mws[_MRI:_MRI + 27].reshape((3, 3, 3)),
                           mws[_MW:_MW + 9].reshape((3, 3)), mws[_MK:_MK + 3], False)
        for k in range(54):
            rec_y[j, k] = y[k]
        for i in range(3):
            for a in range(3):
                rec_u[j, i, a] = u_applied[i, a]
                rec_qd[j, i, a] = q_d[i, a]
        rec_sat[j] = n > 0
        if n > 0:
            n_sat_periods += 1
        if wind_given:
            set_wind(ws, winds[j])
        if not plant_steps(ws, m33, m43, y, u, n0 + j * steps, steps, True):
            return n_sat_periods, False
    last = max(nper, 1) - 1
    _measure(y, acc, z_imu[last], z_att[last], noise[last], sp, bias, Gs, offsets, mws)
    return n_sat_periods, True


@njit(cache=True)
def _measure(y, acc, z_imu, z_att, noise, sp, bias, Gs, offsets, mws):
    """The scenario's measurement model at the plant's present state into the measurement workspace
    (SensorSuite.sample's kernel; position and velocity from truth plus the given noise)."""
    R0 = y[6:15].reshape((3, 3))
    R = y[18:45].reshape((3, 3, 3))
    gyro, accel, enc, _, R0_est = _suite_kernel(R0, y[15:18], acc[0:3], R, z_imu, z_att, sp, bias, Gs,
                                                offsets)
    w_rel_from_state(y, mws[_MW:_MW + 9].reshape((3, 3)))
    for a in range(3):
        mws[_MX + a] = y[a] + noise[a]
        mws[_MV + a] = y[3 + a] + noise[3 + a]
        mws[_MG + a] = gyro[a]
        mws[_MA + a] = accel[a]
    for a in range(3):
        for b in range(3):
            mws[_MR + 3 * a + b] = R0_est[a, b]
    for i in range(3):
        for a in range(3):
            for b in range(3):
                mws[_MRI + 9 * i + 3 * a + b] = enc[i, a, b]
