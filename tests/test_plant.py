"""The plant as a whole: ground contact, spin-up, drag, actuator physics, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.geometry import exp_so3
from flightstack.model import XL430, VehicleParams
from sim.aero import drag_kernel
from sim.dynamics import pack_params
from sim.plant import Plant, initial_state
from sim.wind import AeroParams, ConstantWind, DefaultGust, drag_wrench


def test_default_initial_condition_is_eq_48() -> None:
    s = Plant().state
    np.testing.assert_allclose(s.x0, [0.0, 0.0, 0.0965])
    np.testing.assert_allclose(s.v0, 0.0)
    np.testing.assert_allclose(s.R0, np.eye(3))
    np.testing.assert_allclose(s.w[:, 2], 744.6001)


def test_motors_stopped_vehicle_rests_without_creeping() -> None:
    plant = Plant(VehicleParams(), initial_state(spin=0.0), ground=True)
    plant.step(np.zeros((3, 3)), steps=30_000)  # 3 s
    s = plant.state
    assert s.x0[2] == pytest.approx(0.0965, abs=2e-5)  # CM at Eq. (48)'s height, at rest
    assert np.linalg.norm(s.x0[:2]) < 1e-6
    assert np.linalg.norm(s.v0) < 1e-6 and np.linalg.norm(s.w0) < 1e-6
    plant.step(np.zeros((3, 3)), steps=50_000)  # and it stays there: no creep over 5 s more
    assert np.linalg.norm(plant.state.x0[:2] - s.x0[:2]) < 1e-10
    assert np.linalg.norm(plant.state.x0[2] - s.x0[2]) < 1e-10


def test_drop_from_30_cm_settles_without_bouncing_away() -> None:
    s = initial_state(spin=0.0, z0=0.3965)
    s.R0[:] = exp_so3(np.array([0.05, -0.03, 0.4]))  # a little tilted, to load the feet unevenly
    for i in range(3):
        s.R[i] = s.R0.copy()
    plant = Plant(VehicleParams(), s, ground=True)
    z_after_contact = []
    touched = False
    for _ in range(300):  # 3 s in 10 ms chunks
        plant.step(np.zeros((3, 3)), steps=100)
        z = plant.state.x0[2]
        touched |= z < 0.1
        if touched:
            z_after_contact.append(z)
    assert touched
    assert max(z_after_contact) < 0.0965 + 0.03  # any hop stays below a tenth of the drop
    s = plant.state
    assert s.x0[2] == pytest.approx(0.0965, abs=1e-3)
    assert np.linalg.norm(s.v0) < 1e-4 and np.linalg.norm(s.w0) < 1e-3


def test_constant_motor_torque_spins_up_as_inertia_and_drag_allow() -> None:
    p = VehicleParams()
    plant = Plant(p, initial_state(spin=0.0), ground=True)
    u3 = 0.05  # N m, too little to lift off
    u = np.array([[0.0, 0.0, u3]] * 3)
    k = p.b_m * p.b_T  # J33 dw/dt = u3 - b_m b_T w^2 (Eq. (2))
    w_ss = np.sqrt(u3 / k)
    tau = p.J[2, 2] / np.sqrt(u3 * k)
    for t_check in (0.2, 0.6, 1.5):
        plant.step(u, steps=round((t_check - plant.t) / plant.dt))
        expected = w_ss * np.tanh(t_check / tau)
        np.testing.assert_allclose(plant.state.w[:, 2], expected, rtol=5e-3)
    assert plant.state.x0[2] == pytest.approx(0.0965, abs=1e-3)  # still on the ground


def test_drag_kernel_matches_reference_wrench() -> None:
    rng = np.random.default_rng(0)
    aero = AeroParams()
    cda, arm, rho = aero.as_arrays()
    for b in (0.0, 0.02):
        p = VehicleParams(b=b)
        s = initial_state()
        s.v0[:] = rng.normal(size=3)
        s.R0[:] = exp_so3(rng.normal(size=3))
        s.w0[:] = rng.normal(size=3)
        for i in range(3):
            s.R[i] = exp_so3(rng.normal(size=3))
        wind = rng.normal(size=3)
        f, n = np.zeros((4, 3)), np.zeros((4, 3))
        drag_kernel(pack_params(p), s.to_vector(), wind, cda, arm, rho, f, n)
        f_ref, n_ref = drag_wrench(aero, s.R0, s.w0, s.v0, s.R, s.w, wind, p.r, b)
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(n, n_ref, rtol=1e-12, atol=1e-14)


def test_wind_pushes_the_vehicle_downwind_and_no_air_does_not() -> None:
    p = VehicleParams()
    hover = np.zeros((3, 3))
    runs = {}
    for name, wind in (("none", None), ("still", ConstantWind((0.0, 0.0, 0.0))),
                       ("east", ConstantWind((2.0, 0.0, 0.0)))):
        plant = Plant(p, initial_state(p.hover_spin(), z0=1.0), ground=False, wind=wind)
        plant.step(hover, steps=2000)
        runs[name] = plant.state
    assert runs["east"].v0[0] > 0.01
    assert abs(runs["none"].v0[0]) < 1e-7 and abs(runs["still"].v0[0]) < 1e-7


def test_paper_actuators_clip_to_eq_46_and_count() -> None:
    plant = Plant(ground=False)
    plant.step(np.array([[2.0, -2.0, 1.0], [0.1, 0.0, -0.5], [0.0, 0.0, 0.1]]), steps=1)
    np.testing.assert_allclose(plant.actuators.hold, [[0.8, -0.8, 0.3], [0.1, 0.0, 0.0], [0.0, 0.0, 0.1]])
    assert plant.saturated == 4


def test_paper_actuators_report_xl430_envelope_excess() -> None:
    s = initial_state()
    s.w[0, 0] = 6.0  # faster than the XL430's no-load speed about TA 1's e1
    plant = Plant(state=s, ground=False)
    plant.step(np.array([[0.5, 0.0, 0.08], [0.0, 0.0, 0.08], [0.0, 0.0, 0.08]]), steps=1)
    assert plant.envelope_exceeded == 1
    assert XL430().max_torque(6.0) == 0.0


def test_gimbal_actuators_reproduce_the_command_within_the_envelope() -> None:
    s = initial_state()
    for i in range(3):
        s.R[i] = exp_so3(np.array([0.1, -0.05, 0.3 * i]))
    plant = Plant(state=s, ground=False, actuators="gimbal")
    u = np.array([[0.1, -0.05, 0.08], [0.02, 0.03, 0.07], [-0.04, 0.0, 0.09]])
    plant.step(u, steps=0)
    np.testing.assert_allclose(plant.u_applied, u, atol=1e-12)


def test_gimbal_axis_torque_falls_with_axis_speed() -> None:
    s = initial_state()
    s.w0[:] = [3.0, 0.0, 0.0]  # body 0 rolls about e1; TA 3's outer axis is along e2 (leg 3)
    s.w[:, 2] = 744.0
    plant = Plant(state=s, ground=False, actuators="gimbal")
    plant.step(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), steps=0)
    # TA 3 turns relative to body 0 at -w0, i.e. about its inner axis (e3 x e2 = -e1) at 3 rad/s
    servo = XL430()
    assert np.linalg.norm(plant.u_applied[2, :2]) == pytest.approx(servo.max_torque(3.0), rel=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_command_is_refused(bad: float) -> None:
    plant = Plant(ground=False)
    y = plant.y.copy()
    u = np.zeros((3, 3))
    u[1, 2] = bad
    with pytest.raises(ValueError, match="not finite"):
        plant.step(u, steps=5)
    np.testing.assert_array_equal(plant.y, y)


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        Plant(dt=0.0)
    with pytest.raises(ValueError, match="actuators"):
        Plant(actuators="magic")


class _Delegating:
    """Sensors that are not a SensorSuite: the plant samples them after stepping, by ``sample``."""

    def __init__(self, suite) -> None:
        self.suite, self.rate = suite, suite.rate

    def sample(self, *args):
        return self.suite.sample(*args)


def _flown(sensors, n: int = 300, steps=(5,)) -> tuple[list, Plant]:
    from sim.wind import DefaultGust

    p = VehicleParams()
    plant = Plant(p, initial_state(p.hover_spin(), z0=1.0), ground=False, wind=DefaultGust(), sensors=sensors)
    rng = np.random.default_rng(2)
    samples = [plant.sample]
    for k in range(n):
        u = np.zeros((3, 3))
        u[:, 2] = p.b_m * p.b_T * p.hover_spin() ** 2
        u[:, :2] = rng.normal(scale=1e-3, size=(3, 2))
        plant.step(u, steps=steps[k % len(steps)])
        samples.append(plant.sample)
    return samples, plant


def _fields(s) -> list:
    out = [s.t, s.gyro, s.accel, s.encoders, s.encoder_angles, s.R0_est]
    return out + ([None] if s.mocap is None else list(s.mocap))


def test_suite_sampled_inside_the_step_equals_sampling_after_it() -> None:
    """The stepping kernel's fused SensorSuite sample is the suite's own ``sample`` of the same state,
    bit for bit, also with steps that do not line up with the sensor instants; the samples kept
    from earlier steps keep their values (each owns its arrays)."""
    from sim.sensors import SensorSuite

    for steps in ((5,), (1, 3, 7, 0, 5, 12, 2, 4)):
        fused, plant_a = _flown(SensorSuite(seed=3), steps=steps)
        later, plant_b = _flown(_Delegating(SensorSuite(seed=3)), steps=steps)
        assert plant_a._suite is not None and plant_b._suite is None
        np.testing.assert_array_equal(plant_a.y, plant_b.y)
        assert len({id(s) for s in fused}) == len({s.t for s in fused})  # one object per instant
        assert sum(s.mocap is not None for s in fused) >= 7
        for a, b in zip(fused, later, strict=True):
            for x, z in zip(_fields(a), _fields(b), strict=True):
                np.testing.assert_array_equal(x, z)


def test_extra_wrench_applies_to_its_step_only() -> None:
    """f_wind / n_wind act in their own call only; a refused one changes nothing."""
    zero = np.zeros((3, 3))
    nw = np.zeros((4, 3))
    nw[0, 2] = 0.5  # a yaw moment on body 0
    a, b = Plant(ground=False), Plant(ground=False)
    a.step(zero, steps=5, n_wind=nw)
    b.step(zero, steps=5, f_wind=np.zeros((4, 3)), n_wind=nw.tolist())
    np.testing.assert_array_equal(a.y, b.y)
    assert a.y[17] > 0.0  # body 0 turns in yaw
    with pytest.raises(ValueError):
        b.step(zero, steps=5, f_wind=np.ones((4, 3)), n_wind=np.ones(5))
    np.testing.assert_array_equal(a.y, b.y)
    after = Plant(ground=False)
    after.state = a.state
    for p in (a, b, after):
        p.step(zero, steps=5)
    np.testing.assert_array_equal(a.y, after.y)
    np.testing.assert_array_equal(b.y, after.y)


def test_replaced_sensors_are_sampled() -> None:
    from sim.sensors import SensorSuite

    plant = Plant(ground=False, sensors=SensorSuite(seed=1))
    other = SensorSuite(seed=1)
    plant.sensors = other
    plant.step(np.zeros((3, 3)), steps=5)
    assert plant.sample is not None and plant.sample.t == pytest.approx(5e-4)
    # the new suite took the sample: one row of its IMU stream is used
    np.testing.assert_array_equal(other.draw(1)[0], SensorSuite(seed=1).draw(2)[0][1:])


class _PythonGust(DefaultGust):
    """A DefaultGust the plant evaluates in Python (a subclass may override ``velocity``)."""


def test_default_gust_inside_the_kernel_equals_its_velocity() -> None:
    """The plant evaluates a DefaultGust inside its kernel; the flight is the one ``velocity`` gives,
    bit for bit, over the ramp and with steps that do not line up with the sensor instants; a wind
    replaced in flight is used from the next call."""
    from sim.sensors import SensorSuite

    params = VehicleParams()
    hover = np.zeros((3, 3))
    hover[:, 2] = params.b_m * params.b_T * params.hover_spin() ** 2
    plants = [Plant(params, initial_state(params.hover_spin(), z0=1.0), ground=False, wind=w,
                    sensors=SensorSuite(seed=2)) for w in (DefaultGust(scale=3.0), _PythonGust(scale=3.0))]
    assert plants[0]._ws[-1] == 1.0 and plants[1]._ws[-1] == 0.0
    for k in range(9000):
        for p in plants:
            p.step(hover, steps=(5, 3, 7)[k % 3] if k < 30 else 5)
    np.testing.assert_array_equal(plants[0].y, plants[1].y)
    assert plants[0].y[0] > 0.05  # the gust pushed it downwind
    plants[0].wind, plants[1].wind = _PythonGust(), DefaultGust()
    for _ in range(20):
        for p in plants:
            p.step(hover, steps=5)
    assert plants[0]._ws[-1] == 0.0 and plants[1]._ws[-1] == 1.0
    np.testing.assert_array_equal(plants[0].y, plants[1].y)
