"""The plant: four-body tricopter with physical actuators, ground, wind and sensors.

``Plant.step(u, steps)`` advances ``steps`` RKMK4 steps of ``dt`` holding the command as the
actuators do (sim.actuators); drag comes from the wind model (``wind=None``: no air at all), the
ground from sim.ground (``ground=False``: free space, as the paper's scenarios fly). Sensors, when
given, are sampled at their own instants and the last sample is kept in ``plant.sample``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from flightstack.model import XL430, ActuatorLimits, VehicleParams
from sim.actuators import PhysicalActuators
from sim.dynamics import PlantState, pack_params
from sim.ground import GroundParams
from sim.integrator import N_STATS, ST_ENVELOPE, ST_SATURATED, command_hold, rkmk4_steps

# Eq. (48): initial spin of every TA
INITIAL_SPIN = 744.6001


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
        self._mp = pack_params(self.params)
        self.y = (state if state is not None else initial_state()).to_vector()
        self.ground = bool(ground)
        self.ground_params = ground_params or GroundParams()
        self._feet = self.ground_params.feet(self.params)
        self._gp = self.ground_params.as_array()
        self._anchors = np.zeros((3, 3))
        self.wind = wind
        if aero is None:
            from sim.wind import AeroParams

            aero = AeroParams()
        self.aero = aero
        self._cda, self._arm, self._rho = aero.as_arrays()
        self.actuators = PhysicalActuators(actuators, limits or ActuatorLimits(), servo or XL430())
        self.sensors = sensors
        self.sample: Any = None
        self.n = 0  # steps taken; t = n * dt
        self._next_sample_n = 0
        self._sample_every = (
            max(1, round(1.0 / (sensors.rate * self.dt))) if sensors is not None else 0
        )
        self.acc = np.zeros(15)  # accelerations at the current state: dv0, dw0, dw
        self.u_applied = np.zeros((3, 3))  # torque acting on each TA now, frame i
        self.stats = np.zeros(N_STATS)  # event counters, see sim.integrator ST_*
        self._zero43 = np.zeros((4, 3))
        self._view_of: np.ndarray | None = None
        self._view_cache: tuple[np.ndarray, ...] = ()
        self._wind_now = np.zeros(3)
        # the kernel's trailing arguments, fixed for the plant's life (arrays updated in place)
        self._kernel_tail = (self._wind_now, self._cda, self._arm, self._rho, self.wind is not None,
                             self._feet, self._gp, self._anchors, self.ground, self.acc, self.u_applied,
                             self.stats)
        self.step(np.zeros((3, 3)), steps=0)  # accelerations and applied torque at t = 0
        if sensors is not None:
            self._take_sample()

    # --- state access -----------------------------------------------------------------------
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
        if not (isinstance(u, np.ndarray) and u.dtype == np.float64 and u.shape == (3, 3)
                and u.flags.c_contiguous):
            u = np.ascontiguousarray(u, dtype=float).reshape(3, 3)
        f_user = self._zero43 if f_wind is None else np.ascontiguousarray(f_wind, dtype=float).reshape(4, 3)
        n_user = self._zero43 if n_wind is None else np.ascontiguousarray(n_wind, dtype=float).reshape(4, 3)
        act = self.actuators
        mp, y, hold, mode, a = self._mp, self.y, act.hold, act.mode, act.act
        if not command_hold(mp, y, u, mode, act.lim, a, hold, self.stats):
            raise ValueError(f"actuator command is not finite: {u.tolist()}")
        wind, every, tail = self.wind, self._sample_every, self._kernel_tail
        first = True
        while steps > 0 or first:
            first = False
            chunk = min(steps, self._next_sample_n - self.n) if every else steps
            if wind is not None:
                self._wind_now[:] = wind.velocity(self.n * self.dt)
            rkmk4_steps(mp, y, hold, mode, a, chunk, self.dt, f_user, n_user, *tail)
            self.n += chunk
            steps -= chunk
            if every and self.n >= self._next_sample_n:
                self._take_sample()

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

