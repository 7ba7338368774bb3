"""The control chain of Fig. 4 as the vehicle runs it: signal conditioning (Section 5.1.2), pose
law (Eq. 37) and allocation (Eqs. 39-40) at the pose rate, q_d shaping and the three vectoring
loops (Eq. 28a) at the vectoring rate, then the stack's own command saturation (Eq. 46).

Inputs are measurements, never truth: body-0 attitude, gyro and accelerometer samples, encoder
attitudes of the TAs (^0 R_i), TA relative rates, position and velocity. The chain holds the
stack's estimates of the vehicle parameters (the paper's hat quantities).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from flightstack.butterworth import Butterworth2
from flightstack.control.allocation import allocate, allocation_matrix
from flightstack.control.filters import QdShaper
from flightstack.control.gains import Gains
from flightstack.control.pose import PoseController
from flightstack.control.prediction import DelayPredictor
from flightstack.control.step import CHAIN_LAYOUT, C, acting_into, pose_step, vectoring_step
from flightstack.model import XL430, ActuatorLimits, VehicleParams
from flightstack.trajectory.pose import PoseSetpoint
from flightstack.workspace import ScalarField

__all__ = ["Measurement", "ControlChain", "ChainOutput", "GimbalAlignment"]

E3 = np.array([0.0, 0.0, 1.0])


class GimbalAlignment:
    """Arming: bring the gimbals from wherever they are to the allocation's pointing inside the XL430
    envelope, before the spin motors start.

    Disarmed, the gimbal servos are unpowered (the hardware HAL turns their torque off) and nothing holds
    the TAs: in the SITL's wind the drag on a TA, applied ``AeroParams.arm_i`` above its centre, tips it
    over (measured: 30-120 deg from vertical after a few seconds on the ground, swinging at 2-3 rad/s).
    The q_d shaper alone (a 30 Hz critically damped model, ``QdShaper``) answers such a step with a
    peak rate of about w_n theta / e (~100 rad/s for 90 deg), far above the XL430's no-load speed
    (5.97 rad/s): the vectoring loop saturated and the plant counted the commands outside the XL430
    line (``envelope_exceeded``, 16-207 samples per arming in the SITL).

    Here each TA's pointing is led by a virtual target (q_v, w_v) on S^2 that starts on the measured
    pointing and its measured tilt rate (no rate step) and moves towards the goal with
    |w_v| <= ``rate`` and |dw_v/dt| <= ``acc``: the braking curve |w| = min(rate, sqrt(2 acc theta),
    k theta) along the geodesic (PX4's braking-distance rule, flightstack.navigator.shaper), its rate
    vector slewed at ``acc``. The shaper takes (q_v, w_v) as its target and feed-forward rate and
    follows without lag. The spin motors stay stopped (no torque) until every TA is aligned
    (``done``): no thrust while a propeller points sideways. The torque this asks of an XL430 is
    J_perp acc (< 0.01 N m at 100 rad/s^2, J_perp <= 7.9e-5 kg m^2, Table 1) plus the vectoring
    loop's feedback, inside the line tau_stall (1 - |w| / w_0) = 0.7 N m at |w| = w_0 / 2.
    """

    RATE_FRACTION = 0.5  # rate = RATE_FRACTION x XL430 no-load speed: half the stall torque remains
    ACC = 100.0  # [rad/s^2] the target's angular acceleration (J_perp ACC < 0.01 N m)
    K = 20.0  # [1/s] the linear zone of the braking curve near the goal (no chattering at arrival)
    TOL = math.radians(0.5)  # [rad] aligned: every target within TOL of its goal, slower than K TOL

    def __init__(self, q: np.ndarray, w: np.ndarray, servo: XL430 | None = None) -> None:
        self.rate = self.RATE_FRACTION * (servo or XL430()).no_load_speed
        self.q = np.array(q, dtype=float) / np.linalg.norm(q, axis=1)[:, None]
        w = np.array(w, dtype=float)
        self.w = w - np.sum(w * self.q, axis=1)[:, None] * self.q  # tangent to S^2 at q
        self.done = False

    def step(self, goal: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the targets by dt towards goal (3, 3) (rows unit); returns (q_v, w_v)."""
        arrived = True
        for i in range(3):
            q, w = self.q[i], self.w[i]
            c = np.cross(q, goal[i])
            sn, cs = float(np.linalg.norm(c)), float(q @ goal[i])
            theta = math.atan2(sn, cs)
            if sn > 1e-12:
                axis = c / sn
            elif cs < 0.0:  # antipodal: any axis perpendicular to q
                a = np.cross(q, E3 if abs(q[2]) < 0.9 else np.array([1.0, 0.0, 0.0]))
                axis = a / np.linalg.norm(a)
            else:
                axis = np.zeros(3)
            speed = min(self.rate, math.sqrt(2.0 * self.ACC * theta), self.K * theta)
            dw = speed * axis - w
            n = float(np.linalg.norm(dw))
            if n > self.ACC * dt:
                dw *= self.ACC * dt / n
            w = w + dw
            # q by the exact rotation w dt (Rodrigues), w re-projected on the new tangent plane
            th = float(np.linalg.norm(w)) * dt
            if th > 1e-15:
                k = w * dt / th
                q = q * math.cos(th) + np.cross(k, q) * math.sin(th) + k * (k @ q) * (1.0 - math.cos(th))
                q /= np.linalg.norm(q)
            w = w - (w @ q) * q
            self.q[i], self.w[i] = q, w
            arrived &= theta < self.TOL and float(np.linalg.norm(w)) <= self.K * self.TOL
        self.done = arrived
        return self.q, self.w


@dataclass
class Measurement:
    """What the chain flies on, at one vectoring instant.

    x0 (3,) [m], v0 (3,) [m/s]: position and velocity, inertial (ENU)
    R0 (3,3): estimated ^I R_0
    gyro (3,) [rad/s], accel (3,) [m/s^2]: IMU samples, body 0 (specific force)
    R0i (3,3,3): measured ^0 R_i (encoders)
    w_rel (3,3) [rad/s]: ^i omega_{i/0}, TA rates relative to body 0, frame i
    ta_gain (3,): the TA observer's torque gains kap = J_hat / J (the delay compensation's model)
    """

    x0: np.ndarray
    v0: np.ndarray
    R0: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    R0i: np.ndarray
    w_rel: np.ndarray
    ta_gain: np.ndarray = field(default_factory=lambda: np.ones(3))


@dataclass
class ChainOutput:
    """(Reused by every ``step``: copy what you keep.) u (3,3) saturated command (row i =
    ^i u_i [N m]); u_raw before saturation; q_d (3,3) the
    shaped ^0 q_{i_d} the vectoring loop received; psi (3,) Psi_i against it; saturated (3,3)
    bool; psi0 of the last pose update; faults (vectoring per TA, pose)."""

    u: np.ndarray
    u_raw: np.ndarray
    q_d: np.ndarray
    psi: np.ndarray
    saturated: np.ndarray
    psi0: float
    vectoring_fault: np.ndarray
    pose_fault: int


class ControlChain:
    """Pose law + allocation + shaper + vectoring x3 + saturation.

    params_hat: the stack's VehicleParams estimates; gains: flightstack.control.gains.Gains;
    paper_laws: True flies the paper's laws alone (integral action off).
    """

    def __init__(self, params_hat: VehicleParams, gains: Gains, limits: ActuatorLimits | None = None,
                 paper_laws: bool = False) -> None:
        self.paper_laws = paper_laws
        if paper_laws:
            gains = replace(gains, integral=replace(gains.integral, enabled=False))
        self.P = params_hat
        self.gains = gains
        self.limits = limits or ActuatorLimits()
        # the vectoring group's packed state (flightstack.control.step): the arrays below are views
        self._cw = cw = np.zeros(CHAIN_LAYOUT.size)
        ws = CHAIN_LAYOUT.views(cw)
        self._sc = ws["sc"]
        self._lim = ws["lim"]
        self._lim[:] = self.limits.as_array()
        self.dt = 1.0 / gains.rates.vectoring_hz
        self._sc[C.DT] = self.dt
        self.pose_every = round(gains.rates.vectoring_hz / gains.rates.pose_hz)
        self.pose = PoseController(params_hat, gains, buf=ws["pose"])
        sg = gains.shaper
        self.shaper = QdShaper(self.dt, sg.f_n, sg.f_spin, sg.spin_slew, hold_steps=self.pose_every,
                               buf=ws["shaper"])
        fc = gains.filter.fc
        fs = gains.rates.vectoring_hz
        # one 9-channel Butterworth for [w0, w0_dot, v0_dot]
        self._sig_f = Butterworth2(fs, fc, 9, buf=ws["sig_bw"])
        self._sig_x = ws["sig_x"]
        # [x0, v0] for the pose law, through the same Butterworth at the pose rate (``pose_group``)
        self._xv_f = Butterworth2(gains.rates.pose_hz, fc, 6, buf=ws["xv_bw"])
        self._sc[C.POSE_DT] = self.pose_every * self.dt
        self._sc[C.HOLD_STEPS] = self.shaper.hold_steps
        self._sc[C.F_MAX] = gains.allocation.f_max
        self._gyro_prev = ws["gyro_prev"]
        self._q_d = ws["q_d"]
        self._W_d = ws["W_d"]
        self._dW_d = ws["dW_d"]
        # the output of ``step``, reused: its arrays are overwritten by the next call
        self._out = ChainOutput(ws["u"], ws["u_raw"], self._q_d, ws["psi"],
                                np.zeros((3, 3), dtype=np.bool_), 0.0, np.zeros(3, dtype=np.int64), 0)
        self._acting = np.zeros((3, 3))
        self._pose_k = -1
        self.q_prev = ws["q_prev"]
        self.q_prev[:] = E3
        self._q_a, self._spin_a = ws["q_a"], ws["spin_a"]
        self.gE3 = ws["gE3"]
        self.gE3[:] = params_hat.g * E3
        sc = self._sc
        ws["J"][:] = params_hat.J
        ws["p"][:] = params_hat.p
        ws["r"][:] = params_hat.r
        sc[C.M], sc[C.B_T], sc[C.B_M], sc[C.G] = params_hat.m, params_hat.b_T, params_hat.b_m, params_hat.g
        self._vec_args = (ws["J"], params_hat.m, ws["p"], ws["r"], params_hat.b_T, params_hat.b_m,
                          params_hat.g)
        vg = gains.vectoring
        self._set_vectoring_gains(vg.k_q, vg.k_omega, vg.gamma)
        # the command delay compensated by predicting the TA states (0: off, Eq. (28a) on the sample)
        self.predictor = DelayPredictor(params_hat, vg.delay_comp, self.dt, buf=ws["predictor"])
        # arming: the gimbals led to the allocation's pointing before the spin-up (GimbalAlignment)
        self.alignment: GimbalAlignment | None = None
        self._align_goal = np.tile(E3, (3, 1))
        self._align_spin = np.zeros(3)

    # the vectoring group's counters, in its workspace
    k = ScalarField(C.K, int)
    _have_prev = ScalarField(C.HAVE_PREV, bool)
    samples = ScalarField(C.SAMPLES, int)
    saturation_count = ScalarField(C.SATURATION_COUNT, int)
    alloc_saturated = ScalarField(C.ALLOC_SATURATED, bool)
    #: on the ground: the integral action may only unwind
    hold_integral = ScalarField(C.HOLD_INTEGRAL, bool)
    _xv_started = ScalarField(C.XV_STARTED, bool)

    @property
    def psi0(self) -> float:
        """Psi_0 (Eq. 35) of the last pose update."""
        return self.pose.psi0

    @property
    def pose_fault(self) -> int:
        """The last pose update's fault (flightstack.control.pose.POSE_FAULT_*)."""
        return self.pose.fault

    @property
    def wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """(^I f_0_d (3,) [N], ^0 n_0_d (3,) [N m]): the last pose update's wrench (copies)."""
        return self.pose.wrench

    @property
    def output(self) -> ChainOutput:
        """The last vectoring period's output (reused: its arrays are overwritten by the next period)."""
        return self._out

    def workspace(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(workspace, command history, saturation flags, faults): what ``vectoring_step`` takes, for a
        compiled loop that runs the vectoring group itself (flightstack.runtime.fastpath,
        sim.harness.fastloop)."""
        o = self._out
        return self._cw, self.predictor.history, o.saturated, o.vectoring_fault

    def start_periods(self) -> None:
        """Before a compiled loop's vectoring periods in a run of measurements: w0_dot from the previous
        sample (the in-process scenarios sample every period)."""
        self._have_prev = True

    def _set_vectoring_gains(self, k_q: float, k_w: float, gamma: float) -> None:
        self._vec_gains = (k_q, k_w, gamma)
        self._sc[C.K_Q], self._sc[C.K_W], self._sc[C.GAMMA] = k_q, k_w, gamma

    def set_gains(self, gains: Gains) -> None:
        """New gains, from the next period on (PX4's ``parameters_updated()``): the pose law's, the
        vectoring law's (Eq. 28a) and the delay compensation's. The rates, the shaper and the filters keep
        the values they were built with until the next start; ``paper_laws`` keeps the integral off."""
        if self.paper_laws:
            gains = replace(gains, integral=replace(gains.integral, enabled=False))
        self.gains = gains
        self.pose.gains = gains
        self._sc[C.F_MAX] = gains.allocation.f_max
        vg = gains.vectoring
        self._set_vectoring_gains(vg.k_q, vg.k_omega, vg.gamma)
        if vg.delay_comp != self.predictor.tau:
            self.predictor.set_delay(vg.delay_comp)

    # --- start ---------------------------------------------------------------------------------
    def hover_allocation(self, R0: np.ndarray,
                         R0i: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(q_d (3,3) body 0, spin_d (3,)) that hold the vehicle still at attitude R0 (gravity
        and the co-rotating propeller torques cancelled), for the aligned start of Eq. (48)."""
        P = self.P
        R0i = np.stack([np.eye(3)] * 3) if R0i is None else R0i
        A = allocation_matrix(R0, R0i, np.ones(3), P.r, P.p, P.b_m)
        f0 = P.mass_total * self.gE3
        _, q_d, spin_d = allocate(f0, np.zeros(3), A, R0, self.q_prev, P.b_T)
        return q_d, spin_d

    def reset(self, R0: np.ndarray, q_d: np.ndarray, spin_d: np.ndarray, gyro: np.ndarray | None = None,
              accel_inertial: np.ndarray | None = None, w_tilt: np.ndarray | None = None,
              align: bool = False) -> None:
        """Start the filters and the shaper in steady state (no start-up transient).

        w_tilt (3, 3): the measured pointing rates (body 0, row i perpendicular to q_d[i]) the shaper
        starts with (None: at rest). align: lead the gimbals from q_d to the allocation's pointing
        inside the XL430 envelope first, the spin held until they are there (``GimbalAlignment``;
        ``aligning`` is True until then)."""
        self.shaper.reset(q_d, spin_d, w=w_tilt)
        self.q_prev[:] = q_d
        self.alignment = None
        if align:
            self.alignment = GimbalAlignment(q_d, np.zeros((3, 3)) if w_tilt is None else w_tilt)
            self._align_goal[:] = self.alignment.q  # braking where they are until the first allocation
            self._align_spin[:] = 0.0
            # the spin held where it was (a stopped motor's drift: no thrust, and no negative torque
            # asked of a motor whose lower limit is 0, Eq. (46b))
            self._idle_spin = np.array(self.shaper.spin)
        init = np.zeros(9)
        if gyro is not None:
            init[0:3] = gyro
            self._gyro_prev[:] = gyro
        if accel_inertial is not None:
            init[6:9] = accel_inertial
        self._sig_f.reset(init)
        self._have_prev = gyro is not None
        self._xv_started = False
        self.pose.reset()
        self.predictor.reset()
        self.k = 0
        self._pose_k = -1

    # --- one vectoring period ------------------------------------------------------------------
    @property
    def aligning(self) -> bool:
        """True while the arming alignment of the gimbals runs (``reset(..., align=True)``)."""
        return self.alignment is not None

    @property
    def pose_due(self) -> bool:
        """True when the next ``step`` runs the pose law and allocation (and reads the setpoint)."""
        return self.k % self.pose_every == 0 and self._pose_k != self.k

    @property
    def pose_started(self) -> bool:
        """True once the pose group has run since the last ``reset``."""
        return self._pose_k >= 0

    def step(self, m: Measurement, sp: PoseSetpoint | Callable[[], PoseSetpoint]) -> ChainOutput:
        """One vectoring period: (every pose_every-th call) ``pose_group``, then ``vectoring_group``.
        ``sp`` may be a callable, evaluated only on pose ticks."""
        if self.pose_due:
            self.pose_group(m, sp() if callable(sp) else sp)
        return self.vectoring_group(m)

    def pose_group(self, m: Measurement, sp: PoseSetpoint) -> None:
        """The pose rate group: Eq. (37) and the allocation, Eqs. (39)-(40); sets the shaper's target.
        One compiled call over the chain's workspace (flightstack.control.step.pose_step).

        Uses the filtered body rate of the last vectoring period. ``hold_integral`` (e.g. on the
        ground) lets the integral action only unwind.

        Position and velocity pass the Butterworth of Section 5.1.2 (filter.fc, at the pose rate;
        started on the first measurement after ``reset``) like the other estimated signals: the pose
        law's velocity gain, (zeta + K_x / K_v) M ~ 13 N s/m, turned the measurement's white noise
        (5 mm/s in the scenarios) into ~0.2 deg of q_d jitter at every 500 Hz update, the broadband
        TA motion under the nutation line of Eq. (19) (docs/measured.md)."""
        aligning = self.alignment is not None
        finite = pose_step(self._cw, m.x0, m.v0, m.R0, m.R0i, m.w_rel, sp.x, sp.v, sp.a, sp.R_d, sp.w_d,
                           sp.dw_d, aligning)
        if aligning and finite:
            # the allocation is the alignment's goal (the shaper's target comes from GimbalAlignment
            # at the vectoring rate)
            q_d = self._q_a
            self._align_goal[:] = q_d / np.linalg.norm(q_d, axis=1)[:, None]
            self._align_spin[:] = self._spin_a
            self.q_prev[:] = q_d
        self._pose_k = self.k

    def vectoring_group(self, m: Measurement) -> ChainOutput:
        """The vectoring rate group: Section 5.1.2's filters, the shaper, Eq. (28a) x3, Eq. (46).
        With a compensated delay, Eq. (28a) runs on the TA states predicted to the instant the
        command acts (flightstack.control.prediction)."""
        aligning = self.alignment is not None
        if aligning:
            self._align_step(self.shaper)
        o = self._out
        vectoring_step(self._cw, self.predictor.history, o.saturated, o.vectoring_fault, m.gyro, m.accel,
                       m.R0, m.R0i, m.w_rel, m.ta_gain, aligning)
        o.q_d = self._q_d
        o.psi0 = self.psi0
        o.pose_fault = self.pose_fault
        return o

    def _align_step(self, sh: QdShaper) -> None:
        """The shaper's target and feed-forward rate from the alignment; on arrival the allocation's
        pointing and spin (the spin-up then follows the shaper's slew limit, spin_slew)."""
        al = self.alignment
        q_v, w_v = al.step(self._align_goal, self.dt)
        if al.done:
            self.alignment = None
            sh.set_target(self._align_goal, self._align_spin)
            return
        sh.q_t[:] = q_v
        sh.w_t[:] = w_v
        sh.spin_t[:] = self._idle_spin
        sh.left[0] = 0  # no hold towards an allocation meanwhile

    @property
    def u_acting(self) -> np.ndarray:
        """(3, 3) the torque acting on the TAs over the coming period: the last command, or with a
        compensated delay the mean of the commands sent earlier that act then (``DelayPredictor``);
        reused by the next call."""
        acting_into(self._cw, self.predictor.history, self._acting)
        return self._acting

    def ta_setpoints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, W_d, dW_d (3, 3) body 0, spin_d (3,) [rad/s]): what the vectoring loops track now, the
        shaper's output (copies)."""
        return self._q_d.copy(), self._W_d.copy(), self._dW_d.copy(), np.array(self.shaper.spin, dtype=float)

    @property
    def signals(self) -> np.ndarray:
        """(9,) the filtered [w0 (body 0), w0_dot, v0_dot (inertial)] of Section 5.1.2."""
        return self._sig_f._y.copy()
