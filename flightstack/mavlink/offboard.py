"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET, checked and paired.

Each SET_POSITION_TARGET_LOCAL_NED replaces the position half (position, velocity, acceleration, yaw,
yaw rate; what the type_mask ignores is not commanded, NaN), each SET_ATTITUDE_TARGET the attitude half
(attitude, body rates; an attitude-ignoring message keeps the last attitude). The latest halves pair
into one full-pose :class:`~flightstack.mavlink.vehicle.OffboardSetpoint` (the attitude half's attitude
wins over the position yaw). Frames: local NED (also LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED relative
to the vehicle's position, BODY_* rotated by its yaw) and body FRD. Setpoints with NaN or inf in a used
field, an unsupported frame or a quaternion far from unit norm are dropped and counted, announced at most
once per 5 s. The halves are stored on the receive thread, and each accepted one is forwarded at once as
an arrival (``VehicleApi.offboard_setpoint_arrived``: the commander's offboard-loss timer); the bridge
forwards the pair from ``poll``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flightstack import frames
from flightstack.mavlink.link import Links
from flightstack.mavlink.vehicle import OffboardSetpoint, Severity, Telemetry, VehicleApi

MAV = mavlink2

__all__ = ["Offboard"]

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET
_PT_X, _PT_Y, _PT_Z, _PT_VX, _PT_VY, _PT_VZ, _PT_AX, _PT_AY, _PT_AZ = (1 << i for i in range(9))
_PT_FORCE, _PT_YAW, _PT_YAW_RATE = 512, 1024, 2048
_AT_ROLL_RATE, _AT_PITCH_RATE, _AT_YAW_RATE, _AT_ATTITUDE = 1, 2, 4, 128


class Offboard:
    """The offboard setpoint halves and their pairing (see module doc). State guarded by the links' lock;
    ``last`` [s, vehicle clock] is when the latest setpoint arrived (None: never)."""

    def __init__(self, vehicle: VehicleApi, links: Links, telemetry: Callable[[], Telemetry | None]) -> None:
        self.vehicle = vehicle
        self.links = links
        self._lock = links.lock
        self._telemetry = telemetry
        self._pos_half: dict | None = None
        self._att_half: dict | None = None
        self.last: float | None = None
        self._new = False
        self._bad_setpoint_t: float | None = None

    def _bad_setpoint(self, why: str) -> None:
        now = self.vehicle.now()
        counters = self.links.counters
        with self._lock:
            counters["bad_setpoints"] += 1
            announce = self._bad_setpoint_t is None or now - self._bad_setpoint_t > 5.0
            if announce:
                self._bad_setpoint_t = now
            n = counters["bad_setpoints"]
        if announce:
            self.links.statustext(f"Offboard setpoint ignored ({why}); {n} so far", Severity.WARNING)

    def position_target(self, link: object, addr: object, m: object) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: the position half."""
        tm = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in (
            MAV.MAV_FRAME_LOCAL_NED,
            MAV.MAV_FRAME_LOCAL_OFFSET_NED,
            MAV.MAV_FRAME_BODY_NED,
            MAV.MAV_FRAME_BODY_OFFSET_NED,
        ):
            self._bad_setpoint(f"frame {frame} unsupported")
            return
        pos = np.array([m.x, m.y, m.z], dtype=float)
        vel = np.array([m.vx, m.vy, m.vz], dtype=float)
        acc = np.array([m.afx, m.afy, m.afz], dtype=float)
        pos_use = np.array([not tm & _PT_X, not tm & _PT_Y, not tm & _PT_Z])
        vel_use = np.array([not tm & _PT_VX, not tm & _PT_VY, not tm & _PT_VZ])
        acc_use = np.array([not tm & _PT_AX, not tm & _PT_AY, not tm & _PT_AZ]) & (not tm & _PT_FORCE)
        yaw_use = not tm & _PT_YAW
        rate_use = not tm & _PT_YAW_RATE
        vals = [*pos[pos_use], *vel[vel_use], *acc[acc_use]]
        if yaw_use:
            vals.append(float(m.yaw))
        if rate_use:
            vals.append(float(m.yaw_rate))
        if not vals:
            return  # everything ignored
        if not all(math.isfinite(v) for v in vals):
            self._bad_setpoint("NaN or inf in SET_POSITION_TARGET_LOCAL_NED")
            return
        pos = np.where(pos_use, pos, np.nan)
        vel = np.where(vel_use, vel, np.nan)
        acc = np.where(acc_use, acc, np.nan)
        tel = self._telemetry()
        if frame != MAV.MAV_FRAME_LOCAL_NED and tel is not None:
            cur = frames.enu_to_ned(np.asarray(tel.x))
            if frame in (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED):
                yaw = frames.euler_zyx_from_R(frames.R0_to_ned_frd(np.asarray(tel.R0)))[0]
                c, s = math.cos(yaw), math.sin(yaw)
                Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                pos, vel, acc = Rz @ np.nan_to_num(pos), Rz @ vel, Rz @ acc
                pos = np.where(pos_use, pos, np.nan)
            pos = cur + pos
        half = {
            "x": frames.ned_to_enu(pos),
            "v": frames.ned_to_enu(vel),
            "a": frames.ned_to_enu(acc),
            "yaw": float(m.yaw) if yaw_use else math.nan,
            "yaw_rate": -float(m.yaw_rate) if rate_use else math.nan,
        }
        now = self.vehicle.now()
        with self._lock:
            self._pos_half = half  # each message replaces the position half (ignored = not commanded)
            self.last = now
            self._new = True
        self.vehicle.offboard_setpoint_arrived()

    def attitude_target(self, link: object, addr: object, m: object) -> None:
        """SET_ATTITUDE_TARGET: the attitude half."""
        tm = int(m.type_mask)
        att_use = not tm & _AT_ATTITUDE
        rates = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], dtype=float)
        rate_use = np.array([not tm & _AT_ROLL_RATE, not tm & _AT_PITCH_RATE, not tm & _AT_YAW_RATE])
        q = np.array(m.q, dtype=float)
        vals = list(rates[rate_use]) + (list(q) if att_use else [])
        if not vals:
            return
        if not all(math.isfinite(v) for v in vals):
            self._bad_setpoint("NaN or inf in SET_ATTITUDE_TARGET")
            return
        R_d = None
        if att_use:
            n = float(np.linalg.norm(q))
            if not 0.5 < n < 1.5:
                self._bad_setpoint(f"quaternion norm {n:.2f}")
                return
            R_d = frames.R0_from_quat_ned_frd(q / n)
        w = frames.frd_to_body_rfu(np.where(rate_use, rates, np.nan))
        now = self.vehicle.now()
        with self._lock:
            if R_d is None and self._att_half is not None:
                R_d = self._att_half["R_d"]
            self._att_half = {"R_d": R_d, "w_d": w}
            self.last = now
            self._new = True
        self.vehicle.offboard_setpoint_arrived()

    def paired(self, now: float) -> OffboardSetpoint:
        """Latest position half + latest attitude half (its attitude wins over the position yaw).
        Call with the links' lock held."""
        nan3 = np.full(3, np.nan)
        ph, ah = self._pos_half, self._att_half
        x = ph["x"] if ph else nan3
        v = ph["v"] if ph else nan3
        a = ph["a"] if ph else nan3
        yaw_rate = ph["yaw_rate"] if ph else math.nan
        R_d = None
        w_d = nan3
        if ah is not None:
            R_d = ah["R_d"]
            w_d = ah["w_d"]
        if R_d is None and ph is not None and math.isfinite(ph["yaw"]):
            R_d = frames.R0_from_h_deg(np.array([math.degrees(ph["yaw"]), 0.0, 0.0]))
        source = "both" if (ph and ah) else ("position" if ph else "attitude")
        return OffboardSetpoint(
            t=now,
            x=x.copy(),
            v=v.copy(),
            a=a.copy(),
            R_d=None if R_d is None else R_d.copy(),
            w_d=np.array(w_d),
            yaw_rate=yaw_rate,
            source=source,
        )

    def take(self, now: float) -> tuple[OffboardSetpoint | None, float | None]:
        """On each poll: the paired setpoint if a half arrived since the last call (else None), and when
        the latest setpoint arrived."""
        with self._lock:
            new_sp = self._new
            self._new = False
            sp = self.paired(now) if new_sp else None
            of_last = self.last
        return sp, of_last
