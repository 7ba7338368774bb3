"""The commander (PX4's commander): arming and its checks, flight modes, land detection, and every
failsafe decision of the stack.

- :mod:`.commander`: the state machine (``Commander``) and its parameters;
- :mod:`.arming`: the pre-arm checks;
- :mod:`.failsafe`: one rule per failsafe, each with its parameters, its announcement and the action
  it requests (hold, return, land, disarm).

``PARAMS`` is every parameter the commander reads, declared here beside it.
"""

from flightstack.commander import failsafe
from flightstack.commander.arming import Health, preflight_checks
from flightstack.commander.commander import PARAMS as _STATE_PARAMS
from flightstack.commander.commander import (
    ArmingDeniedError,
    Commander,
    CommanderParams,
    LandState,
    params_from_store,
)

#: every parameter of the commander: the state machine's, then the failsafes'
PARAMS = list(_STATE_PARAMS) + list(failsafe.PARAMS)


def declarations(values: CommanderParams | None = None) -> list:
    """``PARAMS`` with ``values``' as their defaults (a range widened to hold one outside it)."""
    import dataclasses

    if values is None:
        return list(PARAMS)
    out = []
    for d in PARAMS:
        v = getattr(values, d.name)
        out.append(dataclasses.replace(d, default=v, min=min(d.min, v), max=max(d.max, v)))
    return out


__all__ = [
    "PARAMS",
    "declarations",
    "ArmingDeniedError",
    "Commander",
    "CommanderParams",
    "Health",
    "LandState",
    "failsafe",
    "params_from_store",
    "preflight_checks",
]
