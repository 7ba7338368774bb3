"""Every message of the stack, declared in this one place, field by field with unit and frame.

Frames are the paper's (docs/frames.md): inertial ENU; body 0 Right-Forward-Up; TA frame i
with e3 along the propeller axis. ``R0`` is ^I R_0, ``R0i[i]`` is ^0 R_i, ``R[i]`` is ^I R_i,
``u[i]`` is ^i u_i. Arrays indexed by TA have the TA as their first axis (row i is TA i).
``python -m flightstack.msg`` prints the reference table.

Schema versions: bump ``version`` whenever a field, shape, dtype, unit, frame or enum changes
(the header's fingerprint refuses a forgotten bump).
"""

from __future__ import annotations

import enum

import numpy as np

from flightstack.msg.schema import Message, array, message, record, records, scalar, sub
from flightstack.msg.schema import text as text_field

__all__ = [
    "ArmingState", "NavState", "SetpointSource", "ClockSource", "Failsafe", "Fault", "EstimatorHealth",
    "ActuatorFault",
    "Clock", "ImuSample", "EncoderSample", "PoseMeasurement", "TruthState", "SensorBundle",
    "VehicleStateEstimate", "PoseSetpoint", "WrenchSetpoint", "TaSetpoints", "ActuatorCommand",
    "ActuatorStatus", "TaskStatus", "SchedulerStatus", "CommanderStatus", "StartupState", "StartupStatus",
    "SimInfo", "VehicleCommandOp", "MissionOp", "ParamOp",
    "VehicleOdometry", "VehicleOutputs", "VehicleStatus", "StatusText", "MissionItemReached", "GcsHeartbeat",
    "OffboardArrival", "OffboardTarget", "VehicleCommandRequest", "CommandReply", "ParamRequest",
    "ParamValue", "ParamReply", "MissionItemRecord", "MissionRequest", "MissionReply", "MavlinkStatus",
    "LogOp", "LogRequest", "LogEntryRecord", "LogReply",
]


# --- enumerations and named bits ---------------------------------------------------------------
class ArmingState(enum.IntEnum):
    """Whether the motors may spin."""

    DISARMED = 0
    ARMED = 1


class NavState(enum.IntEnum):
    """The commander's navigation state (PX4's nav_state, for a full-pose vehicle)."""

    IDLE = 0        # on the ground, waiting
    TAKEOFF = 1
    HOLD = 2        # hold the present pose (PX4 loiter / position control)
    OFFBOARD = 3
    MISSION = 4
    LAND = 5
    RTL = 6
    EMERGENCY = 7   # failsafe descent or motor stop


class SetpointSource(enum.IntEnum):
    """Which part of the stack produced a pose setpoint."""

    NONE = 0
    HOLD = 1
    TAKEOFF = 2
    LAND = 3
    OFFBOARD = 4
    MISSION = 5
    SCENARIO = 6
    FAILSAFE = 7


class ClockSource(enum.IntEnum):
    """The clock the scheduler runs on."""

    LOCKSTEP = 0    # simulated time from the plant
    REALTIME = 1    # monotonic wall clock


class Failsafe(enum.IntFlag):
    """Failsafe conditions the commander is acting on."""

    GCS_LINK_LOST = 1
    OFFBOARD_LOST = 2
    PLANT_LOST = 4          # the lockstep peer stopped answering
    ESTIMATOR = 8
    SENSOR_TIMEOUT = 16
    ACTUATOR = 32
    GEOFENCE = 64


class Fault(enum.IntFlag):
    """Faults raised anywhere in the stack (CommanderStatus.faults)."""

    ESTIMATOR_DIVERGED = 1
    ESTIMATOR_STALE = 2
    IMU_TIMEOUT = 4
    ENCODER_TIMEOUT = 8
    MOCAP_TIMEOUT = 16
    PLANT_TIMEOUT = 32
    VECTORING = 64
    POSE_LAW = 128
    ALLOCATION_SATURATED = 256
    ACTUATOR_SATURATED = 512
    ENVELOPE_EXCEEDED = 1024
    SCHEDULER_OVERRUN = 2048
    MISSION_INFEASIBLE = 4096
    DECODE_ERRORS = 8192


class EstimatorHealth(enum.IntFlag):
    """Validity and staleness flags of the state estimate."""

    ATTITUDE_VALID = 1
    POSITION_VALID = 2
    VELOCITY_VALID = 4
    BIAS_CONVERGED = 8
    IMU_STALE = 16
    ENCODERS_STALE = 32
    MOCAP_STALE = 64
    DIVERGED = 128


