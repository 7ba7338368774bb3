"""The body-0 and TA state estimator of the flight stack (Section 5.1.2; sensors: docs/architecture.md).

Pure computation: samples in, a ``EstimatorState`` out; no clock, no I/O. Time is what the samples
carry (the stack's clock: simulated time in lockstep).

Filters
-------
One joint error-state (multiplicative) Kalman filter (Markley 2003; Sola 2017; the loosely coupled
INS of Farrell, "Aided Navigation", 2008, Ch. 11) for attitude, gyro bias, position, velocity and
accelerometer bias: nominal R_hat = ^I R_0, b_g, p, v, b_a propagated at the IMU rate, error state
[dtheta, db_g, dp, dv, db_a] (15,) with R = R_hat exp(S(dtheta)) (body 0) and one covariance.
    Attitude: the two-sample rate algorithm (trapezoid plus coning term). Navigation: the trapezoid
    of the inertial acceleration R_hat (f - b_a_hat) - g E3.
    Process noise from the IMU figures only (docs/architecture.md): angular random walk N (white gyro noise of
    density N), the gyro bias Wiener process sigma_b = drift / sqrt(horizon) (Eq. (45) with
    2.5 deg/hr over 100 s), the accelerometer's white noise (100 ug/sqrt(Hz)) and its bias walk
    (20 ug over 100 s).
    Updates with each motion-capture pose: the attitude (residual log(R_hat^T R_meas), noise
    sigma^2 / 3 per axis: Eq. (45)'s total-angle model N(0, sigma) about a uniform axis,
    sigma = 0.5 deg) and the position (5 mm per axis), one after the other.
    Why joint: an attitude error e is, through the specific force, an inertial acceleration error
    -R_hat S(f) e (at hover g e3 x (R_hat e): 1.7 mm/s^2 per 0.01 deg), as large as the position
    fixes' own information about acceleration (5 mm at 100 Hz resolve ~13 mm/s^2 in one second:
    a quadratic fit's sigma_a = sigma_p sqrt(720 / N) / T^2).
    A separate position filter has to treat it as an unexplained acceleration that it re-learns
    from the position fixes each time the attitude filter moves its estimate (worst at the start,
    when the attitude converges from the first pose's 0.5 deg: 50 mm/s^2); with the cross-covariance
    each attitude fix corrects velocity and position by the tilt it removes, and the position fixes
    (with the accelerometer) add their information to the tilt.
    The accelerometer is not used as a gravity reference: under thrust it measures the specific
    force R0^T (dv0 + g E3), equal to gravity's direction only when dv0 = 0; it enters only through
    the navigation equations, where the acceleration is accounted for.
Signals for the controllers (Section 5.1.2): w0 = gyro - b_hat, dw0 = the gyro's first difference
    and dv0 = R_hat (f - b_a_hat) - g E3, each through the paper's 25 Hz 2nd-order Butterworth
    (``flightstack.butterworth.Butterworth2``).
TAs: ^0 R_i as the encoders report it. ^i omega_{i/0} (w_rel) from a model-aided observer per TA
    when the applied torques arrive (``on_command``; b = 0): the TA's Euler equations with the
    stack's J_hat, a torque gain kap = J_hat / J and a spin-axis torque error as states (a uniform
    inertia error is exactly a torque gain, since J^-1 (w x J w) does not change when J is scaled),
    integrated between encoder samples and corrected by the encoders' ^0 R_i (quantisation noise
    mapped through the rate Jacobian). A kinematic rate estimate cannot serve the vectoring loop
    of Eq. (28a) at 2 kHz: it needs ~0.1 ms or less of lag at the 237 Hz nutation with no gain
    above 1, while 4096-count angles give > 1.5 rad/s of rate noise at that lag. Without commands
    (or with b != 0) w_rel comes from per-angle trackers of the encoder angles
    (``flightstack.estimator.encoders``), good for monitoring.
Motion-capture latency: a pose stamped earlier than the latest IMU sample is compared with the
    estimate stored at its own instant (history of ``history_s``) and the correction applied now;
    a pose stamped later waits for the IMU sample of its instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightstack.butterworth import Butterworth2
from flightstack.estimator import _kernels as kn
from flightstack.estimator.encoders import quantum, rate_noise, rate_response, tracker_gain
from flightstack.estimator.health import Fault, Health
from flightstack.estimator.packed import (
    ENCODERS_REFUSED,
    IMU_REFUSED,
    LAYOUT,
    SLOW_ENCODERS,
    SLOW_IMU,
    S,
    ScalarField,
    bind_history,
    history_size,
    pack_into,
    sample_step,
)
from flightstack.model import VehicleParams, gimbal_frame

__all__ = ["EstimatorConfig", "EstimatorState", "Estimator", "start_up", "steady_state"]

DEG = math.pi / 180.0
UG = 9.80665e-6  # one micro-g [m/s^2]
CHI2_3DOF_1E4 = 21.108  # chi-square, 3 degrees of freedom, P(X > x) = 1e-4
# Eq. (45)'s attitude noise is a Gaussian angle about a uniform axis: with the per-axis variance
# sigma^2 / 3 its NIS is 3 z^2 (z standard normal), not chi-square(3); P(3 z^2 > x) = 1e-4 here
ATTITUDE_GATE_1E4 = 3.0 * 15.137

_NOT_INITIALISED = int(Fault.NOT_INITIALISED)
_IMU_STALE = int(Fault.IMU_STALE)
_ENCODER_STALE = int(Fault.ENCODER_STALE)
_MOCAP_STALE = int(Fault.MOCAP_STALE)
_IMU_INVALID = int(Fault.IMU_INVALID)
_ENCODER_INVALID = int(Fault.ENCODER_INVALID)
_MOCAP_INVALID = int(Fault.MOCAP_INVALID)
_ATTITUDE_INNOVATION = int(Fault.ATTITUDE_INNOVATION)
_POSITION_INNOVATION = int(Fault.POSITION_INNOVATION)
_COVARIANCE = int(Fault.COVARIANCE)
_NONFINITE = int(Fault.NONFINITE)
_MAX_PENDING = 8  # poses stamped ahead of the IMU kept waiting for it
_FAULTS: dict[int, Fault] = {}  # Fault objects by value (constructing an IntFlag is slow: docs/measured.md)


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator figures. The sensor figures are the stack's knowledge of the plant's sensors
    (docs/architecture.md).

    IMU (process noise)
        imu_rate                 nominal sample rate [Hz] (Butterworth and tracker design)
        gyro_arw_deg_sqrt_hr     angular random walk N [deg/sqrt(hr)]
        gyro_bias_deg_hr         gyro bias drift after ``bias_horizon_s`` (1 sigma) [deg/hr]
        accel_noise_ug_sqrt_hz   accelerometer white noise density [ug/sqrt(Hz)]
        accel_bias_ug            accelerometer bias drift after ``bias_horizon_s`` (1 sigma) [ug]
                                 (the bias is a Wiener process: 20 ug over 100 s)
        bias_horizon_s           horizon of the drift figures [s]
        gyro_range_deg_s         samples beyond this are refused [deg/s] (ADIS16477-3: 2000)
        accel_range_g            samples beyond this are refused [g] (ADIS16477: 40)
    Motion capture
        mocap_attitude_std_deg   RMS total angle of the pose's attitude noise [deg] (Eq. (45) model)
        mocap_position_std       per-axis position noise [m]
    Initial uncertainty (1 sigma, per axis)
        init_attitude_sigma_deg [deg], init_gyro_bias_sigma_deg_s [deg/s], init_position_sigma [m],
        init_velocity_sigma [m/s], init_accel_bias_sigma [m/s^2] (the accelerometer's turn-on
        bias, body 0; docs/architecture.md gives no turn-on figure and its sensor starts at zero or at its
        100 s drift of 20 ug: 0.02 m/s^2 = 2 mg is an assumed factory-calibrated MEMS figure, 100
        times that; the tilt, which the old acceleration-error state also had to cover, is now
        the attitude's own state)
    Signals
        filter_fc                Butterworth cutoff [Hz] (Section 5.1.2: 25 Hz)
    Encoders
        counts_per_rev           quantisation [counts/rev]
        gimbal_jerk_density      tracker white-jerk density of the outer and inner angles
                                 [rad^2/s^5]; 1e10: rate noise 0.97 rad/s for white quantisation
                                 error, group delay 0.003 ms at 20 Hz, 0.06 ms at 100 Hz, 0.28 ms
                                 at the 237 Hz nutation (gain 1.45 there)
        spin_jerk_density        the same for the spin angle; 1e8: 0.35 rad/s, 0.03 ms at 20 Hz,
                                 0.19 ms at 50 Hz (the spin loop's band is ~30 Hz)
        gimbal_tracker_order, spin_tracker_order   3 (constant acceleration) or 2 (constant rate)
    Model-aided TA observer (``on_command``; Table 1's b = 0 only)
        ta_model                 use it for w_rel while commands arrive (else the trackers alone)
        ta_torque_noise          unmodelled torque on a TA, white [N m/sqrt(Hz)]
        ta_gain_walk             random walk of the torque gain kap = J_hat / J [1/sqrt(s)]
        ta_drag_walk             random walk of the spin-axis torque error d3 [N m/sqrt(s)]
        ta_init_rate_sigma, ta_init_gain_sigma, ta_init_drag_sigma   initial 1-sigma
                                 [rad/s], [-], [N m]
        ta_substeps              integration substeps per encoder sample
        ta_gain_min, ta_gain_max the torque gain is kept in this range (0.5-2: J_hat within a
                                 factor 2 of J)
        command_timeout_s        the observer falls back to the trackers when the last command
                                 is older than this [s]
    Health
        imu_timeout_s, encoder_timeout_s, mocap_timeout_s   stale after this long [s]
        attitude_gate            gate of the attitude NIS (1e-4 false alarms under Eq. (45)'s
                                 noise model, whose NIS is 3 z^2, z standard normal)
        position_gate            gate of the position NIS (chi-square, 3 dof, 1e-4)
        innovation_reject_limit  consecutive gated updates that raise the innovation fault
        nis_average_updates      time constant of the NIS average [updates]
        nis_average_limit        fault when the NIS average exceeds this (expected 3)
        attitude_sigma_max_deg   COVARIANCE fault above this sqrt(trace P_theta) [deg]
        position_sigma_max       COVARIANCE fault above this RMS position sigma (norm) [m]
        reinit_on_divergence     after ``innovation_reject_limit`` gated poses, restart the
                                 attitude (or position) from the pose (the fault stays latched)
    Timing
        latency_tolerance_s      a pose within this of an IMU instant belongs to it [s]
        history_s                how far back a late pose is still used [s]
    """

    imu_rate: float = 2000.0
    gyro_arw_deg_sqrt_hr: float = 0.3
    gyro_bias_deg_hr: float = 2.5
    accel_noise_ug_sqrt_hz: float = 100.0
    accel_bias_ug: float = 20.0
    bias_horizon_s: float = 100.0
    gyro_range_deg_s: float = 2000.0
    accel_range_g: float = 40.0
    mocap_attitude_std_deg: float = 0.5
    mocap_position_std: float = 0.005
    init_attitude_sigma_deg: float = 10.0
    init_gyro_bias_sigma_deg_s: float = 1.0
    init_position_sigma: float = 0.1
    init_velocity_sigma: float = 0.5
    init_accel_bias_sigma: float = 0.02
    filter_fc: float = 25.0
    counts_per_rev: int = 4096
    gimbal_jerk_density: float = 1e10
    spin_jerk_density: float = 1e8
    gimbal_tracker_order: int = 3
    spin_tracker_order: int = 3
    ta_model: bool = True
    ta_torque_noise: float = 1e-4
    ta_gain_walk: float = 1e-2
    ta_drag_walk: float = 1e-2
    ta_init_rate_sigma: float = 2.0
    ta_init_gain_sigma: float = 0.3
    ta_init_drag_sigma: float = 0.05
    ta_substeps: int = 2
    ta_gain_min: float = 0.5
    ta_gain_max: float = 2.0
    command_timeout_s: float = 0.005
    imu_timeout_s: float = 0.005
    encoder_timeout_s: float = 0.005
    mocap_timeout_s: float = 0.1
    attitude_gate: float = ATTITUDE_GATE_1E4
    position_gate: float = CHI2_3DOF_1E4
    innovation_reject_limit: int = 10
    nis_average_updates: float = 100.0
    nis_average_limit: float = 9.0
    attitude_sigma_max_deg: float = 30.0
    position_sigma_max: float = 0.5
    reinit_on_divergence: bool = True
    latency_tolerance_s: float = 0.25e-3
    history_s: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "imu_rate", "gyro_arw_deg_sqrt_hr", "gyro_bias_deg_hr", "accel_noise_ug_sqrt_hz",
            "accel_bias_ug", "bias_horizon_s", "gyro_range_deg_s", "accel_range_g",
            "mocap_attitude_std_deg", "mocap_position_std",
            "init_attitude_sigma_deg", "init_gyro_bias_sigma_deg_s", "init_position_sigma",
            "init_velocity_sigma", "init_accel_bias_sigma", "filter_fc", "gimbal_jerk_density",
            "spin_jerk_density", "ta_torque_noise", "ta_gain_walk", "ta_drag_walk", "ta_init_rate_sigma",
            "ta_init_gain_sigma", "ta_init_drag_sigma", "ta_gain_min", "ta_gain_max", "command_timeout_s",
            "imu_timeout_s",
            "encoder_timeout_s", "mocap_timeout_s",
            "attitude_gate", "position_gate", "nis_average_updates", "nis_average_limit",
            "attitude_sigma_max_deg", "position_sigma_max", "latency_tolerance_s", "history_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
        if not self.ta_gain_min < 1.0 < self.ta_gain_max:
            raise ValueError("ta_gain_min, ta_gain_max: must bracket 1")
        if self.counts_per_rev < 1 or self.innovation_reject_limit < 1 or self.ta_substeps < 1:
            raise ValueError("counts_per_rev, innovation_reject_limit: must be at least 1")
        if not self.filter_fc < 0.5 * self.imu_rate:
            raise ValueError(f"filter_fc: {self.filter_fc} Hz must be below imu_rate / 2")

    # --- derived noise figures (SI) ------------------------------------------------------------
    @property
    def q_arw(self) -> float:
        """N^2 [rad^2/s]: 0.3 deg/sqrt(hr) = 0.3 deg / 60 / sqrt(s)."""
        return (self.gyro_arw_deg_sqrt_hr * DEG / 60.0) ** 2

    @property
    def q_gyro_bias(self) -> float:
        """sigma_b^2 [rad^2/s^3] of the bias Wiener process (drift / sqrt(horizon))."""
        return (self.gyro_bias_deg_hr * DEG / 3600.0) ** 2 / self.bias_horizon_s

    @property
    def q_accel(self) -> float:
        """Accelerometer noise density^2 [m^2/s^3]."""
        return (self.accel_noise_ug_sqrt_hz * UG) ** 2

    @property
    def q_accel_bias(self) -> float:
        """Accelerometer bias Wiener-process density^2 [m^2/s^5]: (drift / sqrt(horizon))^2."""
        return (self.accel_bias_ug * UG) ** 2 / self.bias_horizon_s

    @property
    def mocap_attitude_var(self) -> float:
        """Per-axis variance of the pose's attitude noise [rad^2]: sigma^2 / 3."""
        return (self.mocap_attitude_std_deg * DEG) ** 2 / 3.0


