"""Mission feasibility: does the vehicle's model say it can fly this pose trajectory? (Section 4.4)

The trajectory is sampled densely (every ``dt`` s, default 0.02 s, and at every knot). At each sample
the feed-forward wrench body 0 needs is

    f0 = (m0 + 3 m) (a_d + g E3)                                                     (inertial, N)
    n0 = J_tot dw_d + w_d x (J_tot w_d) + w_d x H_rotors                            (body 0, N m)

with J_tot = J0 + sum_i (J + m (|r_i|^2 1 - r_i r_i^T)) (the TAs carried rigidly) and H_rotors the
three spinning rotors' angular momentum (from the first pass's spins and pointing). The stack's own
allocator (flightstack.control.allocation, Eqs. (39)-(40)) turns the wrench into the thrust vectors
F_i, pointings q_i and spins. Checked, each against TRI_MIS_MARGIN times the limit:

- spin motor: u_i3 = b_m |F_i| + J_33 d(spin_i)/dt <= u_spin_max (0.3 N m, so |F_i| <~ 0.3 / b_m);
  and |F_i| above 5 % of hover (no free fall, Section 4.3's zero-thrust case);
- gimbal torque, Eq. (46a) and the XL430 envelope: the torque that turns the spinning rotor's axis is
  estimated as u_perp = J_33 spin |dq_I/dt| + J_max |d^2 q_I/dt^2| (gyroscopic plus inertial, q_I the
  thrust axis in the inertial frame), its rate as w_perp = |dq_0/dt| (q_0 in body 0). The envelope is
  stall (1 - w / w_no_load) per axis; using the norms u_perp >= |u_ij| and w_perp >= |w_ij| for both
  gimbal axes is a conservative estimate (it also ignores the tracking-error torque the loop adds,
  about J s^2 theta per radian of pointing lag, docs/measured.md: keep the margin for it);
- antipodal steps (Eqs. (31), (41)): no body-attitude and no thrust-direction change between
  consecutive samples larger than ``max_step_deg``;
- the gimbal option's lock (docs/architecture.md): the propeller axis stays ``gimbal_lock_margin_deg``
  away from the outer axis (the leg);
- geofence: horizontal distance from home <= GF_MAX_HOR_DIST, height above home <= GF_MAX_VER_DIST
  (0 disables either), and no dip below the ground.

The first violation in time is reported with the item the segment flies to, the time and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from flightstack.control.allocation import allocate, allocation_matrix
from flightstack.mission.geo import GeoFrame
from flightstack.mission.plan import MissionLimits, MissionPlan
from flightstack.model import XL430, ActuatorLimits, VehicleParams

__all__ = ["VehicleModel", "FeasibilityReport", "check_plan", "MAX_SAMPLES", "warm"]

#: at most this many samples (long missions are sampled more coarsely than ``dt``)
MAX_SAMPLES = 3000


@dataclass(frozen=True)
class VehicleModel:
    """What the feasibility check knows of the vehicle (the stack's estimates, not the plant's truth).

    params: VehicleParams; limits: Eq. (46) command limits; servo: XL430 envelope; gimbal: True for
    the two-axis gimbal option of docs/architecture.md (its lock is refused);
    spin_sign (3,): sgn of each rotor's spin;
    ground_z [m]: CM height standing on the gear; dt [s]: sampling step; max_step_deg: largest attitude
    or thrust-direction change between samples (a jump that no smooth trajectory makes: an antipodal or
    discontinuous command).
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    servo: XL430 = field(default_factory=XL430)
    gimbal: bool = False
    gimbal_lock_margin_deg: float = 10.0
    spin_sign: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ground_z: float = 0.0965
    dt: float = 0.02
    max_step_deg: float = 30.0

    @property
    def thrust_max(self) -> float:
        """Largest thrust per TA the spin motor holds against propeller drag: u_spin_max / b_m [N]."""
        return self.limits.u_spin_max / max(self.params.b_m, 1e-9)


