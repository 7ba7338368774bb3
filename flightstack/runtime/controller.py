"""The control module: the control chain (flightstack.control.chain: Eq. (37) with the integral
observer, the allocation of Eqs. (39)-(40), the q_d shaper, Eq. (28a) for the three TAs and the
Eq. (46) saturation) and the actuator output, with the gains it takes from the parameters.

Its numeric work is the chain's step kernels over the chain's packed state (``ControlChain.workspace``):
the pose group's ``pose_step`` at 500 Hz, and the vectoring kernel the 2 kHz task
(flightstack.runtime.sample) runs compiled together with the estimator's.
"""

from __future__ import annotations

import numpy as np

from flightstack.control.chain import ControlChain, Measurement
from flightstack.control.gains import Gains
from flightstack.model import VehicleParams
from flightstack.msg import messages as msg
from flightstack.paramtable import gains_from_store

__all__ = ["ControlModule"]


class ControlModule:
    """The chain and its output to the HAL (``hal.actuate(cmd)``, ``hal.faults()`` where it has
    drivers that report them)."""

    #: what the vectoring group reads: the measurement, the arming state, the TA setpoints of the
    #: latest pose group (and, on the arming's first period, the setpoint to run one)
    VECTORING_INPUTS = ("measurement", "armed", "ta_setpoints", "pose_setpoint")
    VECTORING_OUTPUTS = ("actuator_command",)
    #: what the pose group reads: the measurement, the navigator's setpoint, and the commander's
    #: arming and land states (the integral holds on the ground)
    POSE_INPUTS = ("measurement", "pose_setpoint", "armed", "land_state")
    #: what the pose group writes: the wrench (Eq. 37), the TA setpoints the vectoring periods track,
    #: the allocation's saturation flag
    POSE_OUTPUTS = ("wrench", "ta_setpoints", "saturation")

    def __init__(self, vehicle_params: VehicleParams, gains: Gains, hal, paper_laws: bool = False) -> None:
        self.vehicle_params = vehicle_params
        self.chain = ControlChain(vehicle_params, gains, paper_laws=paper_laws)
        self.hal = hal
        #: the command of the latest sample (3, 3) [N m], rows TA i: gimbal torques and spin motor
        self.u = np.zeros((3, 3))
        #: the chain started at this arming (``start``); False while disarmed
        self.ready = False
        self.last_cmd: msg.ActuatorCommand | None = None

    @property
    def gains(self) -> Gains:
        return self.chain.gains

    def parameters_updated(self, store) -> tuple[bool, str]:
        """The gains from the parameter store (PX4's ``parameters_updated()``: one public setter);
        (False, why) when the store holds no valid set, and the chain keeps its gains."""
        try:
            g = gains_from_store(store)
        except ValueError as exc:  # the store's validator should have refused it already
            return False, str(exc)
        self.chain.set_gains(g)
        return True, ""

    def vectoring(self, meas: Measurement, fly: bool, setpoint) -> np.ndarray:
        """The vectoring group through the chain's Python method (the same kernel as the compiled
        call): zero torque unless ``fly``; the first period after arming runs the pose group first on
        ``setpoint()``. Returns the torque acting until the next sample (the TA observer's input)."""
        if not fly:
            self.u[:] = 0.0
            return self.u
        ch = self.chain
        if not ch.pose_started:  # the first tick after arming: no target yet
            ch.pose_group(meas, setpoint())
        self.u[:] = ch.vectoring_group(meas).u
        # with a compensated command delay, the commands sent earlier
        return ch.u_acting

    def pose(self, meas: Measurement, sp: msg.PoseSetpoint, on_ground: bool) -> None:
        """The 500 Hz pose group: Eq. (37) (its integral held on the ground), the allocation and the
        shaper's target for the vectoring periods that follow."""
        self.chain.hold_integral = on_ground
        self.chain.pose_group(meas, sp)

    def start(self, est, meas: Measurement) -> None:
        """Arming: start the chain from the measured TA pointing, its tilt rate and spin (no rate
        step), and lead the gimbals to the allocation's pointing inside the XL430 envelope before the
        spin-up (``GimbalAlignment``: unpowered while disarmed, the wind tips them over)."""
        q = est.R0i[:, :, 2]
        w_rel = meas.w_rel
        spin = w_rel[:, 2] + np.einsum("nji,j->ni", est.R0i, est.w0)[:, 2]
        # the pointing's rate in body 0: d/dt (^0R_i e3) = ^0R_i (^i w_{i/0} x e3), i.e. the rate
        # ^0R_i [w_rel_1, w_rel_2, 0] perpendicular to q (Eq. (4)'s relative rate; the spin drops out)
        tilt = w_rel.copy()
        tilt[:, 2] = 0.0
        w_tilt = np.einsum("nij,nj->ni", est.R0i, tilt)
        g_e3 = self.vehicle_params.g * np.array([0.0, 0.0, 1.0])
        self.chain.reset(est.R0, q, np.maximum(spin, 0.0), gyro=meas.gyro,
                         accel_inertial=est.R0 @ meas.accel - g_e3, w_tilt=w_tilt, align=True)
        self.ready = True

    @property
    def aligning(self) -> bool:
        """The gimbals are still being led to the allocation's pointing (``start``)."""
        return self.chain.aligning

    def output(self, t: float, step: int, armed: bool) -> msg.ActuatorCommand:
        """The command answering sample ``step`` at ``t``, handed to the HAL at once."""
        self.last_cmd = cmd = msg.ActuatorCommand(t=t, step=step, u=self.u.copy(), armed=armed)
        self.hal.actuate(cmd)
        return cmd

    def stop_torque(self) -> None:
        """No torque from a failed law (the motors brake)."""
        self.u[:] = 0.0

    def hal_faults(self) -> tuple[msg.ActuatorFault, str]:
        """The HAL's actuator faults now (the hardware HAL's servo and ESC drivers; the sim HAL has
        none), for the commander's actuator-fault failsafe."""
        poll = getattr(self.hal, "faults", None)
        return poll() if poll is not None else (msg.ActuatorFault(0), "")
