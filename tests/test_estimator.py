"""Estimator (flightstack.estimator) against the simulated truth: sim.plant.Plant flown open loop
(u = [0, 0, hover torque], free space, no air) with the default sensors (docs/architecture.md;
sim.sensors.SensorSuite).

The body is moved by external moments on body 0 (``n_wind``): the spin motors' reaction is
cancelled (co-rotating propellers would otherwise spin the body up in yaw) and either a gentle
multi-sine "hover" motion (about 1 deg, 0.3-2 Hz) or a smooth 30 deg roll step is added. The TAs
carry no gimbal torque and so keep their inertial direction (free gyroscopes): their encoder
angles move with the body. Fixed seeds; tolerances leave a margin of about 1.5-2 over the values
these runs give, so a filter that is wrong by a factor sqrt(2) in a noise figure or a sign fails.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from flightstack.estimator import (
    DIVERGED,
    Estimator,
    EstimatorConfig,
    Fault,
    start_up,
    steady_state,
)
from flightstack.estimator.encoders import (
    rate_jacobian,
    rate_noise,
    rate_response,
    relative_rate,
    tracker_gain,
)
from flightstack.geometry import exp_so3, log_so3, rotation_angle
from flightstack.model import VehicleParams, gimbal_frame, gimbal_rotation
from sim.plant import INITIAL_SPIN, Plant, initial_state
from sim.sensors import ImuConfig, SensorSuite

DEG = math.pi / 180.0
P = VehicleParams()
RATE = 2000.0
DT = 1.0 / RATE
SIGMA_R0_DEG = 0.1582  # the paper's sigma_R0, Section 5.1.2
U3 = P.b_m * P.b_T * INITIAL_SPIN**2  # spin-motor torque that holds the initial spin [N m]
J_ROLL = 0.06  # body 0 + TA masses about ^0e1 [kg m^2] (J0_11 + sum m r_y^2), to size the moments


# --- truth generation -------------------------------------------------------------------------------


def _rel_rates(y: np.ndarray) -> np.ndarray:
    """True ^i omega_{i/0} (3, 3) = omega_i - ^iR_I ^IR_0 omega_0 from the plant state y."""
    R0 = y[6:15].reshape(3, 3)
    R = y[18:45].reshape(3, 3, 3)
    return y[45:54].reshape(3, 3) - np.einsum("nji,j->ni", R, R0 @ y[15:18])


def _moment(kind: str, t: float, R0i: np.ndarray) -> np.ndarray:
    """External moment on body 0 (body frame) [N m]: cancel the spin motors' reaction, add the motion."""
    n = np.einsum("nij,j->i", R0i, np.array([0.0, 0.0, U3]))  # reaction -sum ^0R_i u_i, cancelled
    if kind == "hover":
        f = np.array([[0.37, 1.1, 1.9], [0.53, 0.9, 1.7], [0.31, 0.7, 1.3]])  # [Hz], per body axis
        ph = np.array([[0.3, 1.7, 4.0], [2.2, 0.4, 5.1], [1.0, 3.3, 2.5]])
        amp = 0.6 * DEG  # per sine, attitude amplitude
        w = 2.0 * math.pi * f
        n = n - J_ROLL * (amp * w * w * np.sin(w * t + ph)).sum(axis=1)
    elif kind == "step":
        t0, T, th = 0.5, 0.6, 30.0 * DEG  # minimum-jerk roll of 30 deg over 0.6 s from t = 0.5 s
        s = (t - t0) / T
        if 0.0 <= s <= 1.0:
            n = n + np.array([J_ROLL * th / T**2 * (60.0 * s - 180.0 * s * s + 120.0 * s**3), 0.0, 0.0])
    return n


def _spinning(R: np.ndarray, angle: float) -> np.ndarray:
    """R (3, 3, 3) ^I R_i turned by ``angle`` [rad] about each TA's own e3 (a steady spin)."""
    c, s = math.cos(angle), math.sin(angle)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R @ Rz


def _ground_alignment(sensors: SensorSuite, est: Estimator, seconds: float) -> None:
    """The vehicle at rest on its gear for ``seconds`` before t = 0 (TAs spinning, not flying):
    the estimator runs on the same sensor streams (the bias is learned there, as on a real pad)."""
    x0 = np.array([0.0, 0.0, 0.0965])
    R0 = np.eye(3)
    w = np.zeros((3, 3))
    w[:, 2] = INITIAL_SPIN
    z3 = np.zeros(3)
    n = int(round(seconds * RATE))
    for k in range(-n, 0):
        t = k * DT
        R = _spinning(np.stack([np.eye(3)] * 3), INITIAL_SPIN * t)
        s = sensors.sample(t, x0, z3, R0, z3, R, w, z3)
        if k == -n:
            est.reset(t, s.mocap[1], s.mocap[0], z3, attitude_sigma_deg=1.0)
        est.on_imu(t, s.gyro, s.accel)
        est.on_encoders(t, s.encoders, s.encoder_angles)
        if s.mocap is not None:
            est.on_mocap(t, *s.mocap)


