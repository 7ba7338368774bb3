"""Online setpoint shaping: whatever a ground station sends becomes a feasible pose reference.

PX4 never flies a raw position step: its position controller saturates the velocity (MPC_XY_VEL_MAX,
MPC_Z_VEL_MAX_UP/DN) and its trajectory generator limits acceleration and jerk. The holonomic
tricopter flies position and attitude independently (Eq. (37)), so both are shaped here, each by a
saturated third-order tracker of the raw reference r(t) (hold point, offboard setpoint, or a
minimum-snap trajectory with its feed-forward):

    v_c = v_r + sat_{v_max}( min(K_p |e|, v_brake(|e|)) e/|e| ),   e = x_r - x        (velocity demand)
    a_c = sat_{a_max}( a_r + K_v (v_c - v) )                                         (acceleration demand)
    j   = sat_{j_max}( j_r + K_a (a_c - a) )                                         (jerk)

integrated exactly over each step (x, v, a piecewise cubic in t). Below the saturations the error
obeys e''' + K_a e'' + K_a K_v e' + K_a K_v K_p e = 0; K_a = 3 w, K_v = w, K_p = w / 3 puts its three
poles at -w: no overshoot. v_brake(d) is the largest speed from which a jerk- and acceleration-limited
stop still fits in d (PX4's ``math::trajectory::computeMaxSpeedFromDistance``), so a large step brakes
in time. With a feasible reference and the shaper on it, e = 0 and the output is the reference itself
(a mission's minimum-snap trajectory passes through), so a mode change or a jumping setpoint starts
from where the reference is, with its velocity, and is blended in within the limits.

The attitude is shaped the same way on SO(3): e_R = log(R_s^T R_r) in the shaped body frame, the
demand w_c on the body rate (norm <= w_max), angular acceleration dw <= dw_max and angular jerk
<= ddw_max; R_s <- R_s exp(S(w dt + dw dt^2 / 2 + ...)). The output's w_d, dw_d are ^0 omega_{0_d} and
its derivative in the desired (shaped) body frame, as Eq. (36b)'s feed-forward expects.

Limits: effective = min(parameter, derived envelope). :func:`derived_limits` derives the envelope from
the same model the mission feasibility check uses (flightstack.mission.feasibility): the spin motor's
thrust (u_spin_max / b_m), Eq. (46)'s gimbal torque bound and the XL430 torque-speed line, with the
mission margin TRI_MIS_MARGIN. Going beyond PX4: PX4 has no angular-acceleration or attitude-jerk
limit on its attitude setpoints (a multicopter's attitude follows its thrust); here the attitude is a
free input and gets the same treatment as position.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from flightstack.frames import h_deg_into
from flightstack.geometry import exp_so3, log_so3
from flightstack.params import INT32, REAL32, ParamDef
from flightstack.pymath import hypot, pmax, pmin
from flightstack.trajectory.pose import PoseSetpoint
from flightstack.workspace import Layout

__all__ = [
    "ShapeLimits",
    "SetpointShaper",
    "derived_limits",
    "limits_from_params",
    "PARAMS",
    "max_speed_from_distance",
]

#: the shaper's parameters (PX4's names where PX4 has one; PX4 has no angular-acceleration limit)
PARAMS: list[ParamDef] = [
    ParamDef(
        "MPC_XY_VEL_MAX", REAL32, 1.5, 0.05, 20.0, "m/s", "Horizontal speed cap (every mode)", group="shaper"
    ),
    ParamDef(
        "MPC_Z_VEL_MAX_UP", REAL32, 1.0, 0.05, 8.0, "m/s", "Climb speed cap (every mode)", group="shaper"
    ),
    ParamDef(
        "MPC_Z_VEL_MAX_DN", REAL32, 0.7, 0.05, 4.0, "m/s", "Descent speed cap (every mode)", group="shaper"
    ),
    ParamDef(
        "MPC_ACC_HOR_MAX", REAL32, 1.5, 0.05, 20.0, "m/s^2", "Horizontal acceleration cap", group="shaper"
    ),
    ParamDef("MPC_ACC_UP_MAX", REAL32, 1.5, 0.05, 20.0, "m/s^2", "Upward acceleration cap", group="shaper"),
    ParamDef(
        "MPC_ACC_DOWN_MAX", REAL32, 1.0, 0.05, 9.0, "m/s^2", "Downward acceleration cap", group="shaper"
    ),
    ParamDef("MPC_JERK_MAX", REAL32, 4.0, 0.1, 200.0, "m/s^3", "Jerk cap", group="shaper"),
    ParamDef(
        "TRI_ANG_RATE_MAX",
        REAL32,
        60.0,
        1.0,
        720.0,
        "deg/s",
        "Attitude setpoint rate cap (norm)",
        group="shaper",
    ),
    ParamDef(
        "TRI_ANG_ACC_MAX",
        REAL32,
        120.0,
        1.0,
        5000.0,
        "deg/s^2",
        "Attitude setpoint angular acceleration cap (norm)",
        group="shaper",
    ),
    ParamDef(
        "TRI_ANG_JERK_MAX",
        REAL32,
        600.0,
        1.0,
        1e5,
        "deg/s^3",
        "Attitude setpoint angular jerk cap",
        group="shaper",
    ),
    ParamDef(
        "TRI_SP_BW",
        REAL32,
        3.0,
        0.5,
        20.0,
        "rad/s",
        "Setpoint shaper bandwidth (triple pole)",
        group="shaper",
    ),
    ParamDef(
        "TRI_TILT_MAX",
        REAL32,
        90.0,
        5.0,
        180.0,
        "deg",
        "Largest body tilt a setpoint may ask for (the reachable attitude set)",
        group="shaper",
    ),
    ParamDef(
        "TRI_SP_SHAPE", INT32, 1, 0, 1, "", "Shape every setpoint (0: raw, for tests only)", group="shaper"
    ),
]


@dataclass(frozen=True)
class ShapeLimits:
    """Shaping limits: speeds v_xy, v_up, v_dn [m/s]; accelerations a_xy, a_up, a_dn [m/s^2]; jerk j
    [m/s^3] (norm); body rate w [rad/s], angular acceleration dw [rad/s^2], angular jerk ddw [rad/s^3]
    (norms). math.inf: no bound."""

    v_xy: float = math.inf
    v_up: float = math.inf
    v_dn: float = math.inf
    a_xy: float = math.inf
    a_up: float = math.inf
    a_dn: float = math.inf
    j: float = math.inf
    w: float = math.inf
    dw: float = math.inf
    ddw: float = math.inf

    def min(self, other: ShapeLimits) -> ShapeLimits:
        return ShapeLimits(
            **{f.name: min(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)}
        )

    def as_dict(self) -> dict[str, float | None]:
        """JSON-friendly (inf -> None)."""
        return {k: (None if math.isinf(v) else float(v)) for k, v in asdict(self).items()}


def derived_limits(model, margin: float) -> ShapeLimits:
    """The envelope the vehicle model allows (``model``: flightstack.mission.feasibility.VehicleModel,
    ``margin``: TRI_MIS_MARGIN), from the quantities :func:`check_plan` checks:

    - thrust: each TA gives at most T = margin u_spin_max / b_m (the spin motor against propeller drag);
      the three together 3 T, so |a + g E3| <= 3 T / m_tot: a_up = 3T/m - g, a_xy = sqrt((3T/m)^2 - g^2);
      downwards the thrust must stay above 5 % of hover (Section 4.3's zero-thrust case): a_dn = 0.95 g;
    - gimbals (Eq. (46a), XL430 line): a thrust axis turning at W in the inertial frame needs the
      gyroscopic torque J_33 spin W (spin at hover); the servo gives margin tau_stall (1 - w / w_0) at
      its speed w, which is at most W plus the body rate. Half of the speed budget goes to the body
      rate: W_tot solves J_33 spin W = margin min(u_gimbal_max, tau_stall (1 - W / w_0)), then
      w_max = W_tot / 2 and the thrust direction turns at most W_tot / 2, i.e. jerk
      j_max = (W_tot / 2) g (|j_perp| = |a + g| |dq_I/dt| at hover);
    - body torque: the weakest axis' torque from the thrust headroom over hover, lever |r|, divided by
      J_tot (the TAs carried rigidly): dw_max; its rate (a thrust axis turning at W_tot / 2 with the
      hover thrust on the lever arm) over J_tot: ddw_max.
    Speeds have no model bound (no drag in the stack's model): inf.
    """
    P = model.params
    m, g = P.mass_total, P.g
    T = margin * model.thrust_max
    F = 3.0 * T / m
    a_up = max(F - g, 0.0)
    a_xy = math.sqrt(max(F * F - g * g, 0.0))
    hover = m * g / 3.0
    spin = math.sqrt(hover / P.b_T)
    J33 = float(P.J[2, 2])
    s = model.servo
    tau_s, w0 = s.stall_torque, s.no_load_speed
    g_lim = margin * model.limits.u_gimbal_max
    # J33 spin W = margin tau_s (1 - W / w0)  ->  W = margin tau_s / (J33 spin + margin tau_s / w0)
    W = margin * tau_s / (J33 * spin + margin * tau_s / w0)
    W = min(W, g_lim / max(J33 * spin, 1e-12))
    J_tot = P.J0.copy()
    for i in range(3):
        r = P.r[i]
        J_tot = J_tot + P.J + P.m * (float(r @ r) * np.eye(3) - np.outer(r, r))
    lever = float(np.min(np.linalg.norm(P.r, axis=1)))
    J_max = float(np.linalg.eigvalsh(J_tot).max())
    dw = (T - hover) * lever / J_max
    ddw = 0.5 * W * hover * lever / J_max
    return ShapeLimits(a_xy=a_xy, a_up=a_up, a_dn=0.95 * g, j=0.5 * W * g, w=0.5 * W, dw=dw, ddw=ddw)


def limits_from_params(p) -> ShapeLimits:
    """The parameter caps (PARAMS) as ShapeLimits (SI units)."""
    d = math.radians
    return ShapeLimits(
        v_xy=float(p["MPC_XY_VEL_MAX"]),
        v_up=float(p["MPC_Z_VEL_MAX_UP"]),
        v_dn=float(p["MPC_Z_VEL_MAX_DN"]),
        a_xy=float(p["MPC_ACC_HOR_MAX"]),
        a_up=float(p["MPC_ACC_UP_MAX"]),
        a_dn=float(p["MPC_ACC_DOWN_MAX"]),
        j=float(p["MPC_JERK_MAX"]),
        w=d(float(p["TRI_ANG_RATE_MAX"])),
        dw=d(float(p["TRI_ANG_ACC_MAX"])),
        ddw=d(float(p["TRI_ANG_JERK_MAX"])),
    )


def max_speed_from_distance(jerk: float, accel: float, d: float, v_final: float = 0.0) -> float:
    """Largest speed from which a stop (to v_final) with acceleration <= accel and jerk <= jerk fits in d
    (PX4's math::trajectory::computeMaxSpeedFromDistance): the positive root of
    v^2 + b v + c = 0, b = 4 a^2 / j, c = -2 a d - v_final^2."""
    if d <= 0.0:
        return v_final
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * d - v_final * v_final
    return 0.5 * (-b + math.sqrt(b * b - 4.0 * c))


# --- the compiled step ---------------------------------------------------------------------------
# The shaper's packed state (flightstack.workspace): the shaped pose and its derivatives, the
# reference's previous angular acceleration, and the scalars S_*
SHAPER_LAYOUT = Layout(("x", 3), ("v", 3), ("a", 3), ("R", (3, 3)), ("w", 3), ("dw", 3), ("dwr_prev", 3),
                       ("sc", 10))
_SX, _SV, _SA, _SR, _SW, _SDW, _SDP, _SSC = (SHAPER_LAYOUT.offset(n) for n in SHAPER_LAYOUT.spans)
# scalars: time of the last step, flags, and the peaks (``SetpointShaper.peak``)
S_T, S_HAVE_PREV, S_HAVE_OUT, S_PK_VXY, S_PK_VZ, S_PK_A, S_PK_J, S_PK_W, S_PK_DW = range(9)
_PEAKS = ("v_xy", "v_z", "a", "j", "w", "dw")
#: the limits' order in the packed array the step takes (ShapeLimits' fields)
_LIMITS = ("v_xy", "v_up", "v_dn", "a_xy", "a_up", "a_dn", "j", "w", "dw", "ddw")
#: the step's output: the shaped x, v, a, j, R, w, dw
OUT_LAYOUT = Layout(("x", 3), ("v", 3), ("a", 3), ("j", 3), ("R", (3, 3)), ("w", 3), ("dw", 3), ("h", 3))
_OX, _OV, _OA, _OJ, _OR, _OW, _ODW, _OH = (OUT_LAYOUT.offset(n) for n in OUT_LAYOUT.spans)


@njit(cache=True)
def _max_speed(jerk: float, accel: float, d: float) -> float:
    """``max_speed_from_distance(jerk, accel, d)`` to rest, compiled (the same operations in order)."""
    if d <= 0.0:
        return 0.0
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * d
    return 0.5 * (-b + math.sqrt(b * b - 4.0 * c))


@njit(cache=True, inline="always")
def _norm3(a: float, b: float, c: float) -> float:
    return math.sqrt(a * a + b * b + c * c)


@njit(cache=True, inline="always")
def _sat3_into(v: np.ndarray, lim: float) -> None:
    """v scaled in place to norm <= lim (direction kept)."""
    n = _norm3(v[0], v[1], v[2])
    if n > lim:
        k = lim / n
        v[0], v[1], v[2] = v[0] * k, v[1] * k, v[2] * k


@njit(cache=True, inline="always")
def _sat2(x: float, y: float, lim: float) -> tuple[float, float]:
    n = hypot(x, y)
    if n > lim:
        return x * lim / n, y * lim / n
    return x, y


@njit(cache=True, inline="always")
def _clip(v: float, lo: float, hi: float) -> float:
    return -lo if v < -lo else (hi if v > hi else v)


@njit(cache=True, inline="always")
def _mv_into(M: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        out[i] = M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2]


@njit(cache=True)
def shape_step(st, lim, K, t, xr, vr, ar, jr, R_r, w_r, dw_r, vel_only, out) -> bool:
    """One step of the trackers (module doc) to time t towards the reference (xr, vr, ar, jr, R_r,
    w_r, dw_r); ``st`` the packed state (SHAPER_LAYOUT), ``lim`` (10,) the limits in ``_LIMITS``
    order, ``K`` (3,) [K_p, K_v, K_a], ``vel_only`` bit k: axis k commanded by velocity alone. The
    shaped setpoint goes into ``out`` (OUT_LAYOUT). False (and nothing written) when no time passed
    since a step that already gave a setpoint. The operations are those of the Python reference the
    shaper was first written as, in the same order, so that it flies bit for bit the same
    (flightstack.pymath for the builtins that differ)."""
    sc = st[_SSC:_SSC + 10]
    dt = pmin(pmax(t - sc[S_T], 0.0), 0.02)
    if dt <= 0.0 and sc[S_HAVE_OUT] != 0.0:
        return False
    sc[S_T] = t
    v_xy, v_up, v_dn, a_xy, a_up, a_dn, j_max, w_max, dw_max, ddw_max = (
        lim[0], lim[1], lim[2], lim[3], lim[4], lim[5], lim[6], lim[7], lim[8], lim[9])
    Kp, Kv, Ka = K[0], K[1], K[2]
    x, v, a = st[_SX:_SX + 3], st[_SV:_SV + 3], st[_SA:_SA + 3]
    e0, e1, e2 = xr[0] - x[0], xr[1] - x[1], xr[2] - x[2]
    if vel_only & 1:
        e0 = 0.0
    if vel_only & 2:
        e1 = 0.0
    if vel_only & 4:
        e2 = 0.0
    # --- velocity demand: xy as a vector (direction kept), z with its climb / descent limits
    dxy = hypot(e0, e1)
    vcx, vcy = vr[0], vr[1]
    if dxy > 1e-12:
        k = pmin(Kp * dxy, _max_speed(j_max, a_xy, dxy)) / dxy
        vcx, vcy = vcx + k * e0, vcy + k * e1
    vcx, vcy = _sat2(vcx, vcy, v_xy)
    vcz = vr[2]
    if e2 != 0.0:
        brake = _max_speed(j_max, a_dn if e2 > 0.0 else a_up, abs(e2))
        vcz += math.copysign(pmin(Kp * abs(e2), brake), e2)
    vcz = _clip(vcz, v_dn, v_up)
    # --- acceleration demand, then jerk (its norm limited in 3-D)
    acx, acy = _sat2(ar[0] + Kv * (vcx - v[0]), ar[1] + Kv * (vcy - v[1]), a_xy)
    acz = _clip(ar[2] + Kv * (vcz - v[2]), a_dn, a_up)
    j = out[_OJ:_OJ + 3]
    j[0], j[1], j[2] = jr[0] + Ka * (acx - a[0]), jr[1] + Ka * (acy - a[1]), jr[2] + Ka * (acz - a[2])
    _sat3_into(j, j_max)
    h2, h3 = dt * dt / 2.0, dt * dt * dt / 6.0
    for k in range(3):
        xk = x[k] + v[k] * dt + a[k] * h2 + j[k] * h3
        vk = v[k] + a[k] * dt + j[k] * h2
        a[k] = a[k] + j[k] * dt
        x[k], v[k] = xk, vk
    # --- attitude on SO(3), in the shaped body frame
    R = st[_SR:_SR + 9].reshape((3, 3))
    Rt = R.T @ R_r
    eR = log_so3(Rt)
    th = _norm3(eR[0], eR[1], eR[2])
    wc = np.empty(3)
    _mv_into(Rt, w_r, wc)  # the reference's rate in the shaped frame
    if th > 1e-12:
        k = pmin(Kp * th, _max_speed(ddw_max, dw_max, th)) / th
        for i in range(3):
            wc[i] = wc[i] + k * eR[i]
    _sat3_into(wc, w_max)
    w, dw = st[_SW:_SW + 3], st[_SDW:_SDW + 3]
    dwr = np.empty(3)
    _mv_into(Rt, dw_r, dwr)
    dwc = np.empty(3)
    for i in range(3):
        dwc[i] = dwr[i] + Kv * (wc[i] - w[i])
    _sat3_into(dwc, dw_max)
    # the reference's angular jerk (PoseSetpoint carries none): its dw_d's first difference
    prev = st[_SDP:_SDP + 3]
    ddw = np.empty(3)
    for i in range(3):
        ddwr = (dwr[i] - prev[i]) / dt if sc[S_HAVE_PREV] != 0.0 else 0.0
        ddw[i] = ddwr + Ka * (dwc[i] - dw[i])
    prev[:] = dwr
    sc[S_HAVE_PREV] = 1.0
    _sat3_into(ddw, ddw_max)
    phi = np.empty(3)
    for i in range(3):
        phi[i] = w[i] * dt + dw[i] * h2 + ddw[i] * h3
    R[:] = R @ exp_so3(phi)
    for i in range(3):
        wi = w[i] + dw[i] * dt + ddw[i] * h2
        dw[i] = dw[i] + ddw[i] * dt
        w[i] = wi
    sc[S_PK_VXY] = pmax(sc[S_PK_VXY], hypot(v[0], v[1]))
    sc[S_PK_VZ] = pmax(sc[S_PK_VZ], abs(v[2]))
    sc[S_PK_A] = pmax(sc[S_PK_A], _norm3(a[0], a[1], a[2]))
    sc[S_PK_J] = pmax(sc[S_PK_J], _norm3(j[0], j[1], j[2]))
    sc[S_PK_W] = pmax(sc[S_PK_W], _norm3(w[0], w[1], w[2]))
    sc[S_PK_DW] = pmax(sc[S_PK_DW], _norm3(dw[0], dw[1], dw[2]))
    sc[S_HAVE_OUT] = 1.0
    out[_OX:_OX + 3] = x
    out[_OV:_OV + 3] = v
    out[_OA:_OA + 3] = a
    out[_OR:_OR + 9] = st[_SR:_SR + 9]
    h_deg_into(R, out[_OH:_OH + 3])  # A.6's angles of the shaped attitude, for logs and plots
    out[_OW:_OW + 3] = w
    out[_ODW:_ODW + 3] = dw
    return True


class SetpointShaper:
    """The saturated third-order trackers of position and attitude (see module doc). I/O-free: call
    ``reset`` with the pose to start from, then ``step(t, reference)`` at the pose rate (one compiled
    call, ``shape_step``, over the packed state)."""

    def __init__(self, limits: ShapeLimits, bandwidth: float = 3.0) -> None:
        self._st = np.zeros(SHAPER_LAYOUT.size)
        self._sc = SHAPER_LAYOUT.view(self._st, "sc")
        self._lim = np.zeros(len(_LIMITS))
        self._K = np.zeros(3)
        self._out = np.zeros(OUT_LAYOUT.size)
        self._out_views = OUT_LAYOUT.views(self._out)
        self._views = SHAPER_LAYOUT.views(self._st)
        self._views["R"][:] = np.eye(3)
        self.limits = limits
        self.set_bandwidth(bandwidth)
        self.t: float | None = None
        self.out: PoseSetpoint | None = None

    @property
    def limits(self) -> ShapeLimits:
        return self._limits

    @limits.setter
    def limits(self, limits: ShapeLimits) -> None:
        self._limits = limits
        self._lim[:] = [getattr(limits, name) for name in _LIMITS]

    def set_bandwidth(self, w: float) -> None:
        self.K_a, self.K_v, self.K_p = 3.0 * w, w, w / 3.0
        self._K[:] = self.K_p, self.K_v, self.K_a

    def reset_peaks(self) -> None:
        self._sc[S_PK_VXY:S_PK_DW + 1] = 0.0

    @property
    def peak(self) -> dict[str, float]:
        """The largest shaped speeds (v_xy, v_z), acceleration, jerk, body rate and angular
        acceleration since the last ``reset_peaks`` (how hard the shaped references pushed)."""
        return {name: float(self._sc[S_PK_VXY + k]) for k, name in enumerate(_PEAKS)}

    # the shaped pose (copies: the state moves on at the next step)
    x = property(lambda self: self._views["x"].copy())
    v = property(lambda self: self._views["v"].copy())
    a = property(lambda self: self._views["a"].copy())
    R = property(lambda self: self._views["R"].copy())
    w = property(lambda self: self._views["w"].copy())
    dw = property(lambda self: self._views["dw"].copy())

    @property
    def started(self) -> bool:
        return self.t is not None

    def reset(self, t: float, x: np.ndarray, R: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start at the pose (x, R), at rest (or with velocity v), no acceleration or body rate."""
        self.t = float(t)
        V = self._views
        V["x"][:] = x
        V["v"][:] = 0.0 if v is None else v
        V["a"][:] = 0.0
        V["R"][:] = R
        V["w"][:] = 0.0
        V["dw"][:] = 0.0
        V["dwr_prev"][:] = 0.0
        self._sc[S_T] = self.t
        self._sc[S_HAVE_PREV] = 0.0
        self._sc[S_HAVE_OUT] = 0.0
        self.out = None

    def stopping_point(self) -> np.ndarray:
        """Where the shaped position comes to rest braking now at the acceleration limits (PX4's
        braking point for a hold): x + v |v| / (2 a) per axis group."""
        L = self.limits
        x = self.x
        v = self._views["v"]
        vxy = float(np.hypot(v[0], v[1]))
        if vxy > 1e-9 and math.isfinite(L.a_xy):
            x[:2] += v[:2] * (vxy / (2.0 * L.a_xy))
        vz = float(v[2])
        az = L.a_dn if vz > 0.0 else L.a_up
        if math.isfinite(az):
            x[2] += vz * abs(vz) / (2.0 * az)
        return x

    # ------------------------------------------------------------------------------------- step
    def step(self, t: float, ref: PoseSetpoint, vel_only: np.ndarray | None = None) -> PoseSetpoint:
        """The shaped setpoint at t for the raw reference ``ref`` (x, v, a, j, R_d, w_d, dw_d used as
        target and feed-forward). ``vel_only`` (3,) bool: axes commanded by velocity alone (their
        position follows the shaper's own)."""
        if self.t is None:
            self.reset(t, ref.x, ref.R_d)
        mask = 0 if vel_only is None else int(bool(vel_only[0])) | int(bool(vel_only[1])) << 1 | int(
            bool(vel_only[2])) << 2
        f = _as_f8
        if not shape_step(self._st, self._lim, self._K, float(t), f(ref.x), f(ref.v), f(ref.a), f(ref.j),
                          np.ascontiguousarray(ref.R_d, dtype=float), f(ref.w_d), f(ref.dw_d), mask,
                          self._out):
            return self.out
        self.t = float(t)
        o = self._out_views
        z3 = np.zeros(3)
        self.out = PoseSetpoint(t=float(t), x=o["x"].copy(), v=o["v"].copy(), a=o["a"].copy(),
                                j=o["j"].copy(), R_d=o["R"].copy(), w_d=o["w"].copy(), dw_d=o["dw"].copy(),
                                h=o["h"].copy(), h_dot=z3, h_ddot=z3.copy())
        return self.out


def _as_f8(a) -> np.ndarray:
    """A reference's 3-vector as the contiguous float64 array the compiled step takes."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=float)
