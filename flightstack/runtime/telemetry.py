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
    TA_SETPOINTS,
    WRENCH_SETPOINT,
)

__all__ = ["RATE_HZ", "TelemetryPublisher"]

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