def fly(kind: str = "hover", seconds: float = 3.0, seed: int = 0, *, config: EstimatorConfig | None = None,
        ground_s: float = 0.0, attitude_error_deg: float = 0.0, gyro_bias: np.ndarray | None = None,
        imu: ImuConfig | None = None, mocap_delay_samples: int = 0, reset_kwargs: dict | None = None) -> dict:
    """Fly the open-loop plant and run the estimator on its sensor samples; return the records."""
    sensors = SensorSuite(seed=seed, params=P, imu=imu if imu is not None else ImuConfig())
    if gyro_bias is not None:
        sensors._bias[:3] += gyro_bias  # a constant turn-on bias on top of the Wiener process
    est = Estimator(P, config)
    if ground_s > 0.0:
        _ground_alignment(sensors, est, ground_s)
    plant = Plant(P, initial_state(), dt=1e-4, ground=False, wind=None, sensors=sensors)
    y = plant.y
    if ground_s == 0.0:
        # start at the truth rotated by attitude_error_deg about a fixed axis, zero bias estimate
        axis = np.array([1.0, -1.0, 0.5]) / 1.5
        R_start = exp_so3(axis * attitude_error_deg * DEG) @ y[6:15].reshape(3, 3)
        gr = np.zeros((3, 3))
        gr[:, 2] = INITIAL_SPIN
        est.reset(0.0, R_start, y[0:3].copy(), y[3:6].copy(), gimbal_rates=gr, **(reset_kwargs or {}))
    start_error = rotation_angle(est.state().R0.T @ y[6:15].reshape(3, 3))
    n = int(round(seconds * RATE))
    rec = {k: np.empty((n,) + s) for k, s in (
        ("t", ()), ("att", ()), ("pos", (3,)), ("vel", (3,)), ("bias", (3,)), ("w_rel", (3, 3)),
        ("w_rel_true", (3, 3)), ("w0", (3,)), ("w0_true", (3,)), ("dv0", (3,)), ("dv0_true", (3,)),
        ("sigma_att", ()), ("sigma_pos", ()), ("gimbal_rates", (3, 3)), ("gimbal_angles", (3, 3)))}
    delayed: list = []
    nw = np.zeros((4, 3))
    for k in range(n):
        s = plant.sample
        y = plant.y
        est.on_imu(s.t, s.gyro, s.accel)
        est.on_encoders(s.t, s.encoders, s.encoder_angles)
        if s.mocap is not None:
            delayed.append((k + mocap_delay_samples, s.t, s.mocap))
        while delayed and delayed[0][0] <= k:
            _, tm, (xm, Rm) = delayed.pop(0)
            est.on_mocap(tm, xm, Rm)
        st = est.state()
        R0 = y[6:15].reshape(3, 3)
        rec["t"][k] = s.t
        rec["att"][k] = rotation_angle(st.R0.T @ R0)
        rec["pos"][k] = st.x0 - y[0:3]
        rec["vel"][k] = st.v0 - y[3:6]
        rec["bias"][k] = st.gyro_bias - sensors.imu.gyro_bias
        rec["w_rel"][k] = st.w_rel
        rec["w_rel_true"][k] = _rel_rates(y)
        rec["w0"][k] = st.w0
        rec["w0_true"][k] = y[15:18]
        rec["dv0"][k] = st.dv0
        rec["dv0_true"][k] = plant.dv0
        rec["sigma_att"][k] = st.attitude_sigma_deg
        rec["sigma_pos"][k] = st.position_sigma_m
        rec["gimbal_rates"][k] = st.gimbal_rates
        rec["gimbal_angles"][k] = st.gimbal_angles
        R0i = np.einsum("ji,njk->nik", R0, y[18:45].reshape(3, 3, 3))
        nw[0] = _moment(kind, s.t, R0i)
        plant.step(_U, steps=5, n_wind=nw)
    rec["est"] = est
    rec["plant"] = plant
    rec["start_error"] = start_error
    return rec


_U = np.zeros((3, 3))
_U[:, 2] = U3


def _rms_deg(rec: dict, t_from: float, t_to: float = math.inf) -> float:
    m = (rec["t"] >= t_from) & (rec["t"] < t_to)
    return float(np.sqrt(np.mean(rec["att"][m] ** 2)) / DEG)


def _rms_pos(rec: dict, t_from: float) -> float:
    m = rec["t"] >= t_from
    return float(np.sqrt(np.mean(np.sum(rec["pos"][m] ** 2, axis=1))))


@pytest.fixture(scope="module")
def hover() -> dict:
    """4 s hover after 6 s on the pad; random initial IMU biases plus a 0.2 deg/s turn-on bias."""
    return fly("hover", 4.0, seed=3, ground_s=6.0, imu=ImuConfig(random_initial_bias=True),
               gyro_bias=np.array([0.2, -0.15, 0.1]) * DEG)


@pytest.fixture(scope="module")
def step() -> dict:
    """The 30 deg roll step (open loop) after 6 s on the pad."""
    return fly("step", 2.5, seed=4, ground_s=6.0, imu=ImuConfig(random_initial_bias=True))


# --- geometry of the rate map ------------------------------------------------------------------------


def test_relative_rate_matches_finite_difference_of_gimbal_rotation() -> None:
    rng = np.random.default_rng(0)
    for i in range(3):
        G = gimbal_frame(P.r[i])
        for _ in range(5):
            ang = rng.uniform(-1.2, 1.2, 3)
            rates = rng.normal(0.0, 5.0, 3)
            h = 1e-6
            R1 = gimbal_rotation(P.r[i], ang - h * rates)
            R2 = gimbal_rotation(P.r[i], ang + h * rates)
            w_fd = log_so3(R1.T @ R2) / (2.0 * h)  # ^0R_i^T d/dt ^0R_i = S(^i omega_{i/0})
            np.testing.assert_allclose(relative_rate(G, ang, rates), w_fd, atol=1e-6)


# --- the angle trackers ------------------------------------------------------------------------------


