"""What a flow's targets are measured on: the stack's ULog of the flight.

The attitude error is the TRUE attitude (vehicle_attitude_groundtruth: the plant's truth, which the
stack logs and never flies on) against the shaped desired one (vehicle_attitude_setpoint); the
estimate's (vehicle_attitude) is given beside it. The saturated fraction is over the 9 TA axes
(ta_state.saturated, Eq. (46)); the XL430 envelope use is the gimbal torque command over the XL430's
torque at the TA rate the stack estimates (1.0 is the line)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flightstack.model import XL430


def _att_err_deg(att: dict, sp: dict, t_from: float, t_to: float) -> np.ndarray:
    """2 acos |q . q_d| [deg] at each attitude sample in [t_from, t_to] (the setpoint at or before it)."""
    ta, ts = att["timestamp"] / 1e6, sp["timestamp"] / 1e6
    sel = (ta >= t_from) & (ta <= t_to)
    q = np.stack([att[f"q[{k}]"] for k in range(4)], axis=1)[sel]
    idx = np.clip(np.searchsorted(ts, ta[sel], side="right") - 1, 0, ts.size - 1)
    q_sp = np.stack([sp[f"q_d[{k}]"] for k in range(4)], axis=1)[idx]
    return np.degrees(2.0 * np.arccos(np.abs(np.sum(q * q_sp, axis=1)).clip(0.0, 1.0)))


class FlightLog:
    """One flight's ULog, read once; times are seconds on the stack's clock."""

    def __init__(self, path: Path) -> None:
        from pyulog import ULog

        u = ULog(str(path))
        self.path = path
        self.d = {x.name + str(x.multi_id): x.data for x in u.data_list}
        self.messages = [(m.timestamp / 1e6, m.message) for m in u.logged_messages]
        self.t_end = u.last_timestamp / 1e6

    def after(self, text: str, t: float = -1.0) -> float:
        """The first logged message ``text`` after t (KeyError if none)."""
        for tm, m in self.messages:
            if tm > t and m == text:
                return tm
        raise KeyError(f"no message {text!r} after t = {t:.2f} s")

    def last(self, text: str) -> float:
        return max(tm for tm, m in self.messages if m == text)

    def next_mode(self, t: float) -> float:
        """The first mode change after t, or the log's end."""
        return next((tm for tm, m in self.messages if tm > t and m.startswith("Mode ")), self.t_end)

    def metrics(self, t_from: float, t_to: float) -> dict:
        """Peak attitude error (true and estimated, against the shaped desired attitude), the saturated
        fraction of the TA axes and the peak XL430 envelope use in [t_from, t_to]."""
        d = self.d
        sp = d["vehicle_attitude_setpoint0"]
        att_err = _att_err_deg(d["vehicle_attitude_groundtruth0"], sp, t_from, t_to)
        est_err = _att_err_deg(d["vehicle_attitude0"], sp, t_from, t_to)
        sat, use, xl = [], 0.0, XL430()
        for i in range(3):
            s = d[f"ta_state{i}"]
            t = s["timestamp"] / 1e6
            w = (t >= t_from) & (t <= t_to)
            sat.append(np.stack([s[f"saturated[{j}]"][w] for j in range(3)], axis=1))
            for j in range(2):
                env = xl.max_torque(s[f"w_rel[{j}]"][w])
                use = max(use, float(np.max(np.abs(s[f"u[{j}]"][w]) / np.maximum(env, 1e-9), initial=0.0)))
        n = min(len(x) for x in sat)
        sat_any = np.concatenate([x[:n] for x in sat], axis=1)
        return {"att_err_max_deg": float(att_err.max()) if att_err.size else math.nan,
                "att_err_est_max_deg": float(est_err.max()) if est_err.size else math.nan,
                "saturated_fraction": float(sat_any.mean()) if sat_any.size else math.nan,
                "envelope_use_max": use}

    def first_motion(self, t_from: float, t_to: float, v_min: float = 0.02) -> float | None:
        """The first time in [t_from, t_to] the shaped position setpoint moves (|v| > v_min m/s)."""
        sp = self.d["vehicle_local_position_setpoint0"]
        t = sp["timestamp"] / 1e6
        v = np.sqrt(sp["vx"] ** 2 + sp["vy"] ** 2 + sp["vz"] ** 2)
        sel = np.nonzero((t >= t_from) & (t <= t_to) & (v > v_min))[0]
        return float(t[sel[0]]) if sel.size else None

    def reached_at(self, t_from: float, t_to: float, acc_rad: float, acc_deg: float,
                   hold: float, t_target: float | None = None) -> float | None:
        """When the vehicle reached the setpoint it held at t_target (default t_to): within acc_rad
        and acc_deg of it (estimated pose), held ``hold`` s; None if never in [t_from, t_to]."""
        t_target = t_to if t_target is None else t_target
        d = self.d
        lp, sp = d["vehicle_local_position0"], d["vehicle_local_position_setpoint0"]
        att, asp = d["vehicle_attitude0"], d["vehicle_attitude_setpoint0"]
        k = np.searchsorted(sp["timestamp"] / 1e6, t_target) - 1
        target = np.array([sp[c][k] for c in "xyz"])
        ka = np.searchsorted(asp["timestamp"] / 1e6, t_target) - 1
        q_t = np.array([asp[f"q_d[{j}]"][ka] for j in range(4)])
        tl = lp["timestamp"] / 1e6
        sel = (tl >= t_from) & (tl <= t_to)
        dp = np.linalg.norm(np.stack([lp[c][sel] for c in "xyz"], axis=1) - target, axis=1)
        ta = att["timestamp"] / 1e6
        idx = np.clip(np.searchsorted(ta, tl[sel]), 0, ta.size - 1)
        q = np.stack([att[f"q[{j}]"] for j in range(4)], axis=1)[idx]
        da = np.degrees(2.0 * np.arccos(np.abs(q @ q_t).clip(0.0, 1.0)))
        since = None
        for t, ok in zip(tl[sel], (dp < acc_rad) & (da < acc_deg), strict=True):
            if not ok:
                since = None
            elif since is None:
                since = t
            elif t - since >= hold:
                return float(since)
        return None
