"""Sensor models of Section 5.1.2 against docs/architecture.md's figures (sim.sensors), and the gimbal-angle
schema.

Statistical tolerances are about 4 standard errors of the estimate: reliable with the fixed seeds,
yet a formula wrong by a factor sqrt(2) (41 %) or 2 fails every one of them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.geometry import exp_axis_angle, exp_so3, log_so3, rot_x, rot_y, rot_z, rotation_angle
from flightstack.model import (
    VehicleParams,
    gimbal_angles,
    gimbal_axes,
    gimbal_frame,
    gimbal_rotation,
)
from sim.sensors import (
    EncoderConfig,
    EncoderModel,
    ImuConfig,
    ImuModel,
    MocapConfig,
    MocapModel,
    SensorSuite,
    attitude_noise,
)

DEG = math.pi / 180.0
G = 9.8
R_LEGS = VehicleParams().r
# The specification, written out from docs/architecture.md independently of sim.sensors' properties.
GYRO_SIGMA = 0.3 * DEG / 60.0 * math.sqrt(2000.0)  # ARW 0.3 deg/sqrt(hr) = 0.3 deg / 60 / sqrt(s)
GYRO_DRIFT_100S = 2.5 * DEG / 3600.0  # 2.5 deg/hr, bias std after 100 s [rad/s]
ACCEL_SIGMA = 100e-6 * 9.80665 * math.sqrt(2000.0)  # 100 ug/sqrt(Hz)
ACCEL_DRIFT_100S = 20e-6 * 9.80665  # 20 ug after 100 s


def _rest_imu_run(imu: ImuModel, n: int, R0: np.ndarray | None = None, w0=None, dv0=None):
    R0 = np.eye(3) if R0 is None else R0
    w0 = np.zeros(3) if w0 is None else np.asarray(w0, dtype=float)
    dv0 = np.zeros(3) if dv0 is None else np.asarray(dv0, dtype=float)
    gyro = np.empty((n, 3))
    accel = np.empty((n, 3))
    bias = np.empty((n, 6))
    for k in range(n):
        bias[k, :3] = imu.gyro_bias
        bias[k, 3:] = imu.accel_bias
        gyro[k], accel[k] = imu.measure(R0, w0, dv0)
    return gyro, accel, bias


# --- IMU ----------------------------------------------------------------------------------------------


def test_imu_config_figures() -> None:
    c = ImuConfig()
    assert c.rate == 2000.0
    assert c.gyro_sigma == pytest.approx(GYRO_SIGMA, rel=1e-12)
    assert c.gyro_sigma == pytest.approx(3.9026e-3, rel=1e-4)
    assert c.gyro_bias_step * math.sqrt(100.0 * c.rate) == pytest.approx(GYRO_DRIFT_100S, rel=1e-12)
    assert c.accel_sigma == pytest.approx(ACCEL_SIGMA, rel=1e-12)
    assert c.accel_bias_step * math.sqrt(100.0 * c.rate) == pytest.approx(ACCEL_DRIFT_100S, rel=1e-12)


def test_gyro_and_accel_white_noise_and_gravity_at_rest() -> None:
    imu = ImuModel(rng=11)
    gyro, accel, bias = _rest_imu_run(imu, 20000)
    # the biases (zero at start, ~1e-9 rad/s per sample) are negligible here, remove them anyway
    gyro_noise = gyro - bias[:, :3]
    accel_noise = accel - bias[:, 3:] - np.array([0.0, 0.0, G])
    # 60000 values: the std's standard error is 0.3 %
    assert np.std(gyro_noise) == pytest.approx(GYRO_SIGMA, rel=0.015)
    assert np.std(accel_noise) == pytest.approx(ACCEL_SIGMA, rel=0.015)
    for axis in range(3):
        assert np.std(gyro_noise[:, axis]) == pytest.approx(GYRO_SIGMA, rel=0.03)
        assert np.std(accel_noise[:, axis]) == pytest.approx(ACCEL_SIGMA, rel=0.03)
    assert abs(gyro_noise.mean()) < 4 * GYRO_SIGMA / math.sqrt(60000)
    # white: no correlation between consecutive samples
    lag1 = np.corrcoef(gyro_noise[:-1, 0], gyro_noise[1:, 0])[0, 1]
    assert abs(lag1) < 0.03
    # at rest with R0 = 1 the accelerometer reads +g along ^0e3 (specific force), |a| = g
    mean = accel.mean(axis=0)
    np.testing.assert_allclose(mean, [0.0, 0.0, G], atol=4 * ACCEL_SIGMA / math.sqrt(20000))
    assert np.linalg.norm(mean) == pytest.approx(G, abs=1e-3)


def test_imu_frames() -> None:
    # gyro: body-0 rate itself; accel: R0^T (dv0 + g E3)
    imu = ImuModel(rng=3, ideal=True)
    R0 = exp_so3(np.array([0.4, -0.3, 1.2]))
    w0 = np.array([0.1, -0.2, 0.3])
    dv0 = np.array([1.0, 2.0, -3.0])
    gyro, accel = imu.measure(R0, w0, dv0)
    np.testing.assert_allclose(gyro, w0, atol=1e-15)
    np.testing.assert_allclose(accel, R0.T @ (dv0 + [0.0, 0.0, G]), atol=1e-14)
    # pitched 90 deg about e1 (nose up) at rest: E3 is body +e2, so the reading is g ^0e2
    _, accel = imu.measure(rot_x(np.pi / 2), np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(accel, [0.0, G, 0.0], atol=1e-14)
    # free fall reads zero
    _, accel = imu.measure(R0, w0, np.array([0.0, 0.0, -G]))
    np.testing.assert_allclose(accel, 0.0, atol=1e-14)
    # noisy means agree with the same truth
    noisy = ImuModel(rng=4)
    gyro, accel, _ = _rest_imu_run(noisy, 4000, R0=R0, w0=w0, dv0=dv0)
    np.testing.assert_allclose(gyro.mean(axis=0), w0, atol=4 * GYRO_SIGMA / math.sqrt(4000))
    np.testing.assert_allclose(
        accel.mean(axis=0), R0.T @ (dv0 + [0.0, 0.0, G]), atol=4 * ACCEL_SIGMA / math.sqrt(4000)
    )


def test_bias_is_a_random_walk_with_the_specified_increments() -> None:
    # The live model: per-sample increments of the bias have std sigma_b sqrt(dt) and are independent
    imu = ImuModel(rng=5)
    _, _, bias = _rest_imu_run(imu, 20001)
    np.testing.assert_array_equal(bias[0], np.zeros(6))  # a Wiener process starts at zero
    steps = np.diff(bias, axis=0)
    gyro_step = GYRO_DRIFT_100S / math.sqrt(100.0 * 2000.0)
    accel_step = ACCEL_DRIFT_100S / math.sqrt(100.0 * 2000.0)
    assert np.std(steps[:, :3]) == pytest.approx(gyro_step, rel=0.02)
    assert np.std(steps[:, 3:]) == pytest.approx(accel_step, rel=0.02)
    lag1 = np.corrcoef(steps[:-1, 0], steps[1:, 0])[0, 1]
    assert abs(lag1) < 0.03


def test_bias_drift_over_100_s_matches_spec_allan_type() -> None:
    # Many independent walks, vectorised: 100 s of the model's per-sample increments at its rate.
    imu = ImuModel(rng=6)
    n_steps = int(round(100.0 * imu.config.rate))
    rng = np.random.default_rng(99)
    n_walks, chunk = 120, 20000
    for step, expected in (
        (imu.config.gyro_bias_step, GYRO_DRIFT_100S),
        (imu.config.accel_bias_step, ACCEL_DRIFT_100S),
    ):
        end = np.zeros((n_walks, 3))
        for _ in range(n_steps // chunk):
            end += step * rng.standard_normal((n_walks, 3, chunk)).sum(axis=2)
        # 360 walks: standard error of the std 3.7 %
        assert np.sqrt(np.mean(end**2)) == pytest.approx(expected, rel=0.15)


def test_random_initial_bias_option() -> None:
    zero = [ImuModel(rng=s).gyro_bias for s in range(5)]
    np.testing.assert_array_equal(zero, np.zeros((5, 3)))
    cfg = ImuConfig(random_initial_bias=True)
    b = np.array([np.r_[ImuModel(cfg, rng=s).gyro_bias, ImuModel(cfg, rng=s).accel_bias] for s in range(600)])
    assert np.std(b[:, :3]) == pytest.approx(GYRO_DRIFT_100S, rel=0.1)
    assert np.std(b[:, 3:]) == pytest.approx(ACCEL_DRIFT_100S, rel=0.1)


# --- attitude noise (Eq. (45), (A19)) ------------------------------------------------------------------


def test_attitude_noise_formula_is_eq_45() -> None:
    R = exp_so3(np.array([0.3, -0.2, 0.9]))
    sigma = 0.02
    z = np.random.default_rng(8).standard_normal(4)
    t = z[:3] / np.linalg.norm(z[:3])
    expected = exp_axis_angle(sigma * z[3], t) @ R  # left multiplication: inertial-frame error
    np.testing.assert_allclose(attitude_noise(R, sigma, np.random.default_rng(8)), expected, atol=1e-14)


def test_attitude_noise_total_angle_rms_and_isotropic_axis() -> None:
    sigma = 0.1582 * DEG
    R = exp_so3(np.array([0.5, 0.1, -0.7]))
    n = 20000
    noisy = attitude_noise(np.tile(R, (n, 1, 1)), sigma, 21)
    err = np.array([log_so3(Rt @ R.T) for Rt in noisy])  # inertial-frame rotation vectors
    angle = np.linalg.norm(err, axis=1)
    np.testing.assert_allclose([rotation_angle(Rt @ R.T) for Rt in noisy[:50]], angle[:50], atol=1e-12)
    # the total angle's RMS is sigma (std error 0.5 %); |n| is half-normal: mean sigma sqrt(2/pi)
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(sigma, rel=0.02)
    assert np.mean(angle) == pytest.approx(sigma * math.sqrt(2.0 / math.pi), rel=0.02)
    # isotropic axis: E[t] = 0, E[t t^T] = 1/3
    axis = err / angle[:, None]
    assert np.all(np.abs(axis.mean(axis=0)) < 0.03)
    np.testing.assert_allclose(axis.T @ axis / n, np.eye(3) / 3.0, atol=0.015)
    # orthonormal output
    assert np.max(np.abs(noisy[0].T @ noisy[0] - np.eye(3))) < 1e-14


# --- gimbal-angle schema (flightstack.model) --------------------------------------------------------


def test_gimbal_frame_is_right_handed_along_the_leg() -> None:
    for i in range(3):
        Gi = gimbal_frame(R_LEGS[i])
        np.testing.assert_allclose(Gi.T @ Gi, np.eye(3), atol=1e-15)
        assert np.linalg.det(Gi) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(Gi[:, 0], R_LEGS[i] / np.linalg.norm(R_LEGS[i]), atol=1e-15)
        np.testing.assert_allclose(Gi[:, 2], [0.0, 0.0, 1.0], atol=1e-15)


def test_gimbal_angles_round_trip() -> None:
    rng = np.random.default_rng(12)
    for i in range(3):
        for _ in range(500):
            a = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)])
            R0i = gimbal_rotation(R_LEGS[i], a)
            np.testing.assert_allclose(R0i.T @ R0i, np.eye(3), atol=1e-14)
            np.testing.assert_allclose(gimbal_angles(R_LEGS[i], R0i), a, atol=1e-10)
        for _ in range(200):  # any rotation is reached: angles -> rotation reproduces it
            R0i = exp_so3(rng.normal(size=3) * 2.0)
            a = gimbal_angles(R_LEGS[i], R0i)
            assert -np.pi / 2 <= a[1] <= np.pi / 2
            np.testing.assert_allclose(gimbal_rotation(R_LEGS[i], a), R0i, atol=1e-12)


def test_gimbal_angles_definition_and_lock() -> None:
    r3 = R_LEGS[2]  # along ^0e2: G = [e2, -e1, e3]
    a = np.array([0.3, -0.4, 1.1])
    Gi = gimbal_frame(r3)
    np.testing.assert_allclose(
        gimbal_rotation(r3, a), Gi @ rot_x(a[0]) @ rot_y(a[1]) @ rot_z(a[2]) @ Gi.T, atol=1e-15
    )
    # the outer angle turns about the leg: leg 3 tilts the propeller axis in the e1-e3 plane
    q = gimbal_rotation(r3, np.array([0.2, 0.0, 0.0]))[:, 2]
    assert q @ r3 == pytest.approx(0.0, abs=1e-15)
    # gimbal lock at theta_inner = +-pi/2: the propeller axis lies along the outer axis (the leg)
    for sign in (1.0, -1.0):
        R_lock = gimbal_rotation(r3, np.array([0.7, sign * np.pi / 2, 0.2]))
        np.testing.assert_allclose(R_lock[:, 2], sign * r3 / np.linalg.norm(r3), atol=1e-12)
        a_lock = gimbal_angles(r3, R_lock)
        assert a_lock[0] == 0.0 and a_lock[1] == pytest.approx(sign * np.pi / 2)
        np.testing.assert_allclose(gimbal_rotation(r3, a_lock), R_lock, atol=1e-12)


def test_gimbal_angles_match_gimbal_axes() -> None:
    # the inner angle turns about model.gimbal_axes' inner axis (perpendicular to leg and propeller)
    rng = np.random.default_rng(13)
    h = 1e-6
    for i in range(3):
        for _ in range(20):
            a = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3)])
            R_a = gimbal_rotation(R_LEGS[i], a)
            R_b = gimbal_rotation(R_LEGS[i], a + [0.0, h, 0.0])
            a_o, a_in, s = gimbal_axes(R_LEGS[i], R_a[:, 2])
            np.testing.assert_allclose(log_so3(R_b @ R_a.T) / h, a_in, atol=1e-6)
            R_c = gimbal_rotation(R_LEGS[i], a + [h, 0.0, 0.0])
            np.testing.assert_allclose(log_so3(R_c @ R_a.T) / h, a_o, atol=1e-6)
            assert s == pytest.approx(np.linalg.norm(np.cross(a_o, R_a[:, 2])))


# --- encoders -----------------------------------------------------------------------------------------


def _random_truth(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    R0 = exp_so3(rng.normal(size=3))
    R = np.stack([R0 @ exp_so3(rng.normal(size=3) * 0.5) for _ in range(3)])
    return R0, R


def test_ideal_encoders_report_relative_attitude() -> None:
    rng = np.random.default_rng(14)
    enc = EncoderModel(R_LEGS, rng=1, ideal=True)
    R0, R = _random_truth(rng)
    out, ang = enc.measure(R0, R)
    for i in range(3):
        np.testing.assert_allclose(out[i], R0.T @ R[i], rtol=0, atol=1e-15)
        np.testing.assert_allclose(ang[i], gimbal_angles(R_LEGS[i], R0.T @ R[i]), atol=1e-15)


def test_encoder_quantisation_step() -> None:
    q = 2.0 * np.pi / 4096
    enc = EncoderModel(R_LEGS, EncoderConfig(homing_offset_std_deg=0.0), rng=1)
    assert enc.quantum == pytest.approx(q)
    # sweep the outer angle of TA 1 over 25 counts
    sweep = np.linspace(0.1, 0.1 + 25 * q, 1001)
    reported = []
    for th in sweep:
        R0i = gimbal_rotation(R_LEGS[0], np.array([th, 0.2, -1.0]))
        R = np.stack([R0i, np.eye(3), np.eye(3)])
        out, ang = enc.measure(np.eye(3), R)
        reported.append(ang[0, 0])
        # every angle is an integer number of counts, within half a count of the truth
        counts = ang / q
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        assert abs(ang[0, 0] - th) <= q / 2 + 1e-12
        # the reported matrix is the recomposed quantised angles
        np.testing.assert_allclose(out[0], gimbal_rotation(R_LEGS[0], ang[0]), atol=1e-15)
        assert rotation_angle(out[0].T @ R0i) <= 1.5 * q + 1e-9
    levels = np.unique(np.round(np.array(reported) / q))
    np.testing.assert_array_equal(np.diff(levels), 1.0)  # steps of exactly one count
    assert len(levels) in (25, 26)


def test_encoder_homing_offset_is_constant_per_run_with_spec_std() -> None:
    rng = np.random.default_rng(15)
    cfg = EncoderConfig(counts_per_rev=0)  # isolate the offset
    errors = []
    for seed in range(400):
        enc = EncoderModel(R_LEGS, cfg, rng=seed)
        first = None
        for _ in range(2):
            R0, R = _random_truth(rng)
            _, ang = enc.measure(R0, R)
            truth = np.array([gimbal_angles(R_LEGS[i], R0.T @ R[i]) for i in range(3)])
            d = (ang - truth + np.pi) % (2 * np.pi) - np.pi
            if first is None:
                first = d
            else:
                np.testing.assert_allclose(d, first, atol=1e-9)  # constant through the run
        errors.append(first)
    errors = np.array(errors)  # (400, 3 TAs, 3 axes)
    # 3600 values: standard error 1.2 %
    assert np.std(errors) == pytest.approx(0.087 * DEG, rel=0.06)
    for axis in range(3):
        assert np.std(errors[:, :, axis]) == pytest.approx(0.087 * DEG, rel=0.1)
    assert abs(np.mean(errors)) < 4 * 0.087 * DEG / math.sqrt(3600)


# --- mocap ----------------------------------------------------------------------------------------------


def test_mocap_noise() -> None:
    mocap = MocapModel(rng=16)
    x0 = np.array([1.0, -2.0, 3.0])
    R0 = exp_so3(np.array([0.2, 0.3, -0.1]))
    n = 6000
    xs = np.empty((n, 3))
    ang = np.empty(n)
    for k in range(n):
        x, R = mocap.measure(x0, R0)
        xs[k] = x
        ang[k] = rotation_angle(R @ R0.T)
    err = xs - x0
    for axis in range(3):
        assert np.std(err[:, axis]) == pytest.approx(0.005, rel=0.05)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * 0.005 / math.sqrt(n))
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(0.5 * DEG, rel=0.05)


def test_mocap_schedule_100_hz_on_the_2khz_grid() -> None:
    suite = SensorSuite(17)
    I3 = np.eye(3)
    R = np.stack([I3] * 3)
    due_exact, due_accumulated = [], []
    t_acc = 0.0
    for k in range(2000):
        z3 = np.zeros(3)
        s = suite.sample(k / 2000.0, z3, z3, I3, z3, R, np.zeros((3, 3)), z3)
        due_exact.append(s.mocap is not None)
        due_accumulated.append(suite.mocap.is_due(t_acc, 1.0 / 2000.0))
        t_acc += 1.0 / 2000.0  # a plant that accumulates time in floating point
    expected = [k % 20 == 0 for k in range(2000)]
    assert due_exact == expected
    assert due_accumulated == expected
    assert sum(due_exact) == 100
    assert suite.rate == 2000.0
    # another rate that does not divide 2 kHz: one pose per 1/30 s window
    m30 = MocapModel(MocapConfig(rate=30.0))
    hits = [k for k in range(6000) if m30.is_due(k / 2000.0, 1.0 / 2000.0)]
    assert len(hits) == 90
    assert set(np.diff(hits)) <= {66, 67}


# --- suite ----------------------------------------------------------------------------------------------


def _stream(suite: SensorSuite, n: int = 60) -> list:
    rng = np.random.default_rng(0)
    R0, R = _random_truth(rng)
    out = []
    for k in range(n):
        s = suite.sample(k / 2000.0, np.ones(3), np.zeros(3), R0, np.array([0.1, 0.0, 0.0]), R,
                         np.zeros((3, 3)), np.zeros(3))
        out.append(s)
    return out


def _flat(samples: list) -> np.ndarray:
    parts = []
    for s in samples:
        parts += [s.gyro, s.accel, s.encoders.ravel(), s.encoder_angles.ravel(), s.R0_est.ravel()]
        if s.mocap is not None:
            parts += [s.mocap[0], s.mocap[1].ravel()]
    return np.concatenate(parts)


def test_suite_reproducible_by_seed() -> None:
    a = _flat(_stream(SensorSuite(42)))
    b = _flat(_stream(SensorSuite(42)))
    c = _flat(_stream(SensorSuite(43)))
    np.testing.assert_array_equal(a, b)
    assert a.shape == c.shape and not np.allclose(a, c)
    # a Generator seeds it too, reproducibly
    d = _flat(_stream(SensorSuite(np.random.default_rng(5))))
    e = _flat(_stream(SensorSuite(np.random.default_rng(5))))
    np.testing.assert_array_equal(d, e)


def test_suite_sample_and_draw_continue_one_stream_and_samples_keep_their_values() -> None:
    """``draw`` takes the normals where ``sample`` left them, past a refill of the 2048-row blocks
    (a compiled loop may switch from one to the other), and samples kept from before hold what
    they held (each owns its arrays)."""
    n = 2100
    a = SensorSuite(9)
    kept = _stream(a, n)
    z_imu, z_att = a.draw(10)
    zi_all, za_all = SensorSuite(9).draw(n + 10)
    np.testing.assert_array_equal(z_imu, zi_all[n:])
    np.testing.assert_array_equal(z_att, za_all[n:])
    assert len({id(s.gyro.base) for s in kept}) > 1  # several sample blocks
    np.testing.assert_array_equal(_flat(kept), _flat(_stream(SensorSuite(9), n)))


def test_suite_streams_are_independent_per_sensor() -> None:
    full = _stream(SensorSuite(42))
    no_imu = _stream(SensorSuite(42, imu=None))
    no_mocap = _stream(SensorSuite(42, mocap=None))
    for s_full, s_a, s_b in zip(full, no_imu, no_mocap, strict=True):
        assert s_a.gyro is None and s_a.accel is None and s_b.mocap is None
        np.testing.assert_array_equal(s_full.R0_est, s_a.R0_est)
        np.testing.assert_array_equal(s_full.encoders, s_a.encoders)
        np.testing.assert_array_equal(s_full.gyro, s_b.gyro)
        if s_full.mocap is not None:
            np.testing.assert_array_equal(s_full.mocap[0], s_a.mocap[0])


def test_suite_matches_its_models_and_the_paper_sigma() -> None:
    suite = SensorSuite(7)
    rng = np.random.default_rng(3)
    R0, R = _random_truth(rng)
    angles = []
    for k in range(3000):
        z3 = np.zeros(3)
        s = suite.sample(k / 2000.0, z3, z3, R0, z3, R, np.zeros((3, 3)), z3)
        angles.append(rotation_angle(s.R0_est @ R0.T))
    assert np.sqrt(np.mean(np.square(angles))) == pytest.approx(0.1582 * DEG, rel=0.06)
    # the encoders of the suite are the EncoderModel (offset + quantisation of the truth)
    enc_out, _ = suite.encoders.measure(R0, R)
    np.testing.assert_array_equal(s.encoders, enc_out)
    assert suite.encoders.offsets.std() > 0.0
    off = SensorSuite(7, attitude_model=False)
    assert _stream(off, 1)[0].R0_est is None


def test_ideal_suite_is_exact() -> None:
    rng = np.random.default_rng(4)
    R0, R = _random_truth(rng)
    x0 = np.array([0.5, 0.6, 0.7])
    w0 = np.array([0.1, 0.2, 0.3])
    dv0 = np.array([0.3, -0.2, 0.1])
    suite = SensorSuite(1, ideal=True)
    for k in range(45):
        s = suite.sample(k / 2000.0, x0, np.zeros(3), R0, w0, R, np.zeros((3, 3)), dv0)
        np.testing.assert_array_equal(s.gyro, w0)
        np.testing.assert_allclose(s.accel, R0.T @ (dv0 + [0.0, 0.0, G]), atol=1e-14)
        for i in range(3):
            np.testing.assert_allclose(s.encoders[i], R0.T @ R[i], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(s.R0_est, R0)
        if k % 20 == 0:
            np.testing.assert_array_equal(s.mocap[0], x0)
            np.testing.assert_array_equal(s.mocap[1], R0)
        else:
            assert s.mocap is None
    np.testing.assert_array_equal(suite.imu.gyro_bias, 0.0)
