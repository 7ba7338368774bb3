"""Sensor models of Section 5.1.2 with the defaults of docs/architecture.md (binding; figures configurable).

Frames (docs/frames.md): inertial East-North-Up with gravity -g E3; body 0 Right-Forward-Up.
The IMU sits at body 0's CM, axes along body 0; rotations are matrices, ``R0`` = ^I R_0, ``R[i]`` =
^I R_i, encoders report ^0 R_i = R0^T R_i.

Models
------
``ImuModel`` (2 kHz)
    gyro  ^0 w~_0 = ^0 w_0 + n_w + b_w,  d b_w / dt = n_b                                  (Eq. (45))
          n_w: white, sigma_w = N sqrt(rate), N = ARW 0.3 deg/sqrt(hr) in rad/sqrt(s);
          b_w: Wiener process, increment std sigma_b sqrt(dt) per sample with the density
          sigma_b = 2.5 deg/hr / sqrt(100 s), so the bias drifts 2.5 deg/hr (1 sigma) in 100 s.
    accel ^0 a~ = R0^T (dv0 + g E3) + n_a + b_a (specific force), n_a: white with density
          100 ug/sqrt(Hz), sigma_a = density sqrt(rate); b_a: Wiener, 20 ug (1 sigma) over 100 s.
          1 ug = 9.80665e-6 m/s^2.
    Both biases start at zero by default (a Wiener process starts at 0; the flight stack is not
    handed the turn-on bias the real ADIS16477 would have); ``random_initial_bias=True`` draws them
    from the 100 s drift distribution instead.
``EncoderModel`` (2 kHz)
    ^0 R_i through ``flightstack.model.gimbal_angles`` -> + homing offset (constant per run and per
    axis, N(0, 0.087 deg), the paper's sigma_R_i) -> quantised to 2 pi / 4096 (rounded to the
    nearest count, i.e. an unbiased mid-tread quantiser) -> ``gimbal_rotation``.
``attitude_noise``
    Eq. (45) with Eq. (A19): R~ = exp(n, t) R, t a uniformly random unit axis, n ~ N(0, sigma):
    sigma is the RMS of the total rotation angle. Body 0's estimate model: sigma_R0 = 0.1582 deg.
``MocapModel`` (100 Hz)
    x0 + N(0, 5 mm) per axis and attitude_noise(R0, 0.5 deg).

Randomness: every model draws from its own ``numpy.random.Generator`` (a seed or a Generator is
accepted) in a fixed order, pre-drawn in blocks of standard normals; ``SensorSuite(seed)`` spawns
one independent child stream per model from ``numpy.random.SeedSequence(seed)``, so a run repeats
exactly and switching one sensor off leaves the others' streams unchanged.

Cost: ``SensorSuite.sample`` runs all models of an instant in one compiled call (``sample_into``)
on the suite's own arrays, and ``sim.plant.Plant`` makes that call inside its stepping kernel; a
sample's arrays are views of one row of a block of samples (no other sample shares the row), so
no array is allocated or boxed per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from flightstack.model import (
    VehicleParams,
    gimbal_angles_in_frame,
    gimbal_frame,
    gimbal_rotation_in_frame,
)

__all__ = [
    "DEG",
    "UG",
    "ImuConfig",
    "EncoderConfig",
    "MocapConfig",
    "ImuModel",
    "EncoderModel",
    "MocapModel",
    "attitude_noise",
    "SensorSample",
    "SensorSuite",
    "SIGMA_R0_DEG",
]

DEG = math.pi / 180.0
"""One degree [rad]."""
UG = 9.80665e-6
"""One micro-g [m/s^2]."""
SIGMA_R0_DEG = 0.1582
"""The paper's body-0 attitude-estimate noise, RMS total angle [deg] (Section 5.1.2)."""

SeedLike = int | np.random.Generator | np.random.SeedSequence | None

_BLOCK = 2048  # samples of standard normals drawn at once


def _as_generator(rng: SeedLike) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


