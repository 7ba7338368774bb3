"""The setpoint shaper as first written, in plain Python (lists of floats, ``math``): the reference the
compiled step (flightstack.navigator.shaper.shape_step) is checked against, bit for bit
(tests/test_shaper.py)."""

from __future__ import annotations

import math

import numpy as np

from flightstack.geometry import exp_so3, log_so3
from flightstack.navigator.shaper import ShapeLimits, max_speed_from_distance
from flightstack.trajectory.pose import PoseSetpoint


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


class ReferenceShaper:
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
            h=np.zeros(3),
            h_dot=z3,
            h_ddot=z3.copy(),
        )
        return self.out

