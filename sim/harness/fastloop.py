"""The in-process lockstep loop's vectoring periods in one compiled call.

Between two pose updates (every 4th vectoring period) nothing needs Python: per period the
sensor models sample the plant (``sim.sensors._suite_kernel``), the chain's vectoring rate group
runs over its packed state (``flightstack.control.step.vectoring_step``, the kernel the flight
stack's 2 kHz call runs), and the plant integrates its 5 steps
(``sim.integrator.command_hold`` + ``rkmk4_steps``): the same kernels the object API calls one at
a time (Plant.step, SensorSuite.sample, ControlChain.vectoring_group), composed here without the
interpreter in between. The sensor normals are drawn beforehand from the suite's own streams, so
a run is bit for bit the one the object API would fly.
"""

from __future__ import annotations

from numba import njit

from flightstack.control.step import vectoring_step
from sim.dynamics import w_rel_from_state
from sim.integrator import command_hold, rkmk4_steps
from sim.sensors import _suite_kernel

__all__ = ["run_periods"]


@njit(cache=True)
def run_periods(nper, y, mp, hold, mode, lim, act, steps, dt, f0, n0, winds, cda, arm, rho, air, feet, gp,
                anchors, ground, acc, u_applied, stats,
                z_imu, z_att, sp, bias, Gs, offsets, noise,
                cw, u_hist, sat, fault, q_d, u,
                mx0, mv0, mR0, mgyro, maccel, mR0i, mw_rel, kap,
                rec_y, rec_u, rec_qd, rec_sat):
    """nper vectoring periods (see module doc) starting from the measurement already in the m*
    buffers; every period after the first samples its own, and the sample of the period after
    the last is left in the buffers (for the pose update that precedes it). z_imu, z_att, noise
    hold one row per sample taken: max(nper, 1) (nper = 0 only samples). cw, u_hist, sat, fault:
    the chain's workspace and its own arrays (``ControlChain``), q_d and u views of it. Returns
    (periods with a saturated command, ok); ok is False if a command was not finite (the loop stops
    there)."""
    n_sat_periods = 0
    for j in range(nper):
        if j > 0:
            _measure(y, acc, z_imu[j - 1], z_att[j - 1], noise[j - 1], sp, bias, Gs, offsets,
                     mx0, mv0, mR0, mgyro, maccel, mR0i, mw_rel)
        n = vectoring_step(cw, u_hist, sat, fault, mgyro, maccel, mR0, mR0i, mw_rel, kap, False)
        for k in range(54):
            rec_y[j, k] = y[k]
        for i in range(3):
            for a in range(3):
                rec_u[j, i, a] = u_applied[i, a]
                rec_qd[j, i, a] = q_d[i, a]
        rec_sat[j] = n > 0
        if n > 0:
            n_sat_periods += 1
        if not command_hold(mp, y, u, mode, lim, act, hold, stats):
            return n_sat_periods, False
        rkmk4_steps(mp, y, hold, mode, act, steps, dt, f0, n0, winds[j], cda, arm, rho, air, feet, gp,
                    anchors, ground, acc, u_applied, stats)
    last = max(nper, 1) - 1
    _measure(y, acc, z_imu[last], z_att[last], noise[last], sp, bias, Gs, offsets,
             mx0, mv0, mR0, mgyro, maccel, mR0i, mw_rel)
    return n_sat_periods, True


@njit(cache=True)
def _measure(y, acc, z_imu, z_att, noise, sp, bias, Gs, offsets, mx0, mv0, mR0, mgyro, maccel, mR0i, mw_rel):
    """The scenario's measurement model at the plant's present state into the m* buffers
    (SensorSuite.sample's kernel; position and velocity from truth plus the given noise)."""
    R0 = y[6:15].reshape((3, 3))
    R = y[18:45].reshape((3, 3, 3))
    gyro, accel, enc, _, R0_est = _suite_kernel(R0, y[15:18], acc[0:3], R, z_imu, z_att, sp, bias, Gs,
                                                offsets)
    w_rel_from_state(y, mw_rel)
    for a in range(3):
        mx0[a] = y[a] + noise[a]
        mv0[a] = y[3 + a] + noise[3 + a]
        mgyro[a] = gyro[a]
        maccel[a] = accel[a]
        for b in range(3):
            mR0[a, b] = R0_est[a, b]
    for i in range(3):
        for a in range(3):
            for b in range(3):
                mR0i[i, a, b] = enc[i, a, b]
