"""In-process lockstep scenarios of the paper (Sections 3.1, 5.2, 5.3): the plant at 10 kHz, the
control chain at its rates, exchanging once per vectoring period.

The controllers fly on the measurement model of Section 5.1.2: the body attitude from the
paper's estimate model (Eq. (45), sigma_R0 = 0.1582 deg), gyro and accelerometer samples
(Butterworth-filtered in the chain), the TA attitudes from the encoders (homing offset, no
quantisation: Section 5.1.2's model), position and velocity from truth plus white noise of 1 mm
and 5 mm/s. The TA relative rates ^i omega_{i/0} are taken from truth (the paper does not model their sensor).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightstack.control.chain import ControlChain, Measurement
from flightstack.control.gains import Gains, GainsError, gains_from_dict, load_gains
from flightstack.frames import R0_from_h_deg, h_deg_from_R0
from flightstack.model import PAPER_ERRORS, VehicleParams
from flightstack.navigator import PoseSetpoint, PoseTrajectory, PoseWaypoint, figure_r_waypoints
from flightstack.navigator.modes import hold_setpoint
from flightstack.runtime.fastpath import MEASUREMENT_LAYOUT
from sim.dynamics import PlantState, w_rel_from_state
from sim.harness.fastloop import run_periods
from sim.harness.metrics import nutation_peak, nutation_rate, nutation_spectrum, psi0_many, psi_true
from sim.plant import INITIAL_SPIN, Plant
from sim.sensors import EncoderConfig, SensorSuite
from sim.wind import ConstantWind, DefaultGust, wind_from_spec

SCENARIOS = ("step30", "pitch90", "figure-r", "hover")
Z0 = 0.0965  # Eq. (48)


def _rot_e3_to(q: np.ndarray) -> np.ndarray:
    """The smallest rotation taking e3 to the unit vector q (3,)."""
    e3 = np.array([0.0, 0.0, 1.0])
    c = float(e3 @ q)
    v = np.cross(e3, q)
    s = np.linalg.norm(v)
    if s < 1e-12:
        return np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


@dataclass
class Scenario:
    """A named flight: duration [s], the desired pose at any t and the waypoints it flies through
    (the flight log's ``mission_waypoint`` records: a hold is its pose at 0 and at the end)."""

    name: str
    duration: float
    setpoint: Callable[[float], PoseSetpoint]
    waypoints: tuple[PoseWaypoint, ...] = ()


def _hold(name: str, duration: float, sp: PoseSetpoint) -> Scenario:
    h = h_deg_from_R0(sp.R_d)
    return Scenario(name, duration, lambda t: sp,
                    (PoseWaypoint(0.0, sp.x, h), PoseWaypoint(duration, sp.x, h)))


def make_scenario(name: str) -> Scenario:
    """step30 (Section 5.3), pitch90 (Section 3.1, Fig. 3), figure-r (Section 5.2, Appendix A.6);
    hover holds Eq. (48)'s start pose."""
    if name == "hover":
        # hold the start pose of Eq. (48) (free space), 10 s: the short closed-loop check
        sp0 = hold_setpoint(0.0, np.array([0.0, 0.0, Z0]), np.eye(3))
        return _hold(name, 10.0, sp0)
    if name == "step30":
        R_d = np.array([[1.0, 0.0, 0.0], [0.0, 0.8660, 0.5000], [0.0, -0.5000, 0.8660]])
        U, _, Vt = np.linalg.svd(R_d)  # the paper's 4-digit matrix, made exactly orthonormal
        sp = hold_setpoint(0.0, np.array([0.0, 0.0, 1.0]), U @ Vt)
        return _hold(name, 10.0, sp)
    if name == "pitch90":
        # climb to 1 m in 5 s, a smooth 90 deg pitch about ^0e1 over 10 s holding position, hold 5 s
        wps = [
            PoseWaypoint(0.0, np.array([0.0, 0.0, Z0]), np.zeros(3)),
            PoseWaypoint(5.0, np.array([0.0, 0.0, 1.0]), np.zeros(3)),
            PoseWaypoint(15.0, np.array([0.0, 0.0, 1.0]), np.array([0.0, 90.0, 0.0])),
            PoseWaypoint(20.0, np.array([0.0, 0.0, 1.0]), np.array([0.0, 90.0, 0.0])),
        ]
        return Scenario(name, 20.0, _trajectory_setpoints(PoseTrajectory.from_waypoints(wps)), tuple(wps))
    if name == "figure-r":
        wps = figure_r_waypoints()
        traj = PoseTrajectory.from_waypoints(wps)
        return Scenario(name, 60.0, _trajectory_setpoints(traj), tuple(wps))
    raise ValueError(f"scenario: expected one of {SCENARIOS}, got {name!r}")


def _trajectory_setpoints(traj: PoseTrajectory) -> Callable[[float], PoseSetpoint]:
    return traj.evaluate


@dataclass
class RunConfig:
    """How a scenario flies: seed, ideal (no noise, wind or parameter errors), paper_laws,
    gimbal (actuator option), plant step dt [s], an optional duration override [s].

    Campaigns (sim.harness.campaign) also set: ``errors`` (relative errors of the stack's estimates,
    VehicleParams.with_errors; None: PAPER_ERRORS), ``wind_scale`` (of DefaultGust), ``wind`` (a
    sim.wind.wind_from_spec spec replacing DefaultGust; then wind_scale must stay 1) and
    ``gains_overrides`` ({"section.key": value} over the declared gains). ``ideal`` overrides all of them
    but the gains."""

    seed: int = 0
    ideal: bool = False
    paper_laws: bool = False
    gimbal: bool = False
    dt: float = 1e-4
    duration: float | None = None
    progress: bool = False
    errors: dict[str, float] | None = None
    wind_scale: float = 1.0
    wind: str | None = None
    gains_overrides: dict[str, float | bool] | None = None
    log_info: dict[str, object] | None = None  # further sim_* info for flight.ulg (campaign run, ...)


def gains_with_overrides(overrides: dict[str, float | bool] | None = None) -> Gains:
    """load_gains() with {"section.key": value} overrides, validated by their declarations (GainsError names
    the key)."""
    gains = load_gains()
    if not overrides:
        return gains
    data = dataclasses.asdict(gains)
    for name, value in overrides.items():
        section, _, key = name.partition(".")
        if section not in data or key not in data[section]:
            raise GainsError(f"{name}: unknown gain (expected section.key of control.gains.Gains)")
        data[section][key] = value
    return gains_from_dict(data, source="gains overrides")


def run_scenario(name: str, cfg: RunConfig | None = None, out_dir: Path | str | None = None) -> dict:
    """Fly ``name`` in one process; return the metrics (and write them, the timeseries and the
    plots under ``out`` when given)."""
    cfg = cfg or RunConfig()
    scen = make_scenario(name)
    duration = scen.duration if cfg.duration is None else float(cfg.duration)
    truth = VehicleParams()
    hat = truth if cfg.ideal else truth.with_errors(PAPER_ERRORS if cfg.errors is None else cfg.errors)
    gains = gains_with_overrides(cfg.gains_overrides)
    chain = ControlChain(hat, gains, paper_laws=cfg.paper_laws)
    f_vec = gains.rates.vectoring_hz
    steps = round(1.0 / (f_vec * cfg.dt))
    if abs(steps * cfg.dt * f_vec - 1.0) > 1e-9:
        raise ValueError(f"dt: {cfg.dt} s does not divide the vectoring period 1/{f_vec} s")

    # Eq. (48), with the TAs aligned to the hover allocation (R_i(0) ~ 1)
    s0 = PlantState()
    s0.x0[:] = [0.0, 0.0, Z0]
    q_h, spin_h = chain.hover_allocation(s0.R0)
    for i in range(3):
        s0.R[i] = s0.R0 @ _rot_e3_to(q_h[i])
    s0.w[:, 2] = INITIAL_SPIN
    # Section 5.1.2's TA attitude model: the encoders' constant homing offset N(0, 0.087 deg) per axis,
    # not quantised (the runtime's estimator takes the 4096-count encoders of docs/architecture.md)
    sensors = SensorSuite(seed=cfg.seed, params=truth, ideal=cfg.ideal,
                          encoders=EncoderConfig(counts_per_rev=0))
    if cfg.wind is not None and cfg.wind_scale != 1.0:
        raise ValueError("wind_scale: scales the default profile only (give the scale in the wind spec)")
    if cfg.ideal:
        wind = ConstantWind((0.0, 0.0, 0.0))
    else:
        wind = DefaultGust(scale=cfg.wind_scale) if cfg.wind is None else wind_from_spec(cfg.wind)
    plant = Plant(truth, s0, dt=cfg.dt, ground=False, wind=wind,
                  actuators="gimbal" if cfg.gimbal else "paper", sensors=sensors)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 7]))
    pos_sigma, vel_sigma = (0.0, 0.0) if cfg.ideal else (1e-3, 5e-3)
    smp = plant.sample
    chain.reset(smp.R0_est, q_h, np.full(3, INITIAL_SPIN), gyro=smp.gyro,
                accel_inertial=smp.R0_est @ smp.accel - truth.g * np.array([0.0, 0.0, 1.0]))

    n = int(round(duration * f_vec))
    rec = _Recorder(n)
    rec.t[:] = np.arange(n) / f_vec
    flog = None
    if out_dir is not None:
        flog = _open_log(Path(out_dir) / "flight.ulg", name, cfg, gains, truth, hat, wind, chain, scen)
    progress = None
    if cfg.progress:
        from tqdm import tqdm

        progress = tqdm(total=round(duration, 6), desc=name, unit="sim s", mininterval=0.5,
                        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    wall0 = time.perf_counter()
    noise = rng.normal(size=(n + 1, 6)) * np.array([pos_sigma] * 3 + [vel_sigma] * 3)
    # period 0's measurement: the sample the plant took at t = 0
    mws = np.zeros(MEASUREMENT_LAYOUT.size)  # what the chain flies on, packed (Measurement's views)
    meas = Measurement(**MEASUREMENT_LAYOUT.views(mws))
    meas.R0[:] = np.eye(3)
    meas.ta_gain[:] = 1.0
    y = plant.y
    w_rel_from_state(y, meas.w_rel)
    meas.x0[:] = y[0:3] + noise[0, 0:3]
    meas.v0[:] = y[3:6] + noise[0, 3:6]
    meas.R0[:], meas.gyro[:], meas.accel[:], meas.R0i[:] = smp.R0_est, smp.gyro, smp.accel, smp.encoders
    loop = _CompiledPeriods(plant, sensors, chain, mws, rec)
    k = 0
    while k < n:
        t = k / f_vec
        sp_now = scen.setpoint(t)
        chain.pose_group(meas, sp_now)
        m = min(chain.pose_every, n - k)
        loop.run(k, m, noise[k + 1 : k + m + 1])
        rec.x0_d[k : k + m] = sp_now.x
        rec.R0_d[k : k + m] = sp_now.R_d
        if flog is not None and k % 8 == 0:  # 250 Hz
            _log_period(flog, t, meas, sp_now, chain, chain.output)
        k += m
        if progress is not None and k % 2000 == 0:
            progress.update(1.0)
    if progress is not None:
        progress.close()
    wall = time.perf_counter() - wall0
    if flog is not None:
        flog.close()
    metrics = compute_metrics(name, rec, chain, plant, duration, wall)
    metrics.update({"scenario": name, "seed": cfg.seed, "ideal": cfg.ideal, "paper_laws": cfg.paper_laws,
                    "actuators": "gimbal" if cfg.gimbal else "paper"})
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        rec.save(out_dir / "timeseries.npz")
        from sim.harness.plots import plot_scenario

        plot_scenario(name, rec.arrays(), metrics, out_dir)
    return metrics


def _open_log(path: Path, name: str, cfg: RunConfig, gains: Gains, truth: VehicleParams, hat: VehicleParams,
              wind, chain: ControlChain, scen: Scenario):
    """flight.ulg as the stack's own log has it: every parameter of the stack's store with the values
    this flight's gains give it (defaults: the declared gains), the TA limits, the scenario's waypoints
    (``mission_waypoint``) and the seed, true parameters and wind as ``sim_*`` info."""
    from flightstack.commander import CommanderParams
    from flightstack.logger import actuator_limit_params, open_flight_logger
    from flightstack.logger.feed import sim_info_entries, store_params
    from flightstack.paramtable import build_param_store
    from sim.siminfo import sim_info

    path.parent.mkdir(parents=True, exist_ok=True)
    values, _ = store_params(build_param_store(gains, CommanderParams()))
    _, defaults = store_params(build_param_store())
    lim = chain.limits
    limits = actuator_limit_params(lim.u_gimbal_max, lim.u_spin_min, lim.u_spin_max)
    info = sim_info(cfg.seed, cfg.ideal, truth, wind, actuators="gimbal" if cfg.gimbal else "paper",
                    ground=False, source="scenario", **(cfg.log_info or {}))
    flog = open_flight_logger(path=path, params={**values, **limits}, param_defaults={**defaults, **limits},
                              info={"sys_name": "holonomic-tricopter", "scenario": name,
                                    "paper_laws": int(cfg.paper_laws),
                                    **sim_info_entries(info, hat.to_dict())})
    flog.log_mission_waypoints(0.0, scen.waypoints)  # the whole mission, however long this flight
    return flog


def _log_period(flog, t: float, meas: Measurement, sp: PoseSetpoint, chain: ControlChain, out) -> None:
    """One ULog period of an in-process scenario: what the chain flew on, its setpoint and TA states."""
    w0 = chain.signals[0:3]
    flog.log_local_position(t, meas.x0, meas.v0, None, meas.R0)
    flog.log_attitude(t, meas.R0, w0)
    flog.log_setpoint(t, sp.x, sp.v, sp.a, sp.R_d, sp.w_d)
    f0, n0 = chain.wrench
    flog.log_wrench(t, f0, n0, meas.R0)
    flog.log_ta_states(t, out.q_d, out.psi, out.u, q=meas.R0i[:, :, 2], u_raw=out.u_raw, w_rel=meas.w_rel,
                       saturated=out.saturated, faults=out.vectoring_fault)
    flog.log_actuator_outputs(t, out.u)


class _CompiledPeriods:
    """Runs the vectoring periods between two pose updates through ``sim.harness.fastloop`` over the
    plant's, the sensors', the chain's and the measurement's packed state (bound once; they stay the
    objects' state)."""

    def __init__(self, plant: Plant, sensors: SensorSuite, chain: ControlChain, mws: np.ndarray,
                 rec: _Recorder) -> None:
        self.plant, self.sensors, self.chain, self.mws, self.rec = plant, sensors, chain, mws, rec
        self.steps = round(1.0 / (chain.gains.rates.vectoring_hz * plant.dt))
        self._chain_ws = chain.workspace()
        self._calm = np.zeros((chain.pose_every, 3))  # the winds argument when the kernel evaluates it
        # the sensor normals, drawn a block of pose periods ahead (the same rows as one draw a run)
        self._block = 256 * chain.pose_every
        self._z: tuple[np.ndarray, np.ndarray] = sensors.draw(0)
        self._zk = 0

    def _draw(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The next m samples' normals (``SensorSuite.draw`` rows, in order)."""
        z_imu, z_att = self._z
        if self._zk + m > len(z_imu):
            more = self.sensors.draw(max(self._block, m))
            self._z = z_imu, z_att = (np.concatenate([z_imu[self._zk:], more[0]]),
                                      np.concatenate([z_att[self._zk:], more[1]]))
            self._zk = 0
        k = self._zk
        self._zk = k + m
        return z_imu[k : k + m], z_att[k : k + m]

    def run(self, k: int, m: int, noise: np.ndarray) -> None:
        plant, chain = self.plant, self.chain
        ws = plant.workspace()
        wind_given = plant.wind_in_python
        winds = self._calm
        if wind_given:
            winds = np.zeros((m, 3))
            for j in range(m):
                winds[j] = plant.wind.velocity((plant.n + j * self.steps) * plant.dt)
        z_imu, z_att = self._draw(m)
        rec = self.rec
        chain.start_periods()
        _, ok = run_periods(m, *ws, plant.y, plant.n, self.steps, winds, wind_given, z_imu, z_att,
                            self.sensors.kernel_args(), noise, *self._chain_ws, self.mws,
                            rec.y[k : k + m], rec.u[k : k + m], rec.q_d[k : k + m], rec.sat[k : k + m])
        plant.n += m * self.steps
        if not ok:
            raise ValueError("actuator command is not finite")


class _Recorder:
    """Timeseries at the vectoring rate, the plant's names and shapes (TA 2 is index 1)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.t = np.empty(n)
        self.y = np.empty((n, 54))
        self.u = np.empty((n, 3, 3))
        self.x0_d = np.empty((n, 3))
        self.R0_d = np.empty((n, 3, 3))
        self.q_d = np.empty((n, 3, 3))
        self.sat = np.empty(n, dtype=bool)

    def record(self, k, t, y, u_applied, sp, out) -> None:
        self.t[k] = t
        self.y[k] = y
        self.u[k] = u_applied
        self.x0_d[k] = sp.x
        self.R0_d[k] = sp.R_d
        self.q_d[k] = out.q_d
        self.sat[k] = out.saturated.any()

    @property
    def x0(self) -> np.ndarray:
        return self.y[:, 0:3]

    @property
    def v0(self) -> np.ndarray:
        return self.y[:, 3:6]

    @property
    def R0(self) -> np.ndarray:
        return self.y[:, 6:15].reshape(-1, 3, 3)

    @property
    def w0(self) -> np.ndarray:
        return self.y[:, 15:18]

    @property
    def R(self) -> np.ndarray:
        return self.y[:, 18:45].reshape(-1, 3, 3, 3)

    @property
    def w(self) -> np.ndarray:
        return self.y[:, 45:54].reshape(-1, 3, 3)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("t", "x0", "v0", "R0", "w0", "R", "w", "u", "x0_d", "R0_d",
                                               "q_d", "sat")}

    def save(self, path: Path) -> None:
        a = self.arrays()
        a.pop("sat")
        np.savez_compressed(path, **a)


def compute_metrics(name: str, rec: _Recorder, chain: ControlChain, plant: Plant, duration: float,
                    wall: float) -> dict:
    """The metrics of the scenario issue (percentages: Psi% = 50 Psi, 100 % at Psi = 2)."""
    a = rec
    t = a.t
    final = t >= min(duration - 1.0, t[-1])
    after = t >= min(0.5, t[-1])
    e_x = a.x0 - a.x0_d
    e_norm = np.linalg.norm(e_x, axis=1)
    psi0 = psi0_many(a.R0, a.R0_d)
    psi = psi_true(a.R0, a.R, a.q_d)
    ug = np.abs(a.u[:, :, :2])
    # attitude error: total rotation angle between R0 and R0_d
    Rerr = np.einsum("nji,njk->nik", a.R0_d, a.R0)
    ang = np.degrees(np.arccos(np.clip(0.5 * (np.trace(Rerr, axis1=1, axis2=2) - 1.0), -1.0, 1.0)))
    m = {
        "psi0_max_pct": float(50.0 * psi0.max()),
        "psi0_max_after_transient_pct": float(50.0 * psi0[after].max()),
        "psi0_final_pct": float(50.0 * psi0[final].max()),
        "attitude_error_final_deg": float(ang[final].max()),
        "position_error_max_m": float(e_norm.max()),
        "position_error_final_m": float(e_norm[final].max()),
        "altitude_error_max_m": float(np.abs(e_x[:, 2]).max()),
        "altitude_error_max_after_transient_m": float(np.abs(e_x[after, 2]).max()),
        "psi_ta_max_pct": float(50.0 * psi[after].max()),
        "psi_ta2_max_pct": float(50.0 * psi[after, 1].max()),
        "u_gimbal_max_nm": float(ug.max()),
        "u_gimbal_p99_after_1s_nm": float(np.percentile(ug[t >= 1.0], 99)) if np.any(t >= 1.0) else 0.0,
        "saturation_fraction": float(a.sat.mean()),
        "plant_envelope_exceeded": plant.envelope_exceeded,
        "spin_mean_rad_s": float(a.w[:, :, 2].mean()),
        "sim_seconds": float(duration),
        "wall_seconds": float(wall),
        "real_time_factor": float(duration / wall),
    }
    if name == "step30" or name == "pitch90":
        # yaw and roll of the final attitude (ZYX of FRD in NED), degrees
        from flightstack.frames import R0_to_ned_frd, euler_zyx_from_R

        ypr = np.degrees(euler_zyx_from_R(R0_to_ned_frd(a.R0[-1])))
        m["final_yaw_pitch_roll_deg"] = [float(x) for x in ypr]
    if name == "pitch90":
        rate = nutation_rate(a.R[:, 1], a.w[:, 1])
        f, pxx = nutation_spectrum(t, rate, 5.0)
        # the plain maximum of 120-360 Hz (refined by a parabola) and its PSD over the band's largest
        # more than 5 Hz from it
        peak, ratio = nutation_peak(f, pxx, (120.0, 360.0), 5.0)
        spin2 = float(a.w[t >= 5.0, 1, 2].mean())
        est = spin2 / np.pi  # Eq. (19)
        m["nutation_peak_hz"] = peak
        m["nutation_estimate_hz"] = est
        m["nutation_deviation_pct"] = float(100.0 * (peak - est) / est)
        m["nutation_peak_ratio"] = ratio
        m["spin_ta2_mean_rad_s"] = spin2
    return m


__all__ = ["SCENARIOS", "RunConfig", "run_scenario", "make_scenario", "compute_metrics", "R0_from_h_deg"]