@dataclass(slots=True)
class EstimatorState:
    """The estimate at time t [s] (that of the latest IMU sample).

    x0 (3,) [m], v0 (3,) [m/s]    position and velocity of body 0's CM, inertial (ENU)
    R0 (3, 3)                     ^I R_0
    w0 (3,) [rad/s]               ^0 omega_0 = gyro - b_hat, 25 Hz Butterworth
    dw0 (3,) [rad/s^2]            ^0 omega_dot_0, the gyro's first difference, 25 Hz Butterworth
    dv0 (3,) [m/s^2]              ^I v_dot_0 = R_hat (f - b_a_hat) - g E3, 25 Hz Butterworth
    gyro_bias (3,) [rad/s]        b_hat, body 0
    R0i (3, 3, 3)                 ^0 R_i as the encoders report it
    w_rel (3, 3) [rad/s]          ^i omega_{i/0}, row i in frame i
    faults                        Fault bits present now
    accel_error (3,) [m/s^2]      b_a_hat, the accelerometer bias, body 0 (the measured specific
                                  force minus it is the filter's specific force)
    gimbal_angles (3, 3) [rad]    tracked (outer, inner, spin unwrapped) per TA
    gimbal_rates (3, 3) [rad/s]   their rates
    attitude_sigma_deg            sqrt(trace P_theta) [deg], predicted RMS total attitude error
    position_sigma_m              sqrt(trace P_p) [m], predicted RMS position error (norm)
    ta_torque_gain (3,)           the TA observer's torque gain kap = J_hat / J per TA (1.33 under
                                  Section 5.1.5's errors)
    w_rel_source                  "model" (TA observer with the commands) or "trackers"
    """

    t: float
    x0: np.ndarray
    v0: np.ndarray
    R0: np.ndarray
    w0: np.ndarray
    dw0: np.ndarray
    dv0: np.ndarray
    gyro_bias: np.ndarray
    R0i: np.ndarray
    w_rel: np.ndarray
    faults: Fault
    accel_error: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gimbal_angles: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    gimbal_rates: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    attitude_sigma_deg: float = math.nan
    position_sigma_m: float = math.nan
    ta_torque_gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    w_rel_source: str = "trackers"


