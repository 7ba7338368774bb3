"""The 2 kHz task: the estimation and control modules' step kernels composed in one compiled call
(``fastpath.fast_step``: the estimator's IMU and encoder step, Eq. (28a) for the three TAs with the
delay compensation and the Eq. (46) saturation, the command written), then the command handed to the
HAL at once. The call timestamps its stages (estimator, vectoring, output) into a ring that the
telemetry task drains into each stage's statistics and the flight log.

The samples the compiled call cannot take run the same kernels through the modules' Python methods:
motion capture, the estimator's start, and the arming's first periods (the pose group first, and the
gimbals' alignment leading the shaper).
"""

from __future__ import annotations

import math
import time

from flightstack.estimator.packed import SLOW_ENCODERS, SLOW_IMU
from flightstack.msg import messages as msg
from flightstack.runtime.controller import ControlModule
from flightstack.runtime.estimation import EstimationModule
from flightstack.runtime.fastpath import FLY, STAGES, StageRing, fast_step
from flightstack.scheduler.stats import LogHistogram

__all__ = ["SampleTask"]


def _reads(*declared: tuple[str, ...], written: tuple[str, ...]) -> tuple[str, ...]:
    """The modules' declared inputs, in order, less the data they write themselves."""
    return tuple(n for n in dict.fromkeys(n for d in declared for n in d) if n not in written)


class SampleTask:
    """The 2 kHz group over ``estimation``, ``control`` and ``supervision`` (its arming state and, for
    the arming's first period, its setpoint)."""

    OUTPUTS = EstimationModule.OUTPUTS + ControlModule.VECTORING_OUTPUTS
    # what the two modules read, less what they hand each other inside the call (the measurement,
    # and the command the estimator's TA observer integrates)
    INPUTS = _reads(EstimationModule.INPUTS, ControlModule.VECTORING_INPUTS, written=OUTPUTS)

    def __init__(self, estimation, control, supervision) -> None:
        self.estimation = estimation
        self.control = control
        self.supervision = supervision
        self.bundle: msg.SensorBundle | None = None  # the sample being served
        # the stage times of the compiled call, drained by the telemetry task
        self.stage_hist = {name: LogHistogram() for name in STAGES}
        self.stage_ring = StageRing(self.stage_hist)
        self.stamps = None  # a runtime.timeline.StackStamps when the exchange's timeline is recorded

    def run(self, t: float) -> None:
        b = self.bundle
        est, ctl = self.estimation, self.control
        fly = self.supervision.flying
        est.begin_sample()
        chain = ctl.chain
        t_call = time.perf_counter()
        if b.mocap is None and not (fly and (chain.aligning or not chain.pose_started)):
            imu, enc = b.imu, b.encoders
            status = fast_step(est.estimator.workspace, *chain.workspace(), est.workspace, b.t, imu.gyro,
                               imu.accel, enc.R0i, enc.angles, b.w_rel, (FLY if fly else 0) | est.mode, ctl.u,
                               self.stage_ring.rows)
            if status:
                est.finish(status, b)
            compiled = not status & (SLOW_IMU | SLOW_ENCODERS)
            if not compiled:
                self._python(t, fly)
        else:
            compiled = False
            est.sample(b)
            self._python(t, fly)
        t0 = time.perf_counter()
        ctl.output(b.t, b.step, self.supervision.commander.armed)
        t1 = time.perf_counter()
        if compiled:  # the output stage of the row fast_step wrote
            self.stage_ring.set_output(t1 - t0)
        if self.stamps is not None:
            row = self.stage_ring.latest() if compiled else (math.nan, math.nan)
            self.stamps.add(b.step, t_call, row[0], row[1], t0, t1)

    def _python(self, t: float, fly: bool) -> None:
        """The vectoring group through the modules' Python methods (the same kernels)."""
        b, est = self.bundle, self.estimation
        est.measure(b)
        u_acting = self.control.vectoring(est.meas, fly, lambda: self.supervision.setpoint(t))
        # the TA observer integrates the torque that acts until the next sample
        est.on_command(b.t, u_acting)

    def drain(self, log_timing=None) -> None:
        """The compiled call's stage times into their statistics (and the flight log's task timing)."""
        self.stage_ring.drain(log_timing)

    def stages_report(self) -> dict:
        self.drain()
        out = {}
        for name, h in self.stage_hist.items():
            p50, p99 = h.quantiles((0.5, 0.99))
            out[name] = {"runs": h.n, "exec_p50_s": p50, "exec_p99_s": p99,
                         "exec_max_s": h.max if h.n else 0.0}
        return out
