"""The physical servos and spin motors of the plant: what the actuators can really produce.

``paper`` (default, docs/architecture.md; the paper's input model): u_i acts on TA i in frame i, the gimbal
components clipped to Eq. (46a)'s 0.8 N m and the spin-motor torque to [0, 0.3] N m; the XL430
torque-speed envelope is only evaluated (and counted) on (|u_ij|, |omega_i/0,j|), j = 1, 2.

``gimbal``: a two-axis direct-drive gimbal (outer axis along the leg, inner axis perpendicular to
it and to the propeller axis). A command u_i (frame i) is turned into gimbal-axis torques with the
current gimbal geometry and held as axis torques; each axis is limited by the XL430 envelope at
its own speed, inside the integrator (``sim.integrator.gimbal_torque``).

``servo``: the gimbal geometry with PWM-mode XL430s (the hardware-in-the-loop bench): the command,
decomposed the same way, gives each axis' drive tau_stall d (d the duty the simulated servo
applies) and the integrator applies tau_stall d - (tau_stall / omega_0) rate continuously, so
the servos' back-EMF damping acts at every stage instead of being held over an exchange.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flightstack.model import XL430, ActuatorLimits
from sim.integrator import MODE_GIMBAL, MODE_PAPER, MODE_SERVO

ACTUATOR_MODELS = ("paper", "gimbal", "servo")


@dataclass
class PhysicalActuators:
    """Actuator physics of the plant (see module doc)."""

    model: str = "paper"
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    servo: XL430 = field(default_factory=XL430)

    def __post_init__(self) -> None:
        if self.model not in ACTUATOR_MODELS:
            raise ValueError(f"actuators: expected one of {ACTUATOR_MODELS}, got {self.model!r}")
        self.mode = {"paper": MODE_PAPER, "gimbal": MODE_GIMBAL, "servo": MODE_SERVO}[self.model]
        self.lim = self.limits.as_array()
        self.act = np.array([self.servo.stall_torque, self.servo.no_load_speed,
                             self.limits.u_spin_min, self.limits.u_spin_max])
        self.hold = np.zeros((3, 3))  # what the integrator holds (see sim.integrator.command_hold)