def test_tracker_noise_and_delay_match_design() -> None:
    """The compiled trackers inside Estimator against encoders.rate_noise / rate_response: white
    quantisation error on a fast spin ramp, and the group delay on an unquantised 20 Hz sine."""
    est = Estimator(P, EstimatorConfig(counts_per_rev=4096))
    q = 2.0 * math.pi / 4096
    G = est._G
    n = 8000
    t = np.arange(n) * DT
    rng = np.random.default_rng(5)
    # spin at ~744 rad/s (242.5 counts per sample), slowly accelerating so that the fractional
    # counts per sample sweep and the quantisation error is white
    spin = 744.3 * t + 2.0 * t * t + 0.1
    ang = np.zeros((n, 3, 3))
    ang[:, :, 2] = np.round(spin / q)[:, None] * q
    ang[:, :, 2] = (ang[:, :, 2] + math.pi) % (2.0 * math.pi) - math.pi  # reported wrapped
    ang[:, :, 0] = np.round(rng.uniform(-0.1, 0.1, 3) / q) * q  # still gimbals
    gr = np.zeros((3, 3))
    gr[:, 2] = 744.3
    est.reset(0.0, np.eye(3), np.zeros(3), gimbal_rates=gr)
    rates = np.empty((n, 3))
    R0i = np.stack([np.eye(3)] * 3)
    for k in range(n):
        est.on_encoders(t[k], R0i, ang[k])
        rates[k] = est.state().gimbal_rates[:, 2]
    err = rates[1000:] - (744.3 + 4.0 * t[1000:, None])
    design = est.encoder_design(np.array([20.0]))
    assert abs(np.sqrt(np.mean(err**2)) / design["spin"]["noise_rad_s"] - 1.0) < 0.15
    assert abs(err.mean()) < 0.05  # unwrapping through the wrapped innovation: no lost turns
    # and the w_rel map: still gimbals, the spin along ^i e3
    np.testing.assert_allclose(est.state().w_rel[:, 2], rates[-1], rtol=1e-12)
    del G
    # group delay on a 20 Hz, 0.2 rad sine of the outer angle, no quantisation
    cfg = EstimatorConfig()
    k_g = tracker_gain(DT, cfg.gimbal_jerk_density, est.encoder_r)
    f = 20.0
    a = 0.2 * np.sin(2.0 * math.pi * f * t)
    est2 = Estimator(P, cfg)
    est2.reset(0.0, np.eye(3), np.zeros(3), gimbal_rates=np.zeros((3, 3)) + [[2 * math.pi * f * 0.2, 0, 0]])
    out = np.empty(n)
    z = np.zeros((3, 3))
    for k in range(n):
        z[:, 0] = a[k]
        est2.on_encoders(t[k], R0i, z)
        out[k] = est2._trk[0, 0, 1]
    m = t > 0.1
    true_rate = 2.0 * math.pi * f * 0.2 * np.cos(2.0 * math.pi * f * t)
    # least-squares phase of the estimate against the true rate
    c = np.exp(-1j * 2.0 * math.pi * f * t[m])
    H = np.sum(out[m] * c) / np.sum(true_rate[m] * c)
    H_design = rate_response(DT, k_g, np.array([f]))[0]
    assert abs(H - H_design) < 0.01
    assert -np.angle(H) / (2.0 * math.pi * f) < 0.01e-3  # under 10 us of lag at 20 Hz
    assert rate_noise(DT, k_g, est.encoder_r) < 1.25  # quieter than a raw first difference


# --- attitude ----------------------------------------------------------------------------------------


def test_converges_from_a_20_deg_attitude_error_and_zero_bias() -> None:
    rec = fly("hover", 2.0, seed=1, attitude_error_deg=20.0)
    assert rec["start_error"] / DEG == pytest.approx(20.0, abs=1e-6)
    assert rec["att"][0] / DEG < 1.0  # the first pose takes most of it
    assert rec["att"][(rec["t"] > 0.2)].max() / DEG < 0.3
    assert _rms_deg(rec, 1.0) < SIGMA_R0_DEG
    h = rec["est"].health()
    assert h.counters["attitude_gated"] == 0
    assert not (h.latched & DIVERGED)


def test_gyro_bias_of_half_a_degree_per_second_is_learned() -> None:
    b = np.array([0.5, -0.5, 0.5]) * DEG
    rec = fly("hover", 5.0, seed=2, gyro_bias=b)
    err = rec["bias"][-1]
    P_b = rec["est"].covariance[3:6, 3:6]
    assert np.abs(err).max() / DEG < 0.03  # 94 % or more of the 0.5 deg/s learned in 5 s
    assert np.all(np.abs(err) < 4.0 * np.sqrt(np.diag(P_b)))  # and consistent with its covariance
    assert np.abs(rec["bias"][0]).min() / DEG > 0.49  # it did start from zero
    assert _rms_deg(rec, 3.0) < SIGMA_R0_DEG


def test_hover_rms_targets_and_the_filter_s_own_prediction(hover: dict) -> None:
    att = _rms_deg(hover, 0.0)
    pos = _rms_pos(hover, 0.0)
    assert att <= SIGMA_R0_DEG / 2.0  # the paper's sigma_R0, with a factor 2 to spare
    assert pos <= 2e-3
    pred = steady_state()
    # the covariance's own figures agree with the truth errors (steady state: within a factor 2)
    assert 0.5 < att / pred["attitude_deg"] < 2.0
    assert 0.5 < pos / pred["position_m"] < 2.0
    assert 0.5 < att / float(np.sqrt(np.mean(hover["sigma_att"] ** 2))) < 2.0
    h = hover["est"].health()
    assert 2.0 < h.attitude_nis_avg < 4.5 and 2.0 < h.position_nis_avg < 4.5
    assert h.faults == Fault.NONE


def test_step_30_deg_rms_target(step: dict) -> None:
    t = step["t"]
    plant_angle = rotation_angle(step["plant"].y[6:15].reshape(3, 3)) / DEG
    assert 25.0 < plant_angle < 35.0  # the manoeuvre happened
    assert _rms_deg(step, 0.0) <= SIGMA_R0_DEG / 2.0
    assert _rms_deg(step, 0.5, 1.1) <= SIGMA_R0_DEG / 2.0  # during the roll
    assert _rms_pos(step, 0.0) <= 2e-3
    assert step["att"][t > 0.0].max() / DEG < 0.15


# --- signals for the controllers ---------------------------------------------------------------------


