"""The topic table: each topic's name, message type, publisher and delivery class.

On zenoh a topic lives at key ``tricopter/<vehicle>/<topic>``. ``lockstep`` topics are the
2 kHz exchange: published express (no batching), congestion control BLOCK (never dropped),
priority REAL_TIME. The others are telemetry: DROP under congestion, so a slow subscriber can
never stall the control loop.
"""

from __future__ import annotations

from dataclasses import dataclass

from flightstack.msg import messages as m
from flightstack.msg.schema import Message

__all__ = ["Topic", "TOPICS", "topic_type", "SENSORS", "ACTUATOR_COMMAND", "CLOCK", "TRUTH", "IMU",
           "ENCODERS", "MOCAP", "ESTIMATE", "POSE_SETPOINT", "WRENCH_SETPOINT", "TA_SETPOINTS",
           "ACTUATOR_STATUS", "SCHEDULER_STATUS", "COMMANDER_STATUS", "STARTUP", "SIM_INFO",
           "VEHICLE_ODOMETRY", "VEHICLE_OUTPUTS", "VEHICLE_STATUS", "STATUSTEXT", "MISSION_ITEM_REACHED",
           "GCS_HEARTBEAT", "OFFBOARD_ARRIVAL", "OFFBOARD_TARGET", "Query", "QUERIES", "VEHICLE_COMMAND",
           "PARAM_LIST", "PARAM_GET", "PARAM_SET", "MISSION_UPLOAD", "MISSION_DOWNLOAD", "MISSION_CLEAR",
           "BRIDGE_RATE_HZ", "MAVLINK_STATUS", "LOG_REQUEST", "TRUTH_RATE_HZ"]


@dataclass(frozen=True)
class Topic:
    """name: topic name (key suffix); type: message class; publisher: who publishes it;
    lockstep: delivery class (see module doc); doc: meaning."""

    name: str
    type: type[Message]
    publisher: str
    lockstep: bool
    doc: str


SENSORS = "sensors"
ACTUATOR_COMMAND = "actuator_command"
CLOCK = "clock"
TRUTH = "truth"
IMU = "imu"
ENCODERS = "encoders"
MOCAP = "mocap"
ESTIMATE = "estimate"
POSE_SETPOINT = "pose_setpoint"
WRENCH_SETPOINT = "wrench_setpoint"
TA_SETPOINTS = "ta_setpoints"
ACTUATOR_STATUS = "actuator_status"
SCHEDULER_STATUS = "scheduler_status"
COMMANDER_STATUS = "commander_status"
STARTUP = "startup"
SIM_INFO = "sim_info"
VEHICLE_ODOMETRY = "vehicle_odometry"
VEHICLE_OUTPUTS = "vehicle_outputs"
VEHICLE_STATUS = "vehicle_status"
STATUSTEXT = "statustext"
MISSION_ITEM_REACHED = "mission_item_reached"
GCS_HEARTBEAT = "mavlink/gcs_heartbeat"
OFFBOARD_ARRIVAL = "mavlink/offboard_arrival"
OFFBOARD_TARGET = "mavlink/offboard_target"
MAVLINK_STATUS = "mavlink/status"

#: [Hz] the stack publishes the bridge's state topics at its commander's rate: at least the fastest
#: stream built from them (ATTITUDE on the offboard-API link, 50 Hz)
BRIDGE_RATE_HZ = 50.0

#: [Hz] the plant publishes its true state on ``truth`` at this rate (ground tools: the 3D view); the
#: flight stack's logger takes it from the sensor bundle, every exchange
TRUTH_RATE_HZ = 50.0

TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic(SENSORS, m.SensorBundle, "plant", True, "one lockstep sensor exchange per vectoring period"),
    Topic(ACTUATOR_COMMAND, m.ActuatorCommand, "stack", True, "the command answering a SensorBundle"),
    Topic(CLOCK, m.Clock, "plant (lockstep) or stack (real time)", False, "time base"),
    Topic(TRUTH, m.TruthState, "plant", False,
          "TRUTH_RATE_HZ: true state for logging, metrics and the 3D view only"),
    Topic(IMU, m.ImuSample, "HAL (hardware)", True, "IMU samples when sensors arrive one by one"),
    Topic(ENCODERS, m.EncoderSample, "HAL (hardware)", True, "encoder samples"),
    Topic(MOCAP, m.PoseMeasurement, "HAL / motion capture", False, "motion-capture poses"),
    Topic(ESTIMATE, m.VehicleStateEstimate, "estimator", False, "state estimate"),
    Topic(POSE_SETPOINT, m.PoseSetpoint, "navigator / commander", False, "pose setpoint"),
    Topic(WRENCH_SETPOINT, m.WrenchSetpoint, "pose controller", False, "pose-law wrench"),
    Topic(TA_SETPOINTS, m.TaSetpoints, "allocator and shaper", False, "per-TA setpoints"),
    Topic(ACTUATOR_STATUS, m.ActuatorStatus, "actuator layer", False, "saturation and envelope"),
    Topic(SCHEDULER_STATUS, m.SchedulerStatus, "scheduler", False, "task timing"),
    Topic(COMMANDER_STATUS, m.CommanderStatus, "commander", False, "arming, modes, failsafes, faults"),
    Topic(STARTUP, m.StartupStatus, "plant and stack", False, "starting heartbeat: warm-up progress, ready"),
    Topic(SIM_INFO, m.SimInfo, "plant", False, "seed, true parameters, wind: for the flight log only"),
    # the MAVLink bridge process' view of the stack (flightstack.runtime.vehicle_service publishes them
    # when a bridge is configured; BRIDGE_RATE_HZ for the three periodic ones)
    Topic(VEHICLE_ODOMETRY, m.VehicleOdometry, "stack (vehicle service)", False,
          "50 Hz: the estimate for ATTITUDE, LOCAL_POSITION_NED, ODOMETRY ..."),
    Topic(VEHICLE_OUTPUTS, m.VehicleOutputs, "stack (vehicle service)", False,
          "50 Hz: the setpoint flown and the TA outputs (ATTITUDE_TARGET, ACTUATOR_OUTPUT_STATUS ...)"),
    Topic(VEHICLE_STATUS, m.VehicleStatus, "stack (vehicle service)", False,
          "50 Hz: arming, mode, mission progress, home (HEARTBEAT, SYS_STATUS, MISSION_CURRENT ...)"),
    Topic(STATUSTEXT, m.StatusText, "stack (vehicle service)", False, "each announcement, as made"),
    Topic(MISSION_ITEM_REACHED, m.MissionItemReached, "stack (vehicle service)", False,
          "each mission item reached"),
    Topic(GCS_HEARTBEAT, m.GcsHeartbeat, "MAVLink bridge", False, "each ground-station HEARTBEAT"),
    Topic(OFFBOARD_ARRIVAL, m.OffboardArrival, "MAVLink bridge", False,
          "each accepted offboard setpoint half"),
    Topic(OFFBOARD_TARGET, m.OffboardTarget, "MAVLink bridge", False,
          "the paired offboard setpoint, at the bridge's poll (50 Hz) while one streams"),
    Topic(MAVLINK_STATUS, m.MavlinkStatus, "MAVLink bridge", False,
          "1 Hz: traffic and signing (keys, refusals) for tricopter status"),
)}


@dataclass(frozen=True)
class Query:
    """A query (zenoh queryable at ``tricopter/<vehicle>/<name>``): name, request and reply message
    types, who serves it, meaning."""

    name: str
    request: type[Message]
    reply: type[Message]
    server: str
    doc: str


VEHICLE_COMMAND = "vehicle/command"
PARAM_LIST = "param/list"
PARAM_GET = "param/get"
PARAM_SET = "param/set"
MISSION_UPLOAD = "mission/upload"
MISSION_DOWNLOAD = "mission/download"
MISSION_CLEAR = "mission/clear"
LOG_REQUEST = "log/request"

QUERIES: dict[str, Query] = {q.name: q for q in (
    Query(VEHICLE_COMMAND, m.VehicleCommandRequest, m.CommandReply, "stack (vehicle service)",
          "arm, disarm, take off, land, return, hold, reposition, offboard, mission start and current, home"),
    Query(PARAM_LIST, m.ParamRequest, m.ParamReply, "stack (vehicle service)", "every parameter"),
    Query(PARAM_GET, m.ParamRequest, m.ParamReply, "stack (vehicle service)", "one parameter"),
    Query(PARAM_SET, m.ParamRequest, m.ParamReply, "stack (vehicle service)", "set one parameter"),
    Query(MISSION_UPLOAD, m.MissionRequest, m.MissionReply, "stack (vehicle service)",
          "validate a mission and store it only if accepted"),
    Query(MISSION_DOWNLOAD, m.MissionRequest, m.MissionReply, "stack (vehicle service)",
          "the stored mission"),
    Query(MISSION_CLEAR, m.MissionRequest, m.MissionReply, "stack (vehicle service)", "clear the mission"),
    Query(LOG_REQUEST, m.LogRequest, m.LogReply, "stack (logger)",
          "the log files: list (oldest first), read a block, erase (PX4's log transfer)"),
)}



def topic_type(name: str) -> type[Message] | None:
    """The message class a declared topic carries (None for an undeclared topic)."""
    t = TOPICS.get(name)
    return t.type if t is not None else None
