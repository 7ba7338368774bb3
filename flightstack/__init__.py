"""Flight stack of the holonomic tricopter: everything that would fly on the vehicle.

Layers (docs/architecture.md): pure computation (``geometry``, ``model``, ``control``, ``navigator``),
modules that own one computation each, and the edges (bus, MAVLink bridge, HAL, logger).
"""

__version__ = "0.1.0"