def _is_rotation(R: np.ndarray) -> bool:
    if not np.all(np.isfinite(R)):
        return False
    return bool(np.abs(R.T @ R - np.eye(3)).max() < 1e-6 and np.linalg.det(R) > 0.0)


class Estimator:
    """The estimator facade (module docstring).

    params_hat: the stack's VehicleParams (legs r fix the gimbal frames; g); config: EstimatorConfig.

    ``reset(t, R0, ...)`` then, per sensor instant, ``on_imu``, ``on_encoders``, ``on_mocap`` (any
    order within an instant; a pose waits for its IMU sample) and ``state()``; ``health()``.
    """

    # the scalars of the packed state (the compiled step reads and writes them in the workspace)
    _now = ScalarField(S.NOW)  # latest time seen on any input
    _t_imu = ScalarField(S.T_IMU)
    _t = ScalarField(S.T)  # time of the estimate (latest IMU sample)
    _flags = ScalarField(S.FLAGS, int)  # Fault bits present (stale ones added by ``faults``)
    _latched = ScalarField(S.LATCHED, int)
    _slot = ScalarField(S.SLOT, int)
    _bw_seeded = ScalarField(S.BW_SEEDED, bool)
    _enc_mode = ScalarField(S.ENC_MODE, int)
    _t_enc = ScalarField(S.T_ENC)
    _t_u = ScalarField(S.T_U)
    _obs_on = ScalarField(S.OBS_ON, bool)
    _initialised = ScalarField(S.INITIALISED, bool)
    _n_pending = ScalarField(S.N_PENDING, int)
    _t_reset = ScalarField(S.T_RESET)
    _t_mocap = ScalarField(S.T_MOCAP)

    def __init__(
        self, params_hat: VehicleParams | None = None, config: EstimatorConfig | None = None
    ) -> None:
        self.params = params_hat if params_hat is not None else VehicleParams()
        self.config = c = config if config is not None else EstimatorConfig()
        self.g = float(self.params.g)
        self.dt_nominal = 1.0 / c.imu_rate
        # the estimator's packed state (flightstack.estimator.packed): every array and scalar its
        # 2 kHz step touches, as views of one workspace
        n_hist = int(math.ceil(c.history_s * c.imu_rate)) + 2
        self._ws = ws = np.zeros(LAYOUT.size + history_size(n_hist))
        for name, view in LAYOUT.views(ws).items():
            setattr(self, "_" + name, view)
        self._hist_R, self._hist_x, self._hist_t = bind_history(ws, n_hist)
        sc = self._sc
        sc[S.N_HIST] = n_hist
        self._G[:] = np.stack([gimbal_frame(np.asarray(self.params.r[i], dtype=float)) for i in range(3)])
        # kernel parameters [N^2, sigma_b^2, accel density^2, accel-bias density^2, g, renormalise,
        # gyro range, accel range]
        self._par[:] = (c.q_arw, c.q_gyro_bias, c.q_accel, c.q_accel_bias, self.g, 1.0,
                        c.gyro_range_deg_s * DEG, c.accel_range_g * 9.80665)
        self._var_att = c.mocap_attitude_var
        self._var_pos = c.mocap_position_std**2
        q = quantum(c.counts_per_rev)
        self.encoder_r = q * q / 12.0  # mid-tread quantiser noise [rad^2]
        kg = tracker_gain(self.dt_nominal, c.gimbal_jerk_density, self.encoder_r, c.gimbal_tracker_order)
        ks = tracker_gain(self.dt_nominal, c.spin_jerk_density, self.encoder_r, c.spin_tracker_order)
        self._enc_gains[:] = np.stack([kg, kg, ks])
        # model-aided TA observer (b = 0): J_hat, its inverse, b_m b_T, noise densities^2
        self.ta_model_available = bool(c.ta_model and self.params.b == 0.0)
        self._J[:] = np.array(self.params.J, dtype=float)
        self._Ji[:] = np.linalg.inv(self._J)
        self._bmbt = float(self.params.b_m * self.params.b_T)
        self._q_ta[:] = (c.ta_torque_noise**2, c.ta_gain_walk**2, c.ta_drag_walk**2)
        self._ta_substeps = int(c.ta_substeps)
        self._kap_lim = (float(c.ta_gain_min), float(c.ta_gain_max))
        self._bw = Butterworth2(c.imu_rate, c.filter_fc, (3, 3), buf=self._bw_state)
        self._att_var_max = (c.attitude_sigma_max_deg * DEG) ** 2  # on trace P_theta
        self._pos_var_max = c.position_sigma_max**2 / 3.0  # on P_pp of one axis
        # the constants the compiled step reads from the workspace
        sc[S.K_DT_NOMINAL] = self.dt_nominal
        sc[S.K_ATT_VAR_MAX] = self._att_var_max
        sc[S.K_POS_VAR_MAX] = self._pos_var_max
        sc[S.K_TA_MODEL] = self.ta_model_available
        sc[S.K_COMMAND_TIMEOUT] = c.command_timeout_s
        sc[S.K_BMBT] = self._bmbt
        sc[S.K_ENCODER_R] = self.encoder_r
        sc[S.K_TA_SUBSTEPS] = self._ta_substeps
        sc[S.K_KAP_MIN], sc[S.K_KAP_MAX] = self._kap_lim
        sc[S.K_IMU_TIMEOUT] = c.imu_timeout_s
        sc[S.K_ENCODER_TIMEOUT] = c.encoder_timeout_s
        sc[S.K_MOCAP_TIMEOUT] = c.mocap_timeout_s
        self._nis_alpha = 1.0 / c.nis_average_updates
        self.reset(0.0)

    # --- start -----------------------------------------------------------------------------------
    def reset(
        self,
        t: float = 0.0,
        R0: np.ndarray | None = None,
        x0: np.ndarray | None = None,
        v0: np.ndarray | None = None,
        gyro_bias: np.ndarray | None = None,
        *,
        gimbal_rates: np.ndarray | None = None,
        attitude_sigma_deg: float | None = None,
        gyro_bias_sigma_deg_s: float | None = None,
        position_sigma: float | None = None,
        velocity_sigma: float | None = None,
    ) -> None:
        """Start at time t [s] from R0 (3, 3) ^I R_0, x0 (3,) [m], v0 (3,) [m/s], gyro_bias (3,)
        [rad/s] with the given 1-sigma uncertainties per axis (config defaults when None).

        R0 None: wait for the first motion-capture pose and start from it (attitude and position
        at the pose's noise); x0 None with R0 given: position from the first pose. gimbal_rates
        (3, 3) [rad/s]: the TAs' angle rates (outer, inner, spin) at the start (e.g. the spin of a
        run that starts in flight, Eq. (48)); the trackers then track from the first encoder
        sample instead of starting from two samples.
        """
        c = self.config
        self._R[:] = np.eye(3)
        self._b[:] = 0.0
        self._P[:] = 0.0  # joint error covariance [dtheta, db_g, dp, dv, db_a]
        self._nav[:] = 0.0  # columns: p, v (inertial), accelerometer bias (body 0)
        self._prev[:] = 0.0
        self._out[:] = 0.0
        self._res = np.zeros(4)
        self._sig[:] = 0.0  # filtered [w0, dw0, dv0]
        self._bw_seeded = False
        self._trk[:] = 0.0
        self._w_rel[:] = 0.0
        self._w_rel_kin[:] = 0.0  # from the trackers alone
        self._obs_R[:] = np.eye(3)
        self._obs_x[:] = 0.0
        self._obs_P[:] = 0.0
        self._obs_res[:] = 0.0
        self._obs_on = False
        self._obs_w0[:] = 0.0  # body rate at the observer's time
        self._u[:] = 0.0
        self._t_u = -math.inf
        self._w0 = self._out[:3]  # view: gyro - b_hat at the latest IMU sample
        self._R0i[:] = np.eye(3)
        self._enc_mode = 0
        if gimbal_rates is not None:
            self._trk[:, :, 1] = np.asarray(gimbal_rates, dtype=float).reshape(3, 3)
            self._enc_mode = -1  # first sample: angles only, keep these rates
        self._hist_t[:] = -np.inf
        self._slot = 0
        self._pending: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._n_pending = 0
        t = float(t)
        self._t_reset = t
        self._t = t  # time of the estimate (latest IMU sample)
        self._now = t  # latest time seen on any input
        self._t_imu = -math.inf
        self._t_enc = -math.inf
        self._t_enc_prev = -math.inf
        self._t_mocap = -math.inf
        self._flags = 0  # Fault bits as a plain int (IntFlag arithmetic is slow: docs/measured.md, Costs)
        self._latched = 0
        self._att_rejects = 0
        self._pos_rejects = 0
        self._att_accepts = 0
        self._pos_accepts = 0
        self._att_nis = math.nan
        self._pos_nis = math.nan
        self._att_nis_avg = 3.0
        self._pos_nis_avg = 3.0
        self.counters = {
            "imu_refused": 0, "encoder_refused": 0, "mocap_refused": 0, "mocap_late": 0,
            "attitude_gated": 0, "position_gated": 0, "attitude_reinit": 0, "position_reinit": 0,
            "mocap_used": 0,
        }
        self._init_sigmas = (
            (c.init_attitude_sigma_deg if attitude_sigma_deg is None else attitude_sigma_deg) * DEG,
            (c.init_gyro_bias_sigma_deg_s if gyro_bias_sigma_deg_s is None else gyro_bias_sigma_deg_s) * DEG,
            c.init_position_sigma if position_sigma is None else position_sigma,
            c.init_velocity_sigma if velocity_sigma is None else velocity_sigma,
        )
        sa, sb, sp, sv = self._init_sigmas
        self._P[:] = np.diag(np.repeat([sa**2, sb**2, sp**2, sv**2, c.init_accel_bias_sigma**2], 3))
        if gyro_bias is not None:
            self._b[:] = gyro_bias
        if v0 is not None:
            self._nav[:, 1] = v0
        self._initialised = R0 is not None
        self._pos_initialised = x0 is not None
        if R0 is not None:
            R0 = np.array(R0, dtype=float)
            if not _is_rotation(R0):
                raise ValueError("R0: not a rotation matrix")
            self._R[:] = R0
        else:
            self._flags |= _NOT_INITIALISED
        if x0 is not None:
            self._nav[:, 0] = x0
        self._refresh_sigmas()

    def _refresh_sigmas(self) -> None:
        """out[9], out[10] <- trace P_theta, trace P_p / 3 (the kernel writes them at each IMU step)."""
        P = self._P
        self._out[9] = P[0, 0] + P[1, 1] + P[2, 2]
        self._out[10] = (P[6, 6] + P[7, 7] + P[8, 8]) / 3.0

    def _start_from_pose(self, x: np.ndarray, R: np.ndarray, attitude: bool, position: bool) -> None:
        """(Re)start the attitude and/or position from a pose at its noise level."""
        c = self.config
        P = self._P
        if attitude:  # the pose's attitude, independent of the rest (cross-covariances dropped)
            self._R[:] = R
            P[:3, :] = 0.0
            P[:, :3] = 0.0
            P[:3, :3] = np.eye(3) * self._var_att
            if not self._initialised:
                P[3:6, :] = 0.0
                P[:, 3:6] = 0.0
                P[3:6, 3:6] = np.eye(3) * self._init_sigmas[1] ** 2
            self._initialised = True
            self._flags &= ~_NOT_INITIALISED
            self._prev[6] = 0.0  # restart the two-sample integration at the next IMU sample
            self._bw_seeded = False
        if position:
            self._nav[:, 0] = x
            P[6:9, :] = 0.0
            P[:, 6:9] = 0.0
            P[6:9, 6:9] = np.eye(3) * self._var_pos
            if not self._pos_initialised:
                P[9:, :] = 0.0
                P[:, 9:] = 0.0
                P[9:12, 9:12] = np.eye(3) * self._init_sigmas[3] ** 2
                P[12:, 12:] = np.eye(3) * c.init_accel_bias_sigma**2
            self._pos_initialised = True
        self._refresh_sigmas()

    # --- inputs ----------------------------------------------------------------------------------
    def _raise(self, f: int) -> None:
        self._flags |= f
        self._latched |= f

    def on_imu(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """IMU sample at t [s]: gyro (3,) [rad/s], accel (3,) specific force [m/s^2], body 0."""
        t = float(t)
        if t > self._now:
            self._now = t
        if not self._initialised:
            if np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel)):
                self._t_imu = t
                self._flags &= ~_IMU_INVALID
            return
        first = self._prev[6] == 0.0
        dt = t - self._t_imu
        if not first and not dt > 0.0:
            self.counters["imu_refused"] += 1
            self._raise(_IMU_INVALID)
            return
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        slot = self._slot
        status = kn.imu_step(self._R, self._b, self._P, self._nav, self._prev, gyro, accel,
                            dt if not first else self.dt_nominal, self._par, self._out,
                            self._hist_R, self._hist_x, self._hist_t, slot, t)
        if status == kn.IMU_INPUT_INVALID:
            self.counters["imu_refused"] += 1
            self._raise(_IMU_INVALID)
            return
        self._slot = slot + 1 if slot + 1 < self._hist_t.size else 0
        self._t_imu = t
        self._t = t
        self._flags &= ~_IMU_INVALID
        out = self._out
        if status == kn.IMU_STATE_NONFINITE:
            self._raise(_NONFINITE)
        if not self._bw_seeded:
            self._bw.reset(out[:9].reshape(3, 3))
            self._bw_seeded = True
        self._sig[:] = self._bw.step(out[:9])
        if not (out[9] <= self._att_var_max and 0.0 < out[10] <= self._pos_var_max):
            self._raise(_COVARIANCE)
        elif self._flags & _COVARIANCE:
            self._flags &= ~_COVARIANCE
        if self._pending:
            self._apply_pending()
            self._n_pending = len(self._pending)

    def on_encoders(self, t: float, R0i: np.ndarray, angles: np.ndarray) -> None:
        """Encoder sample at t [s]: R0i (3, 3, 3) ^0 R_i, angles (3, 3) [rad] (outer, inner, spin)
        per TA as ``flightstack.model.gimbal_angles`` defines them."""
        t = float(t)
        if t > self._now:
            self._now = t
        dt = t - self._t_enc
        mode = self._enc_mode
        R0i = np.asarray(R0i, dtype=float)
        angles = np.asarray(angles, dtype=float)
        if mode > 0 and not dt > 0.0:
            self.counters["encoder_refused"] += 1
            self._raise(_ENCODER_INVALID)
            return
        w0 = self._w0  # gyro - b_hat at the latest IMU sample (unfiltered)
        observe = (self.ta_model_available and mode == 2 and self._initialised
                   and t - self._t_u <= self.config.command_timeout_s)
        if observe and not self._obs_on:
            observe = False
            start = True
        else:
            start = False
            self._obs_on = observe
        if not kn.encoder_sample(self._trk, self._enc_gains, self._G, R0i, angles, dt, mode, self._w_rel_kin,
                                 self._R0i, observe, self._obs_R, self._obs_x, self._obs_P, self._u,
                                 self._obs_w0, w0, self._J, self._Ji, self._bmbt, self._q_ta,
                                 self._ta_substeps, self.encoder_r, self._w_rel, self._obs_res,
                                 self._kap_lim[0], self._kap_lim[1]):
            self.counters["encoder_refused"] += 1
            self._raise(_ENCODER_INVALID)
            return
        self._enc_mode = 2 if mode < 0 else min(mode + 1, 2)
        if start:
            self._start_observer(w0)
        self._obs_w0[:] = w0
        self._t_enc = t
        self._flags &= ~_ENCODER_INVALID

    def on_command(self, t: float, u: np.ndarray) -> None:
        """The torque command u (3, 3) (row i = ^i u_i [N m], after the stack's saturation) applied
        from t [s] until the next one: the model-aided TA observer integrates the TA dynamics with it
        between encoder samples."""
        self._u[:] = u  # (a non-finite component acts as zero torque in the observer)
        self._t_u = float(t)

    def _start_observer(self, w0: np.ndarray) -> None:
        """Start the TA observers from the encoders and the trackers' rates."""
        c = self.config
        self._obs_R[:] = self._R0i
        for i in range(3):
            self._obs_x[i, :3] = self._w_rel_kin[i] + self._R0i[i].T @ w0  # om = w_rel + ^iR_0 w0
        self._obs_x[:, 3] = 1.0
        self._obs_x[:, 4] = 0.0
        d = np.array([self.encoder_r] * 3 + [c.ta_init_rate_sigma**2] * 3
                     + [c.ta_init_gain_sigma**2, c.ta_init_drag_sigma**2])
        self._obs_P[:] = np.diag(d)
        self._w_rel[:] = self._w_rel_kin
        self._obs_on = True

    def on_mocap(self, t: float, x: np.ndarray, R: np.ndarray) -> None:
        """Motion-capture pose at t [s]: x (3,) [m] inertial, R (3, 3) ^I R_0."""
        t = float(t)
        if t > self._now:
            self._now = t
        x = np.array(x, dtype=float)
        R = np.array(R, dtype=float)
        if x.shape != (3,) or R.shape != (3, 3) or not np.all(np.isfinite(x)) or not _is_rotation(R):
            self.counters["mocap_refused"] += 1
            self._raise(_MOCAP_INVALID)
            return
        self._t_mocap = max(self._t_mocap, t)
        self._flags &= ~_MOCAP_INVALID
        if not self._initialised or not self._pos_initialised:
            self._start_from_pose(x, R, not self._initialised, not self._pos_initialised)
            self._t = max(self._t, t)
            return
        tol = self.config.latency_tolerance_s
        if t > self._t + tol:
            self._pending.append((t, x, R))
            if len(self._pending) > _MAX_PENDING:
                self._pending.pop(0)
                self.counters["mocap_refused"] += 1
            self._n_pending = len(self._pending)
            return
        self._use_pose(t, x, R)

    def _apply_pending(self) -> None:
        tol = self.config.latency_tolerance_s
        keep = []
        for t, x, R in self._pending:
            if t <= self._t + tol:
                self._use_pose(t, x, R)
            else:
                keep.append((t, x, R))
        self._pending = keep

    def _use_pose(self, t: float, x: np.ndarray, R: np.ndarray) -> None:
        c = self.config
        tol = c.latency_tolerance_s
        if abs(t - self._t) <= tol:
            R_ref = self._R
            x_ref = self._nav[:, 0].copy()
        else:
            k = int(np.argmin(np.abs(self._hist_t - t)))
            if not abs(self._hist_t[k] - t) <= tol:
                self.counters["mocap_late"] += 1
                self._raise(_MOCAP_INVALID)
                return
            R_ref = self._hist_R[k].copy()
            x_ref = self._hist_x[k].copy()
        self.counters["mocap_used"] += 1
        res = self._res
        limit = c.innovation_reject_limit
        # attitude (first; the two fixes' noises are independent, so one after the other is exact)
        p_before = self._nav[:, 0].copy()
        if kn.attitude_update(self._R, self._b, self._nav, self._P, R, R_ref, self._var_att, c.attitude_gate,
                              False, res):
            self._att_nis = res[0]
            self._att_nis_avg += self._nis_alpha * (res[0] - self._att_nis_avg)
            self._att_rejects = 0
            self._att_accepts += 1
            if self._att_accepts >= limit and self._att_nis_avg <= c.nis_average_limit:
                self._flags &= ~_ATTITUDE_INNOVATION
        else:
            self._att_nis = res[0]
            self.counters["attitude_gated"] += 1
            self._att_rejects += 1
            self._att_accepts = 0
            if self._att_rejects >= limit:
                self._raise(_ATTITUDE_INNOVATION)
                if c.reinit_on_divergence:
                    self.counters["attitude_reinit"] += 1
                    self._restart_attitude(R, R_ref)
                    self._att_rejects = 0
        if self._att_nis_avg > c.nis_average_limit:
            self._raise(_ATTITUDE_INNOVATION)
        # position; its reference moves with the correction the attitude fix just made to p now
        x_ref += self._nav[:, 0] - p_before
        if kn.position_update(self._R, self._b, self._nav, self._P, x, x_ref, self._var_pos, c.position_gate,
                              False, res):
            self._pos_nis = res[0]
            self._pos_nis_avg += self._nis_alpha * (res[0] - self._pos_nis_avg)
            self._pos_rejects = 0
            self._pos_accepts += 1
            if self._pos_accepts >= limit and self._pos_nis_avg <= c.nis_average_limit:
                self._flags &= ~_POSITION_INNOVATION
        else:
            self._pos_nis = res[0]
            self.counters["position_gated"] += 1
            self._pos_rejects += 1
            self._pos_accepts = 0
            if self._pos_rejects >= limit:
                self._raise(_POSITION_INNOVATION)
                if c.reinit_on_divergence:
                    self.counters["position_reinit"] += 1
                    self._restart_navigation(self._nav[:, 0] + x - x_ref)
                    self._pos_rejects = 0
        if self._pos_nis_avg > c.nis_average_limit:
            self._raise(_POSITION_INNOVATION)
        self._refresh_sigmas()

    def _restart_navigation(self, x_now: np.ndarray) -> None:
        """After persistent position rejections: position from the pose (carried to now), velocity
        zero, and velocity and accelerometer bias at their start-up uncertainty. A velocity or bias
        gone wrong (an impact beyond the IMU's range is refused, so its velocity change is never
        integrated) is then re-learned from the next fixes, instead of carrying the position away
        again between them and getting every fix gated."""
        c = self.config
        P = self._P
        self._nav[:, 0] = x_now
        self._nav[:, 1] = 0.0
        P[6:, :] = 0.0
        P[:, 6:] = 0.0
        P[6:9, 6:9] = np.eye(3) * self._var_pos
        P[9:12, 9:12] = np.eye(3) * self._init_sigmas[3] ** 2
        P[12:, 12:] = np.eye(3) * c.init_accel_bias_sigma**2
        self._refresh_sigmas()

    def _restart_attitude(self, R_meas: np.ndarray, R_ref: np.ndarray) -> None:
        """Take the pose's attitude (carried to now by the estimate's own motion since R_ref)."""
        R_now = R_meas @ (R_ref.T @ self._R)
        prev_valid = self._prev[6]
        self._start_from_pose(self._nav[:, 0].copy(), R_now, True, False)
        self._prev[6] = prev_valid  # keep integrating: the IMU is fine, the attitude was not
        self._bw_seeded = True
        self._att_nis_avg = 3.0

    # --- outputs ---------------------------------------------------------------------------------
    def faults(self, t: float | None = None) -> Fault:
        """Fault bits present at t [s] (default: the latest time seen on any input)."""
        now = self._now if t is None else max(float(t), self._now)
        c = self.config
        f = self._flags
        if now - max(self._t_imu, self._t_reset) > c.imu_timeout_s:
            f |= _IMU_STALE
        if now - max(self._t_enc, self._t_reset) > c.encoder_timeout_s:
            f |= _ENCODER_STALE
        if now - max(self._t_mocap, self._t_reset) > c.mocap_timeout_s:
            f |= _MOCAP_STALE
        self._latched |= f
        out = _FAULTS.get(f)
        if out is None:
            out = _FAULTS[f] = Fault(f)
        return out

    def state(self, t: float | None = None) -> EstimatorState:
        """The current estimate (a fresh snapshot); faults evaluated at t (default: latest input time)."""
        self.pack(self._now if t is None else t)
        return self.snapshot()

    @property
    def workspace(self) -> np.ndarray:
        """The packed state (flightstack.estimator.packed.LAYOUT and the history): what ``sample_step``
        takes, for a compiled call that composes the estimator's step (flightstack.runtime.fastpath)."""
        return self._ws

    def snapshot(self) -> EstimatorState:
        """The estimate as last packed (by ``state`` or by the compiled step, ``sample``): a fresh copy."""
        v = self._state.copy()
        out = self._out
        f = int(self._sc[S.FAULTS])
        faults = _FAULTS.get(f)
        if faults is None:
            faults = _FAULTS[f] = Fault(f)
        return EstimatorState(
            self._t, v[0:3], v[3:6], v[6:15].reshape(3, 3), v[15:18], v[18:21], v[21:24], v[24:27],
            v[27:54].reshape(3, 3, 3), v[54:63].reshape(3, 3), faults, v[63:66],
            v[66:75].reshape(3, 3), v[75:84].reshape(3, 3),
            math.sqrt(max(0.0, out[9])) / DEG, math.sqrt(max(0.0, 3.0 * out[10])),
            v[84:87], "model" if self._obs_on else "trackers",
        )

    def sample(self, t: float, gyro: np.ndarray, accel: np.ndarray, R0i: np.ndarray, angles: np.ndarray,
               mocap=None) -> None:
        """One sensor instant: ``on_imu``, ``on_encoders``, ``on_mocap`` (when ``mocap``, a pose with
        t, x, R, is given) and the snapshot of t packed for ``snapshot()``, in one compiled call in the
        steady state without a pose (flightstack.estimator.packed); Python runs what the kernel hands
        back."""
        t = float(t)
        status = sample_step(self._ws, t, gyro, accel, R0i, angles, mocap is None)
        self.finish_sample(status, t, gyro, accel, R0i, angles, mocap)

    def finish_sample(self, status: int, t: float, gyro: np.ndarray, accel: np.ndarray, R0i: np.ndarray,
                      angles: np.ndarray, mocap=None) -> None:
        """What ``sample_step`` (status) handed back: the refusals' counts, the inputs it left to Python,
        and the packing of the snapshot after them."""
        if status & IMU_REFUSED:
            self.counters["imu_refused"] += 1
        if status & ENCODERS_REFUSED:
            self.counters["encoder_refused"] += 1
        if status & SLOW_IMU:
            self.on_imu(t, gyro, accel)
        if status & (SLOW_IMU | SLOW_ENCODERS):
            self.on_encoders(t, R0i, angles)
        if mocap is not None:
            self.on_mocap(mocap.t, mocap.x, mocap.R)
        if mocap is not None or status & (SLOW_IMU | SLOW_ENCODERS):
            self.pack(t)

    def pack(self, t: float) -> None:
        """Pack the snapshot of t (faults evaluated at t) for ``snapshot``: after an input outside
        ``sample``."""
        pack_into(self._ws, float(t))

    @property
    def attitude_sigma_deg(self) -> float:
        """sqrt(trace P_theta) [deg]: the filter's RMS total attitude error."""
        P = self._P
        return math.sqrt(max(0.0, P[0, 0] + P[1, 1] + P[2, 2])) / DEG

    @property
    def position_sigma_m(self) -> float:
        """sqrt(trace P_p) [m]: the filter's RMS position error (norm)."""
        P = self._P
        return math.sqrt(max(0.0, float(P[6, 6] + P[7, 7] + P[8, 8])))

    @property
    def covariance(self) -> tuple[np.ndarray, np.ndarray]:
        """P (15, 15) of the error state [dtheta [rad], db_g [rad/s], dp [m], dv [m/s], db_a [m/s^2]]."""
        return self._P.copy()

    def health(self, t: float | None = None) -> Health:
        """Health at t [s] (default: the latest time seen on any input)."""
        now = self._now if t is None else max(float(t), self._now)
        f = self.faults(now)

        def age(t_last: float) -> float:
            return now - t_last if math.isfinite(t_last) else math.inf

        return Health(
            t=now, faults=f, latched=Fault(self._latched), imu_age_s=age(self._t_imu),
            encoder_age_s=age(self._t_enc), mocap_age_s=age(self._t_mocap),
            attitude_sigma_deg=self.attitude_sigma_deg, position_sigma_m=self.position_sigma_m,
            attitude_nis=self._att_nis, position_nis=self._pos_nis,
            attitude_nis_avg=self._att_nis_avg, position_nis_avg=self._pos_nis_avg,
            counters=dict(self.counters),
        )

    # --- design figures --------------------------------------------------------------------------
    def encoder_design(self, f: np.ndarray | None = None) -> dict[str, dict[str, object]]:
        """Rate-tracker figures per angle kind: gain, rate noise [rad/s] for white quantisation
        error, group delay [s] and gain at frequencies f [Hz] (default 1, 20, 50, 100, 237 Hz)."""
        f = np.array([1.0, 20.0, 50.0, 100.0, 237.0]) if f is None else np.asarray(f, dtype=float)
        out = {}
        for name, k in (("gimbal", self._enc_gains[0]), ("spin", self._enc_gains[2])):
            H = rate_response(self.dt_nominal, k, f)
            out[name] = {
                "gain": k.copy(), "noise_rad_s": rate_noise(self.dt_nominal, k, self.encoder_r),
                "f_hz": f, "delay_s": -np.angle(H) / (2.0 * np.pi * f), "magnitude": np.abs(H),
            }
        return out


