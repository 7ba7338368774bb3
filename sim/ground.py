"""Ground contact of the landing gear: stiff spring-damper normal force with stick-slip friction.

Three feet fixed in body 0 under the legs. Normal force per foot k*pen + c*pen_rate (never
pulling); friction from a tangential spring-damper anchored where the foot touched down, capped
at mu * N: when the cap is reached the anchor slides (a bristle model). A vehicle with its
motors stopped therefore rests without creeping; a sideways push beyond mu N makes it slide.
The anchors are updated once per integration step, outside the Runge-Kutta stages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from flightstack.model import VehicleParams
from flightstack.tuple3 import m_vec, mt_vec, v_add, v_cross
from sim.dynamics import I_R0, I_V0, I_W0, I_X0, _mat3, _vec3


@dataclass(frozen=True)
class GroundParams:
    """Landing gear and ground (defaults: CM at rest 0.0965 m above ground, Eq. (48)).

    rest_height  CM height at rest on level ground [m]
    foot_radius  horizontal distance of each foot from the CM, along each leg [m]
    k, c         normal stiffness [N/m] and damping [N s/m] per foot
    k_t, c_t     tangential (stiction) stiffness [N/m] and damping [N s/m] per foot
    mu           Coulomb friction coefficient
    """

    rest_height: float = 0.0965
    foot_radius: float = 0.19
    k: float = 2.0e4
    c: float = 600.0
    k_t: float = 2.0e4
    c_t: float = 100.0
    mu: float = 0.6

    def feet(self, params: VehicleParams) -> np.ndarray:
        """(3,3) foot positions in body 0, row k under leg k, at the depth that makes the
        static compression land the CM exactly at rest_height."""
        weight = params.mass_total * params.g
        pen = weight / (3.0 * self.k)
        dirs = params.r / np.linalg.norm(params.r, axis=1, keepdims=True)
        feet = self.foot_radius * dirs
        feet[:, 2] = -(self.rest_height + pen)
        return feet

    def as_array(self) -> np.ndarray:
        """(5,) [k, c, k_t, c_t, mu] for the kernels."""
        return np.array([self.k, self.c, self.k_t, self.c_t, self.mu])


# _nrt=False on the kernels of the step that allocate nothing: numba then keeps no reference counts
# of their array arguments, which cost a third of the step (docs/measured.md, the plant's speed).
@njit(cache=True, _nrt=False)
def ground_kernel(y, feet, gp, anchors, f_out, n_out):
    """Add the ground wrench on body 0 for state y to f_out[0] (inertial), n_out[0] (body 0).

    feet (3,3) body-0 foot positions; gp (5,) GroundParams.as_array(); anchors (3,3): columns
    0-1 the stiction anchor (x, y) of each foot, column 2 = 1 while the foot is in contact.
    """
    x0 = _vec3(y, I_X0)
    v0 = _vec3(y, I_V0)
    R0 = _mat3(y, I_R0)
    w0 = _vec3(y, I_W0)
    k, c, kt, ct, mu = gp[0], gp[1], gp[2], gp[3], gp[4]
    for f in range(3):
        cf = (feet[f, 0], feet[f, 1], feet[f, 2])
        X = v_add(x0, m_vec(R0, cf))
        pen = -X[2]
        if pen <= 0.0:
            continue
        V = v_add(v0, m_vec(R0, v_cross(w0, cf)))
        N = k * pen - c * V[2]
        if N <= 0.0:
            continue
        if anchors[f, 2] > 0.5:
            ax, ay = anchors[f, 0], anchors[f, 1]
        else:
            ax, ay = X[0], X[1]
        fx = -kt * (X[0] - ax) - ct * V[0]
        fy = -kt * (X[1] - ay) - ct * V[1]
        ft = math.sqrt(fx * fx + fy * fy)
        cap = mu * N
        if ft > cap:
            fx *= cap / ft
            fy *= cap / ft
        F = (fx, fy, N)
        nb = v_cross(cf, mt_vec(R0, F))
        for a in range(3):
            f_out[0, a] += F[a]
            n_out[0, a] += nb[a]


@njit(cache=True, _nrt=False)
def update_anchors(y, feet, gp, anchors):
    """After a step: feet out of contact forget their anchor; slipping feet drag it along."""
    x0 = _vec3(y, I_X0)
    R0 = _mat3(y, I_R0)
    k, kt, mu = gp[0], gp[2], gp[4]
    for f in range(3):
        cf = (feet[f, 0], feet[f, 1], feet[f, 2])
        X = v_add(x0, m_vec(R0, cf))
        pen = -X[2]
        if pen <= 0.0:
            anchors[f, 2] = 0.0
            continue
        if anchors[f, 2] < 0.5:
            anchors[f, 0], anchors[f, 1], anchors[f, 2] = X[0], X[1], 1.0
            continue
        dx, dy = X[0] - anchors[f, 0], X[1] - anchors[f, 1]
        dmax = mu * k * pen / kt
        dd = math.sqrt(dx * dx + dy * dy)
        if dd > dmax:
            s = dmax / dd
            anchors[f, 0] = X[0] - dx * s
            anchors[f, 1] = X[1] - dy * s