@dataclass
class FeasibilityReport:
    """Result of :func:`check_plan`: ok, the first violation (text, item seq, time [s from start], limit
    name) and the peaks found (thrust [N], spin-motor torque [N m], gimbal torque [N m], gimbal rate
    [rad/s], largest fraction of the XL430 envelope used, min thrust [N])."""

    ok: bool = True
    text: str = ""
    seq: int | None = None
    t: float | None = None
    limit: str = ""
    max_thrust: float = 0.0
    max_spin_torque: float = 0.0
    max_gimbal_torque: float = 0.0
    max_gimbal_rate: float = 0.0
    max_envelope_use: float = 0.0
    min_thrust: float = math.inf
    samples: int = 0


@njit(cache=True)
def _allocate_batch(R, f0, n_rigid, w, signs, r_leg, p_hat, b_m, b_T, J33):
    """Eqs. (39)-(40) at every sample: (F (M, 3, 3) inertial thrusts [N], q (M, 3, 3) body pointings,
    spin (M, 3) [rad/s]); a first pass gives the rotors' momentum, the second adds w x H to the torque."""
    M = R.shape[0]
    F = np.empty((M, 3, 3))
    Q0 = np.empty((M, 3, 3))
    spin = np.empty((M, 3))
    R0i = np.zeros((3, 3, 3))
    q_prev = np.zeros((3, 3))
    for i in range(3):
        for a in range(3):
            R0i[i, a, a] = 1.0
        q_prev[i, 2] = 1.0
    for k in range(M):
        Rk = R[k]
        A = allocation_matrix(Rk, R0i, signs, r_leg, p_hat, b_m)
        Fk, qk, sk = allocate(f0[k], n_rigid[k], A, Rk, q_prev, b_T)
        H = np.zeros(3)
        for i in range(3):
            for a in range(3):
                H[a] += J33 * sk[i] * signs[i] * qk[i, a]
        wk = w[k]
        n = n_rigid[k].copy()
        n[0] += wk[1] * H[2] - wk[2] * H[1]
        n[1] += wk[2] * H[0] - wk[0] * H[2]
        n[2] += wk[0] * H[1] - wk[1] * H[0]
        Fk, qk, sk = allocate(f0[k], n, A, Rk, q_prev, b_T)
        F[k] = Fk
        Q0[k] = qk
        spin[k] = sk
        q_prev = qk
    return F, Q0, spin


_WARM = False


def warm() -> None:
    """Compile (or load from numba's cache) the batch allocation once per process, so the first
    validation (inside a mission upload, before its MISSION_ACK) does not pay for it."""
    global _WARM
    if _WARM:
        return
    P = VehicleParams()
    R = np.eye(3)[None].copy()
    f0 = np.array([[0.0, 0.0, P.mass_total * P.g]])
    z = np.zeros((1, 3))
    _allocate_batch(R, f0, z, z, np.ones(3), np.ascontiguousarray(P.r), np.zeros(3), P.b_m, P.b_T, 5.77e-5)
    _WARM = True


def _sample_times(plan: MissionPlan, dt: float) -> np.ndarray:
    """An even grid over the run with every waypoint's time in it. A grid point closer than a quarter
    step to a waypoint gives way to it: a grid point 1e-15 s from a knot (a start time of 0.7015 s
    put 4.701499999999999 beside 4.7015) made np.gradient divide the spin's rounding by that gap and
    refuse a gentle mission for a spin acceleration of 2432 rad/s^2."""
    t0, t1 = plan.trajectory.t_start, plan.trajectory.t_end
    dt = max(dt, (t1 - t0) / MAX_SAMPLES)
    n = max(2, int(math.ceil((t1 - t0) / dt)) + 1)
    grid = np.linspace(t0, t1, n)
    knots = np.unique(np.array([wp.t for wp in plan.waypoints], dtype=float))
    if knots.size:
        gap = 0.25 * (t1 - t0) / (n - 1) if n > 1 else 0.0
        j = np.clip(np.searchsorted(knots, grid), 1, knots.size) - 1
        near = np.minimum(np.abs(grid - knots[j]), np.abs(grid - knots[np.minimum(j + 1, knots.size - 1)]))
        grid = grid[near >= gap]
        # knots closer than the gap to each other: the first of them
        knots = knots[np.concatenate([[True], np.diff(knots) >= gap])] if knots.size > 1 else knots
    return np.unique(np.concatenate([grid, knots]))