def test_filtered_signals_track_the_truth_through_the_25_hz_butterworth(step: dict) -> None:
    from flightstack.butterworth import Butterworth2

    bw_w, bw_a = Butterworth2(RATE, 25.0, 3), Butterworth2(RATE, 25.0, 3)
    bw_w.reset(step["w0_true"][0])
    bw_a.reset(step["dv0_true"][0])
    w_ref = np.array([bw_w.step(w) for w in step["w0_true"]])
    a_ref = np.array([bw_a.step(a) for a in step["dv0_true"]])
    m = step["t"] > 0.05
    # w0: gyro noise (0.22 deg/s per sample) through the filter, bias removed
    assert np.sqrt(np.mean((step["w0"][m] - w_ref[m]) ** 2)) < 0.05 * DEG * 3
    assert np.abs(step["w0"][m] - w_ref[m]).max() < 0.5 * DEG
    # dv0: accelerometer noise through the filter plus the tilt error times g
    assert np.sqrt(np.mean((step["dv0"][m] - a_ref[m]) ** 2)) < 0.01
    assert np.abs(step["w0_true"]).max() > 0.5  # a real manoeuvre (rad/s)


# --- TA relative rates -------------------------------------------------------------------------------


def test_w_rel_against_truth_noise_and_lag(step: dict) -> None:
    """During the roll the free TAs turn relative to body 0 at up to ~1.3 rad/s."""
    e = step["w_rel"] - step["w_rel_true"]
    m = step["t"] > 0.05
    rms = np.sqrt(np.mean(e[m] ** 2, axis=(0, 1)))
    assert rms[0] < 1.2 and rms[1] < 1.2  # transverse (frame i, spinning with the TA)
    assert rms[2] < 0.6  # spin: quantisation noise through the spin tracker
    # lag: least-squares delay tau with e ~ -tau d/dt(truth) on the gimbal-angle rates, the true
    # ones from the true w_rel through the inverse of the rate map (away from the gimbal lock)
    G = [gimbal_frame(P.r[i]) for i in range(3)]
    sel = np.flatnonzero((step["t"] > 0.4) & (step["t"] < 1.2))
    est_rates = step["gimbal_rates"][sel][:, :, :2]
    true_rates = np.array([[np.linalg.solve(rate_jacobian(step["gimbal_angles"][k, i]),
                                            G[i].T @ step["w_rel_true"][k, i])[:2] for i in range(3)]
                           for k in sel])
    d_true = np.gradient(true_rates, DT, axis=0)
    tau = -np.sum((est_rates - true_rates) * d_true) / np.sum(d_true * d_true)
    assert abs(tau) < 0.05e-3  # under 0.05 ms either way (the tracker has no lag at DC)
    assert np.abs(true_rates).max() > 1.0  # the outer angles turned at up to ~1.3 rad/s


# --- timing, latency -------------------------------------------------------------------------------


def test_late_and_early_poses_are_used_at_their_own_instant() -> None:
    late = fly("hover", 2.0, seed=6, mocap_delay_samples=12, attitude_error_deg=0.0,
               reset_kwargs={"attitude_sigma_deg": 0.5, "gyro_bias_sigma_deg_s": 0.05})
    ref = fly("hover", 2.0, seed=6, attitude_error_deg=0.0,
              reset_kwargs={"attitude_sigma_deg": 0.5, "gyro_bias_sigma_deg_s": 0.05})
    assert late["est"].health().counters["mocap_late"] == 0
    assert late["est"].health().counters["mocap_used"] == ref["est"].health().counters["mocap_used"]
    assert _rms_deg(late, 0.5) < 1.5 * _rms_deg(ref, 0.5)
    assert _rms_pos(late, 0.5) < 1.5 * _rms_pos(ref, 0.5)
    # a pose stamped ahead of the IMU waits for its sample
    est = Estimator(P)
    est.reset(0.0, np.eye(3), np.zeros(3))
    est.on_imu(0.0, np.zeros(3), np.array([0.0, 0.0, P.g]))
    R_off = exp_so3(np.array([0.0, 0.0, 1.0]) * DEG)
    est.on_mocap(0.01, np.zeros(3), R_off)
    assert rotation_angle(est.state().R0) == 0.0  # not yet
    for k in range(1, 21):
        est.on_imu(k * DT, np.zeros(3), np.array([0.0, 0.0, P.g]))
    assert rotation_angle(est.state().R0) > 0.5 * DEG  # used at t = 0.01 s (large initial sigma)


def test_cost_per_2khz_step() -> None:
    """IMU + encoders (with the TA observers running on the commands) + state, the 100 Hz pose
    amortised: CPU time of this process per sample (robust to other processes on the machine),
    best of five blocks of 400 consecutive samples."""
    est = Estimator(P)
    sensors = SensorSuite(seed=0, params=P)
    plant = Plant(P, initial_state(), dt=1e-4, ground=False, wind=None, sensors=sensors)
    samples = []
    nw = np.zeros((4, 3))
    nw[0, 2] = 3.0 * U3  # cancel the spin motors' yaw reaction: a steady hover
    for _ in range(2400):
        samples.append(plant.sample)
        plant.step(_U, steps=5, n_wind=nw)
    s0 = samples[0]
    gr = np.zeros((3, 3))
    gr[:, 2] = INITIAL_SPIN
    est.reset(s0.t, s0.mocap[1], s0.mocap[0], gimbal_rates=gr)
    best = math.inf
    for block in range(6):
        t0 = time.process_time()
        for s in samples[400 * block: 400 * (block + 1)]:
            est.on_imu(s.t, s.gyro, s.accel)
            est.on_encoders(s.t, s.encoders, s.encoder_angles)
            if s.mocap is not None:
                est.on_mocap(s.t, *s.mocap)
            est.state()
            est.on_command(s.t, _U)
        if block > 0:  # the first block loads the compiled kernels
            best = min(best, (time.process_time() - t0) / 400)
    assert est.state().w_rel_source == "model"
    assert est.health().counters["attitude_gated"] == 0
    print(f"estimator cost per 2 kHz step: {best * 1e6:.1f} us (CPU time, best block)")  # measured


