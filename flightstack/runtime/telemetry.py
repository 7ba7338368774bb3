"""The stack's telemetry publishers: what the live view, the logs and other tools read on the bus.

Every topic here is a telemetry topic (flightstack.msg.topics): dropped under congestion, so a
slow subscriber never stalls the flight. The estimate and the three setpoint stages (the pose the
navigator flies, the wrench Eq. (37) asks, the TA setpoints Eqs. (39)-(40) and the q_d shaper give
the vectoring loops) go out at ``RATE_HZ``; the commander's status as well.
"""

from __future__ import annotations

import math

import numpy as np

from flightstack.msg import messages as msg
from flightstack.msg.topics import (
    COMMANDER_STATUS,
    ESTIMATE,
    POSE_SETPOINT,
    SCHEDULER_STATUS,
    TA_SETPOINTS,
    WRENCH_SETPOINT,
)

__all__ = ["RATE_HZ", "TelemetryPublisher", "TelemetryModule"]

#: [Hz] the publishers' rate: at least the 30 Hz a live view needs, and the ATTITUDE stream's 50 Hz
RATE_HZ = 50.0

_NAN3 = np.full(3, math.nan)

# the setpoint's producer by the commander's navigation state
_SOURCE = {msg.NavState.IDLE: msg.SetpointSource.NONE, msg.NavState.TAKEOFF: msg.SetpointSource.TAKEOFF,
           msg.NavState.HOLD: msg.SetpointSource.HOLD, msg.NavState.OFFBOARD: msg.SetpointSource.OFFBOARD,
           msg.NavState.MISSION: msg.SetpointSource.MISSION, msg.NavState.LAND: msg.SetpointSource.LAND,
           msg.NavState.RTL: msg.SetpointSource.MISSION, msg.NavState.EMERGENCY: msg.SetpointSource.FAILSAFE}


class TelemetryPublisher:
    """Publishes the estimate, the setpoints and the commander's status (module doc) from the
    modules' outputs; it reads them and changes nothing."""

    def __init__(self, bus) -> None:
        self.bus = bus

    def publish(self, t: float, est, commander, navigator, chain) -> None:
        """One round at t [s]: est, the estimator's state (None before its first sample)."""
        if est is None:
            return
        bus = self.bus
        bus.publish(ESTIMATE, msg.VehicleStateEstimate(
            t=t, x0=est.x0, v0=est.v0, R0=est.R0, w0=est.w0, dw0=est.dw0, dv0=est.dv0,
            gyro_bias=est.gyro_bias, accel_bias=est.accel_error, attitude_std=_NAN3,
            position_std=_NAN3, R0i=est.R0i, w_rel=est.w_rel, health=msg.EstimatorHealth(0)))
        c = commander
        bus.publish(COMMANDER_STATUS, msg.CommanderStatus(
            t=t, arming_state=c.arming, nav_state=c.nav, failsafe=c.failsafe,
            faults=msg.Fault(0), text=c.text[-1] if c.text else ""))
        sp = navigator.last
        if not c.armed or sp is None:
            return
        # the navigator's setpoint, stamped with its producer (a copy: the navigator keeps its own)
        bus.publish(POSE_SETPOINT, msg.PoseSetpoint(
            t=float(sp.t), x=sp.x, v=sp.v, a=sp.a, j=sp.j, R_d=sp.R_d, w_d=sp.w_d, dw_d=sp.dw_d, h=sp.h,
            h_dot=sp.h_dot, h_ddot=sp.h_ddot, source=_SOURCE.get(c.nav, msg.SetpointSource.NONE)))
        f0, n0 = chain.wrench
        bus.publish(WRENCH_SETPOINT, msg.WrenchSetpoint(t=t, f0=f0, n0=n0, psi0=chain.psi0))
        q_d, W_d, dW_d, spin_d = chain.ta_setpoints()
        bus.publish(TA_SETPOINTS, msg.TaSetpoints(t=t, q_d=q_d, W_d=W_d, dW_d=dW_d, spin_d=spin_d))


class TelemetryModule:
    """The stack's outputs to the bus and the flight log, read from the other modules and changing
    nothing they fly on: the publishers (``RATE_HZ``), the scheduler's status (1 Hz) and the logger
    feed (250 Hz; the logger batches and writes on its own thread, flightstack.logger)."""

    #: what its tasks read
    INPUTS = ("estimate", "measurement", "armed", "nav_state", "pose_setpoint", "wrench", "ta_setpoints",
              "actuator_command", "sensors")
    #: the telemetry task's bus topics, the status task's, the logger task's flight log (a topic is
    #: named "topic:<key>": the data it carries has its own producer)
    OUTPUTS = {"telemetry": tuple(f"topic:{k}" for k in (ESTIMATE, COMMANDER_STATUS, POSE_SETPOINT,
                                                         WRENCH_SETPOINT, TA_SETPOINTS)),
               "status": (f"topic:{SCHEDULER_STATUS}",), "logger": ("flight_log",)}

    def __init__(self, bus, sample, supervision, logger=None, log_feed=None, status=None) -> None:
        """``sample``: the 2 kHz task (its bundle and stage times); ``status()``: the scheduler's
        status message."""
        self.bus = bus
        self.publishers = TelemetryPublisher(bus)
        self.sample = sample
        self.estimation, self.control = sample.estimation, sample.control
        self.supervision = supervision
        self.logger = logger
        self.log_feed = log_feed
        self.status = status
        self._logged_text = 0

    def publish(self, t: float) -> None:
        """The telemetry task: the 2 kHz call's stage times into the report's and the flight log's
        (task_timing) statistics (the ring holds 256 samples, 40 pass between two drains), then the
        topics."""
        L = self.logger
        self.sample.drain(L.log_task_timing_many if L is not None else None)
        s = self.supervision
        self.publishers.publish(t, self.estimation.est, s.commander, s.navigator, self.control.chain)

    def publish_status(self, t: float) -> None:
        self.bus.publish(SCHEDULER_STATUS, self.status(t))

    def log(self, t: float) -> None:
        """The logger task: the estimate, the setpoint stages and the command into the flight log."""
        L, est = self.logger, self.estimation.est
        if L is None or est is None:
            return
        if self.log_feed is not None:
            self.log_feed.poll(t)
        L.log_local_position(t, est.x0, est.v0, est.dv0, est.R0)
        L.log_attitude(t, est.R0, est.w0)
        b = self.sample.bundle
        tr = b.truth if b is not None else None
        if tr is not None:  # the plant's truth, logged for review only (never flown on)
            L.log_groundtruth(t, tr.R0)
        c, nav, chain = self.supervision.commander, self.supervision.navigator, self.control.chain
        if c.armed and nav.last is not None:
            sp = nav.last
            L.log_setpoint(t, sp.x, sp.v, sp.a, sp.R_d, sp.w_d)
            f0, n0 = chain.wrench
            L.log_wrench(t, f0, n0, est.R0)
            o = chain.output
            L.log_ta_states(t, o.q_d, o.psi, o.u, q=est.R0i[:, :, 2], u_raw=o.u_raw,
                            w_rel=self.estimation.meas.w_rel, saturated=o.saturated, faults=o.vectoring_fault)
        L.log_actuator_outputs(t, self.control.u)
        texts = c.text
        while self._logged_text < len(texts):
            L.message("INFO", texts[self._logged_text], t)
            self._logged_text += 1

    def close(self) -> None:
        if self.log_feed is not None:
            self.log_feed.close()
        if self.logger is not None:
            self.logger.close()