class ActuatorFault(enum.IntFlag):
    """Faults of the actuator layer; 128 and up are the hardware HAL's drivers (flightstack.hal)."""

    VECTORING_TA1 = 1
    VECTORING_TA2 = 2
    VECTORING_TA3 = 4
    POSE_LAW = 8
    ALLOCATION_SATURATED = 16
    NONFINITE_COMMAND = 32
    COMMAND_TIMEOUT = 64
    SERVO_TIMEOUT = 128     # a gimbal servo stopped answering (or its bus watchdog stopped it)
    SERVO_HARDWARE = 256    # a servo reports a hardware error or shut its torque off
    SERVO_OVERHEAT = 512    # a servo at or above the overheat threshold
    SERVO_VOLTAGE = 1024    # a servo's input voltage outside its window (brown-out, over-voltage)
    ESC_LINK = 2048         # an ESC sends no telemetry (or its command watchdog stopped it)
    ESC_FAULT = 4096        # an ESC reports a fault code or under-voltage
    SERIAL_ERROR = 8192     # a serial port failed
    ARMING = 16384          # the drivers refused to arm (torque enable or ESC arm failed)


class StartupState(enum.IntEnum):
    """Where a process of the SITL (plant or stack) is in its start-up."""

    STARTING = 0    # importing, loading or compiling its kernels, opening its links
    READY = 1       # nothing left to compile: the lockstep exchange may begin
    FAILED = 2      # it gave up (the stage says where)


# --- plant -> stack ------------------------------------------------------------------------------
@message(id=1, version=1)
class Clock(Message):
    """The time base: simulated time in lockstep (published by the plant), wall time otherwise."""

    t: float = scalar("f8", "s", "-", "time")
    step: int = scalar("u8", "count", "-", "lockstep exchange index k (0 in real time)")


@message(id=2, version=1)
class ImuSample(Message):
    """One IMU sample (2 kHz): rate gyro and accelerometer of body 0, bias and noise included."""

    t: float = scalar("f8", "s", "-", "sample time")
    gyro: np.ndarray = array("f8", (3,), "rad/s", "body0", "measured ^0 omega_0")
    accel: np.ndarray = array("f8", (3,), "m/s^2", "body0",
                              "specific force (acceleration minus gravity), ^0 R_I (dv0 + g E3)")


@message(id=3, version=1)
class EncoderSample(Message):
    """TA encoders (2 kHz): the attitude of each TA relative to body 0, quantised."""

    t: float = scalar("f8", "s", "-", "sample time")
    R0i: np.ndarray = array("f8", (3, 3, 3), "1", "body0<-TA_i", "measured ^0 R_i of TA i")
    angles: np.ndarray = array("f8", (3, 3), "rad", "gimbal_i",
                               "reported [theta_outer, theta_inner, psi_spin] of TA i")


@message(id=4, version=1)
class PoseMeasurement(Message):
    """A motion-capture pose of body 0 (100 Hz)."""

    t: float = scalar("f8", "s", "-", "sample time")
    x: np.ndarray = array("f8", (3,), "m", "ENU", "position of body 0's CM")
    R: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0", "measured ^I R_0")


@message(id=5, version=1, truth=True)
class TruthState(Message):
    """The plant's true state, for logging and metrics only: the flight stack never flies on it."""

    t: float = scalar("f8", "s", "-", "simulated time")
    x0: np.ndarray = array("f8", (3,), "m", "ENU", "position of body 0's CM")
    v0: np.ndarray = array("f8", (3,), "m/s", "ENU", "velocity of body 0's CM")
    R0: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0", "^I R_0")
    w0: np.ndarray = array("f8", (3,), "rad/s", "body0", "^0 omega_0")
    R: np.ndarray = array("f8", (3, 3, 3), "1", "ENU<-TA_i", "^I R_i of TA i")
    w: np.ndarray = array("f8", (3, 3), "rad/s", "TA_i", "^i omega_i, absolute rate of TA i")
    u_applied: np.ndarray = array("f8", (3, 3), "N m", "TA_i",
                                  "^i u_i the plant's actuators really applied (after servo/motor physics)")


