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

from flightstack.frames import R0_to_ned_frd, euler_zyx_from_R
from flightstack.geometry import exp_so3, log_so3
from flightstack.params import INT32, REAL32, ParamDef
from flightstack.trajectory.pose import PoseSetpoint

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


def _h_deg(R0: np.ndarray) -> np.ndarray:
    """[yaw, pitch, roll] [deg] of ^I R_0 (ZYX of FRD in NED; for logs and plots)."""
    return np.degrees(euler_zyx_from_R(R0_to_ned_frd(R0)))


def _norm(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _sat3(v: list[float], lim: float) -> list[float]:
    """v scaled to norm <= lim (direction kept). Plain floats: the step runs at the pose rate and
    numpy's per-call overhead on 3-vectors would cost several times the arithmetic."""
    n = _norm(v)
    if n > lim:
        k = lim / n
        return [v[0] * k, v[1] * k, v[2] * k]
    return v


def _sat2(x: float, y: float, lim: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > lim:
        return x * lim / n, y * lim / n
    return x, y


def _clip(v: float, lo: float, hi: float) -> float:
    return -lo if v < -lo else (hi if v > hi else v)


def _mv(M, v) -> list[float]:
    """M (3, 3) times v (3,) as floats (M a list of rows)."""
    return [
        M[0][0] * v[0] + M[0][1] * v[1] + M[0][2] * v[2],
        M[1][0] * v[0] + M[1][1] * v[1] + M[1][2] * v[2],
        M[2][0] * v[0] + M[2][1] * v[1] + M[2][2] * v[2],
    ]


class SetpointShaper:
    """The saturated third-order trackers of position and attitude (see module doc). I/O-free: call
    ``reset`` with the pose to start from, then ``step(t, reference)`` at the pose rate."""

    def __init__(self, limits: ShapeLimits, bandwidth: float = 3.0) -> None:
        self.limits = limits
        self.set_bandwidth(bandwidth)
        self.t: float | None = None
        self.x = np.zeros(3)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.R = np.eye(3)
        self.w = np.zeros(3)
        self.dw = np.zeros(3)
        self.out: PoseSetpoint | None = None
        self._dwr_prev: list[float] | None = None
        # peaks since the last reset_peaks (report: how hard the shaped references pushed)
        self.peak: dict[str, float] = {}
        self.reset_peaks()

    def set_bandwidth(self, w: float) -> None:
        self.K_a, self.K_v, self.K_p = 3.0 * w, w, w / 3.0

    def reset_peaks(self) -> None:
        self.peak = {"v_xy": 0.0, "v_z": 0.0, "a": 0.0, "j": 0.0, "w": 0.0, "dw": 0.0}

    @property
    def started(self) -> bool:
        return self.t is not None

    def reset(self, t: float, x: np.ndarray, R: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start at the pose (x, R), at rest (or with velocity v), no acceleration or body rate."""
        self.t = float(t)
        self.x = np.array(x, dtype=float)
        self.v = np.zeros(3) if v is None else np.array(v, dtype=float)
        self.a = np.zeros(3)
        self.R = np.array(R, dtype=float)
        self.w = np.zeros(3)
        self.dw = np.zeros(3)
        self.out = None
        self._dwr_prev = None

    def stopping_point(self) -> np.ndarray:
        """Where the shaped position comes to rest braking now at the acceleration limits (PX4's
        braking point for a hold): x + v |v| / (2 a) per axis group."""
        L = self.limits
        x = self.x.copy()
        vxy = float(np.hypot(self.v[0], self.v[1]))
        if vxy > 1e-9 and math.isfinite(L.a_xy):
            x[:2] += self.v[:2] * (vxy / (2.0 * L.a_xy))
        vz = float(self.v[2])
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
        dt = min(max(float(t) - self.t, 0.0), 0.02)
        if dt <= 0.0 and self.out is not None:
            return self.out
        self.t = float(t)
        L = self.limits
        Kp, Kv, Ka = self.K_p, self.K_v, self.K_a
        x, v, a = self.x.tolist(), self.v.tolist(), self.a.tolist()
        xr, vr, ar, jr = ref.x.tolist(), ref.v.tolist(), ref.a.tolist(), ref.j.tolist()
        e = [xr[0] - x[0], xr[1] - x[1], xr[2] - x[2]]
        if vel_only is not None:
            e = [0.0 if vel_only[k] else e[k] for k in range(3)]
        # --- velocity demand: xy as a vector (direction kept), z with its climb / descent limits
        dxy = math.hypot(e[0], e[1])
        vcx, vcy = vr[0], vr[1]
        if dxy > 1e-12:
            k = min(Kp * dxy, max_speed_from_distance(L.j, L.a_xy, dxy)) / dxy
            vcx, vcy = vcx + k * e[0], vcy + k * e[1]
        vcx, vcy = _sat2(vcx, vcy, L.v_xy)
        vcz = vr[2]
        if e[2] != 0.0:
            brake = max_speed_from_distance(L.j, L.a_dn if e[2] > 0.0 else L.a_up, abs(e[2]))
            vcz += math.copysign(min(Kp * abs(e[2]), brake), e[2])
        vcz = _clip(vcz, L.v_dn, L.v_up)
        # --- acceleration demand, then jerk (its norm limited in 3-D)
        acx, acy = _sat2(ar[0] + Kv * (vcx - v[0]), ar[1] + Kv * (vcy - v[1]), L.a_xy)
        acz = _clip(ar[2] + Kv * (vcz - v[2]), L.a_dn, L.a_up)
        j = _sat3([jr[0] + Ka * (acx - a[0]), jr[1] + Ka * (acy - a[1]), jr[2] + Ka * (acz - a[2])], L.j)
        h2, h3 = dt * dt / 2.0, dt * dt * dt / 6.0
        x = [x[k] + v[k] * dt + a[k] * h2 + j[k] * h3 for k in range(3)]
        v = [v[k] + a[k] * dt + j[k] * h2 for k in range(3)]
        a = [a[k] + j[k] * dt for k in range(3)]
        # --- attitude on SO(3), in the shaped body frame
        R_r = np.asarray(ref.R_d, dtype=float)
        Rt_np = self.R.T @ R_r
        Rt = Rt_np.tolist()
        eR = log_so3(Rt_np).tolist()
        th = _norm(eR)
        wc = _mv(Rt, ref.w_d.tolist())  # the reference's rate in the shaped frame
        if th > 1e-12:
            k = min(Kp * th, max_speed_from_distance(L.ddw, L.dw, th)) / th
            wc = [wc[i] + k * eR[i] for i in range(3)]
        wc = _sat3(wc, L.w)
        w, dw = self.w.tolist(), self.dw.tolist()
        dwr = _mv(Rt, ref.dw_d.tolist())
        dwc = _sat3([dwr[i] + Kv * (wc[i] - w[i]) for i in range(3)], L.dw)
        # the reference's angular jerk (PoseSetpoint carries none): its dw_d's first difference
        prev = self._dwr_prev
        self._dwr_prev = dwr
        ddwr = [(dwr[i] - prev[i]) / dt for i in range(3)] if prev is not None else [0.0, 0.0, 0.0]
        ddw = _sat3([ddwr[i] + Ka * (dwc[i] - dw[i]) for i in range(3)], L.ddw)
        phi = np.array([w[i] * dt + dw[i] * h2 + ddw[i] * h3 for i in range(3)])
        self.R = self.R @ exp_so3(phi)
        w = [w[i] + dw[i] * dt + ddw[i] * h2 for i in range(3)]
        dw = [dw[i] + ddw[i] * dt for i in range(3)]
        self.x, self.v, self.a = np.array(x), np.array(v), np.array(a)
        self.w, self.dw = np.array(w), np.array(dw)
        pk = self.peak
        pk["v_xy"] = max(pk["v_xy"], math.hypot(v[0], v[1]))
        pk["v_z"] = max(pk["v_z"], abs(v[2]))
        pk["a"] = max(pk["a"], _norm(a))
        pk["j"] = max(pk["j"], _norm(j))
        pk["w"] = max(pk["w"], _norm(w))
        pk["dw"] = max(pk["dw"], _norm(dw))
        z3 = np.zeros(3)
        self.out = PoseSetpoint(
            t=float(t),
            x=self.x.copy(),
            v=self.v.copy(),
            a=self.a.copy(),
            j=np.array(j),
            R_d=self.R.copy(),
            w_d=self.w.copy(),
            dw_d=self.dw.copy(),
            h=self._h,
            h_dot=z3,
            h_ddot=z3.copy(),
        )
        return self.out

    @property
    def _h(self) -> np.ndarray:
        return _h_deg(self.R)