class _NormalBlock:
    """Standard normals of a fixed width per sample, drawn from ``rng`` in blocks (fixed order).

    ``buf`` (_BLOCK, width) is the current block, ``cursor[0]`` its next unused row. The stream is
    the same however its rows are taken: one row at a time, n at once, or by a compiled sampler
    the block is bound to (``bind``), which advances the cursor itself and calls ``refill`` when
    it runs out; a bound block is refilled in place (the sampler's view stays valid) and as soon
    as it is used up, so a row is always there.
    """

    __slots__ = ("_rng", "_width", "buf", "cursor", "_eager")

    def __init__(self, rng: np.random.Generator, width: int) -> None:
        self._rng = rng
        self._width = width
        self.buf = np.empty((0, width))  # drawn on first use: rng may be the caller's own Generator
        self.cursor = np.zeros(1, dtype=np.int64)
        self._eager = False

    def bind(self, cell: np.ndarray, buf: np.ndarray) -> None:
        """Keep the cursor in ``cell`` ((1,) int64) and the block in ``buf`` ((_BLOCK, width),
        C-contiguous), views of a compiled sampler's arrays, from now on, with a row always ready
        (for a private ``rng`` only: it draws blocks ahead of need)."""
        if self.buf.shape[0]:
            buf[:] = self.buf
            cell[0] = self.cursor[0]
        else:
            cell[0] = buf.shape[0]  # nothing drawn yet: the refill below draws the first block
        self.buf, self.cursor, self._eager = buf, cell, True
        self.refill()

    def refill(self) -> None:
        """Draw the next block if the current one is used up."""
        if self.cursor[0] >= self.buf.shape[0]:
            if not self._eager:  # a new array: rows handed out earlier keep their values
                self.buf = np.empty((_BLOCK, self._width))
            self._rng.standard_normal(out=self.buf)
            self.cursor[0] = 0

    def next(self) -> np.ndarray:
        self.refill()
        k = int(self.cursor[0])
        self.cursor[0] = k + 1
        row = self.buf[k]
        if self._eager and k + 1 >= self.buf.shape[0]:
            row = row.copy()  # the refill overwrites buf in place
            self.refill()
        return row

    def take(self, n: int) -> np.ndarray:
        """(n, width): the next n rows, exactly what n calls of ``next`` would give."""
        out = np.empty((n, self._width))
        j = 0
        while j < n:
            self.refill()
            k = int(self.cursor[0])
            m = min(n - j, self.buf.shape[0] - k)
            out[j : j + m] = self.buf[k : k + m]
            self.cursor[0] = k + m
            j += m
        if self._eager:
            self.refill()
        return out


