"""Pre-arm checks (PX4's HealthAndArmingChecks): what must hold before the motors may spin.

The commander keeps the vehicle's health as it is told it (:class:`Health`: the estimator, the plant
link, the parameters, the actuators) and checks it when arming is asked for. Each check has a name, and
a denial names the first that fails.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Health", "preflight_checks"]


@dataclass
class Health:
    """The vehicle's health as the commander last heard it.

    estimator_ok: no estimator fault now; plant_ok: the plant (the actuators' far end) answers;
    params_ok: the parameters make a valid set of gains; actuators_ok: the HAL has reported no actuator
    fault since the start (a fault seen stays until the stack restarts); extra: further named checks
    a vehicle adds (a stand-in's preflight switch).
    """

    estimator_ok: bool = True
    plant_ok: bool = True
    params_ok: bool = True
    actuators_ok: bool = True
    extra: dict[str, bool] | None = None


def preflight_checks(h: Health) -> dict[str, bool]:
    """The named checks in the order a denial reports them."""
    checks = {"estimator healthy": h.estimator_ok, "plant connected": h.plant_ok,
              "parameters valid": h.params_ok, "actuators healthy": h.actuators_ok}
    checks.update(h.extra or {})
    return checks
