"""Hardware drivers behind the HAL: the XL430-W250-T gimbal servos (``dynamixel``, with the
control table in ``flightstack.xl430_table``, which the simulated servos share) and the VESC
spin-motor ESCs (``vesc``); ``hardware`` is the HAL's actuator side on them (``HardwareActuators``,
``tricopter stack --hal hardware``)."""

from flightstack.hal.dynamixel import (
    DEFAULT_IDS,
    BusBudget,
    DynamixelConfigError,
    DynamixelError,
    DynamixelIdentifyError,
    ServoFault,
    ServoInfo,
    ServoReadings,
    TorqueMap,
    XL430Driver,
    bus_budget,
)
from flightstack.hal.vesc import EscFault, EscReadings, SpinMotor, VescError, VescEscDriver, uart_budget

__all__ = [
    "DEFAULT_IDS", "BusBudget", "DynamixelConfigError", "DynamixelError", "DynamixelIdentifyError",
    "ServoFault", "ServoInfo", "ServoReadings", "TorqueMap", "XL430Driver", "bus_budget",
    "EscFault", "EscReadings", "SpinMotor", "VescEscDriver", "VescError", "uart_budget",
]
