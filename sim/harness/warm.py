"""Compile every numba kernel once (``cache=True`` stores them under __pycache__), so later
processes start in ~0.3 s and timing-sensitive code (a lockstep exchange, a MAVLink command's
acknowledgement) never waits for a compiler. The test session calls it before its workers start."""

from __future__ import annotations

import numpy as np


def warm() -> None:
    from flightstack.model import VehicleParams
    from sim.plant import Plant, initial_state
    from sim.sensors import SensorSuite
    from sim.wind import DefaultGust

    p = VehicleParams()
    for actuators in ("paper", "gimbal", "servo"):
        try:
            plant = Plant(p, initial_state(), ground=True, wind=DefaultGust(), actuators=actuators,
                          sensors=SensorSuite(seed=0))
        except ValueError:  # an actuator model this version does not have
            continue
        plant.step(np.zeros((3, 3)), steps=5)
    # the in-process scenario loop (chain, shaper, vectoring, pose, allocation, the compiled periods)
    from sim.harness.scenario import RunConfig, run_scenario

    run_scenario("hover", RunConfig(duration=0.01))
    # the flight stack's process: estimator, observer, commander, navigator; armed, so the chain runs
    from flightstack.bus import InProcessBus
    from flightstack.runtime import FlightStack, StackConfig
    from sim.node import PlantNode, PlantNodeConfig

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=0))
    stack = FlightStack(bus, StackConfig(hover=0.5, log_dir=None, arm_delay=0.02))
    for _ in range(200):
        node.period(stack.on_bundle(node.bundle()))
    # the report's Psi_0 (first called when the hold starts), the hardware HAL's gimbal geometry
    from flightstack.geometry import psi0
    from flightstack.hal.hardware import axis_torques, gimbal_rates
    from flightstack.model import gimbal_angles

    eye = np.stack([np.eye(3)] * 3)
    psi0(eye[0], eye[0])
    axis_torques(np.zeros((3, 3)), eye, np.asarray(p.r, dtype=float))
    gimbal_rates(eye, np.zeros((3, 3)), np.asarray(p.r, dtype=float))
    gimbal_angles(np.asarray(p.r[0], dtype=float), eye[0])
    # the vectoring loop's delay compensation (TRI_VEC_DLY > 0; first called at arming)
    from flightstack.control.prediction import DelayPredictor

    DelayPredictor(p, 6e-4, 5e-4).predict(eye, np.zeros((3, 3)), np.zeros(3), np.ones(3))
    # the mission feasibility check (a mission upload's validation)
    from flightstack.mission.feasibility import warm as warm_feasibility

    warm_feasibility()


if __name__ == "__main__":
    warm()
