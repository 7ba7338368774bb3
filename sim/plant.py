"""The plant: four-body tricopter with physical actuators, ground, wind and sensors.

``Plant.step(u, steps)`` advances ``steps`` RKMK4 steps of ``dt`` holding the command as the
actuators do (sim.actuators); drag comes from the wind model (``wind=None``: no air at all), the
ground from sim.ground (``ground=False``: free space, as the paper's scenarios fly). Sensors, when
given, are sampled at their own instants and the last sample is kept in ``plant.sample``.

Cost: one compiled call (``_advance``) per stretch between sensor instants holds the command,
evaluates a DefaultGust, integrates and samples a SensorSuite, on arguments bound once (the
workspace below), so the 2 kHz lockstep pays the interpreter once per period; other winds are
evaluated before it and other sensor objects sampled after it.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numba import njit

from flightstack.model import XL430, ActuatorLimits, VehicleParams
from sim.actuators import PhysicalActuators
from sim.dynamics import N_PARAMS, PlantState, pack_params
from sim.ground import GroundParams
from sim.integrator import MODE_PAPER, N_STATS, ST_ENVELOPE, ST_SATURATED, command_hold, rkmk4_steps
from sim.sensors import SensorSuite, sample_into
from sim.wind import GUST_LEN, GUST_MAX_FREQUENCIES, AeroParams, DefaultGust, gust_into

# Eq. (48): initial spin of every TA
INITIAL_SPIN = 744.6001

_F64 = np.dtype(np.float64)

# The plant's kernel workspace, three arrays so that a compiled call takes three arguments instead
# of twenty (numba unboxes each argument: docs/measured.md, Costs), laid out so that the kernel gets every
# part as a view without a reshape. The arrays the plant and its actuators expose
# (plant._mp, plant.acc, plant.u_applied, actuators.hold, ...) are views of them.
# ws (flat): the parameters mp, the actuator limits lim and act, drag (arm, rho), the ground's gp,
#     dt, the flags mode, air, ground, then the state the kernels update: acc (15,), stats, wind now,
#     then the DefaultGust the kernel evaluates (gust: DefaultGust.as_array(), gust_on: 1 when it does)
# m33 (4, 3, 3): the held command hold, the ground anchors, u_applied, the feet
# m43 (3, 4, 3): drag's cda, the extra forces and moments of ``step`` (f_wind, n_wind)
# (numba compiles the offsets in as constants; a changed source gets a cache of its own,
# flightstack.kernel_cache)
_WS_PARTS = (("mp", N_PARAMS), ("lim", 3), ("act", 4), ("arm", 4), ("rho", 1), ("gp", 5), ("dt", 1),
             ("mode", 1), ("air", 1), ("ground", 1), ("acc", 15), ("stats", N_STATS), ("wind", 3),
             ("gust", GUST_LEN), ("gust_on", 1))
_M33_HOLD, _M33_ANCHORS, _M33_UAPP, _M33_FEET = range(4)
_M43_CDA, _M43_F, _M43_N = range(3)


def _layout(parts: tuple[tuple[str, int], ...]) -> tuple[dict[str, tuple[int, int]], int]:
    """({name: (start, end)}, total length) of parts laid end to end."""
    spans, lo = {}, 0
    for name, size in parts:
        spans[name] = (lo, lo + size)
        lo += size
    return spans, lo


_WS, _WS_LEN = _layout(_WS_PARTS)
(_W_MP, _W_LIM, _W_ACT, _W_ARM, _W_RHO, _W_GP, _W_DT, _W_MODE, _W_AIR, _W_GROUND, _W_ACC, _W_STATS,
 _W_WIND, _W_GUST, _W_GUST_ON) = (_WS[name][0] for name, _ in _WS_PARTS)


@njit(cache=True)
def plant_steps(ws, m33, m43, y, u, n, nsteps, hold_u):
    """``nsteps`` integration steps of the plant's packed state (``Plant.workspace`` and y) from step
    n: the actuators' hold of command u (when hold_u), the DefaultGust at n dt (when the workspace
    holds one; any other wind is the one ``set_wind`` wrote), the RKMK4 steps. False if u is not
    finite (nothing stepped)."""
    mp = ws[_W_MP:_W_LIM]
    lim = ws[_W_LIM:_W_ACT]
    act = ws[_W_ACT:_W_ARM]
    mode = int(ws[_W_MODE])
    hold = m33[_M33_HOLD]
    stats = ws[_W_STATS:_W_WIND]
    if hold_u and not command_hold(mp, y, u, mode, lim, act, hold, stats):
        return False
    acc = ws[_W_ACC:_W_STATS]
    dt = ws[_W_DT]
    wind = ws[_W_WIND:_W_GUST]
    if ws[_W_GUST_ON] != 0.0:
        gust_into(ws[_W_GUST:_W_GUST_ON], n * dt, wind)
    f_user, n_user, cda = m43[_M43_F], m43[_M43_N], m43[_M43_CDA]
    arm, rho, air = ws[_W_ARM:_W_RHO], ws[_W_RHO], ws[_W_AIR] != 0.0
    feet, gp, anchors, u_applied = m33[_M33_FEET], ws[_W_GP:_W_DT], m33[_M33_ANCHORS], m33[_M33_UAPP]
    ground = ws[_W_GROUND] != 0.0
    # the paper's actuators with and without the ground get the mode and the ground flag as constants,
    # so that numba compiles a step for each without the branches it does not take (the same
    # arithmetic, a third faster: docs/measured.md)
    if mode == MODE_PAPER and ground:
        rkmk4_steps(mp, y, hold, MODE_PAPER, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet,
                    gp, anchors, True, acc, u_applied, stats)
    elif mode == MODE_PAPER:
        rkmk4_steps(mp, y, hold, MODE_PAPER, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet,
                    gp, anchors, False, acc, u_applied, stats)
    else:
        rkmk4_steps(mp, y, hold, mode, act, nsteps, dt, f_user, n_user, wind, cda, arm, rho, air, feet, gp,
                    anchors, ground, acc, u_applied, stats)
    return True


@njit(cache=True)
def set_wind(ws, w):
    """The wind (3,) [m/s] of the next ``plant_steps`` for a wind the kernel does not evaluate."""
    for a in range(3):
        ws[_W_WIND + a] = w[a]


@njit(cache=True)
def plant_acc(ws):
    """The accelerations at the present state (dv0, dw0, dw: (15,)), a view of the workspace."""
    return ws[_W_ACC:_W_STATS]


@njit(cache=True)
def plant_u_applied(m33):
    """The torque (3, 3) acting on each TA now, frame i, a view of the workspace."""
    return m33[_M33_UAPP]


@njit(cache=True)
def _advance(ws, m33, m43, y, u, n, nsteps, hold_u, sample, s_state, s_geom, cursor, block):
    """One chunk of ``Plant.step`` in one compiled call from step n: ``plant_steps``, and, when
    ``sample``, the SensorSuite sample of the final state at its instant (n + nsteps) dt
    (``sim.sensors.sample_into`` with the suite's ``sampler_args``).

    Returns (-1, -1) if u is not finite (nothing stepped), else the sample's (flags, row)
    ((0, -1) without one).
    """
    if not plant_steps(ws, m33, m43, y, u, n, nsteps, hold_u):
        return -1, -1
    if not sample:
        return 0, -1
    acc = ws[_W_ACC:_W_STATS]
    dt = ws[_W_DT]
    return sample_into(y[6:15].reshape((3, 3)), y[15:18], acc[0:3], y[18:45].reshape((3, 3, 3)), y[0:3],
                       (n + nsteps) * dt, s_state, s_geom, cursor, block)


class WindModel(Protocol):
    def velocity(self, t: float) -> np.ndarray: ...


class Sensors(Protocol):
    rate: float

    def sample(self, t: float, x0: np.ndarray, v0: np.ndarray, R0: np.ndarray, w0: np.ndarray,
               R: np.ndarray, w: np.ndarray, dv0: np.ndarray) -> Any: ...


def initial_state(spin: float = INITIAL_SPIN, z0: float = 0.0965) -> PlantState:
    """Eq. (48): x0 = [0, 0, 0.0965] m, at rest, R0 = R_i = 1, every TA spinning ``spin`` e3."""
    s = PlantState()
    s.x0[2] = z0
    s.w[:, 2] = spin
    return s


class Plant:
    """The simulated vehicle (truth).

    params     VehicleParams (truth); state: PlantState (default Eq. (48), TAs spinning 744.6 rad/s)
    dt         integration step [s]
    ground     landing-gear contact on (True, default) or free space
    wind       a wind model with ``velocity(t)`` (sim.wind), or None for no air (no drag at all)
    actuators  "paper" or "gimbal" (sim.actuators)
    sensors    optional sensor suite sampled at ``sensors.rate`` [Hz]
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        state: PlantState | None = None,
        dt: float = 1e-4,
        ground: bool = True,
        wind: WindModel | None = None,
        actuators: str = "paper",
        sensors: Sensors | None = None,
        aero: Any = None,
        ground_params: GroundParams | None = None,
        limits: ActuatorLimits | None = None,
        servo: XL430 | None = None,
    ) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: must be a positive number of seconds, got {dt}")
        self.params = params if params is not None else VehicleParams()
        self.dt = float(dt)
        self._ws = ws = np.zeros(_WS_LEN)
        self._m33 = m33 = np.zeros((4, 3, 3))
        self._m43 = m43 = np.zeros((3, 4, 3))
        self._mp = self._ws_part("mp", pack_params(self.params))
        self.y = (state if state is not None else initial_state()).to_vector()
        self.ground = bool(ground)
        self.ground_params = ground_params or GroundParams()
        m33[_M33_FEET] = self.ground_params.feet(self.params)
        self._feet = m33[_M33_FEET]
        self._gp = self._ws_part("gp", self.ground_params.as_array())
        self._anchors = m33[_M33_ANCHORS]
        self.wind = wind
        if aero is None:
            aero = AeroParams()
        self.aero = aero
        m43[_M43_CDA], arm, self._rho = aero.as_arrays()
        self._cda = m43[_M43_CDA]
        self._arm = self._ws_part("arm", arm)
        self._wrench_set = False  # m43's extra wrenches hold a step's f_wind / n_wind
        self.actuators = act = PhysicalActuators(actuators, limits or ActuatorLimits(), servo or XL430())
        # the actuators' arrays move into the workspace (same values, the kernels' one state)
        act.lim = self._ws_part("lim", act.lim)
        act.act = self._ws_part("act", act.act)
        m33[_M33_HOLD] = act.hold
        act.hold = m33[_M33_HOLD]
        ws[_W_RHO], ws[_W_DT], ws[_W_MODE] = self._rho, self.dt, act.mode
        ws[_W_AIR], ws[_W_GROUND] = self.wind is not None, self.ground
        self.sensors = sensors
        self.sample: Any = None
        self.n = 0  # steps taken; t = n * dt
        self._next_sample_n = 0
        self._sample_every = (
            max(1, round(1.0 / (sensors.rate * self.dt))) if sensors is not None else 0
        )
        self.acc = self._ws_part("acc", 0.0)  # accelerations at the current state: dv0, dw0, dw
        self.u_applied = m33[_M33_UAPP]  # torque acting on each TA now, frame i
        self.stats = self._ws_part("stats", 0.0)  # event counters, see sim.integrator ST_*
        self._wind_now = self._ws_part("wind", 0.0)
        self._wind_bound: Any = self  # the wind the workspace is set up for (none yet)
        self._wind_py = False  # the wind is evaluated in Python (not a DefaultGust)
        self._zero43 = np.zeros((4, 3))
        self._view_of: np.ndarray | None = None
        self._view_cache: tuple[np.ndarray, ...] = ()
        # a SensorSuite (its own sample, not a subclass's) is sampled inside the stepping kernel;
        # any other sensors by their ``sample`` after it
        self._suite = sensors if getattr(type(sensors), "sample", None) is SensorSuite.sample else None
        self._no_sampler = (np.zeros(1), np.zeros((4, 3, 3)), np.zeros(4, dtype=np.int64),
                            np.zeros((1, 7, 3, 3)))
        self.step(np.zeros((3, 3)), steps=0)  # accelerations and applied torque at t = 0
        if sensors is not None:
            self._take_sample()

    def _ws_part(self, name: str, value: Any) -> np.ndarray:
        """The flat workspace's part ``name`` set to ``value``, as a view."""
        lo, hi = _WS[name]
        part = self._ws[lo:hi]
        part[:] = value
        return part

    # --- state access -----------------------------------------------------------------------
    def workspace(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ws, m33, m43): the packed state that ``plant_steps`` advances with ``y``, for a compiled
        loop that steps the plant itself (sim.harness.fastloop), bound to the plant's present wind:
        a DefaultGust is evaluated inside the kernel; for any other (``wind_in_python``) the loop
        writes each chunk's wind (``set_wind``)."""
        if self.wind is not self._wind_bound:
            self._bind_wind(self.wind)
        return self._ws, self._m33, self._m43

    @property
    def wind_in_python(self) -> bool:
        """The wind is not one the kernel evaluates (see ``workspace``)."""
        if self.wind is not self._wind_bound:
            self._bind_wind(self.wind)
        return self._wind_py

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.n * self.dt

    @property
    def state(self) -> PlantState:
        """A copy of the true state."""
        return PlantState.from_vector(self.y)

    @state.setter
    def state(self, s: PlantState) -> None:
        self.y = s.to_vector()
        self._anchors[:] = 0.0

    @property
    def saturated(self) -> int:
        """Command components the actuators clipped so far (paper mode, Eq. (46))."""
        return int(self.stats[ST_SATURATED])

    @property
    def envelope_exceeded(self) -> int:
        """Gimbal commands so far outside the XL430 torque-speed envelope (paper mode, reported)."""
        return int(self.stats[ST_ENVELOPE])

    @property
    def dv0(self) -> np.ndarray:
        """Inertial acceleration of body 0 (3,) at the current state [m/s^2]."""
        return self.acc[0:3]

    # --- stepping ---------------------------------------------------------------------------
    def step(self, u: np.ndarray, steps: int = 1, f_wind: np.ndarray | None = None,
             n_wind: np.ndarray | None = None) -> None:
        """Advance ``steps`` integration steps holding command u (3,3) (row i = ^i u_i [N m]).

        f_wind (4,3) / n_wind (4,3): extra external forces (inertial) and moments (body frames)
        on bodies 0..3, added to the drag and ground wrenches (for tests).
        """
        steps = int(steps)
        if steps < 0:
            raise ValueError("steps must be non-negative")
        if not (type(u) is np.ndarray and u.dtype is _F64 and u.shape == (3, 3) and u.flags.c_contiguous):
            u = np.ascontiguousarray(u, dtype=float).reshape(3, 3)
        if f_wind is not None or n_wind is not None or self._wrench_set:
            self._set_wrench(f_wind, n_wind)
        if self.wind is not self._wind_bound:
            self._bind_wind(self.wind)
        suite = self._suite
        n = self.n
        if self._next_sample_n - n == steps and suite is not None and self.sensors is suite:
            # the lockstep call: one chunk ending at a sensor instant
            if self._wind_py:
                self._wind_now[:] = self.wind.velocity(n * self.dt)
            flags, row = _advance(self._ws, self._m33, self._m43, self.y, u, n, steps, True, True,
                                  *suite.sampler_args)
            if flags < 0:
                raise ValueError(f"actuator command is not finite: {u.tolist()}")
            self.n = n = n + steps
            self._next_sample_n = n + self._sample_every
            self.sample = suite.finish(n * self.dt, flags, row)
            return
        every, dt = self._sample_every, self.dt
        if self.sensors is not suite:
            suite = None  # sensors replaced: sampled by their ``sample``
        hold = True  # the command is held once, before the first chunk
        while True:
            # chunks end at the sensor instants
            chunk = steps
            if every and self._next_sample_n - n < steps:
                chunk = self._next_sample_n - n
            if self._wind_py:
                self._wind_now[:] = self.wind.velocity(n * dt)
            due = every > 0 and n + chunk >= self._next_sample_n
            fused = due and suite is not None
            flags, row = _advance(self._ws, self._m33, self._m43, self.y, u, n, chunk, hold, fused,
                                  *(suite.sampler_args if fused else self._no_sampler))
            if flags < 0:
                raise ValueError(f"actuator command is not finite: {u.tolist()}")
            hold = False
            self.n = n = n + chunk
            steps -= chunk
            if fused:
                self.sample = suite.finish(n * dt, flags, row)
                self._next_sample_n = n + every
            elif due:
                self._take_sample()
            if steps <= 0:
                break

    def _bind_wind(self, wind: WindModel | None) -> None:
        """Set the workspace up for ``wind``: a DefaultGust is evaluated inside the kernel (the same
        bits as its ``velocity``), any other wind by its ``velocity`` before each chunk."""
        gust = type(wind) is DefaultGust and len(wind.gust_frequencies) <= GUST_MAX_FREQUENCIES
        if gust:
            self._ws_part("gust", wind.as_array())
        self._ws[_W_GUST_ON] = gust
        self._wind_py = wind is not None and not gust
        self._wind_bound = wind

    def _set_wrench(self, f_wind: np.ndarray | None, n_wind: np.ndarray | None) -> None:
        """The extra wrenches of this step (zero where None) into the workspace."""
        fw = [None if w is None else np.asarray(w, dtype=float).reshape(4, 3) for w in (f_wind, n_wind)]
        for k, w in zip((_M43_F, _M43_N), fw, strict=True):
            self._m43[k] = 0.0 if w is None else w
        self._wrench_set = f_wind is not None or n_wind is not None

    def _views(self) -> tuple[np.ndarray, ...]:
        """(x0, v0, R0, w0, R, w, dv0) views into the state vector (valid while y is updated in place)."""
        y = self.y
        if self._view_of is not y:
            self._view_cache = (y[0:3], y[3:6], y[6:15].reshape(3, 3), y[15:18], y[18:45].reshape(3, 3, 3),
                                y[45:54].reshape(3, 3), self.acc[0:3])
            self._view_of = y
        return self._view_cache

    def _take_sample(self) -> None:
        self.sample = self.sensors.sample(self.t, *self._views())
        self._next_sample_n = self.n + self._sample_every