# --- closed loop: the control chain flies on the estimator --------------------------------------


def test_closed_loop_30_deg_step_flies_on_the_estimates() -> None:
    """The 30 deg roll step of Section 5.3 (position held) with the control chain fed only by the
    estimator (attitude, position, velocity, bias-corrected gyro, encoders' ^0R_i and the TA
    observer's w_rel on the applied commands), the paper's parameter errors, the default wind."""
    from types import SimpleNamespace

    from flightstack.control.chain import ControlChain, Measurement
    from flightstack.control.gains import load_gains
    from flightstack.geometry import rot_x
    from flightstack.model import PAPER_ERRORS
    from sim.dynamics import PlantState
    from sim.wind import DefaultGust

    hat = P.with_errors(PAPER_ERRORS)
    chain = ControlChain(hat, load_gains())
    s0 = PlantState()
    s0.x0[:] = [0.0, 0.0, 1.0]
    q_h, _ = chain.hover_allocation(s0.R0)
    e3 = np.array([0.0, 0.0, 1.0])
    for i in range(3):  # TAs aligned with the hover allocation (Eq. (48), docs/measured.md)
        ax = np.cross(e3, q_h[i])
        s0.R[i] = exp_so3(ax / np.linalg.norm(ax) * math.acos(q_h[i] @ e3))
    s0.w[:, 2] = INITIAL_SPIN
    sensors = SensorSuite(seed=8, params=P, imu=ImuConfig(random_initial_bias=True))
    est = Estimator(hat)
    # 3 s on a stand at the start pose: the estimator aligns (bias) before the run starts
    z3 = np.zeros(3)
    for k in range(-6000, 0):
        s = sensors.sample(k * DT, s0.x0, z3, s0.R0, z3, _spinning(s0.R, INITIAL_SPIN * k * DT), s0.w, z3)
        if k == -6000:
            gr = np.zeros((3, 3))
            gr[:, 2] = INITIAL_SPIN
            est.reset(s.t, s.mocap[1], s.mocap[0], z3, gimbal_rates=gr, attitude_sigma_deg=1.0)
        est.on_imu(s.t, s.gyro, s.accel)
        est.on_encoders(s.t, s.encoders, s.encoder_angles)
        est.on_command(s.t, np.array([[0.0, 0.0, hat.b_m * hat.b_T * INITIAL_SPIN**2]] * 3))
        if s.mocap is not None:
            est.on_mocap(s.t, *s.mocap)
    plant = Plant(P, s0, dt=1e-4, ground=False, wind=DefaultGust(), sensors=sensors)
    smp = plant.sample
    st = est.state()
    chain.reset(st.R0, q_h, np.full(3, INITIAL_SPIN), gyro=smp.gyro - st.gyro_bias,
                accel_inertial=st.dv0)
    R_d = rot_x(-30.0 * DEG)  # the paper's step: R_d = [[1, 0, 0], [0, .866, .5], [0, -.5, .866]]
    sp = SimpleNamespace(x=s0.x0.copy(), v=z3, a=z3, j=z3, R_d=R_d, w_d=z3, dw_d=z3)
    meas = Measurement(z3, z3, np.eye(3), z3, z3, np.stack([np.eye(3)] * 3), np.zeros((3, 3)))
    n = 4000
    err = np.empty((n, 3, 3))
    truth = np.empty((n, 3, 3))
    att = np.empty(n)
    sat = 0
    u_g = np.empty((n, 3, 2))
    for k in range(n):
        smp = plant.sample
        y = plant.y
        est.on_imu(smp.t, smp.gyro, smp.accel)
        est.on_encoders(smp.t, smp.encoders, smp.encoder_angles)
        if smp.mocap is not None:
            est.on_mocap(smp.t, *smp.mocap)
        st = est.state()
        meas.x0, meas.v0, meas.R0 = st.x0, st.v0, st.R0
        meas.gyro, meas.accel = smp.gyro - st.gyro_bias, smp.accel
        meas.R0i, meas.w_rel = st.R0i, st.w_rel
        out = chain.step(meas, sp)
        est.on_command(smp.t, out.u)
        truth[k] = _rel_rates(y)
        err[k] = st.w_rel - truth[k]
        att[k] = rotation_angle(st.R0.T @ y[6:15].reshape(3, 3))
        sat += int(out.saturated[:, :2].any())
        u_g[k] = out.u[:, :2]
        plant.step(out.u, steps=5)
    R0 = plant.y[6:15].reshape(3, 3)
    assert rotation_angle(R_d.T @ R0) < 2.0 * DEG  # the step was flown (30 deg away at the start)
    assert np.linalg.norm(plant.y[0:3] - s0.x0) < 0.05
    assert sat == 0 and np.percentile(np.abs(u_g), 99) < 0.3  # no gimbal saturation
    assert st.w_rel_source == "model"
    m = slice(200, n)
    rms = np.sqrt(np.mean(err[m] ** 2, axis=(0, 1)))
    assert rms[0] < 0.3 and rms[1] < 0.4 and rms[2] < 0.15  # [rad/s]; truth std ~0.6 transverse
    d = np.gradient(truth, DT, axis=0)[m][:, :, :2]
    tau = -np.sum(err[m][:, :, :2] * d) / np.sum(d * d)
    assert abs(tau) < 0.1e-3  # transverse lag under 0.1 ms (docs/measured.md: 0.2 ms of delay flew)
    assert np.all((1.15 < st.ta_torque_gain) & (st.ta_torque_gain < 1.7))  # J_hat = 1.33 J
    assert np.sqrt(np.mean(att**2)) / DEG < SIGMA_R0_DEG


