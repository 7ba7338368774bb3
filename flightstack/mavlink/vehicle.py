"""The contract between the MAVLink bridge and the flight stack: :class:`VehicleApi`.

The bridge (flightstack.mavlink.bridge) talks MAVLink (local NED, body FRD) to ground stations and
calls a VehicleApi in the paper's frames (inertial ENU, body-0 RFU); flightstack.frames converts.
Every time is on the stack's clock (``now()``, seconds: simulated time in lockstep, wall time in real
time); the bridge never reads the wall clock for a timer.

Threads: ``now()`` must be callable from any thread (the bridge's receive thread runs the mission
protocol's timers on it), and so must ``gcs_heartbeat()`` and ``offboard_setpoint_arrived()``, which
only enqueue the arrival. Every other
method is called only from ``Bridge.poll()``, i.e. on the thread the stack calls ``poll`` from (its
commander rate group).

Failsafes: the bridge decides none. It forwards arrivals (a GCS heartbeat, an offboard setpoint); the
vehicle's commander stamps them on its own clock at its own rate and applies the loss timers
(COM_DL_LOSS_T, COM_OF_LOSS_T). ``params`` (flightstack.params.ParamStore) and
``mission_store`` (flightstack.mission.MissionStore) are thread-safe objects the bridge reads from its
receive thread too.

Results: every request answers ``(ok, reason)``; ``reason`` is a short human text (it becomes the
STATUSTEXT beside a denied COMMAND_ACK), empty when ok.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from flightstack.mission.items import MissionItem
from flightstack.msg.messages import Failsafe, MissionItemRecord, NavState

__all__ = ["Telemetry", "OffboardSetpoint", "VehicleApi", "Result", "Severity", "text_severity",
           "VehicleUnavailableError", "item_record", "record_item"]

#: (ok, reason)
Result = tuple[bool, str]


class Severity:
    """MAV_SEVERITY values for :attr:`Telemetry.text` entries."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def text_severity(text: str) -> int:
    """The MAV_SEVERITY of a bare announcement: CRITICAL for a failsafe, WARNING for a denial or a loss,
    else INFO."""
    low = text.lower()
    if low.startswith("failsafe") or "emergency" in low:
        return Severity.CRITICAL
    if any(w in low for w in ("denied", "refused", "rejected", "infeasible", "lost", "error", "timed out")):
        return Severity.WARNING
    return Severity.INFO


class VehicleUnavailableError(RuntimeError):
    """The vehicle cannot be reached (a VehicleApi over the bus whose stack does not answer): any
    request may raise it; the bridge answers the ground station with a failure naming it."""


def item_record(it: MissionItem) -> MissionItemRecord:
    """A mission item as it travels between the bridge process and the stack."""
    return MissionItemRecord(seq=it.seq, frame=it.frame, command=it.command, param1=it.param1,
                             param2=it.param2, param3=it.param3, param4=it.param4, x=it.x, y=it.y, z=it.z,
                             autocontinue=it.autocontinue, current=it.current, mission_type=it.mission_type)


def record_item(r: MissionItemRecord) -> MissionItem:
    """The inverse of :func:`item_record`."""
    return MissionItem(seq=int(r.seq), frame=int(r.frame), command=int(r.command), param1=float(r.param1),
                       param2=float(r.param2), param3=float(r.param3), param4=float(r.param4), x=float(r.x),
                       y=float(r.y), z=float(r.z), autocontinue=int(r.autocontinue), current=int(r.current),
                       mission_type=int(r.mission_type))


def _z3() -> np.ndarray:
    return np.zeros(3)


def _eye3() -> np.ndarray:
    return np.eye(3)


