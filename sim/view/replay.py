"""A flight log (ULog) as view samples on a 30 Hz grid, for ``tricopter log view FILE`` (time slider).

From the logged topics (flightstack.logger): the pose from ``vehicle_local_position`` and
``vehicle_attitude`` (NED / FRD, turned back into ENU / RFU by flightstack.frames), the desired pose
from ``vehicle_local_position_setpoint`` and ``vehicle_attitude_setpoint``, each TA from ``ta_state``
(its propeller axis ^0 q_i, the desired ^0 q_{i_d}, the command u_i and ^i omega_{i/0}, whose third
component stands in for the spin), and the planned mission's knots from ``mission_waypoint``. The log keeps a
TA's axis, not its spin phase: the propeller's phase is the integral of the logged spin rate.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flightstack.frames import R0_from_quat_ned_frd, ned_to_enu
from sim.view.pose import ViewSample, psi0

__all__ = ["LogReplay"]


def _frame_with_axis(z: np.ndarray, phase: float) -> np.ndarray:
    """A rotation whose third column is the unit vector z, turned by ``phase`` about it."""
    z = z / np.linalg.norm(z)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(phase), math.sin(phase)
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=1)


class LogReplay:
    """The samples of one log at ``rate_hz`` (``samples[k]`` at ``t[k]``, seconds from the log's start)."""

    def __init__(self, path: str | Path, rate_hz: float = 30.0) -> None:
        from pyulog import ULog

        self.path = Path(path)
        ulog = ULog(str(self.path))
        sets = {(d.name, d.multi_id): d.data for d in ulog.data_list}
        pos, att = sets.get(("vehicle_local_position", 0)), sets.get(("vehicle_attitude", 0))
        if pos is None or att is None:
            raise ValueError(f"{self.path}: no vehicle_local_position / vehicle_attitude to replay")
        t0 = ulog.start_timestamp
        ts = lambda d: (np.asarray(d["timestamp"], float) - t0) * 1e-6  # noqa: E731
        tp, ta = ts(pos), ts(att)
        self.t = np.arange(max(tp[0], ta[0]), min(tp[-1], ta[-1]), 1.0 / rate_hz)
        if len(self.t) < 2:
            raise ValueError(f"{self.path}: the log is too short to replay")

        def at(d, keys) -> np.ndarray:  # the last record at or before each grid time
            i = np.clip(np.searchsorted(ts(d), self.t, side="right") - 1, 0, len(d["timestamp"]) - 1)
            return np.stack([np.asarray(d[k], float)[i] for k in keys], axis=1)

        x_ned = np.stack([np.interp(self.t, tp, np.asarray(pos[k], float)) for k in ("x", "y", "z")], axis=1)
        q = at(att, [f"q[{j}]" for j in range(4)])
        sp, asp = sets.get(("vehicle_local_position_setpoint", 0)), sets.get(("vehicle_attitude_setpoint", 0))
        xd_ned = at(sp, ("x", "y", "z")) if sp is not None else np.full_like(x_ned, math.nan)
        qd = at(asp, [f"q_d[{j}]" for j in range(4)]) if asp is not None else None
        tas = [sets.get(("ta_state", i)) for i in range(3)]
        have_ta = all(d is not None for d in tas)
        if have_ta:
            axis = [at(d, [f"q[{j}]" for j in range(3)]) for d in tas]
            axis_d = [at(d, [f"q_d[{j}]" for j in range(3)]) for d in tas]
            u = [at(d, [f"u[{j}]" for j in range(3)]) for d in tas]
            spin = np.stack([at(d, ["w_rel[2]"])[:, 0] for d in tas], axis=1)
            phase = np.cumsum(spin, axis=0) / rate_hz
        self.samples: list[ViewSample] = []
        for k, tk in enumerate(self.t):
            R0 = R0_from_quat_ned_frd(q[k])
            if have_ta:
                R_ta = np.stack([R0 @ _frame_with_axis(axis[i][k], phase[k, i]) for i in range(3)])
                s_k, u_k = spin[k], np.stack([u[i][k] for i in range(3)])
                q_d = np.stack([R0 @ axis_d[i][k] for i in range(3)])
            else:
                R_ta, s_k, q_d = np.stack([R0] * 3), np.full(3, math.nan), None
                u_k = np.full((3, 3), math.nan)
            s = ViewSample(t=float(tk), x0=ned_to_enu(x_ned[k]), R0=R0, R_ta=R_ta, spin=s_k, u=u_k, q_d=q_d)
            if np.all(np.isfinite(xd_ned[k])):
                s.x_d = ned_to_enu(xd_ned[k])
            if qd is not None and np.all(np.isfinite(qd[k])):
                s.R_d = R0_from_quat_ned_frd(qd[k])
                s.psi0 = psi0(R0, s.R_d)
            self.samples.append(s)
        self.waypoints, self.path_enu = self._mission(sets.get(("mission_waypoint", 0)))

    @staticmethod
    def _mission(d) -> tuple[np.ndarray, np.ndarray]:
        """The knots of the last planned run (ENU) and the polyline through them: the log does not keep
        which knots the planner stopped at, so a minimum-snap path rebuilt through them with free interior
        velocities would not be the one flown (a figure-R run stops at each waypoint: straight segments)."""
        if d is None or len(d["timestamp"]) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        run = np.asarray(d["run"])
        last = np.flatnonzero(run == run.max())
        order = last[np.argsort(np.asarray(d["index"])[last], kind="stable")]
        x = np.stack([ned_to_enu(np.array([d["x"][i], d["y"][i], d["z"][i]], float)) for i in order])
        return x, x