def test_flight_stack_position_estimate_rms_from_the_first_pose_is_at_most_2_mm() -> None:
    """The flight stack in one process (as tests/test_stack.py: in-process bus, PlantNode seed 1,
    hover at 1 m) flies 10 s on its estimates; against truth, from the first estimate on (pad,
    take-off and climb included), the position estimate's RMS is at most 2 mm (the separate
    attitude/position filters gave 2.30 mm here), in line with the filter's own prediction for a
    start from one pose (``start_up``: 1.92 mm, the start-up transient on top of the 1.36 mm
    steady state), and the attitude RMS stays within sigma_R0 / 2."""
    from flightstack.bus import InProcessBus
    from flightstack.runtime import FlightStack, StackConfig
    from sim.node import PlantNode, PlantNodeConfig

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=1))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=None))
    for _ in range(round(10.0 * RATE)):
        node.period(stack.on_bundle(node.bundle()))
    rep = stack.report(1.0)
    pos = rep["position_estimate_error_rms_m"]
    pred = start_up(seconds=10.0)
    print(f"stack seed 1: position RMS {pos * 1e3:.3f} mm (predicted {pred['position_m'] * 1e3:.3f} mm), "
          f"attitude RMS {rep['attitude_estimate_error_rms_deg']:.4f} deg")  # measured
    assert pos <= 2e-3
    assert 0.8 < pos / pred["position_m"] < 1.25
    assert rep["attitude_estimate_error_rms_deg"] <= SIGMA_R0_DEG / 2.0
    assert rep["position_error_max_m"] < 0.05 and rep["psi0_max_pct"] < 0.5
    h = stack.estimator.health()
    assert 2.0 < h.position_nis_avg < 4.5 and h.counters["position_gated"] == 0


def test_an_attitude_fix_also_removes_the_velocity_and_position_error_its_tilt_built_up() -> None:
    """The joint filter's tilt coupling, dv_dot = -R_hat S(f) dtheta: started 0.5 deg off in roll at
    rest, 0.5 s without poses turn gravity into g sin(0.5 deg) = 86 mm/s^2 of horizontal
    acceleration (43 mm/s and 11 mm of drift). One exact attitude fix, with the position fix made
    worthless (10 m noise), removes 3/4 of the tilt (P_theta = (0.5 deg)^2 against the fix's
    (0.5 deg)^2 / 3) and, through the cross-covariance the drift built, the same share of the
    velocity and position errors; a separate position filter would keep them all."""
    est = Estimator(P, EstimatorConfig(mocap_position_std=10.0))
    est.reset(0.0, exp_so3(np.array([0.5 * DEG, 0.0, 0.0])), np.zeros(3), np.zeros(3), attitude_sigma_deg=0.5,
              gyro_bias_sigma_deg_s=1e-3, position_sigma=1e-4, velocity_sigma=1e-4)
    t = _static_run(est, 0.0, 1000, mocap=False)
    before = est.state()
    assert before.v0[1] == pytest.approx(-P.g * math.sin(0.5 * DEG) * 0.5, rel=0.02)
    est.on_imu(t, np.zeros(3), np.array([0.0, 0.0, P.g]))
    est.on_mocap(t, np.zeros(3), np.eye(3))
    after = est.state()
    tilt = rotation_angle(after.R0) / (0.5 * DEG)
    assert 0.2 < tilt < 0.3
    assert abs(after.v0[1]) < 0.3 * abs(before.v0[1]) and abs(after.x0[1]) < 0.3 * abs(before.x0[1])
    assert np.abs(after.v0 / before.v0[1])[[0, 2]].max() < 0.01  # only the roll's axis


# --- health ------------------------------------------------------------------------------------------


def _static_run(est: Estimator, t0: float, n: int, *, imu: bool = True, enc: bool = True, mocap: bool = True,
                R_meas: np.ndarray | None = None, x_meas: np.ndarray | None = None) -> float:
    """Feed n samples of a vehicle at rest (R0 = 1, x = 0) from t0; returns the next time."""
    f = np.array([0.0, 0.0, P.g])
    R0i = np.stack([np.eye(3)] * 3)
    z = np.zeros((3, 3))
    R_meas = np.eye(3) if R_meas is None else R_meas
    x_meas = np.zeros(3) if x_meas is None else x_meas
    t = t0
    for k in range(n):
        t = t0 + k * DT
        if imu:
            est.on_imu(t, np.zeros(3), f)
        if enc:
            est.on_encoders(t, R0i, z)
        if mocap and k % 20 == 0:
            est.on_mocap(t, x_meas, R_meas)
    return t + DT


def test_stale_sensors_raise_named_faults() -> None:
    cfg = EstimatorConfig()
    est = Estimator(P, cfg)
    est.reset(0.0, np.eye(3), np.zeros(3))
    t = _static_run(est, 0.0, 400)
    assert est.health().faults == Fault.NONE
    # IMU stops, encoders and poses go on: stale after imu_timeout_s (5 ms = 10 samples)
    t_last = t - DT
    t = _static_run(est, t, 9, imu=False)
    assert not est.health().faults & Fault.IMU_STALE
    t = _static_run(est, t, 3, imu=False)
    h = est.health()
    assert h.faults & Fault.IMU_STALE and h.stale and not h.diverged
    assert h.imu_age_s == pytest.approx(t - DT - t_last)
    assert est.state().faults & Fault.IMU_STALE
    t = _static_run(est, t, 1)  # it comes back
    assert not est.health().faults & Fault.IMU_STALE
    assert est.health().latched & Fault.IMU_STALE  # remembered
    # poses stop: stale after 0.1 s; the encoders: after 5 ms
    t = _static_run(est, t, 220, mocap=False)
    assert est.health().faults & Fault.MOCAP_STALE
    assert "MOCAP_STALE" in est.health().names
    t = _static_run(est, t, 20, enc=False)
    assert est.health().faults & Fault.ENCODER_STALE
    # nothing arrives at all: the caller's clock says so
    assert est.health(t + 0.5).faults & (Fault.IMU_STALE | Fault.ENCODER_STALE | Fault.MOCAP_STALE)


