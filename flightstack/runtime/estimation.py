"""The estimation module: the estimator (flightstack.estimator) on each sensor sample, and the
measurement the control chain flies on.

Its numeric work is the estimator's step kernel over the estimator's packed workspace
(``Estimator.workspace``) and ``fastpath.measure`` over this module's measurement workspace; the 2 kHz
task (flightstack.runtime.sample) composes them with the control module's kernels in one compiled call.
"""

from __future__ import annotations

import numpy as np

from flightstack.control.chain import Measurement
from flightstack.estimator import Estimator, fault_names
from flightstack.model import VehicleParams
from flightstack.msg import messages as msg
from flightstack.runtime.fastpath import MEASUREMENT_LAYOUT, W_REL_BUNDLE, measure

__all__ = ["EstimationModule"]


class EstimationModule:
    """The estimator and the measurement; ``est``, the estimate of the latest sample."""

    #: what the module reads: the plant's or the HAL's sample, and the torque command that acts until
    #: the next one (the TA observer integrates it)
    INPUTS = ("sensors", "actuator_command")
    #: the estimate (a snapshot, taken when first read) and the chain's measurement (views of the
    #: measurement workspace)
    OUTPUTS = ("estimate", "measurement")

    def __init__(self, vehicle_params: VehicleParams, w_rel_source: str = "estimator") -> None:
        if w_rel_source not in ("estimator", "bundle"):
            raise ValueError(f"w_rel_source must be 'estimator' or 'bundle', got {w_rel_source!r}")
        self.estimator = Estimator(vehicle_params)
        #: the measurement workspace (MEASUREMENT_LAYOUT); ``meas`` holds views of it
        self.workspace = np.zeros(MEASUREMENT_LAYOUT.size)
        self.meas = Measurement(**MEASUREMENT_LAYOUT.views(self.workspace))
        self.meas.R0[:] = np.eye(3)
        self.meas.R0i[:] = np.eye(3)
        self.meas.ta_gain[:] = 1.0
        #: fastpath mode bit: fly on the bundle's ESC/servo velocity feedback instead of the estimate's
        self.mode = W_REL_BUNDLE if w_rel_source == "bundle" else 0
        self._est = None
        self.have_estimate = False

    def begin_sample(self) -> None:
        """A new sample is being estimated: the snapshot of the previous one is stale."""
        self._est = None
        self.have_estimate = True

    def sample(self, b: msg.SensorBundle) -> None:
        """The estimator's step through its Python method (motion capture, the estimator's start)."""
        imu, enc = b.imu, b.encoders
        self.estimator.sample(b.t, imu.gyro, imu.accel, enc.R0i, enc.angles, b.mocap)

    def finish(self, status: int, b: msg.SensorBundle) -> None:
        """What the compiled step left to Python (``status`` bits of ``fast_step``)."""
        imu, enc = b.imu, b.encoders
        self.estimator.finish_sample(status, b.t, imu.gyro, imu.accel, enc.R0i, enc.angles)

    def measure(self, b: msg.SensorBundle) -> None:
        """The measurement from the estimate and this sample's gyro, accelerometer and TA rates."""
        measure(self.estimator.workspace, self.workspace, b.imu.gyro, b.imu.accel, b.w_rel, self.mode != 0)

    def on_command(self, t: float, u_acting: np.ndarray) -> None:
        """The torque (3, 3) that acts from ``t`` until the next sample (the TA observer's input)."""
        self.estimator.on_command(t, u_acting)

    @property
    def est(self):
        """The estimator's state at the latest sample (a snapshot, taken when first asked for; None
        before the first sample)."""
        if self._est is None and self.have_estimate:
            self._est = self.estimator.snapshot()
        return self._est

    def ok(self) -> bool:
        """An estimate exists and no fault is raised (the commander's estimator check)."""
        est = self.est
        return est is not None and int(est.faults) == 0

    def report(self) -> dict:
        """The estimator's latched faults (by name) and counters: why a failsafe said "estimator fault"."""
        return {"latched_faults": fault_names(self.estimator.health().latched),
                "counters": dict(self.estimator.counters)}