@message(id=6, version=1)
class SensorBundle(Message):
    """One lockstep exchange from the plant: every sensor at one sensor instant (2 kHz).

    The plant publishes it on topic ``sensors`` and waits for the ActuatorCommand whose ``step``
    equals this ``step``. ``truth`` is present only when the plant is asked to publish it."""

    t: float = scalar("f8", "s", "-", "simulated time of the sensor instant")
    step: int = scalar("u8", "count", "-", "exchange index k; the answering ActuatorCommand carries it")
    imu: ImuSample = sub(ImuSample, "IMU sample")
    encoders: EncoderSample = sub(EncoderSample, "TA encoder sample")
    w_rel: np.ndarray = array("f8", (3, 3), "rad/s", "TA_i",
                              "^i omega_{i/0}, TA rates relative to body 0 (ESC and servo velocity feedback)")
    mocap: PoseMeasurement | None = sub(PoseMeasurement, "motion-capture pose when one is due",
                                        optional=True)
    R0_est: np.ndarray | None = array("f8", (3, 3), "1", "ENU<-body0",
                                      "the paper's attitude-estimate model of ^I R_0 (Eq. 45), when on",
                                      optional=True)
    truth: TruthState | None = sub(TruthState, "true state at t (logging and metrics only)",
                                   optional=True, truth=True)


# --- estimator ------------------------------------------------------------------------------------
@message(id=10, version=1)
class VehicleStateEstimate(Message):
    """The estimator's state of the vehicle (the paper's hat quantities) the controllers fly on."""

    t: float = scalar("f8", "s", "-", "time of the estimate")
    x0: np.ndarray = array("f8", (3,), "m", "ENU", "position of body 0's CM")
    v0: np.ndarray = array("f8", (3,), "m/s", "ENU", "velocity of body 0's CM")
    R0: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0", "^I R_0")
    w0: np.ndarray = array("f8", (3,), "rad/s", "body0", "^0 omega_0, filtered, bias removed")
    dw0: np.ndarray = array("f8", (3,), "rad/s^2", "body0", "^0 omega_dot_0, filtered")
    dv0: np.ndarray = array("f8", (3,), "m/s^2", "ENU", "acceleration of body 0's CM, filtered")
    gyro_bias: np.ndarray = array("f8", (3,), "rad/s", "body0", "estimated gyro bias")
    accel_bias: np.ndarray = array("f8", (3,), "m/s^2", "body0", "estimated accelerometer bias")
    attitude_std: np.ndarray = array("f8", (3,), "rad", "body0", "1-sigma attitude error about each axis")
    position_std: np.ndarray = array("f8", (3,), "m", "ENU", "1-sigma position error per axis")
    R0i: np.ndarray = array("f8", (3, 3, 3), "1", "body0<-TA_i", "^0 R_i of TA i")
    w_rel: np.ndarray = array("f8", (3, 3), "rad/s", "TA_i", "^i omega_{i/0}, TA rates relative to body 0")
    health: EstimatorHealth = scalar("u4", "bitfield", "-", "validity and staleness flags",
                                     enum=EstimatorHealth)


# --- controllers ----------------------------------------------------------------------------------
@message(id=20, version=2)
class PoseSetpoint(Message):
    """A full-pose setpoint with its derivatives: what the trajectories, the navigator's modes and its
    shaper produce, and what the pose group (Eq. 37) tracks (the paper's subscript-d quantities).
    For ``PoseTrajectory.evaluate_many`` every field gains a leading axis M (never published so)."""

    t: float = scalar("f8", "s", "-", "time the setpoint is for")
    x: np.ndarray = array("f8", (3,), "m", "ENU", "desired position of body 0's CM")
    v: np.ndarray = array("f8", (3,), "m/s", "ENU", "desired velocity")
    a: np.ndarray = array("f8", (3,), "m/s^2", "ENU", "desired acceleration")
    j: np.ndarray = array("f8", (3,), "m/s^3", "ENU", "desired jerk")
    R_d: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0_d", "desired attitude ^I R_{0_d}")
    w_d: np.ndarray = array("f8", (3,), "rad/s", "body0_d", "desired body rate")
    dw_d: np.ndarray = array("f8", (3,), "rad/s^2", "body0_d", "desired body angular acceleration")
    h: np.ndarray = array("f8", (3,), "deg", "NED<-FRD_d",
                          "A.6's [yaw, pitch, roll] of R_d, unwrapped (for logs and plots)")
    h_dot: np.ndarray = array("f8", (3,), "deg/s", "NED<-FRD_d", "d/dt h (zero where none)")
    h_ddot: np.ndarray = array("f8", (3,), "deg/s^2", "NED<-FRD_d", "d^2/dt^2 h (zero where none)")
    source: SetpointSource = scalar("u1", "enum", "-", "producer of the setpoint", enum=SetpointSource)


