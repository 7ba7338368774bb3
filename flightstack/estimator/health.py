"""Estimator health: named fault flags and the ``Health`` report.

Faults are bits of ``Fault`` (an ``enum.IntFlag``, so ``int(faults)`` goes on a topic and
``Fault(x).names`` reads it back). ``Health.faults`` holds the conditions present now,
``Health.latched`` every fault seen since the last ``Estimator.reset``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

__all__ = ["Fault", "Health", "fault_names", "DIVERGED", "STALE"]


class Fault(enum.IntFlag):
    """Estimator fault bits.

    NOT_INITIALISED     no attitude yet (``reset`` without R0 waits for the first pose)
    IMU_STALE           no valid IMU sample for more than ``imu_timeout_s``
    ENCODER_STALE       no valid encoder sample for more than ``encoder_timeout_s``
    MOCAP_STALE         no motion-capture pose for more than ``mocap_timeout_s``
    IMU_INVALID         the last IMU sample was refused (non-finite, or not after the previous one)
    ENCODER_INVALID     the last encoder sample was refused (non-finite or out of order)
    MOCAP_INVALID       the last pose was refused (non-finite, not a rotation, or too old)
    ATTITUDE_INNOVATION attitude innovations fail the chi-square gate persistently
                        (``innovation_reject_limit`` in a row) or their NIS average is too high
    POSITION_INNOVATION the same for the position fixes
    COVARIANCE          covariance blow-up: attitude or position sigma above its limit, or a
                        variance not positive
    NONFINITE           the filter state became non-finite
    """

    NONE = 0
    NOT_INITIALISED = 1 << 0
    IMU_STALE = 1 << 1
    ENCODER_STALE = 1 << 2
    MOCAP_STALE = 1 << 3
    IMU_INVALID = 1 << 4
    ENCODER_INVALID = 1 << 5
    MOCAP_INVALID = 1 << 6
    ATTITUDE_INNOVATION = 1 << 7
    POSITION_INNOVATION = 1 << 8
    COVARIANCE = 1 << 9
    NONFINITE = 1 << 10


DIVERGED = Fault.ATTITUDE_INNOVATION | Fault.POSITION_INNOVATION | Fault.COVARIANCE | Fault.NONFINITE
"""The faults that mean the estimate itself cannot be trusted."""
STALE = Fault.IMU_STALE | Fault.ENCODER_STALE | Fault.MOCAP_STALE
"""The faults of missing sensor data."""


def fault_names(faults: int) -> list[str]:
    """Names of the set bits of ``faults``, lowest bit first."""
    return [f.name for f in Fault if f.value and (int(faults) & f.value) and f.name is not None]


@dataclass
class Health:
    """Estimator health at time ``t`` [s].

    faults, latched          Fault bits now / since reset
    imu_age_s, encoder_age_s, mocap_age_s   time since the last valid sample [s] (inf: never)
    attitude_sigma_deg       sqrt(trace P_theta) [deg]: predicted RMS total attitude error
    position_sigma_m         sqrt(3 P_pp) [m]: predicted RMS position error (norm)
    attitude_nis, position_nis   last normalised innovation squared (chi-square, 3 dof)
    attitude_nis_avg, position_nis_avg   its exponential average (expected 3)
    counters                 refused samples, gate rejections, re-initialisations, by name
    """

    t: float
    faults: Fault
    latched: Fault
    imu_age_s: float
    encoder_age_s: float
    mocap_age_s: float
    attitude_sigma_deg: float
    position_sigma_m: float
    attitude_nis: float
    position_nis: float
    attitude_nis_avg: float
    position_nis_avg: float
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """No fault now."""
        return self.faults == Fault.NONE

    @property
    def diverged(self) -> bool:
        """A divergence fault (innovation, covariance, non-finite) is present now."""
        return bool(self.faults & DIVERGED)

    @property
    def stale(self) -> bool:
        """A sensor is stale now."""
        return bool(self.faults & STALE)

    @property
    def names(self) -> list[str]:
        """Names of the faults present now."""
        return fault_names(self.faults)