@dataclass
class Telemetry:
    """A snapshot of the vehicle for the bridge (paper's frames, SI units).

    t [s] stack clock; x (3,) position of body 0's CM, ENU [m]; v (3,) its velocity, ENU [m/s];
    R0 (3, 3) ^I R_0 (body RFU -> ENU); w0 (3,) ^0 omega_0, body RFU [rad/s];
    armed; nav_state (NavState); landed (land detector: on the ground);
    x_d, v_d (3,) ENU and R0_d (3, 3), w_d (3,) RFU: the setpoint being flown;
    ta_u (3, 3) ^i u_i [N m] row i = TA i (gimbal torques e1, e2 and spin motor e3);
    ta_spin (3,) absolute spin of each rotor [rad/s]; ta_angles (3, 2) gimbal angles [rad];
    battery_v [V] (nan: unknown); estimator_ok; failsafe (Failsafe flags);
    mission_current: seq of the item flown to (or to be flown next);
    mission_state: MAVLink MISSION_STATE (0 unknown, 1 no mission, 2 not started, 3 active, 4 paused,
    5 complete); mission_reached: item seqs reached since the previous snapshot (events);
    text: STATUSTEXT messages since the previous snapshot, each (severity, text) or a bare text (INFO,
    or WARNING / CRITICAL when it reads as a denial / failsafe).
    The vehicle drains its queues into each snapshot: ``telemetry()`` is called by ``poll`` only.
    """

    t: float = 0.0
    x: np.ndarray = field(default_factory=_z3)
    v: np.ndarray = field(default_factory=_z3)
    R0: np.ndarray = field(default_factory=_eye3)
    w0: np.ndarray = field(default_factory=_z3)
    armed: bool = False
    nav_state: NavState = NavState.IDLE
    landed: bool = True
    x_d: np.ndarray = field(default_factory=_z3)
    v_d: np.ndarray = field(default_factory=_z3)
    R0_d: np.ndarray = field(default_factory=_eye3)
    w_d: np.ndarray = field(default_factory=_z3)
    ta_u: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    ta_spin: np.ndarray = field(default_factory=_z3)
    ta_angles: np.ndarray = field(default_factory=lambda: np.zeros((3, 2)))
    battery_v: float = float("nan")
    estimator_ok: bool = True
    failsafe: Failsafe = Failsafe(0)
    mission_current: int = 0
    mission_state: int = 0
    mission_reached: tuple[int, ...] = ()
    text: list = field(default_factory=list)


@dataclass
class OffboardSetpoint:
    """One full-pose offboard setpoint, paired from SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET.

    t [s] stack clock when it was formed. x, v, a (3,) ENU [m, m/s, m/s^2]: NaN in a component means
    "not commanded" (type_mask ignore bits); R_d (3, 3) ^I R_0d or None (keep the attitude the vehicle
    holds); w_d (3,) body RFU rate feed-forward [rad/s] (NaN: none); yaw_rate [rad/s] about the inertial
    up axis E3 (NaN: none; positive turns from east to north, i.e. a negative NED yaw rate).
    source: "position", "attitude" or "both" (which streams have contributed so far).
    """

    t: float
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    R_d: np.ndarray | None = None
    w_d: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rate: float = float("nan")
    source: str = "position"

    @property
    def has_position(self) -> bool:
        return bool(np.all(np.isfinite(self.x)))


@runtime_checkable
class VehicleApi(Protocol):
    """What the bridge needs from the flight stack (see module doc for frames and threads).

    Attributes: ``params`` (flightstack.params.ParamStore), ``mission_store``
    (flightstack.mission.MissionStore, whose ``geo`` is the global origin and home).
    """

    params: object
    mission_store: object

    def now(self) -> float:
        """Stack clock [s]; callable from any thread."""
        ...

    def telemetry(self) -> Telemetry:
        """A snapshot (draining the text and mission-reached queues into it)."""
        ...

    def arm(self, force: bool) -> Result:
        """Arm after the pre-arm checks (``force``: skip them, 21196); a denial names the check."""
        ...

    def disarm(self, force: bool) -> Result:
        """Disarm (on the ground, or anywhere with ``force``)."""
        ...

    def takeoff(self, alt_m: float) -> Result:
        """Take off to ``alt_m`` [m] above home (CM height = home z + alt_m) and hold there."""
        ...

    def land(self) -> Result:
        """Land where the vehicle is (then auto-disarm after COM_DISARM_LAND)."""
        ...

    def rtl(self) -> Result:
        """Return above home (mission_store.geo.home_enu) and land."""
        ...

    def hold(self) -> Result:
        """Hold the present pose (PX4's position hold / loiter)."""
        ...

    def reposition(self, x_enu: np.ndarray, speed: float, yaw_deg: float) -> Result:
        """MAV_CMD_DO_REPOSITION: HOLD, fly to x_enu (3,) ENU [m] (NaN keeps a component) at ``speed``
        m/s (-1: the default), turning to ``yaw_deg`` (NED, NaN keeps the heading), then hold there."""
        ...

    def set_offboard(self, enabled: bool) -> Result:
        """Enter (True) or leave (False, to hold) offboard mode; entering needs a setpoint already given."""
        ...

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        """The latest paired offboard setpoint (given whether or not offboard is active)."""
        ...

    def offboard_setpoint_arrived(self) -> None:
        """An offboard setpoint (either half) arrived and was accepted: any thread; enqueued, stamped on
        the stack's clock, for the commander's offboard-loss timer (COM_OF_LOSS_T)."""
        ...

    def gcs_heartbeat(self) -> None:
        """A ground station's HEARTBEAT arrived: any thread; enqueued, stamped on the stack's clock, for
        the commander's GCS-link-loss timer (COM_DL_LOSS_T)."""
        ...

    def mission_start(self, first_item: int = 0) -> Result:
        """Start the stored mission from ``first_item`` at the present pose (mission_store.start)."""
        ...

    def set_mission_current(self, seq: int) -> Result:
        """Make ``seq`` the current item (the next run, or the running one, continues from it)."""
        ...