@message(id=21, version=1)
class WrenchSetpoint(Message):
    """The pose law's (Eq. 37) output: the wrench body 0 needs."""

    t: float = scalar("f8", "s", "-", "time of the pose update")
    f0: np.ndarray = array("f8", (3,), "N", "ENU", "desired total force f0_d")
    n0: np.ndarray = array("f8", (3,), "N m", "body0", "desired torque n0_d about body 0's CM")
    psi0: float = scalar("f8", "1", "-", "attitude error function Psi_0 at this update")


@message(id=22, version=1)
class TaSetpoints(Message):
    """Allocation and shaping output (Eqs. 39-40): what each TA's vectoring loop tracks."""

    t: float = scalar("f8", "s", "-", "time")
    q_d: np.ndarray = array("f8", (3, 3), "1", "body0", "^0 q_{i_d}, unit thrust direction of TA i")
    W_d: np.ndarray = array("f8", (3, 3), "rad/s", "body0",
                            "^0 R_{i_d} ^i omega_{i_d/0}, desired relative rate of TA i")
    dW_d: np.ndarray = array("f8", (3, 3), "rad/s^2", "body0", "d/dt W_d of TA i")
    spin_d: np.ndarray = array("f8", (3,), "rad/s", "TA_i", "desired absolute spin of TA i about its e3")


@message(id=30, version=1)
class ActuatorCommand(Message):
    """The torque command of the three TAs (stack -> plant or HAL), Eq. (46)-saturated."""

    t: float = scalar("f8", "s", "-", "time of the sensor sample the command was computed from")
    step: int = scalar("u8", "count", "-", "exchange index k of the SensorBundle it answers")
    u: np.ndarray = array("f8", (3, 3), "N m", "TA_i", "^i u_i: gimbal torques (e1, e2) and spin motor (e3)")
    armed: bool = scalar("?", "bool", "-", "False: the plant applies no torque and brakes the motors")


@message(id=31, version=2)
class ActuatorStatus(Message):
    """The stack's own command saturation (Eq. 46) and the XL430 envelope check."""

    t: float = scalar("f8", "s", "-", "time")
    step: int = scalar("u8", "count", "-", "exchange index of the last command")
    saturated: np.ndarray = array("?", (3, 3), "bool", "TA_i", "axis j of TA i saturated in the last command")
    saturation_counts: np.ndarray = array("u4", (3, 3), "count", "TA_i",
                                          "commands saturated per TA and axis since start")
    envelope_exceeded: np.ndarray = array("?", (3, 2), "bool", "TA_i",
                                          "gimbal axis j of TA i outside the XL430 torque-speed envelope")
    envelope_counts: np.ndarray = array("u4", (3, 2), "count", "TA_i", "envelope excursions since start")
    faults: ActuatorFault = scalar("u4", "bitfield", "-", "actuator-layer faults", enum=ActuatorFault)


# --- supervision ----------------------------------------------------------------------------------
@record(version=1)
class TaskStatus(Message):
    """Timing of one scheduler task (a SchedulerStatus list element)."""

    name: str = text_field("task name")
    period_s: float = scalar("f8", "s", "-", "nominal period")
    runs: int = scalar("u8", "count", "-", "runs since start")
    exec_p50_s: float = scalar("f8", "s", "-", "execution time, median")
    exec_p99_s: float = scalar("f8", "s", "-", "execution time, 99th percentile")
    exec_max_s: float = scalar("f8", "s", "-", "execution time, maximum")
    jitter_p50_s: float = scalar("f8", "s", "-", "release jitter (start - release), median")
    jitter_p99_s: float = scalar("f8", "s", "-", "release jitter, 99th percentile")
    jitter_max_s: float = scalar("f8", "s", "-", "release jitter, maximum")
    deadline_misses: int = scalar("u8", "count", "-", "runs not finished by their next release")


