"""MAVLink edge of the stack (PX4-compatible dialect, docs/mavlink.md): the bridge, its protocols and streams,
the VehicleApi contract it calls and PX4's mode encoding. (The kinematic stand-in vehicle for protocol tests
is sim.harness.standin.)"""

from flightstack.mavlink.bridge import Bridge, BridgeConfig
from flightstack.mavlink.vehicle import OffboardSetpoint, Severity, Telemetry, VehicleApi

__all__ = ["Bridge", "BridgeConfig", "OffboardSetpoint", "Severity", "Telemetry", "VehicleApi"]
