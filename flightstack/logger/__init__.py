"""Flight logs in ULog, PX4's format: :mod:`.ulog` the streaming writer, :mod:`.logger` the flight
logger (topics at rates, parameters, info, messages; one file per flight named by UTC date and time),
:mod:`.feed` what a running stack adds (parameter changes, missions, the plant's SimInfo).
"""

from .logger import (
    DEFAULT_RATES_HZ,
    DEFAULT_TASKS,
    LIMIT_PARAMS,
    MISSION_TOPICS,
    DisabledLogger,
    FlightLogger,
    actuator_limit_params,
    default_topics,
    flight_log_path,
    open_flight_logger,
    quat_ned_frd,
    ulog_fields,
)
from .ulog import (
    LOG_LEVELS,
    Field,
    MessageFormat,
    Subscription,
    ULogError,
    ULogOpenError,
    ULogWriter,
    WriterStats,
)

__all__ = [
    "DEFAULT_RATES_HZ",
    "DEFAULT_TASKS",
    "LIMIT_PARAMS",
    "LOG_LEVELS",
    "MISSION_TOPICS",
    "DisabledLogger",
    "Field",
    "FlightLogger",
    "MessageFormat",
    "Subscription",
    "ULogError",
    "ULogOpenError",
    "ULogWriter",
    "WriterStats",
    "actuator_limit_params",
    "default_topics",
    "flight_log_path",
    "open_flight_logger",
    "quat_ned_frd",
    "ulog_fields",
]