@message(id=40, version=1)
class SchedulerStatus(Message):
    """Per-task timing of the scheduler (shown by ``tricopter status``)."""

    t: float = scalar("f8", "s", "-", "time")
    clock: ClockSource = scalar("u1", "enum", "-", "clock the scheduler runs on", enum=ClockSource)
    sched_fifo: bool = scalar("?", "bool", "-", "SCHED_FIFO granted")
    tasks: list[TaskStatus] = records(TaskStatus, "one entry per task")


@message(id=41, version=1)
class CommanderStatus(Message):
    """Arming, navigation state, failsafes and faults of the commander."""

    t: float = scalar("f8", "s", "-", "time")
    arming_state: ArmingState = scalar("u1", "enum", "-", "arming state", enum=ArmingState)
    nav_state: NavState = scalar("u1", "enum", "-", "navigation state", enum=NavState)
    failsafe: Failsafe = scalar("u4", "bitfield", "-", "failsafe conditions acted on", enum=Failsafe)
    faults: Fault = scalar("u4", "bitfield", "-", "active faults", enum=Fault)
    text: str = text_field("human-readable status line")


@message(id=42, version=1)
class StartupStatus(Message):
    """A process' starting heartbeat (about 2 Hz from its start, also after it is ready): the plant
    begins the lockstep exchange only once both sides say READY, and a side whose heartbeat stops
    for 10 s during the start is reported as failed in the stage it last named."""

    t: float = scalar("f8", "s", "-", "wall seconds since the process started")
    process: str = text_field("'plant', 'stack' or 'bridge'")
    state: StartupState = scalar("u1", "enum", "-", "start-up state", enum=StartupState)
    stage: str = text_field("the warm-up stage running (or why it failed)")
    k: int = scalar("u2", "count", "-", "warm-up stages begun")
    n: int = scalar("u2", "count", "-", "warm-up stages in all")


@message(id=43, version=1, truth=True)
class SimInfo(Message):
    """What the plant simulates, for the flight log only (the stack's logger writes it as ``sim_*``
    ULog info messages; nothing in the stack flies on it): published by the plant at exchange 0 and
    about once per simulated second after it."""

    t: float = scalar("f8", "s", "-", "simulated time")
    seed: int = scalar("u8", "count", "-", "the plant's noise seed")
    ideal: bool = scalar("?", "bool", "-", "no noise, wind or parameter errors")
    truth: str = text_field("the true vehicle parameters (Table 1), JSON of VehicleParams.to_dict()")
    wind: str = text_field("the wind profile (its repr, e.g. DefaultGust(scale=1.0, ...)), 'none' for none")
    extra: str = text_field("JSON object of further conditions (actuators, ground, ...)")


# --- the MAVLink bridge process <-> the stack (flightstack.mavlink.busvehicle, runtime.vehicle_service) ---
class VehicleCommandOp(enum.IntEnum):
    """What a VehicleCommandRequest asks of the stack (the VehicleApi's requests)."""

    ARM = 0
    DISARM = 1
    TAKEOFF = 2
    LAND = 3
    RTL = 4
    HOLD = 5
    REPOSITION = 6
    SET_OFFBOARD = 7
    MISSION_START = 8
    SET_MISSION_CURRENT = 9
    SET_HOME = 10


class MissionOp(enum.IntEnum):
    """What a MissionRequest asks of the stack's mission store."""

    UPLOAD = 0      # validate the items and store them only if accepted
    DOWNLOAD = 1    # the stored items
    CLEAR = 2


class ParamOp(enum.IntEnum):
    """What a ParamRequest asks of the stack's parameter store."""

    LIST = 0
    GET = 1
    SET = 2


@message(id=50, version=1)
class VehicleOdometry(Message):
    """The estimate the MAVLink streams show (published at the commander's rate, 50 Hz)."""

    t: float = scalar("f8", "s", "-", "stack time")
    x: np.ndarray = array("f8", (3,), "m", "ENU", "position of body 0's CM")
    v: np.ndarray = array("f8", (3,), "m/s", "ENU", "velocity of body 0's CM")
    R0: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0", "^I R_0")
    w0: np.ndarray = array("f8", (3,), "rad/s", "body0", "^0 omega_0")


