"""Software-in-the-loop world of the holonomic tricopter: plant dynamics, wind, sensors, devices.

Physics modules import only the vehicle-model schema from ``flightstack`` (``flightstack.model``,
``flightstack.geometry``); ``sim.harness`` is the one place that runs a flight stack inside the world.
"""

import flightstack  # noqa: F401 - first: it picks the compiled kernels' cache (flightstack.kernel_cache)
