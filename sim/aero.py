"""Aerodynamic drag on the four bodies, Section 5.1.4 (compiled kernel).

Each body j feels the drag equation at its application point (0.03 ^0e3 for body 0, 0.01 ^ie3
for the TAs) from its air-relative velocity there, in its own frame:
    f_j = -1/2 rho |v_rel| (C_D A_D)_j v_rel,     n_j = (arm_j e3) x f_j.
"""

from __future__ import annotations

import math

from numba import njit

from flightstack.tuple3 import m_vec, mt_vec, v_add, v_cross, v_sub
from sim.dynamics import I_R, I_R0, I_V0, I_W, I_W0, P_P, P_R, _mat3, _vec3


# _nrt=False on the kernels of the step that allocate nothing: numba then keeps no reference counts
# of their array arguments, which cost a third of the step (docs/measured.md, the plant's speed).
@njit(cache=True, _nrt=False, fastmath=True, error_model="numpy")
def drag_kernel(mp, y, wind, cda, arm, rho, f_out, n_out):
    """Add the drag wrench of state y (54,) in wind (3,) [m/s, inertial] to f_out, n_out (4,3).

    cda (4,3) diagonal of C_D A_D per body [m^2]; arm (4,) application point along e3 [m];
    f_out rows are inertial forces, n_out rows moments about each CM in the body's frame.
    """
    R0 = _mat3(y, I_R0)
    v0 = _vec3(y, I_V0)
    w0 = _vec3(y, I_W0)
    p = _vec3(mp, P_P)
    for j in range(4):
        if j == 0:
            Rj = R0
            wj = w0
            vcm = v0
        else:
            i = j - 1
            Rj = _mat3(y, I_R + 9 * i)
            wj = _vec3(y, I_W + 3 * i)
            ri = _vec3(mp, P_R + 3 * i)
            # ^I v_i = v0 + R0 (w0 x r_i) - R_i (w_i x p_i), (A2a)
            vcm = v_sub(v_add(v0, m_vec(R0, v_cross(w0, ri))), m_vec(Rj, v_cross(wj, p)))
        pt = (0.0, 0.0, arm[j])
        vb = v_add(mt_vec(Rj, v_sub(vcm, wind)), v_cross(wj, pt))
        sp = math.sqrt(vb[0] * vb[0] + vb[1] * vb[1] + vb[2] * vb[2])
        k = -0.5 * rho * sp
        fb = (k * cda[j, 0] * vb[0], k * cda[j, 1] * vb[1], k * cda[j, 2] * vb[2])
        fi = m_vec(Rj, fb)
        nb = v_cross(pt, fb)
        for a in range(3):
            f_out[j, a] += fi[a]
            n_out[j, a] += nb[a]
