"""The plant process' warm-up stages (``flightstack.jit``): each actuator model, with and without wind
and sensor noise, stepped through the plant node's own exchange (bundle out, command in)."""

from __future__ import annotations

import numpy as np

from flightstack.jit import Stage

__all__ = ["plant_stages"]


def _node(actuators: str, ideal: bool) -> None:
    from flightstack.bus import InProcessBus
    from flightstack.msg import messages as msg
    from sim.delay import CommandDelay
    from sim.node import PlantNode, PlantNodeConfig

    for delay in (None, CommandDelay(p50=1.5e-4, p99=3e-4)):
        cfg = PlantNodeConfig(actuators=actuators, ideal=ideal, command_delay=delay)
        node = PlantNode(InProcessBus(), cfg)
        for k in range(4):
            b = node.bundle()
            node.period(msg.ActuatorCommand(t=b.t, step=k, u=np.zeros((3, 3)), armed=True))


def _servo() -> None:
    # the hardware bench's plant: PWM-mode XL430s
    from flightstack.model import VehicleParams
    from sim.plant import Plant, initial_state
    from sim.sensors import SensorSuite
    from sim.wind import DefaultGust

    plant = Plant(VehicleParams(), initial_state(), ground=True, wind=DefaultGust(), actuators="servo",
                  sensors=SensorSuite(seed=0))
    plant.step(np.zeros((3, 3)), steps=5)


def plant_stages() -> list[Stage]:
    return [
        Stage("plant (paper actuators)", lambda: _node("paper", ideal=False)),
        Stage("plant (ideal)", lambda: _node("paper", ideal=True)),
        Stage("plant (gimbal actuators)", lambda: _node("gimbal", ideal=False)),
        Stage("plant (XL430 servos)", _servo),
    ]
