"""The flight stack's warm-up stages (``flightstack.jit``): every kernel the stack process runs, called
once with the argument types of a flight, before the process reports ready.

The last stage flies a throw-away ``FlightStack`` (in-process bus, log in a temporary folder) on
synthetic sensor bundles of a vehicle at rest: the estimator, the commander's arming (``chain.reset``),
the pose and vectoring groups, the logger, telemetry and status all run through the code a flight
runs, so nothing the stack calls later can meet a kernel for the first time.
"""

from __future__ import annotations

import tempfile

import numpy as np

from flightstack.jit import Stage

__all__ = ["stack_stages"]


def _geometry() -> None:
    from flightstack.geometry import psi0, rotation_angle
    from flightstack.model import VehicleParams, gimbal_angles
    from flightstack.runtime.fastpath import TRUTH_ACC_SIZE, accumulate_truth

    p = VehicleParams()
    eye = np.eye(3)
    psi0(eye, eye)
    rotation_angle(eye)
    gimbal_angles(np.asarray(p.r[0], dtype=float), eye)
    # the report's truth errors: first called on the plant's first bundle with truth (the warm-up
    # flight's bundles carry none)
    z = np.zeros(3)
    accumulate_truth(np.zeros(TRUTH_ACC_SIZE), eye, z, eye.copy(), z.copy(), True, z, eye)


def _hal() -> None:
    # the hardware HAL's gimbal geometry (servo torques and rates from the TA commands)
    from flightstack.hal.dynamixel import warm_kernels
    from flightstack.hal.hardware import axis_torques, gimbal_rates
    from flightstack.hal.xl430_loop import warm_loop
    from flightstack.model import VehicleParams

    r = np.asarray(VehicleParams().r, dtype=float)
    eye = np.stack([np.eye(3)] * 3)
    axis_torques(np.zeros((3, 3)), eye, r)
    gimbal_rates(eye, np.zeros((3, 3)), r)
    warm_kernels()  # the servo cycle's packets
    warm_loop()  # the servo cycle without the GIL (real time)


def _delay_predictor() -> None:
    # TRI_VEC_DLY > 0: first called at arming
    from flightstack.control.prediction import DelayPredictor
    from flightstack.model import VehicleParams

    eye = np.stack([np.eye(3)] * 3)
    DelayPredictor(VehicleParams(), 6e-4, 5e-4).predict(eye, np.zeros((3, 3)), np.zeros(3), np.ones(3))


def _feasibility() -> None:
    # a mission upload's validation, before its MISSION_ACK
    from flightstack.mission.feasibility import warm

    warm()


def _bundles(n: int, dt: float):
    """Sensor bundles of a vehicle standing level at the origin (the plant's message layout)."""
    from flightstack.model import VehicleParams
    from flightstack.msg import messages as msg

    g = VehicleParams().g
    eye = np.eye(3)
    R0i = np.stack([eye] * 3)
    for k in range(n):
        t = k * dt
        mocap = msg.PoseMeasurement(t=t, x=np.zeros(3), R=eye.copy()) if k % 20 == 0 else None
        yield msg.SensorBundle(
            t=t, step=k, imu=msg.ImuSample(t=t, gyro=np.zeros(3), accel=np.array([0.0, 0.0, g])),
            encoders=msg.EncoderSample(t=t, R0i=R0i.copy(), angles=np.zeros((3, 3))),
            w_rel=np.zeros((3, 3)), mocap=mocap, R0_est=None, truth=None)


def _mission():
    """Two plain waypoints in the local NED frame (the items a ground station uploads most)."""
    from flightstack.mission.items import MavCmd, MavFrame, MissionItem

    return [MissionItem(seq=i, frame=MavFrame.LOCAL_NED, command=MavCmd.NAV_WAYPOINT, x=x, y=0.0, z=-1.0)
            for i, x in enumerate((0.0, 0.5))]


def _flight(ideal: bool, delay_comp: float) -> None:
    from flightstack.bus import InProcessBus
    from flightstack.runtime.stack import FlightStack, StackConfig

    with tempfile.TemporaryDirectory(prefix="tricopter-warm-") as tmp:
        bus = InProcessBus()
        stack = FlightStack(bus, StackConfig(hover=0.5, ideal=ideal, log_dir=tmp, arm_delay=0.05))
        if delay_comp:
            stack.param_store.set("TRI_VEC_DLY", delay_comp)
        f = stack.gains.rates.vectoring_hz
        # a mission upload's validation (the feasibility check, before its MISSION_ACK)
        chk = stack.mission_store.replace(_mission())
        if not chk.ok:
            raise RuntimeError(f"the warm-up mission was refused: {chk.text}")
        # 1.2 s: arming, pose and vectoring groups, logger, telemetry, and the 1 Hz status task once;
        # then the mission's start (its plan from the vehicle's pose)
        for k, b in enumerate(_bundles(round(1.5 * f), 1.0 / f)):
            stack.on_bundle(b)
            if k == round(1.2 * f):
                stack.supervision.mission_start(0)
        stack.supervision.disarm(True)
        for b in _bundles(20, 1.0 / f):
            stack.on_bundle(b)
        stack.report(1.0)
        if stack.logger is not None:
            stack.logger.close()
        bus.close()


def stack_stages() -> list[Stage]:
    """The stack process' stages, cheapest first (a later stage reuses the kernels compiled before)."""
    return [
        Stage("geometry", _geometry),
        Stage("estimator and control chain", lambda: _flight(ideal=True, delay_comp=0.0)),
        Stage("delay compensation", _delay_predictor),
        Stage("mission feasibility", _feasibility),
        Stage("hardware HAL", _hal),
        Stage("flight stack (parameter errors, delay compensation)", lambda: _flight(ideal=False,
                                                                                     delay_comp=6e-4)),
    ]