def test_persistent_attitude_innovation_raises_the_divergence_fault_and_restarts() -> None:
    cfg = EstimatorConfig()
    est = Estimator(P, cfg)
    est.reset(0.0, np.eye(3), np.zeros(3), attitude_sigma_deg=0.3)
    t = _static_run(est, 0.0, 2000)
    assert est.health().faults == Fault.NONE
    # the poses now say the vehicle is 20 deg off (a wrong marker set, or a diverged estimate)
    R_off = exp_so3(np.array([0.0, 1.0, 0.0]) * 20.0 * DEG)
    t = _static_run(est, t, 20 * (cfg.innovation_reject_limit - 1), R_meas=R_off)
    assert est.health().counters["attitude_gated"] == cfg.innovation_reject_limit - 1
    assert not est.health().faults & Fault.ATTITUDE_INNOVATION  # single outliers are only gated
    t = _static_run(est, t, 20, R_meas=R_off)
    h = est.health()
    assert h.faults & Fault.ATTITUDE_INNOVATION and h.diverged
    assert h.counters["attitude_reinit"] == 1
    assert rotation_angle(est.state().R0.T @ R_off) < 1.0 * DEG  # restarted from the pose
    # consistent poses again: the fault clears after innovation_reject_limit accepted updates
    t = _static_run(est, t, 20 * (cfg.innovation_reject_limit + 1), R_meas=R_off)
    h = est.health()
    assert not h.faults & Fault.ATTITUDE_INNOVATION
    assert h.latched & Fault.ATTITUDE_INNOVATION
    # without the restart the estimate stays put and the fault stays raised
    est2 = Estimator(P, EstimatorConfig(reinit_on_divergence=False))
    est2.reset(0.0, np.eye(3), np.zeros(3), attitude_sigma_deg=0.3)
    t = _static_run(est2, 0.0, 2000)
    t = _static_run(est2, t, 20 * 30, R_meas=R_off)
    assert est2.health().faults & Fault.ATTITUDE_INNOVATION
    assert rotation_angle(est2.state().R0) < 0.1 * DEG


def test_position_jump_raises_the_position_innovation_fault() -> None:
    est = Estimator(P)
    est.reset(0.0, np.eye(3), np.zeros(3), position_sigma=0.005, velocity_sigma=0.01)
    t = _static_run(est, 0.0, 2000)
    t = _static_run(est, t, 20 * 12, x_meas=np.array([0.5, 0.0, 0.0]))
    h = est.health()
    assert h.faults & Fault.POSITION_INNOVATION
    assert h.counters["position_gated"] >= 10 and h.counters["position_reinit"] == 1
    assert abs(est.state().x0[0] - 0.5) < 0.02


def test_invalid_samples_are_refused_and_flagged() -> None:
    est = Estimator(P)
    est.reset(0.0, np.eye(3), np.zeros(3))
    t = _static_run(est, 0.0, 100)
    before = est.state()
    est.on_imu(t, np.array([np.nan, 0.0, 0.0]), np.array([0.0, 0.0, P.g]))
    assert est.health().faults & Fault.IMU_INVALID
    est.on_imu(t, np.array([1e3, 0.0, 0.0]), np.array([0.0, 0.0, P.g]))  # beyond 2000 deg/s
    assert est.health().counters["imu_refused"] == 2
    after = est.state()
    np.testing.assert_array_equal(after.R0, before.R0)
    assert after.t == before.t
    est.on_imu(t - 0.1, np.zeros(3), np.array([0.0, 0.0, P.g]))  # out of order
    assert est.health().counters["imu_refused"] == 3
    est.on_mocap(t, np.zeros(3), 2.0 * np.eye(3))  # not a rotation
    assert est.health().faults & Fault.MOCAP_INVALID
    est.on_encoders(t, np.stack([np.eye(3)] * 3), np.full((3, 3), np.inf))
    assert est.health().faults & Fault.ENCODER_INVALID
    _static_run(est, t, 40)  # good samples clear the present faults
    h = est.health()
    assert h.faults == Fault.NONE
    assert h.latched & (Fault.IMU_INVALID | Fault.MOCAP_INVALID | Fault.ENCODER_INVALID)
    assert np.all(np.isfinite(est.state().R0))


def test_covariance_blow_up_and_nonfinite_state_are_faults() -> None:
    # a gyro far noisier than the filter can hold without poses: sigma passes the limit
    # (the tilt it allows is an acceleration error g theta that the joint filter carries into the
    # position covariance, 1.7 m/s^2 per 10 deg: the position limit is lifted so that the attitude
    # limit is the one tested)
    cfg = EstimatorConfig(gyro_arw_deg_sqrt_hr=600.0, init_accel_bias_sigma=1e-4,  # 10 deg/sqrt(s)
                          position_sigma_max=1e3)
    est = Estimator(P, cfg)
    est.reset(0.0, np.eye(3), np.zeros(3), attitude_sigma_deg=0.1, position_sigma=1e-3, velocity_sigma=1e-3)
    t = _static_run(est, 0.0, 2000, mocap=False)  # 1 s: sqrt(3) * 10 deg = 17 deg
    assert not est.health().faults & Fault.COVARIANCE
    t = _static_run(est, t, 6000, mocap=False)  # 4 s: 35 deg > 30 deg
    h = est.health()
    assert h.faults & Fault.COVARIANCE and h.diverged
    assert h.attitude_sigma_deg > cfg.attitude_sigma_max_deg
    # validated inputs cannot make the state non-finite, so corrupt it (a numerical failure):
    # the next IMU step reports it
    est2 = Estimator(P)
    est2.reset(0.0, np.eye(3), np.zeros(3))
    t = _static_run(est2, 0.0, 10)
    assert not est2.health().faults & Fault.NONFINITE
    est2._P[4, 4] = np.nan
    _static_run(est2, t, 1)
    assert est2.health().faults & Fault.NONFINITE and est2.health().diverged