@message(id=51, version=1)
class VehicleOutputs(Message):
    """The setpoint being flown and the TA outputs, for the MAVLink streams (50 Hz)."""

    t: float = scalar("f8", "s", "-", "stack time")
    x_d: np.ndarray = array("f8", (3,), "m", "ENU", "desired position")
    v_d: np.ndarray = array("f8", (3,), "m/s", "ENU", "desired velocity")
    R0_d: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0_d", "desired attitude ^I R_{0_d}")
    w_d: np.ndarray = array("f8", (3,), "rad/s", "body0_d", "desired body rate")
    ta_u: np.ndarray = array("f8", (3, 3), "N m", "TA_i", "^i u_i, the last command")
    ta_spin: np.ndarray = array("f8", (3,), "rad/s", "TA_i", "absolute spin of each rotor")
    ta_angles: np.ndarray = array("f8", (3, 2), "rad", "gimbal_i", "gimbal angles of each TA")


@message(id=52, version=1)
class VehicleStatus(Message):
    """Arming, mode, mission progress and the geodetic frame, for the MAVLink streams (50 Hz)."""

    t: float = scalar("f8", "s", "-", "stack time")
    armed: bool = scalar("?", "bool", "-", "armed")
    nav_state: NavState = scalar("u1", "enum", "-", "navigation state", enum=NavState)
    landed: bool = scalar("?", "bool", "-", "the land detector says on the ground")
    estimator_ok: bool = scalar("?", "bool", "-", "the estimator reports no fault")
    failsafe: Failsafe = scalar("u4", "bitfield", "-", "failsafe conditions acted on", enum=Failsafe)
    battery_v: float = scalar("f8", "1", "-", "battery voltage [V] (NaN: unknown)")
    mission_current: int = scalar("u4", "count", "-", "seq of the item flown to (or next)")
    mission_state: int = scalar("u1", "1", "-", "MAVLink MISSION_STATE")
    mission_count: int = scalar("u4", "count", "-", "items stored")
    mission_generation: int = scalar("u8", "count", "-", "missions stored so far (uploads and clears)")
    mission_max_items: int = scalar("u4", "count", "-", "largest mission the store takes")
    geo_origin: np.ndarray = array("f8", (3,), "1", "-", "global origin: lat [deg], lon [deg], alt AMSL [m]")
    home_enu: np.ndarray = array("f8", (3,), "m", "ENU", "home, a ground point")
    ground_z: float = scalar("f8", "m", "ENU", "CM height of the vehicle at rest on its gear")


@message(id=53, version=1)
class StatusText(Message):
    """One announcement of the stack for the ground stations (MAVLink STATUSTEXT), as it is made."""

    t: float = scalar("f8", "s", "-", "stack time")
    severity: int = scalar("u1", "1", "-", "MAV_SEVERITY (0 emergency .. 7 debug)")
    text: str = text_field("the announcement")


@message(id=54, version=1)
class MissionItemReached(Message):
    """A mission item reached (MAVLink MISSION_ITEM_REACHED), as it happens."""

    t: float = scalar("f8", "s", "-", "stack time")
    seq: int = scalar("u4", "count", "-", "the item's seq")


@message(id=55, version=1)
class GcsHeartbeat(Message):
    """A ground station's HEARTBEAT arrived at the bridge: the commander stamps it on its clock."""

    t: float = scalar("f8", "s", "-", "the bridge's view of the stack time at the arrival")
    system: int = scalar("u1", "count", "-", "the ground station's MAVLink system id")
    component: int = scalar("u1", "count", "-", "its component id")


@message(id=56, version=1)
class OffboardArrival(Message):
    """An offboard setpoint (either half) arrived at the bridge and was accepted (COM_OF_LOSS_T)."""

    t: float = scalar("f8", "s", "-", "the bridge's view of the stack time at the arrival")


@message(id=57, version=1)
class OffboardTarget(Message):
    """The latest paired full-pose offboard setpoint (NaN components: not commanded)."""

    t: float = scalar("f8", "s", "-", "stack time it was formed")
    x: np.ndarray = array("f8", (3,), "m", "ENU", "position (NaN: not commanded)")
    v: np.ndarray = array("f8", (3,), "m/s", "ENU", "velocity (NaN: not commanded)")
    a: np.ndarray = array("f8", (3,), "m/s^2", "ENU", "acceleration (NaN: not commanded)")
    R_d: np.ndarray | None = array("f8", (3, 3), "1", "ENU<-body0_d", "attitude (absent: keep the one held)",
                                   optional=True)
    w_d: np.ndarray = array("f8", (3,), "rad/s", "body0_d", "body rate feed-forward (NaN: none)")
    yaw_rate: float = scalar("f8", "rad/s", "ENU", "rate about E3 (NaN: none)")
    source: str = text_field("'position', 'attitude' or 'both'")


