"""Flight stack of the holonomic tricopter: everything that would fly on the vehicle.

Layers (docs/architecture.md): pure computation (``geometry``, ``model``, ``control``, ``navigator``),
modules that own one computation each, and the edges (bus, MAVLink bridge, HAL, logger).
"""

from flightstack import kernel_cache

__version__ = "0.1.0"

# before any kernel is declared: the compiled kernels' cache for this version of the sources
kernel_cache.select()