def check_plan(
    plan: MissionPlan, model: VehicleModel, limits: MissionLimits, geo: GeoFrame
) -> FeasibilityReport:
    """Check a planned run against the vehicle model (see module doc). Never raises for infeasibility."""
    P = model.params
    rep = FeasibilityReport()
    traj = plan.trajectory
    t = _sample_times(plan, model.dt)
    M = t.size
    rep.samples = M
    knots = traj.t_knots
    seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)

    fails: list[tuple[int, str, str]] = []

    def fail(k: int, limit: str, what: str) -> None:
        fails.append((int(k), limit, what))

    sp = traj.evaluate_many(t)
    x, a, R, w, dw = sp.x, sp.a, sp.R_d, sp.w_d, sp.dw_d
    # geofence and ground
    home = geo.home_enu
    hor = np.hypot(x[:, 0] - home[0], x[:, 1] - home[1])
    ver = x[:, 2] - home[2]
    if limits.gf_hor > 0.0 and np.any(hor > limits.gf_hor):
        k = int(np.argmax(hor > limits.gf_hor))
        fail(k, "GF_MAX_HOR_DIST", f"{hor[k]:.1f} m from home > GF_MAX_HOR_DIST {limits.gf_hor:g} m")
    if limits.gf_ver > 0.0 and np.any(ver > limits.gf_ver):
        k = int(np.argmax(ver > limits.gf_ver))
        fail(k, "GF_MAX_VER_DIST", f"{ver[k]:.1f} m above home > GF_MAX_VER_DIST {limits.gf_ver:g} m")
    low = x[:, 2] < home[2] + model.ground_z - 0.02
    if np.any(low):
        k = int(np.argmax(low))
        fail(k, "ground", f"trajectory {home[2] + model.ground_z - x[k, 2]:.2f} m below the ground stance")
    # body attitude steps (antipodal rule, Eq. (41))
    cos_step = math.cos(math.radians(model.max_step_deg))
    if M > 1:
        tr = np.einsum("kij,kij->k", R[:-1], R[1:])  # trace(R_k^T R_k+1)
        c = (tr - 1.0) / 2.0
        if np.any(c < cos_step):
            k = int(np.argmax(c < cos_step))
            ang = math.degrees(math.acos(max(-1.0, min(1.0, c[k]))))
            fail(
                k,
                "attitude step",
                f"desired attitude steps {ang:.0f} deg between samples "
                f"(> {model.max_step_deg:g} deg; antipodal commands are refused)",
            )
    # wrench
    m_tot = P.mass_total
    f0 = m_tot * (a + np.array([0.0, 0.0, P.g]))
    J_tot = P.J0.copy()
    for i in range(3):
        r = P.r[i]
        J_tot += P.J + P.m * (float(r @ r) * np.eye(3) - np.outer(r, r))
    Jw = w @ J_tot.T
    n_rigid = dw @ J_tot.T + np.cross(w, Jw)
    J33 = float(P.J[2, 2])
    J_max = float(np.linalg.eigvalsh(P.J).max())
    r_leg = np.ascontiguousarray(P.r)
    signs = np.array(model.spin_sign, dtype=float)
    F, Q0, spin = _allocate_batch(
        np.ascontiguousarray(R),
        np.ascontiguousarray(f0),
        np.ascontiguousarray(n_rigid),
        np.ascontiguousarray(w),
        signs,
        r_leg,
        np.ascontiguousarray(P.p),
        float(P.b_m),
        float(P.b_T),
        J33,
    )
    fn = np.linalg.norm(F, axis=2)  # (M, 3)
    margin = limits.margin
    hover = m_tot * P.g / 3.0
    rep.max_thrust = float(fn.max())
    rep.min_thrust = float(fn.min())
    if np.any(fn < 0.05 * hover):
        k, i = np.unravel_index(int(np.argmax(fn < 0.05 * hover)), fn.shape)
        fail(k, "thrust", f"TA {i + 1} thrust {fn[k, i]:.2f} N vanishes (free fall; < 5 % of hover)")
    # spin-motor torque
    if M > 1:
        dspin = np.gradient(spin, t, axis=0)
    else:
        dspin = np.zeros_like(spin)
    u3 = P.b_m * fn + J33 * np.abs(dspin)
    rep.max_spin_torque = float(u3.max())
    u3_lim = margin * model.limits.u_spin_max
    if np.any(u3 > u3_lim):
        k, i = np.unravel_index(int(np.argmax(u3 > u3_lim)), u3.shape)
        fail(
            k,
            "spin motor",
            f"TA {i + 1} spin torque {u3[k, i]:.3f} N m (thrust {fn[k, i]:.1f} N, spin acceleration "
            f"{abs(dspin[k, i]):.0f} rad/s^2) > {margin:g} x {model.limits.u_spin_max:g} N m "
            f"(thrust limit {margin * model.thrust_max:.1f} N)",
        )
    # thrust-direction steps and gimbal effort
    qI = F / np.maximum(fn, 1e-9)[:, :, None]
    if M > 2:
        cq = np.einsum("kia,kia->ki", qI[:-1], qI[1:])
        if np.any(cq < cos_step):
            k, i = np.unravel_index(int(np.argmax(cq < cos_step)), cq.shape)
            ang = math.degrees(math.acos(max(-1.0, min(1.0, cq[k, i]))))
            fail(k, "thrust step", f"TA {i + 1} thrust direction steps {ang:.0f} deg (antipodal rule)")
        dqI = np.gradient(qI, t, axis=0)
        ddqI = np.gradient(dqI, t, axis=0)
        dq0 = np.gradient(Q0, t, axis=0)
        u_perp = J33 * spin * np.linalg.norm(dqI, axis=2) + J_max * np.linalg.norm(ddqI, axis=2)
        w_perp = np.linalg.norm(dq0, axis=2)
        rep.max_gimbal_torque = float(u_perp.max())
        rep.max_gimbal_rate = float(w_perp.max())
        g_lim = margin * model.limits.u_gimbal_max
        if np.any(u_perp > g_lim):
            k, i = np.unravel_index(int(np.argmax(u_perp > g_lim)), u_perp.shape)
            fail(
                k,
                "gimbal torque",
                f"TA {i + 1} gimbal torque {u_perp[k, i]:.2f} N m > {margin:g} x "
                f"{model.limits.u_gimbal_max:g} N m (Eq. 46a)",
            )
        env = model.servo.max_torque(w_perp)
        use = np.where(env > 0.0, u_perp / np.maximum(env, 1e-12), np.inf)
        rep.max_envelope_use = float(use.max())
        if np.any(use > margin):
            k, i = np.unravel_index(int(np.argmax(use > margin)), use.shape)
            fail(
                k,
                "XL430 envelope",
                f"TA {i + 1} gimbal at {w_perp[k, i]:.2f} rad/s with {u_perp[k, i]:.2f} N m is outside "
                f"{margin:g} x the XL430 envelope ({env[k, i]:.2f} N m at that speed)",
            )
    if model.gimbal:
        a_o = P.r / np.linalg.norm(P.r, axis=1, keepdims=True)
        c = np.abs(np.einsum("kia,ia->ki", Q0, a_o))
        c_lim = math.cos(math.radians(model.gimbal_lock_margin_deg))
        if np.any(c > c_lim):
            k, i = np.unravel_index(int(np.argmax(c > c_lim)), c.shape)
            ang = math.degrees(math.acos(min(1.0, c[k, i])))
            fail(
                k,
                "gimbal lock",
                f"TA {i + 1} propeller axis {ang:.1f} deg from its outer gimbal axis "
                f"(< {model.gimbal_lock_margin_deg:g} deg: gimbal lock)",
            )
    if fails:
        k, limit, what = min(fails, key=lambda f: f[0])  # the first violation in time
        rep.ok = False
        rep.seq = plan.segment_item(int(seg[k]))
        rep.t = float(t[k] - plan.start_time)
        rep.limit = limit
        rep.text = f"item {rep.seq} (t = {rep.t:.1f} s): {what}"
    return rep