@message(id=60, version=1)
class VehicleCommandRequest(Message):
    """A request to the stack (query ``vehicle/command``); answered by a CommandReply."""

    op: VehicleCommandOp = scalar("u1", "enum", "-", "the request", enum=VehicleCommandOp)
    force: bool = scalar("?", "bool", "-", "arm / disarm: skip the checks")
    value: float = scalar("f8", "m", "-", "take-off height above home [m]")
    x: np.ndarray = array("f8", (3,), "m", "ENU", "reposition target / new home (NaN keeps a component)")
    speed: float = scalar("f8", "m/s", "-", "reposition speed (-1: the default)")
    yaw: float = scalar("f8", "rad", "-", "reposition heading, NED yaw (NaN keeps it)")
    seq: int = scalar("i4", "count", "-", "mission item (start, set current)")
    enabled: bool = scalar("?", "bool", "-", "offboard on or off")
    timeout_s: float = scalar("f8", "s", "-", "served only within this many seconds of its arrival")


@message(id=61, version=1)
class CommandReply(Message):
    """The stack's answer to a VehicleCommandRequest."""

    t: float = scalar("f8", "s", "-", "stack time it was served")
    ok: bool = scalar("?", "bool", "-", "done")
    reason: str = text_field("why not (empty when ok)")


@message(id=62, version=1)
class ParamRequest(Message):
    """A request to the stack's parameter store (queries ``param/list``, ``param/get``, ``param/set``)."""

    op: ParamOp = scalar("u1", "enum", "-", "list, get or set", enum=ParamOp)
    name: str = text_field("parameter id (get by name, set)")
    index: int = scalar("i4", "count", "-", "get by index when >= 0")
    value: float = scalar("f8", "1", "-", "the new value (set)")
    timeout_s: float = scalar("f8", "s", "-", "served only within this many seconds of its arrival")


@record(version=1)
class ParamValue(Message):
    """One parameter's value in force (a ParamReply list element)."""

    name: str = text_field("parameter id")
    value: float = scalar("f8", "1", "-", "value in force")
    ptype: str = text_field("'REAL32' or 'INT32'")
    index: int = scalar("u4", "count", "-", "index in the store")


@message(id=63, version=1)
class ParamReply(Message):
    """The stack's answer to a ParamRequest: the values asked for (set: the one in force after it)."""

    ok: bool = scalar("?", "bool", "-", "found (get), accepted (set)")
    reason: str = text_field("why not")
    count: int = scalar("u4", "count", "-", "parameters in the store")
    params: list[ParamValue] = records(ParamValue, "the values")


@record(version=1)
class MissionItemRecord(Message):
    """One mission item (flightstack.mission.items.MissionItem) in a MissionRequest or MissionReply."""

    seq: int = scalar("u4", "count", "-", "index in the mission")
    frame: int = scalar("u4", "1", "-", "MAV_FRAME")
    command: int = scalar("u4", "1", "-", "MAV_CMD")
    param1: float = scalar("f8", "1", "-", "command parameter 1")
    param2: float = scalar("f8", "1", "-", "command parameter 2")
    param3: float = scalar("f8", "1", "-", "command parameter 3")
    param4: float = scalar("f8", "1", "-", "command parameter 4")
    x: float = scalar("f8", "1", "-", "x in the item's frame (latitude [deg] or [m])")
    y: float = scalar("f8", "1", "-", "y in the item's frame (longitude [deg] or [m])")
    z: float = scalar("f8", "1", "-", "z in the item's frame [m]")
    autocontinue: int = scalar("u1", "count", "-", "autocontinue")
    current: int = scalar("u1", "count", "-", "current flag")
    mission_type: int = scalar("u1", "1", "-", "MAV_MISSION_TYPE")


