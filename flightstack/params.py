"""Typed parameters with PX4-style names, ranges, defaults and descriptions, and their store.

Every parameter is declared once, beside the module that reads it, as a :class:`ParamDef` in that
module's ``PARAMS`` list (the control laws' rates and gains in flightstack.control.gains and
flightstack.control.integral, the mission limits in flightstack.mission.plan, ...);
flightstack.paramtable collects them into the stack's store, the table the MAVLink parameter
protocol serves, the flight log records and docs/parameters.md lists. This module sits below every
module that declares parameters and imports none of them.

Names follow PX4 where the meaning matches (COM_OF_LOSS_T, COM_DL_LOSS_T, MIS_TAKEOFF_ALT,
MPC_XY_VEL_MAX, GF_MAX_HOR_DIST, NAV_ACC_RAD, ...); the tricopter's own laws use the prefix ``TRI_``.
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
    "params_dataclass",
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
    its next start (rates). ``group``: the section it belongs to (e.g. "pose", the ``pose`` field of
    flightstack.control.gains.Gains); ``field``: the attribute of that section's dataclass it fills
    (e.g. "K_x" of PoseGains; empty when the module reads the store by name).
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
    field: str = ""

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


def params_dataclass(name: str, defs: list[ParamDef], doc: str, module: str) -> type:
    """A frozen dataclass with one field per declaration: ``d.field`` with ``d.default``.

    REAL32 fields are floats; an INT32 declared 0..1 is a switch (a bool field), any other INT32 an
    int. Each field's metadata holds its ParamDef under "param", so a loader can check the declared
    range. ``module`` is the declaring module's ``__name__`` (the class pickles by that name).
    """
    specs = []
    for d in defs:
        if not d.field:
            raise ValueError(f"{d.name}: no field to fill in {name}")
        if d.ptype == REAL32:
            typ, default = float, float(d.default)
        elif (d.min, d.max) == (0, 1):
            typ, default = bool, bool(d.default)
        else:
            typ, default = int, int(d.default)
        specs.append((d.field, typ, dataclasses.field(default=default, metadata={"param": d})))
    cls = dataclasses.make_dataclass(name, specs, frozen=True)
    cls.__doc__ = doc
    cls.__module__ = module
    return cls