def _covariance_run(c: EstimatorConfig, mocap_rate: float, updates: int, P: np.ndarray,
                    every: bool) -> dict[str, object]:
    """Run the joint covariance at rest in hover (w = 0, R_hat = 1, f = g e3) with the kernels'
    own recursions: IMU-rate ``predict_cov``, then the attitude and the position fix
    (``block_update``) at ``mocap_rate``. Records the traces at every IMU step (``every``) or
    over the last pose period only."""
    dt = 1.0 / c.imu_rate
    n = int(round(c.imu_rate / mocap_rate))
    g = float(VehicleParams().g)
    I3 = np.eye(3)
    A = np.empty((3, 3))
    kn.tilt_coupling(I3, 0.0, 0.0, g, A)
    R, b, nav, r, res = np.eye(3), np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(4)
    va, vp = c.mocap_attitude_var, c.mocap_position_std**2
    tr = {"att": [], "pos": [], "vel": []}
    post = prior = 0.0
    for u in range(updates):
        last = every or u == updates - 1
        for _ in range(n):
            kn.predict_cov(P, I3, A, I3, dt, c.q_arw, c.q_gyro_bias, c.q_accel, c.q_accel_bias)
            if last:
                tr["att"].append(P[0, 0] + P[1, 1] + P[2, 2])
                tr["pos"].append(P[6, 6] + P[7, 7] + P[8, 8])
                tr["vel"].append(P[9, 9] + P[10, 10] + P[11, 11])
        prior = P[0, 0] + P[1, 1] + P[2, 2]
        kn.block_update(R, b, nav, P, r, 0, va, math.inf, True, res)  # r = 0: the covariance only
        kn.block_update(R, b, nav, P, r, 6, vp, math.inf, True, res)
        post = P[0, 0] + P[1, 1] + P[2, 2]
    return {"tr": {k: np.array(v) for k, v in tr.items()}, "prior": prior, "post": post, "P": P}


