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
           "ACTUATOR_STATUS", "SCHEDULER_STATUS", "COMMANDER_STATUS", "STARTUP", "SIM_INFO"]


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

TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic(SENSORS, m.SensorBundle, "plant", True, "one lockstep sensor exchange per vectoring period"),
    Topic(ACTUATOR_COMMAND, m.ActuatorCommand, "stack", True, "the command answering a SensorBundle"),
    Topic(CLOCK, m.Clock, "plant (lockstep) or stack (real time)", False, "time base"),
    Topic(TRUTH, m.TruthState, "plant", False, "true state for logging and metrics only"),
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
)}


def topic_type(name: str) -> type[Message] | None:
    """The message class a declared topic carries (None for an undeclared topic)."""
    t = TOPICS.get(name)
    return t.type if t is not None else None
