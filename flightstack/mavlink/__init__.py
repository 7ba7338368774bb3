"""MAVLink edge of the stack (PX4-compatible dialect, docs/mavlink.md): the bridge, the VehicleApi contract
it calls, PX4's mode encoding and a kinematic stand-in vehicle for protocol tests."""

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from flightstack.mavlink.vehicle import OffboardSetpoint, Severity, Telemetry, VehicleApi

__all__ = ["Bridge", "BridgeConfig", "OffboardSetpoint", "Severity", "Telemetry", "VehicleApi"]
