"""The stack's parameter store: typed parameters with PX4-style names, ranges, defaults and descriptions.

The MAVLink parameter protocol (flightstack.mavlink.bridge) serves this store; the stack reads its
gains, rates, failsafe timeouts and mission limits from it. Names follow PX4 where the meaning matches
(COM_OF_LOSS_T, COM_DL_LOSS_T, MIS_TAKEOFF_ALT, MPC_XY_VEL_MAX, GF_MAX_HOR_DIST, NAV_ACC_RAD, ...);
parameters read by one module are declared beside it (its ``PARAMS`` list, e.g.
flightstack.navigator.shaper) and collected here (``_module_params``);
the tricopter's own laws use the prefix ``TRI_`` (the gains of flightstack/params/gains.toml).
Names are at most 16 characters (MAVLink's param_id).

Types: ``REAL32`` (float) and ``INT32`` (int; booleans are INT32 0/1), as MAVLink's MAV_PARAM_TYPE.
``set(name, value)`` refuses a value outside [min, max], a non-finite value, a non-integer for an INT32
parameter, an unknown name, and a value a store-level validator refuses (for example a vectoring rate
that is not a whole multiple of the pose rate): the old value is kept and the reason returned.

Thread safety: every method takes the store's lock, so the bridge's receive thread may read while the
stack's thread sets. Change callbacks run on the thread that called ``set`` (the bridge calls ``set``
from ``poll``, i.e. on the stack's thread), outside the lock.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = [
    "REAL32",
    "INT32",
    "ParamDef",
    "ParamStore",
    "build_param_store",
    "gains_from_store",
    "commander_params_from_store",
    "NAME_MAX",
]

REAL32 = "REAL32"
INT32 = "INT32"
NAME_MAX = 16


@dataclass(frozen=True)
class ParamDef:
    """Definition of one parameter.

    name: PX4-style id (<= 16 characters); ptype: REAL32 or INT32; default, min, max in ``unit``;
    description: one line for ground stations; reboot: True when the stack applies a change only at
    its next start (rates). ``group`` is the section it maps to (e.g. "pose" of gains.toml).
    """

    name: str
    ptype: str
    default: float
    min: float
    max: float
    unit: str = ""
    description: str = ""
    reboot: bool = False
    group: str = ""

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > NAME_MAX:
            raise ValueError(f"parameter name {self.name!r} must have 1..{NAME_MAX} characters")
        if self.ptype not in (REAL32, INT32):
            raise ValueError(f"{self.name}: type must be REAL32 or INT32, got {self.ptype!r}")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")


Validator = Callable[[dict[str, float]], str | None]
Callback = Callable[[str, float, float], None]


class ParamStore:
    """Typed parameters in a fixed order (the index of the MAVLink parameter protocol)."""

    def __init__(self, defs: list[ParamDef] | None = None) -> None:
        self._lock = threading.RLock()
        self._defs: dict[str, ParamDef] = {}
        self._order: list[str] = []
        self._values: dict[str, float] = {}
        self._validators: list[Validator] = []
        self._callbacks: list[tuple[str | None, Callback]] = []
        for d in defs or []:
            self.define(d)

    # ----------------------------------------------------------------------------- definition
    def define(self, d: ParamDef) -> None:
        """Add a parameter at the end of the list (its index is its position)."""
        with self._lock:
            if d.name in self._defs:
                raise ValueError(f"parameter {d.name} defined twice")
            self._defs[d.name] = d
            self._order.append(d.name)
            self._values[d.name] = int(d.default) if d.ptype == INT32 else float(d.default)

    def add_validator(self, fn: Validator) -> None:
        """``fn(candidate) -> None | reason``: candidate is every value with the proposed change applied."""
        with self._lock:
            self._validators.append(fn)

    def on_change(self, fn: Callback, name: str | None = None) -> None:
        """Call ``fn(name, old, new)`` after a successful change (of ``name``, or of any parameter)."""
        with self._lock:
            self._callbacks.append((name, fn))

    # --------------------------------------------------------------------------------- access
    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._defs

    def __iter__(self) -> Iterator[str]:
        with self._lock:
            return iter(list(self._order))

    def __getitem__(self, name: str) -> float:
        return self.get(name)

    def names(self) -> list[str]:
        with self._lock:
            return list(self._order)

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def get(self, name: str) -> float:
        """Present value (int for INT32, float for REAL32); KeyError for an unknown name."""
        with self._lock:
            return self._values[name]

    def index(self, name: str) -> int:
        with self._lock:
            return self._order.index(name)

    def by_index(self, i: int) -> tuple[str, float]:
        """(name, value) at index i; IndexError when out of range (negative indices refused)."""
        with self._lock:
            if not 0 <= i < len(self._order):
                raise IndexError(f"parameter index {i} out of range 0..{len(self._order) - 1}")
            n = self._order[i]
            return n, self._values[n]

    def items(self) -> list[tuple[str, float]]:
        with self._lock:
            return [(n, self._values[n]) for n in self._order]

    def as_dict(self) -> dict[str, float]:
        with self._lock:
            return dict(self._values)

    # ---------------------------------------------------------------------------------- change
    def check(self, name: str, value: Any) -> tuple[bool, str, float]:
        """(ok, reason, coerced value) of a proposed change, without applying it."""
        with self._lock:
            d = self._defs.get(name)
            if d is None:
                return False, f"unknown parameter {name!r}", math.nan
            try:
                v = float(value)
            except (TypeError, ValueError):
                return False, f"{name}: not a number: {value!r}", math.nan
            if not math.isfinite(v):
                return False, f"{name}: value must be finite, got {v}", math.nan
            if d.ptype == INT32:
                if v != round(v):
                    return False, f"{name}: integer parameter, got {v}", math.nan
                v = int(round(v))
            if not d.min <= v <= d.max:
                return False, f"{name}: {v:g} outside [{d.min:g}, {d.max:g}] {d.unit}".rstrip(), math.nan
            candidate = dict(self._values)
            candidate[name] = v
            for fn in self._validators:
                reason = fn(candidate)
                if reason:
                    return False, f"{name}: {reason}", math.nan
            return True, "", v

    def set(self, name: str, value: Any) -> tuple[bool, str]:
        """Set a value: (True, "") or (False, reason) with the old value kept."""
        with self._lock:
            ok, reason, v = self.check(name, value)
            if not ok:
                return False, reason
            old = self._values[name]
            self._values[name] = v
            cbs = [fn for n, fn in self._callbacks if n is None or n == name]
        if old != v:
            for fn in cbs:
                fn(name, old, v)
        return True, ""

    def reset(self, name: str | None = None) -> None:
        """Back to the default (one parameter or all), bypassing callbacks."""
        with self._lock:
            for n in [name] if name else self._order:
                d = self._defs[n]
                self._values[n] = int(d.default) if d.ptype == INT32 else float(d.default)


# --------------------------------------------------------------------------- the stack's parameters
# (name, gains section, field, min, max, unit, description, reboot)
_GAIN_PARAMS: list[tuple[str, str, str, float, float, str, str, bool]] = [
    ("TRI_VEC_HZ", "rates", "vectoring_hz", 500.0, 10000.0, "Hz", "Vectoring loop rate, Eq. (28a) x3", True),
    ("TRI_POSE_HZ", "rates", "pose_hz", 50.0, 2000.0, "Hz", "Pose law and allocation rate, Eq. (37)", True),
    ("TRI_KX", "pose", "K_x", 0.1, 2000.0, "1/s^2", "Position gain K_x, Eq. (37)", False),
    ("TRI_KV", "pose", "K_v", 0.1, 500.0, "1/s", "Velocity gain K_v, Eq. (37)", False),
    ("TRI_KR", "pose", "K_R", 0.1, 500.0, "", "Attitude gain K_R, Eq. (37)", False),
    ("TRI_KOMEGA", "pose", "K_Omega", 0.01, 100.0, "", "Body-rate gain K_Omega, Eq. (37)", False),
    ("TRI_ZETA", "pose", "zeta", 0.01, 50.0, "1/s", "Composite-error decay rate zeta, Eq. (37b)", False),
    ("TRI_KQ", "vectoring", "k_q", 1.0, 1e6, "", "Pointing gain k_q, Eq. (28a)", False),
    ("TRI_KW", "vectoring", "k_omega", 0.1, 1e4, "", "Pointing-rate gain k_omega, Eq. (28a)", False),
    ("TRI_GAMMA", "vectoring", "gamma", 1.0, 1e5, "1/s", "Sliding-surface gain gamma, Eq. (28a)", False),
    ("TRI_VEC_DLY", "vectoring", "delay_comp", 0.0, 0.005, "s", "Vectoring delay compensation",
     False),
    (
        "TRI_INT_LX",
        "integral",
        "lambda_x",
        0.1,
        50.0,
        "rad/s",
        "Disturbance observer pole, translation",
        False,
    ),
    ("TRI_INT_LR", "integral", "lambda_R", 0.1, 50.0, "rad/s", "Disturbance observer pole, rotation", False),
    ("TRI_INT_AMAX", "integral", "a_max", 0.01, 9.8, "m/s^2", "Clamp of the translational estimate", False),
    (
        "TRI_INT_ALMAX",
        "integral",
        "alpha_max",
        0.01,
        100.0,
        "rad/s^2",
        "Clamp of the rotational estimate",
        False,
    ),
    ("TRI_SHP_FN", "shaper", "f_n", 0.5, 500.0, "Hz", "q_d shaper natural frequency", False),
    ("TRI_SHP_FSPIN", "shaper", "f_spin", 0.5, 500.0, "Hz", "Spin reference-model frequency", False),
    ("TRI_SHP_SLEW", "shaper", "spin_slew", 10.0, 1e5, "rad/s^2", "Spin slew limit", False),
    ("TRI_FLT_FC", "filter", "fc", 1.0, 500.0, "Hz", "Butterworth cutoff for w0, dw0, dv0", False),
    ("TRI_ALLOC_FMAX", "allocation", "f_max", 1.0, 100.0, "N", "Per-TA thrust counted as saturated", False),
]

# (name, CommanderParams field, ptype, min, max, unit, description)
_COMMANDER_PARAMS: list[tuple[str, str, str, float, float, str, str]] = [
    ("COM_DISARM_LAND", "COM_DISARM_LAND", REAL32, 0.0, 60.0, "s", "Auto-disarm this long after landing"),
    ("LNDMC_Z_VEL_MAX", "LNDMC_Z_VEL_MAX", REAL32, 0.01, 2.0, "m/s", "Land detector vertical speed"),
    ("LNDMC_ALT_MAX", "LNDMC_ALT_MAX", REAL32, 0.001, 1.0, "m", "Height above the gear counted as landed"),
    ("MIS_TAKEOFF_ALT", "MIS_TAKEOFF_ALT", REAL32, 0.2, 50.0, "m", "Default takeoff height above home"),
    ("MPC_TKO_SPEED", "MPC_TKO_SPEED", REAL32, 0.05, 5.0, "m/s", "Takeoff climb rate"),
    ("MPC_LAND_SPEED", "MPC_LAND_SPEED", REAL32, 0.05, 3.0, "m/s", "Landing descent rate"),
    ("COM_OF_LOSS_T", "COM_OF_LOSS_T", REAL32, 0.1, 60.0, "s", "Offboard setpoints lost after this long"),
    ("COM_DL_LOSS_T", "COM_DL_LOSS_T", REAL32, 1.0, 300.0, "s", "GCS link lost after this long"),
    ("SAT_HOLD_T", "SAT_HOLD_T", REAL32, 0.1, 60.0, "s", "Actuator saturation held this long: land"),
    ("COM_POS_FS_DELAY", "COM_POS_FS_DELAY", REAL32, 0.0, 60.0, "s",
     "Estimator fault held this long: failsafe"),
    ("GF_MAX_HOR_DIST", "GF_MAX_HOR_DIST", REAL32, 0.0, 10000.0, "m", "Geofence radius from home (0: off)"),
    ("GF_MAX_VER_DIST", "GF_MAX_VER_DIST", REAL32, 0.0, 10000.0, "m", "Geofence height above home (0: off)"),
]

# parameters of the bridge, navigator and mission timing (no dataclass of their own)
_OTHER_PARAMS: list[ParamDef] = [
    ParamDef("TRI_INT_EN", INT32, 1, 0, 1, "", "Integral action (disturbance estimate) on", group="integral"),
    ParamDef(
        "NAV_DLL_ACT",
        INT32,
        1,
        0,
        3,
        "",
        "GCS link loss action: 0 none, 1 hold, 2 return, 3 land",
        group="failsafe",
    ),
    ParamDef(
        "COM_OBL_ACT",
        INT32,
        0,
        0,
        2,
        "",
        "Offboard loss action: 0 position hold, 1 land, 2 return",
        group="failsafe",
    ),
    ParamDef("MPC_XY_CRUISE", REAL32, 1.0, 0.05, 20.0, "m/s", "Horizontal cruise speed of missions",
             group="mission"),
    ParamDef("MPC_Z_V_AUTO_UP", REAL32, 0.5, 0.05, 8.0, "m/s", "Climb speed of missions", group="mission"),
    ParamDef("MPC_Z_V_AUTO_DN", REAL32, 0.5, 0.05, 4.0, "m/s", "Descent speed of missions", group="mission"),
    ParamDef(
        "MPC_ACC_HOR", REAL32, 1.0, 0.05, 10.0, "m/s^2", "Acceleration for mission timing", group="mission"
    ),
    ParamDef(
        "MPC_YAWRAUTO_MAX",
        REAL32,
        30.0,
        1.0,
        360.0,
        "deg/s",
        "Attitude-angle rate (yaw, pitch, roll) for mission timing",
        group="mission",
    ),
    ParamDef(
        "NAV_ACC_RAD", REAL32, 0.25, 0.01, 10.0, "m", "Acceptance radius of a waypoint", group="mission"
    ),
    ParamDef(
        "TRI_MIS_MARGIN",
        REAL32,
        0.8,
        0.1,
        1.0,
        "",
        "Fraction of thrust, torque and gimbal limits a mission may use",
        group="mission",
    ),
]


def _module_params() -> list[ParamDef]:
    """The parameters declared beside the module that reads them (each module's ``PARAMS``)."""
    from flightstack.mission import plan, store
    from flightstack.navigator import manager, shaper

    return list(shaper.PARAMS) + list(store.PARAMS) + list(plan.PARAMS) + list(manager.PARAMS)


def _gains_validator(candidate: dict[str, float]) -> str | None:
    from flightstack.control.gains import GainsError, gains_from_dict

    try:
        gains_from_dict(_gains_dict(candidate))
    except GainsError as exc:
        return str(exc)
    return None


def _gains_dict(values: dict[str, float]) -> dict[str, dict[str, Any]]:
    data: dict[str, dict[str, Any]] = {}
    for name, section, fld, *_ in _GAIN_PARAMS:
        if name in values:
            data.setdefault(section, {})[fld] = float(values[name])
    if "TRI_INT_EN" in values:
        data.setdefault("integral", {})["enabled"] = bool(values["TRI_INT_EN"])
    return data


def build_param_store(gains: Any = None, commander: Any = None) -> ParamStore:
    """The store seeded with the stack's real parameters.

    ``gains``: a flightstack.control.gains.Gains (default: ``load_gains()``, i.e. gains.toml);
    ``commander``: a flightstack.commander.CommanderParams (default: its defaults). Their values become
    the defaults; the ranges are this module's. A validator runs gains.toml's own cross-checks
    (vectoring rate a multiple of the pose rate, filter and shaper limits) on every change.
    """
    from flightstack.commander import CommanderParams
    from flightstack.control.gains import load_gains

    G = load_gains() if gains is None else gains
    C = CommanderParams() if commander is None else commander
    store = ParamStore()
    for name, section, fld, lo, hi, unit, desc, reboot in _GAIN_PARAMS:
        v = float(getattr(getattr(G, section), fld))
        store.define(ParamDef(name, REAL32, v, min(lo, v), max(hi, v), unit, desc, reboot, section))
    for name, fld, ptype, lo, hi, unit, desc in _COMMANDER_PARAMS:
        v = float(getattr(C, fld))
        store.define(ParamDef(name, ptype, v, min(lo, v), max(hi, v), unit, desc, False, "commander"))
    for d in _OTHER_PARAMS:
        if d.name == "TRI_INT_EN":
            d = dataclasses.replace(d, default=int(bool(G.integral.enabled)))
        store.define(d)
    for d in _module_params():
        store.define(d)
    store.add_validator(_gains_validator)
    return store


def gains_from_store(store: ParamStore) -> Any:
    """A validated flightstack.control.gains.Gains from the store's present values."""
    from flightstack.control.gains import gains_from_dict

    return gains_from_dict(_gains_dict(store.as_dict()))


def commander_params_from_store(store: ParamStore, base: Any = None) -> Any:
    """A flightstack.commander.CommanderParams with the present values (others from ``base``)."""
    from flightstack.commander import CommanderParams

    base = CommanderParams() if base is None else base
    vals = store.as_dict()
    changes = {fld: float(vals[name]) for name, fld, *_ in _COMMANDER_PARAMS if name in vals}
    return dataclasses.replace(base, **changes)