@message(id=64, version=2)
class MissionRequest(Message):
    """A request to the stack's mission store (queries ``mission/upload``, ``mission/download``,
    ``mission/clear``) for one mission type (the mission, the geofence or the rally points). An upload
    is served only within ``timeout_s`` of its arrival: one the bridge stopped waiting for never
    replaces the stored plan."""

    op: MissionOp = scalar("u1", "enum", "-", "upload, download or clear", enum=MissionOp)
    mission_type: int = scalar("u1", "1", "-", "MAV_MISSION_TYPE: 0 mission, 1 fence, 2 rally")
    items: list[MissionItemRecord] = records(MissionItemRecord, "the mission (upload)")
    has_start: bool = scalar("?", "bool", "-", "start_x and start_R hold the fallback start pose")
    start_x: np.ndarray = array("f8", (3,), "m", "ENU", "fallback start position")
    start_R: np.ndarray = array("f8", (3, 3), "1", "ENU<-body0", "fallback start attitude")
    landed: bool = scalar("?", "bool", "-", "the vehicle on the ground (MIS_TKO_LAND_REQ 5)")
    timeout_s: float = scalar("f8", "s", "-", "served only within this many seconds of its arrival")


@message(id=65, version=1)
class MissionReply(Message):
    """The stack's answer to a MissionRequest."""

    ok: bool = scalar("?", "bool", "-", "accepted")
    result: int = scalar("u1", "1", "-", "MAV_MISSION_RESULT")
    text: str = text_field("why not")
    generation: int = scalar("u8", "count", "-", "missions stored so far")
    current: int = scalar("u4", "count", "-", "the current item")
    items: list[MissionItemRecord] = records(MissionItemRecord, "the stored mission (download)")


# --- the MAVLink bridge's own state (``tricopter status``) and the log transfer ---------------------
@message(id=80, version=1)
class MavlinkStatus(Message):
    """The MAVLink bridge process' link state, once per second (shown by ``tricopter status``)."""

    t: float = scalar("f8", "s", "-", "wall seconds since the bridge started")
    system_id: int = scalar("u1", "count", "-", "the vehicle's MAVLink system id")
    rx: int = scalar("u8", "count", "-", "messages received and accepted")
    tx: int = scalar("u8", "count", "-", "messages sent")
    parse_errors: int = scalar("u8", "count", "-", "malformed frames dropped")
    signing_key: bool = scalar("?", "bool", "-", "a signing key is set")
    sign_cfg: int = scalar("u1", "1", "-", "MAV_SIGN_CFG in force at the bridge")
    signing_enforced: bool = scalar("?", "bool", "-", "outgoing signed, incoming checked")
    refused_unsigned: int = scalar("u8", "count", "-", "unsigned messages refused")
    refused_bad_signature: int = scalar("u8", "count", "-", "refused: a wrong key or a replayed timestamp")
    accepted_signed: int = scalar("u8", "count", "-", "messages with a valid signature")
    accepted_unsigned: int = scalar("u8", "count", "-", "unsigned messages let through (RADIO_STATUS, "
                                    "MAV_SIGN_CFG 0)")
    key_file: str = text_field("where the key persists ('' : in memory only)")


class LogOp(enum.IntEnum):
    """What a LogRequest asks of the stack's logger."""

    LIST = 0    # the log files, oldest first
    DATA = 1    # bytes of one file
    ERASE = 2   # remove every finished log


@message(id=81, version=1)
class LogRequest(Message):
    """A request to the stack's logger (query ``log/request``): list, read or erase its files."""

    op: LogOp = scalar("u1", "enum", "-", "list, data or erase", enum=LogOp)
    id: int = scalar("u2", "count", "-", "the log (data): its index in the list, oldest first, from 0")
    offset: int = scalar("u4", "count", "-", "first byte (data)")
    count: int = scalar("u4", "count", "-", "bytes wanted (data; at most the logger's block)")
    timeout_s: float = scalar("f8", "s", "-", "served only within this many seconds of its arrival")


@record(version=1)
class LogEntryRecord(Message):
    """One log file (a LogReply list element)."""

    id: int = scalar("u2", "count", "-", "index in the list, oldest first, from 0")
    name: str = text_field("file name")
    time_utc: int = scalar("u4", "s", "-", "start of the log, seconds since 1970 (0: unknown)")
    size: int = scalar("u4", "count", "-", "bytes now")
    writing: bool = scalar("?", "bool", "-", "the log being written (its size still grows)")


@message(id=82, version=1)
class LogReply(Message):
    """The logger's answer to a LogRequest: the list, or the bytes asked for (base64)."""

    ok: bool = scalar("?", "bool", "-", "done")
    reason: str = text_field("why not")
    entries: list[LogEntryRecord] = records(LogEntryRecord, "the logs (list; data: the one read)")
    offset: int = scalar("u4", "count", "-", "first byte of data")
    data: str = text_field("the bytes read, base64 (fewer than asked at the end of the file)")