def test_starts_from_the_first_pose_when_no_attitude_is_given() -> None:
    est = Estimator(P)
    est.reset(0.0)
    assert est.health().faults & Fault.NOT_INITIALISED
    R_true = exp_so3(np.array([0.3, -0.2, 1.0]))
    f = R_true.T @ np.array([0.0, 0.0, P.g])
    R0i = np.stack([np.eye(3)] * 3)
    for k in range(20):
        est.on_imu(k * DT, np.zeros(3), f)
        est.on_encoders(k * DT, R0i, np.zeros((3, 3)))
    assert est.state().faults & Fault.NOT_INITIALISED
    est.on_mocap(20 * DT, np.array([1.0, 2.0, 3.0]), R_true)
    s = est.state()
    assert not s.faults & Fault.NOT_INITIALISED
    assert rotation_angle(s.R0.T @ R_true) < 1e-12
    np.testing.assert_allclose(s.x0, [1.0, 2.0, 3.0])


def test_navigation_restarts_after_an_impact_the_imu_could_not_measure() -> None:
    """A fall the motion capture does not see (0.3 s of free fall, markers occluded), then an impact
    beyond the IMU's range (refused samples: its velocity change is never integrated), then rest at
    the pose it fell from: the estimate believes in a fall at ~3 m/s. The position fixes are gated,
    the divergence restarts the navigation states from the pose (velocity and accelerometer bias
    re-learned), and the estimate settles at the pose; the fault clears."""
    est = Estimator(P)
    est.reset(0.0, np.eye(3), np.zeros(3), position_sigma=0.005, velocity_sigma=0.01)
    t = _static_run(est, 0.0, 2000)
    R0i, z = np.stack([np.eye(3)] * 3), np.zeros((3, 3))
    for _ in range(600):  # free fall: zero specific force, no poses
        est.on_imu(t, np.zeros(3), np.zeros(3))
        est.on_encoders(t, R0i, z)
        t += DT
    for _ in range(20):  # the impact: beyond the accelerometer's range, refused
        est.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 1e4]))
        est.on_encoders(t, R0i, z)
        t += DT
    assert est.health().counters["imu_refused"] >= 20
    assert est.state().v0[2] < -2.5  # what the filter believes
    t = _static_run(est, t, 2 * 2000)  # at rest, poses back
    h, s = est.health(), est.state()
    assert h.counters["position_reinit"] >= 1 and h.latched & Fault.POSITION_INNOVATION
    assert not h.faults & Fault.POSITION_INNOVATION, h.counters
    assert np.linalg.norm(s.x0) < 0.005 and np.linalg.norm(s.v0) < 0.01, (s.x0, s.v0, h.counters)
    assert h.counters["position_reinit"] <= 3, h.counters


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_compiled_sample_step_equals_the_python_inputs_bit_for_bit(seed: int) -> None:
    """``Estimator.sample`` (one compiled call in the steady state, packed state) against
    ``on_imu`` + ``on_encoders`` + ``state`` on the same flight's sensor instants: the start, the TA
    observer's start on the first commands, motion-capture poses, a refused IMU sample, a refused
    encoder sample and a dropped instant. Every snapshot, counter and fault equal, bit for bit."""
    from flightstack.bus import InProcessBus
    from flightstack.estimator.packed import sample_step
    from flightstack.runtime import FlightStack, StackConfig
    from sim.node import PlantNode, PlantNodeConfig

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=seed))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=None))
    py, fast = Estimator(stack.vehicle_params), Estimator(stack.vehicle_params)
    rng = np.random.default_rng(seed)
    bad_imu, bad_enc, skip = (int(k) for k in rng.integers(2500, 5000, 3))
    compiled = 0
    for k in range(5200):
        b = node.bundle()
        cmd = stack.on_bundle(b)
        node.period(cmd)
        if k == skip:
            continue  # an instant that never arrives: both see the gap
        gyro, R0i = b.imu.gyro.copy(), b.encoders.R0i.copy()
        if k == bad_imu:
            gyro[1] = np.nan
        if k == bad_enc:
            R0i[2, 0, 0] = np.inf
        py.on_imu(b.t, gyro, b.imu.accel)
        py.on_encoders(b.t, R0i, b.encoders.angles)
        if b.mocap is not None:
            py.on_mocap(b.mocap.t, b.mocap.x, b.mocap.R)
        status = sample_step(fast._ws, b.t, gyro, b.imu.accel, R0i, b.encoders.angles, b.mocap is None)
        compiled += status == 0
        fast.finish_sample(status, b.t, gyro, b.imu.accel, R0i, b.encoders.angles, b.mocap)
        a, f = py.state(b.t), fast.snapshot()
        for name in ("t", "x0", "v0", "R0", "w0", "dw0", "dv0", "gyro_bias", "R0i", "w_rel", "accel_error",
                     "gimbal_angles", "gimbal_rates", "ta_torque_gain", "attitude_sigma_deg", "faults",
                     "w_rel_source"):
            assert np.array_equal(getattr(a, name), getattr(f, name)), (k, name)
        u = stack.chain.u_acting if stack.commander.armed else np.zeros((3, 3))
        py.on_command(b.t, u)
        fast.on_command(b.t, u)
    assert stack.commander.armed and fast.snapshot().w_rel_source == "model"
    assert compiled > 0.9 * 5200  # the kernel alone: all but the start, the poses and the bad samples
    assert py.counters == fast.counters
    assert py.counters["imu_refused"] == 1 and py.counters["encoder_refused"] == 1
    assert py.counters["mocap_used"] > 0
    assert py.health(b.t).latched == fast.health(b.t).latched
