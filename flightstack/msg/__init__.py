"""Typed messages of the flight stack (PX4's ``msg/*.msg`` role), their binary codec and the topics.

Declared in :mod:`flightstack.msg.messages` (fields with dtype, shape, unit and frame), encoded by
:mod:`flightstack.msg.codec`, carried on the topics of :mod:`flightstack.msg.topics`.
"""

from flightstack.msg.codec import HEADER_SIZE, DecodeError, EncodeError, Header, decode, encode, peek_header
from flightstack.msg.messages import (
    ActuatorCommand,
    ActuatorFault,
    ActuatorStatus,
    ArmingState,
    Clock,
    ClockSource,
    CommanderStatus,
    EncoderSample,
    EstimatorHealth,
    Failsafe,
    Fault,
    ImuSample,
    NavState,
    PoseMeasurement,
    PoseSetpoint,
    SchedulerStatus,
    SensorBundle,
    SetpointSource,
    TaSetpoints,
    TaskStatus,
    TruthState,
    VehicleStateEstimate,
    WrenchSetpoint,
)
from flightstack.msg.schema import (
    FRAMES,
    UNITS,
    FieldSpec,
    Message,
    MessageSpec,
    message_types,
    messages_equal,
    registry,
    schema_markdown,
    schema_table,
)
from flightstack.msg.topics import TOPICS, Topic, topic_type

__all__ = [
    "HEADER_SIZE", "DecodeError", "EncodeError", "Header", "decode", "encode", "peek_header",
    "ActuatorCommand", "ActuatorFault", "ActuatorStatus", "ArmingState", "Clock", "ClockSource",
    "CommanderStatus", "EncoderSample", "EstimatorHealth", "Failsafe", "Fault", "ImuSample", "NavState",
    "PoseMeasurement", "PoseSetpoint", "SchedulerStatus", "SensorBundle", "SetpointSource", "TaSetpoints",
    "TaskStatus", "TruthState", "VehicleStateEstimate", "WrenchSetpoint",
    "FRAMES", "UNITS", "FieldSpec", "Message", "MessageSpec", "message_types", "messages_equal", "registry",
    "schema_markdown", "schema_table", "TOPICS", "Topic", "topic_type",
]