# --- configuration ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuConfig:
    """IMU figures (docs/architecture.md; the ADIS16477 of Section 5.1.2), in datasheet units.

    rate                        sample rate [Hz]
    gyro_arw_deg_sqrt_hr        gyro angular random walk N [deg/sqrt(hr)]
    gyro_bias_deg_hr            gyro bias drift, 1 sigma after ``bias_horizon_s`` [deg/hr]
    accel_noise_ug_sqrt_hz      accelerometer white-noise density [ug/sqrt(Hz)]
    accel_bias_ug               accelerometer bias drift, 1 sigma after ``bias_horizon_s`` [ug]
    bias_horizon_s              the horizon the two drift figures refer to [s]
    random_initial_bias         draw the initial biases from the drift at the horizon (else zero)
    """

    rate: float = 2000.0
    gyro_arw_deg_sqrt_hr: float = 0.3
    gyro_bias_deg_hr: float = 2.5
    accel_noise_ug_sqrt_hz: float = 100.0
    accel_bias_ug: float = 20.0
    bias_horizon_s: float = 100.0
    random_initial_bias: bool = False

    def __post_init__(self) -> None:
        if not self.rate > 0.0:
            raise ValueError(f"rate: must be positive, got {self.rate}")
        if not self.bias_horizon_s > 0.0:
            raise ValueError(f"bias_horizon_s: must be positive, got {self.bias_horizon_s}")
        for name in ("gyro_arw_deg_sqrt_hr", "gyro_bias_deg_hr", "accel_noise_ug_sqrt_hz", "accel_bias_ug"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and non-negative, got {value}")

    @property
    def gyro_sigma(self) -> float:
        """Gyro white noise per sample [rad/s]: N [rad/sqrt(s)] * sqrt(rate)."""
        arw = self.gyro_arw_deg_sqrt_hr * DEG / 60.0  # deg/sqrt(hr) -> rad/sqrt(s): sqrt(3600 s) = 60
        return arw * math.sqrt(self.rate)

    @property
    def gyro_bias_density(self) -> float:
        """sigma_b of Eq. (45) [rad/s/sqrt(s)]: drift / sqrt(horizon)."""
        return self.gyro_bias_deg_hr * DEG / 3600.0 / math.sqrt(self.bias_horizon_s)

    @property
    def gyro_bias_step(self) -> float:
        """Std of one sample's gyro bias increment [rad/s]: sigma_b sqrt(1 / rate)."""
        return self.gyro_bias_density / math.sqrt(self.rate)

    @property
    def accel_sigma(self) -> float:
        """Accelerometer white noise per sample [m/s^2]: density * sqrt(rate)."""
        return self.accel_noise_ug_sqrt_hz * UG * math.sqrt(self.rate)

    @property
    def accel_bias_density(self) -> float:
        """Accelerometer bias random-walk density [m/s^2/sqrt(s)]."""
        return self.accel_bias_ug * UG / math.sqrt(self.bias_horizon_s)

    @property
    def accel_bias_step(self) -> float:
        """Std of one sample's accelerometer bias increment [m/s^2]."""
        return self.accel_bias_density / math.sqrt(self.rate)


@dataclass(frozen=True)
class EncoderConfig:
    """TA encoders (docs/architecture.md): sampled with the IMU (2 kHz).

    counts_per_rev          quantisation of each of the three angles [counts/rev]; 0: none
    homing_offset_std_deg   std of the constant per-run, per-axis homing offset [deg] (sigma_R_i)
    """

    counts_per_rev: int = 4096
    homing_offset_std_deg: float = 0.087

    def __post_init__(self) -> None:
        if self.counts_per_rev < 0:
            raise ValueError(f"counts_per_rev: must be non-negative, got {self.counts_per_rev}")
        if not (math.isfinite(self.homing_offset_std_deg) and self.homing_offset_std_deg >= 0.0):
            raise ValueError(f"homing_offset_std_deg: must be non-negative, got {self.homing_offset_std_deg}")

    @property
    def quantum(self) -> float:
        """One count [rad] (0 when not quantised)."""
        return 2.0 * math.pi / self.counts_per_rev if self.counts_per_rev else 0.0


@dataclass(frozen=True)
class MocapConfig:
    """Raw motion-capture pose sensor (docs/architecture.md).

    rate               pose rate [Hz]
    position_std       per-axis position noise [m]
    attitude_std_deg   RMS total attitude-error angle [deg] (the attitude_noise model)
    """

    rate: float = 100.0
    position_std: float = 0.005
    attitude_std_deg: float = 0.5

    def __post_init__(self) -> None:
        if not self.rate > 0.0:
            raise ValueError(f"rate: must be positive, got {self.rate}")
        if not (self.position_std >= 0.0 and self.attitude_std_deg >= 0.0):
            raise ValueError("position_std, attitude_std_deg: must be non-negative")


# --- kernels (scalar loops: numba's small matmuls and temporaries cost more: docs/measured.md) ------
# Each model writes into arrays it is given (``*_into``); the ``*_kernel`` forms allocate them.


@njit(cache=True)
def _imu_into(R0, w0, dv0, z, p, bias, gyro, accel):
    """One IMU sample, Eq. (45), into gyro (3,), accel (3,); z (12,) standard normals [gyro noise,
    accel noise, gyro bias step, accel bias step], p (5,) [g, sigma_gyro, gyro bias step,
    sigma_accel, accel bias step].

    Measures with the current biases bias (6,) = [b_gyro, b_accel] and then advances them in place.
    """
    f0 = dv0[0]
    f1 = dv0[1]
    f2 = dv0[2] + p[0]  # specific force dv0 + g E3, inertial
    for k in range(3):
        gyro[k] = w0[k] + p[1] * z[k] + bias[k]
        # R0^T f: column k of R0 dotted with f
        accel[k] = R0[0, k] * f0 + R0[1, k] * f1 + R0[2, k] * f2 + p[3] * z[3 + k] + bias[3 + k]
        bias[k] += p[2] * z[6 + k]  # Wiener bias: d b / dt = n_b
        bias[3 + k] += p[4] * z[9 + k]


@njit(cache=True)
def _imu_kernel(R0, w0, dv0, z, p, bias):
    """``_imu_into`` returning (gyro (3,), accel (3,))."""
    gyro = np.empty(3)
    accel = np.empty(3)
    _imu_into(R0, w0, dv0, z, p, bias, gyro, accel)
    return gyro, accel


@njit(cache=True)
def _encoder_into(Gs, R0, R, offsets, quantum, exact, out, ang):
    """^0R_i into out (3, 3, 3) and the reported angles into ang (3, 3), through offset and
    quantisation.

    Gs (3, 3, 3): ``gimbal_frame`` of each leg. exact: report R0^T R_i itself (the ideal encoder).
    """
    R0i = np.empty((3, 3))
    for i in range(3):
        for a in range(3):
            for b in range(3):
                R0i[a, b] = R0[0, a] * R[i, 0, b] + R0[1, a] * R[i, 1, b] + R0[2, a] * R[i, 2, b]
        th = gimbal_angles_in_frame(Gs[i], R0i)
        if exact:
            out[i] = R0i
            ang[i] = th
            continue
        for j in range(3):
            x = th[j] + offsets[i, j]
            if quantum > 0.0:
                x = np.round(x / quantum) * quantum
            ang[i, j] = x
        out[i] = gimbal_rotation_in_frame(Gs[i], ang[i])


@njit(cache=True)
def _encoder_kernel(Gs, R0, R, offsets, quantum, exact):
    """``_encoder_into`` returning (^0R_i (3, 3, 3), angles (3, 3))."""
    out = np.empty((3, 3, 3))
    ang = np.empty((3, 3))
    _encoder_into(Gs, R0, R, offsets, quantum, exact, out, ang)
    return out, ang


@njit(cache=True)
def _attitude_noise_into(R, sigma, z, out):
    """Eq. (45) into out (3, 3): exp(n, t) R with t = z[:3] / |z[:3]| (uniform on S^2) and
    n = sigma z[3].

    exp(n, t) by Eq. (A19), written out: 1 + S(t) sin n + S(t)^2 (1 - cos n), S(t)^2 = t t^T - 1.
    """
    nz = np.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
    if nz == 0.0 or sigma == 0.0:
        out[:, :] = R
        return
    t0 = z[0] / nz
    t1 = z[1] / nz
    t2 = z[2] / nz
    n = sigma * z[3]
    s = np.sin(n)
    c = np.cos(n)
    v = 1.0 - c
    E = np.empty((3, 3))
    E[0, 0] = c + v * t0 * t0
    E[0, 1] = v * t0 * t1 - s * t2
    E[0, 2] = v * t0 * t2 + s * t1
    E[1, 0] = v * t1 * t0 + s * t2
    E[1, 1] = c + v * t1 * t1
    E[1, 2] = v * t1 * t2 - s * t0
    E[2, 0] = v * t2 * t0 - s * t1
    E[2, 1] = v * t2 * t1 + s * t0
    E[2, 2] = c + v * t2 * t2
    for a in range(3):
        for b in range(3):
            out[a, b] = E[a, 0] * R[0, b] + E[a, 1] * R[1, b] + E[a, 2] * R[2, b]


@njit(cache=True)
def _attitude_noise_kernel(R, sigma, z):
    """``_attitude_noise_into`` returning a new (3, 3)."""
    out = np.empty((3, 3))
    _attitude_noise_into(R, sigma, z, out)
    return out


@njit(cache=True)
def _suite_into(R0, w0, dv0, R, z_imu, z_att, p, bias, Gs, offsets, gyro, accel, enc, ang, R0_est):
    """The per-sample models of ``SensorSuite.sample`` into gyro (3,), accel (3,), enc (3, 3, 3),
    ang (3, 3), R0_est (3, 3); a sensor that is off gets zeros.

    p (12,) = [g, sigma_gyro, gyro bias step, sigma_accel, accel bias step, quantum, sigma_R0,
    exact, do_imu, do_encoders, do_attitude, unused].
    """
    if p[8] != 0.0:
        _imu_into(R0, w0, dv0, z_imu, p[:5], bias, gyro, accel)
    else:
        gyro[:] = 0.0
        accel[:] = 0.0
    if p[9] != 0.0:
        _encoder_into(Gs, R0, R, offsets, p[5], p[7] != 0.0, enc, ang)
    else:
        enc[:] = 0.0
        ang[:] = 0.0
    if p[10] != 0.0:
        _attitude_noise_into(R0, p[6], z_att, R0_est)
    else:
        R0_est[:] = 0.0


@njit(cache=True)
def _suite_kernel(R0, w0, dv0, R, z_imu, z_att, p, bias, Gs, offsets):
    """``_suite_into`` returning (gyro, accel, enc, ang, R0_est) (the fast loop's form)."""
    gyro, accel = np.empty(3), np.empty(3)
    enc, ang, R0_est = np.empty((3, 3, 3)), np.empty((3, 3)), np.empty((3, 3))
    _suite_into(R0, w0, dv0, R, z_imu, z_att, p, bias, Gs, offsets, gyro, accel, enc, ang, R0_est)
    return gyro, accel, enc, ang, R0_est


@njit(cache=True)
def _mocap_into(x0, R0, z, std, sigma_R, ideal, x_out, R_out):
    """One motion-capture pose into x_out (3,), R_out (3, 3): x0 + std z[:3] and
    attitude_noise(R0, sigma_R) with z[3:] (z (7,) standard normals); ideal: the true pose."""
    if ideal:
        x_out[:] = x0
        R_out[:, :] = R0
        return
    for k in range(3):
        x_out[k] = x0[k] + std * z[k]
    _attitude_noise_into(R0, sigma_R, z[3:], R_out)


@njit(cache=True)
def _pose_due(t, sample_period, rate):
    """True at the sensor instant t [s] whose window (t - 3/4 T, t + 1/4 T] holds a pose instant
    k / rate (T = sample_period)."""
    hi = math.floor((t + 0.25 * sample_period) * rate)
    lo = math.floor((t - 0.75 * sample_period) * rate)
    return hi > lo


# SensorSuite's compiled sampler (``sample_into``) works on four arrays, laid out so that every
# model gets its arrays as views without a reshape (a reshape costs numba time: docs/measured.md):
# state (float64): p (12) | bias (6) | take (3) | mocap (5) | the IMU's, the attitude model's and
#     the mocap's normals (_BLOCK x 12, x 4, x 7); take = [IMU normals, attitude normals, poses]
#     (0/1; a stream not taken reads its first row, zeros); mocap = [sample period, pose rate,
#     position std, sigma_R, ideal]
# geom (4, 3, 3): the gimbal frames of the encoders (0-2) and their homing offsets (3)
# cursor (int64): [next IMU normal row, next attitude normal row, next sample row, next mocap row]
# block (_SAMPLE_BLOCK, 7, 3, 3), a sample per row: R0_est | encoders (3) | encoder angles |
#     [gyro, accel, mocap x] | mocap R
_S_P, _S_BIAS, _S_TAKE, _S_MOCAP, _S_Z_IMU = 0, 12, 18, 21, 26
_S_Z_ATT = _S_Z_IMU + 12 * _BLOCK
_S_Z_MOCAP = _S_Z_ATT + 4 * _BLOCK
_S_LEN = _S_Z_MOCAP + 7 * _BLOCK
_SAMPLE_BLOCK = 128  # sample rows allocated at once (samples are views of their block's row)
# sample_into's flags: what is now used up, and whether the row holds a pose
REFILL_IMU, REFILL_ATT, REFILL_BLOCK, REFILL_MOCAP, HAS_POSE = 1, 2, 4, 8, 16
_REFILL_ANY = REFILL_IMU | REFILL_ATT | REFILL_BLOCK | REFILL_MOCAP


@njit(cache=True)
def sample_into(R0, w0, dv0, R, x0, t, state, geom, cursor, block):
    """One ``SensorSuite`` sample at the sensor instant t [s] of the truth (R0 (3, 3), w0 (3,),
    dv0 (3,), R (3, 3, 3), x0 (3,)) into the next row of ``block``, the normals taken at the
    cursor (the layouts above).

    Returns (flags: REFILL_* for what is now used up, HAS_POSE; the row written).
    """
    row = cursor[2]
    ki = cursor[0]
    ka = cursor[1]
    out = block[row]
    zi = _S_Z_IMU + 12 * ki
    za = _S_Z_ATT + 4 * ka
    _suite_into(R0, w0, dv0, R, state[zi : zi + 12], state[za : za + 4], state[_S_P:_S_BIAS],
                state[_S_BIAS:_S_TAKE], geom[0:3], geom[3], out[5, 0], out[5, 1], out[1:4], out[4], out[0])
    flags = 0
    if state[_S_TAKE] != 0.0:
        cursor[0] = ki + 1
        if ki + 1 >= _BLOCK:
            flags |= REFILL_IMU
    if state[_S_TAKE + 1] != 0.0:
        cursor[1] = ka + 1
        if ka + 1 >= _BLOCK:
            flags |= REFILL_ATT
    m = _S_MOCAP
    if state[_S_TAKE + 2] != 0.0 and _pose_due(t, state[m], state[m + 1]):
        flags |= HAS_POSE
        km = cursor[3]
        ideal = state[m + 4] != 0.0
        zm = _S_Z_MOCAP + 7 * km
        _mocap_into(x0, R0, state[zm : zm + 7], state[m + 2], state[m + 3], ideal, out[5, 2], out[6])
        if not ideal:
            cursor[3] = km + 1
            if km + 1 >= _BLOCK:
                flags |= REFILL_MOCAP
    cursor[2] = row + 1
    if row + 1 >= block.shape[0]:
        flags |= REFILL_BLOCK
    return flags, row


@njit(cache=True)
def _attitude_noise_many(R, sigma, z):
    out = np.empty_like(R)
    for k in range(R.shape[0]):
        _attitude_noise_into(R[k], sigma, z[k], out[k])
    return out


def attitude_noise(R: np.ndarray, sigma: float, rng: SeedLike) -> np.ndarray:
    """The paper's attitude-measurement model, Eq. (45) with Eq. (A19).

    Parameters
    ----------
    R : (3, 3) or (n, 3, 3) true attitude(s) ^I R.
    sigma : std of the rotation angle n ~ N(0, sigma) [rad]; the RMS of the total error angle.
    rng : Generator or seed; draws 4 standard normals per matrix (axis 3, angle 1).

    Returns
    -------
    (3, 3) or (n, 3, 3): exp(n, t) R with t a uniformly random unit axis (inertial frame).
    """
    gen = _as_generator(rng)
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        return _attitude_noise_kernel(R, float(sigma), gen.standard_normal(4))
    return _attitude_noise_many(R, float(sigma), gen.standard_normal((R.shape[0], 4)))


# --- models -----------------------------------------------------------------------------------------


class ImuModel:
    """Gyro and accelerometer of body 0 (Eq. (45)), one sample per ``measure`` call at ``config.rate``.

    Parameters
    ----------
    config : ImuConfig
    rng : Generator or seed.
    g : gravity [m/s^2] of the truth model (VehicleParams.g).
    ideal : no noise and no bias (the paper's ``--ideal`` runs).
    """

    def __init__(
        self, config: ImuConfig | None = None, rng: SeedLike = None, g: float = 9.8, ideal: bool = False
    ) -> None:
        self.config = config if config is not None else ImuConfig()
        self.g = float(g)
        self.ideal = bool(ideal)
        self.dt = 1.0 / self.config.rate
        c = self.config
        # kernel parameters p (5,) = [g, sigma_gyro, gyro bias step, sigma_accel, accel bias step]
        self._p = np.array([self.g, c.gyro_sigma, c.gyro_bias_step, c.accel_sigma, c.accel_bias_step])
        self._rng = _as_generator(rng)
        self._bias = np.zeros(6)  # [gyro bias [rad/s], accel bias [m/s^2]], body-0 frame
        if not ideal and c.random_initial_bias:
            horizon = math.sqrt(c.bias_horizon_s)
            z = self._rng.standard_normal(6)
            self._bias[:3] = z[:3] * c.gyro_bias_density * horizon
            self._bias[3:] = z[3:] * c.accel_bias_density * horizon
        self._normals = _NormalBlock(self._rng, 12)
        self._zeros = np.zeros(12)

    @property
    def gyro_bias(self) -> np.ndarray:
        """Current gyro bias (3,) [rad/s], body-0 frame (the one the next sample carries)."""
        return self._bias[:3].copy()

    @property
    def accel_bias(self) -> np.ndarray:
        """Current accelerometer bias (3,) [m/s^2], body-0 frame."""
        return self._bias[3:].copy()

    def measure(self, R0: np.ndarray, w0: np.ndarray, dv0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample: (gyro (3,) [rad/s], accel (3,) [m/s^2]), body-0 frame.

        R0 (3, 3) ^I R_0; w0 (3,) ^0 omega_0 [rad/s]; dv0 (3,) inertial acceleration of body 0's CM
        [m/s^2]. The accelerometer reads the specific force R0^T (dv0 + g E3).
        """
        z = self._zeros if self.ideal else self._normals.next()
        return _imu_kernel(R0, w0, dv0, z, self._p, self._bias)


class EncoderModel:
    """TA encoders: ^0 R_i through gimbal angles, homing offset and quantisation (docs/architecture.md).

    Parameters
    ----------
    r : (3, 3) legs ^0 r_i [m] (truth), which fix each gimbal's axes.
    config : EncoderConfig
    rng : Generator or seed; the homing offsets (3, 3) are drawn once, at construction.
    ideal : no offset, no quantisation: reports R0^T R_i exactly.
    """

    def __init__(
        self,
        r: np.ndarray | None = None,
        config: EncoderConfig | None = None,
        rng: SeedLike = None,
        ideal: bool = False,
    ) -> None:
        self.config = config if config is not None else EncoderConfig()
        self.r = np.array(VehicleParams().r if r is None else r, dtype=float)
        if self.r.shape != (3, 3):
            raise ValueError(f"r: expected shape (3, 3), got {self.r.shape}")
        self.ideal = bool(ideal)
        self.frames = np.stack([gimbal_frame(self.r[i]) for i in range(3)])  # (3, 3, 3) G_i
        gen = _as_generator(rng)
        if ideal:
            self.offsets = np.zeros((3, 3))
            self.quantum = 0.0
        else:
            # row i: TA i's [outer, inner, spin] offsets [rad]
            self.offsets = gen.standard_normal((3, 3)) * self.config.homing_offset_std_deg * DEG
            self.quantum = self.config.quantum

    def measure(self, R0: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(^0R_i (3, 3, 3), angles (3, 3)) from R0 (3, 3) ^I R_0 and R (3, 3, 3) ^I R_i.

        angles[i] = reported [theta_outer, theta_inner, psi_spin] of TA i [rad]
        (``flightstack.model.gimbal_angles``), multiples of ``quantum`` unless ideal.
        """
        return _encoder_kernel(self.frames, R0, R, self.offsets, self.quantum, self.ideal)


class MocapModel:
    """Motion-capture pose: x0 + N(0, position_std) per axis, attitude_noise(R0, attitude_std).

    Parameters
    ----------
    config : MocapConfig
    rng : Generator or seed; 7 standard normals per pose (position 3, then axis 3 and angle 1).
    ideal : the true pose.
    """

    def __init__(self, config: MocapConfig | None = None, rng: SeedLike = None, ideal: bool = False) -> None:
        self.config = config if config is not None else MocapConfig()
        self.ideal = bool(ideal)
        self._normals = _NormalBlock(_as_generator(rng), 7)
        self._sigma_R = self.config.attitude_std_deg * DEG
        self._zeros7 = np.zeros(7)

    def measure(self, x0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (3,) [m] inertial, R (3, 3) ^I R_0 measured)."""
        x, R = np.empty(3), np.empty((3, 3))
        z = self._zeros7 if self.ideal else self._normals.next()
        _mocap_into(np.asarray(x0, dtype=float), np.asarray(R0, dtype=float), z, self.config.position_std,
                    self._sigma_R, self.ideal, x, R)
        return x, R

    def is_due(self, t: float, sample_period: float) -> bool:
        """True at the sensor instant t [s] whose window (t - 3/4 T, t + 1/4 T] holds a pose instant.

        Pose instants are k / rate (k = 0, 1, ...); T is the sampling period of the caller
        (2 kHz: every 20th sample, t = 0 included). Stateless: depends on t only.
        """
        return bool(_pose_due(float(t), float(sample_period), float(self.config.rate)))


# --- the suite the plant samples --------------------------------------------------------------------


@dataclass(slots=True)
class SensorSample:
    """One 2 kHz sensor instant.

    t               simulated time [s]
    gyro            (3,) ^0 omega~_0 [rad/s], body-0 frame (None if no IMU)
    accel           (3,) specific force [m/s^2], body-0 frame (None if no IMU)
    encoders        (3, 3, 3) measured ^0 R_i (None if no encoders)
    encoder_angles  (3, 3) reported [theta_outer, theta_inner, psi_spin] of each TA [rad]
    R0_est          (3, 3) the paper's attitude-estimate model of ^I R_0 (None if off)
    mocap           (x (3,) [m] inertial, R (3, 3) ^I R_0) when a pose is due, else None
    """

    t: float
    gyro: np.ndarray | None
    accel: np.ndarray | None
    encoders: np.ndarray | None
    encoder_angles: np.ndarray | None
    R0_est: np.ndarray | None
    mocap: tuple[np.ndarray, np.ndarray] | None


class SensorSuite:
    """All sensors of the plant, sampled at every sensor instant (the IMU rate, 2 kHz).

    Parameters
    ----------
    seed : int, SeedSequence, Generator or None; one independent child stream per model is
        spawned from it (IMU, encoders, attitude-estimate model, mocap), so equal seeds give equal
        streams.
    params : truth VehicleParams (legs r for the encoders, g for the accelerometer); Table 1 if None.
    imu, encoders, mocap : configurations; None switches that sensor off (its fields are None).
    attitude_model : produce ``R0_est`` with the paper's model at ``attitude_sigma_deg``.
    attitude_sigma_deg : sigma_R0 [deg] (0.1582, Section 5.1.2).
    ideal : no noise, bias, offset or quantisation anywhere (the paper's ``--ideal`` runs).

    Attributes
    ----------
    rate : sensor instants per second [Hz], the IMU rate (2000); ``sample`` is called at each.
    sample_period : 1 / rate [s].
    """

    def __init__(
        self,
        seed: SeedLike = None,
        *,
        params: VehicleParams | None = None,
        imu: ImuConfig | None = ImuConfig(),  # noqa: B008 (frozen dataclass)
        encoders: EncoderConfig | None = EncoderConfig(),  # noqa: B008
        mocap: MocapConfig | None = MocapConfig(),  # noqa: B008
        attitude_model: bool = True,
        attitude_sigma_deg: float = SIGMA_R0_DEG,
        ideal: bool = False,
    ) -> None:
        params = params if params is not None else VehicleParams()
        if isinstance(seed, np.random.Generator):
            gens = seed.spawn(4)
        else:
            ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
            gens = [np.random.default_rng(s) for s in ss.spawn(4)]
        self.ideal = bool(ideal)
        self.imu = ImuModel(imu, gens[0], g=params.g, ideal=ideal) if imu is not None else None
        self.encoders = (
            EncoderModel(params.r, encoders, gens[1], ideal=ideal) if encoders is not None else None
        )
        self.mocap = MocapModel(mocap, gens[3], ideal=ideal) if mocap is not None else None
        self.attitude_model = bool(attitude_model)
        self.attitude_sigma = 0.0 if ideal else attitude_sigma_deg * DEG
        self._att_normals = _NormalBlock(gens[2], 4)
        self.sample_period = self.imu.dt if self.imu is not None else 1.0 / ImuConfig().rate
        self.rate = 1.0 / self.sample_period  # sensor instants per second [Hz] (the IMU rate)
        # the sampler's arrays (layouts at _S_*); the models' bias, frames, offsets and normal
        # streams are rebound to views of them, so either way of sampling advances the same state
        st = np.zeros(_S_LEN)
        self._state = st
        self._geom = np.zeros((4, 3, 3))
        self._cursor = np.zeros(4, dtype=np.int64)
        self._p = st[_S_P:_S_BIAS]
        self._bias = st[_S_BIAS:_S_TAKE]
        self._frames, self._offsets = self._geom[0:3], self._geom[3]
        if self.imu is not None:
            self._p[:5] = self.imu._p
            self._bias[:] = self.imu._bias
            self.imu._bias = self._bias
            self._p[8] = 1.0
        if self.encoders is not None:
            self._frames[:] = self.encoders.frames
            self._offsets[:] = self.encoders.offsets
            self.encoders.frames, self.encoders.offsets = self._frames, self._offsets
            self._p[5] = self.encoders.quantum
            self._p[9] = 1.0
        self._p[6] = self.attitude_sigma
        self._p[7] = 1.0 if self.ideal else 0.0
        self._p[10] = 1.0 if self.attitude_model else 0.0
        self._imu_normals = self.imu._normals if self.imu is not None and not self.ideal else None
        self._draw_att = self.attitude_model and not self.ideal
        if self.mocap is not None:
            c = self.mocap.config
            st[_S_MOCAP : _S_MOCAP + 5] = (self.sample_period, c.rate, c.position_std, self.mocap._sigma_R,
                                          self.mocap.ideal)
            st[_S_TAKE + 2] = 1.0
        # the suite's streams are its own, so drawing their blocks ahead of need changes nothing in them
        mocap = self.mocap._normals if self.mocap is not None and not self.mocap.ideal else None
        att = self._att_normals if self._draw_att else None
        self._streams = ((REFILL_IMU, self._imu_normals), (REFILL_ATT, att), (REFILL_MOCAP, mocap))
        for nb, width, at, cell in ((self._imu_normals, 12, _S_Z_IMU, 0), (att, 4, _S_Z_ATT, 1),
                                    (mocap, 7, _S_Z_MOCAP, 3)):
            if nb is not None:
                nb.bind(self._cursor[cell : cell + 1], st[at : at + width * _BLOCK].reshape(_BLOCK, width))
        st[_S_TAKE] = self._imu_normals is not None
        st[_S_TAKE + 1] = self._draw_att
        self._new_block()

    def _new_block(self) -> None:
        """Rows for the next _SAMPLE_BLOCK samples and their SensorSample objects, made at once (their
        arrays are views of the rows, None for a sensor that is off; ``finish`` sets t and mocap)."""
        block = np.empty((_SAMPLE_BLOCK, 7, 3, 3))
        self._cursor[2] = 0
        self._block = block
        nones = [None] * _SAMPLE_BLOCK
        fields = (
            list(block[:, 5, 0]) if self.imu is not None else nones,
            list(block[:, 5, 1]) if self.imu is not None else nones,
            list(block[:, 1:4]) if self.encoders is not None else nones,
            list(block[:, 4]) if self.encoders is not None else nones,
            list(block[:, 0]) if self.attitude_model else nones,
        )
        self._samples = [SensorSample(0.0, *row, None) for row in zip(*fields, strict=True)]
        self.sampler_args = (self._state, self._geom, self._cursor, block)

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Normals of the next n samples, (z_imu (n, 12), z_att (n, 4)), from the same streams and in
        the same order as n calls of ``sample`` (for compiled loops that sample in a batch; the
        motion-capture stream is not drawn)."""
        z_imu = self._imu_normals.take(n) if self._imu_normals is not None else np.zeros((n, 12))
        z_att = self._att_normals.take(n) if self._draw_att else np.zeros((n, 4))
        return z_imu, z_att

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, bias, frames, offsets) of ``_suite_kernel`` (bias is the live state, advanced in place)."""
        return self._p, self._bias, self._frames, self._offsets

    def sample(
        self,
        t: float,
        x0: np.ndarray,
        v0: np.ndarray,
        R0: np.ndarray,
        w0: np.ndarray,
        R: np.ndarray,
        w: np.ndarray,
        dv0: np.ndarray,
    ) -> SensorSample:
        """Measure the truth state at the sensor instant ``t`` [s].

        x0 (3,) [m], v0 (3,) [m/s] inertial; R0 (3, 3) ^I R_0; w0 (3,) ^0 omega_0 [rad/s];
        R (3, 3, 3) ^I R_i; w (3, 3) ^i omega_i [rad/s]; dv0 (3,) inertial acceleration of body 0's
        CM [m/s^2]. Call once per sensor instant, in time order (biases advance per call).
        The arrays of a sample are its own (views of a row no other sample shares).
        """
        flags, row = sample_into(R0, w0, dv0, R, x0, float(t), *self.sampler_args)
        return self.finish(t, flags, row)

    def finish(self, t: float, flags: int, row: int) -> SensorSample:
        """The SensorSample of the instant t [s] that ``sample_into(..., t, *sampler_args)`` wrote to
        ``row`` (it returned ``flags``, ``row``); renews what the sampler used up, so
        ``sampler_args`` may change here."""
        smp = self._samples[row]
        smp.t = t
        if flags & HAS_POSE:
            smp.mocap = (self._block[row, 5, 2], self._block[row, 6])
        if flags & _REFILL_ANY:
            self._refill(flags)
        return smp

    def _refill(self, flags: int) -> None:
        """Renew what ``flags`` (REFILL_*) says may be used up (each part only if it is)."""
        for bit, nb in self._streams:
            if flags & bit and nb is not None:
                nb.refill()
        if flags & REFILL_BLOCK and self._cursor[2] >= _SAMPLE_BLOCK:
            self._new_block()
