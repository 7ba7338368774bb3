"""The flight-stack process: the modules of docs/architecture.md on the bus, scheduled in rate groups."""

from flightstack.runtime.stack import FlightStack, StackConfig

__all__ = ["FlightStack", "StackConfig"]