def steady_state(config: EstimatorConfig | None = None, mocap_rate: float = 100.0,
                 updates: int = 3000) -> dict[str, float]:
    """The filter's predicted steady-state errors at rest in hover, from its own covariance.

    Runs the covariance recursions (IMU-rate prediction, pose updates at ``mocap_rate``) to steady
    state and averages over one pose period. Returns RMS figures: ``attitude_deg`` (total angle,
    sqrt of the time-averaged trace P_theta), ``attitude_post_deg`` / ``attitude_prior_deg``
    (just after / before an update), ``gyro_bias_deg_hr`` (RMS norm), ``position_m`` (norm) and
    ``position_axis_m``, ``velocity_m_s`` (norm).
    """
    c = config if config is not None else EstimatorConfig()
    sig = [c.init_attitude_sigma_deg * DEG, c.init_gyro_bias_sigma_deg_s * DEG, c.init_position_sigma,
           c.init_velocity_sigma, c.init_accel_bias_sigma]
    P = np.diag(np.repeat(np.square(sig), 3))
    run = _covariance_run(c, mocap_rate, updates, P, every=False)
    tr, P = run["tr"], run["P"]
    return {
        "attitude_deg": math.sqrt(np.mean(tr["att"])) / DEG,
        "attitude_post_deg": math.sqrt(run["post"]) / DEG,
        "attitude_prior_deg": math.sqrt(run["prior"]) / DEG,
        "gyro_bias_deg_hr": math.sqrt(np.trace(P[3:6, 3:6])) / DEG * 3600.0,
        "position_m": math.sqrt(np.mean(tr["pos"])),
        "position_axis_m": math.sqrt(np.mean(tr["pos"]) / 3.0),
        "velocity_m_s": math.sqrt(np.mean(tr["vel"])),
    }


