"""Compile every numba kernel once (``cache=True`` stores them under __pycache__), so later
processes start in ~0.3 s and timing-sensitive code never waits for a compiler."""

from __future__ import annotations

import numpy as np


def warm() -> None:
    from flightstack.model import VehicleParams
    from sim.plant import Plant, initial_state
    from sim.sensors import SensorSuite
    from sim.wind import DefaultGust

    p = VehicleParams()
    for actuators in ("paper", "gimbal"):
        plant = Plant(p, initial_state(), ground=True, wind=DefaultGust(), actuators=actuators,
                      sensors=SensorSuite(seed=0))
        plant.step(np.zeros((3, 3)), steps=5)
    try:
        import flightstack.control  # noqa: F401  (compiled laws, when present)
    except ImportError:
        pass


if __name__ == "__main__":
    warm()