def start_up(config: EstimatorConfig | None = None, seconds: float = 10.0,
             mocap_rate: float = 100.0) -> dict[str, float]:
    """The filter's predicted RMS errors over the first ``seconds`` after it starts from a pose
    (as the stack's estimator does: attitude and position at the pose's noise, the initial
    velocity and bias sigmas of ``config``), at rest in hover, from its own covariance: the
    start-up transient included, the figure a flight's RMS from its first estimate on compares
    with. ``attitude_deg`` (total angle), ``position_m`` (norm), ``velocity_m_s`` (norm): the
    square roots of the time-averaged traces, one value per IMU step from the first pose on."""
    c = config if config is not None else EstimatorConfig()
    var = [c.mocap_attitude_var, (c.init_gyro_bias_sigma_deg_s * DEG) ** 2, c.mocap_position_std**2,
           c.init_velocity_sigma**2, c.init_accel_bias_sigma**2]
    P = np.diag(np.repeat(var, 3))
    updates = int(round(seconds * mocap_rate))
    tr = _covariance_run(c, mocap_rate, updates, P, every=True)["tr"]
    return {"attitude_deg": math.sqrt(np.mean(tr["att"])) / DEG, "position_m": math.sqrt(np.mean(tr["pos"])),
            "velocity_m_s": math.sqrt(np.mean(tr["vel"]))}
