"""State estimation for the flight stack (Section 5.1.2; sensors: docs/architecture.md): pure computation.

- ``Estimator``: the facade (``reset``, ``on_imu``, ``on_encoders``, ``on_mocap``, ``on_command``,
  ``state``, ``health``) over one multiplicative (error-state) EKF for attitude on SO(3), gyro
  bias, position, velocity and accelerometer bias (the tilt coupled into the navigation equations),
  the paper's 25 Hz Butterworth signals for the controllers, and the
  TA relative rates from a model-aided observer on the applied torques (encoder-angle trackers
  without them).
- ``EstimatorConfig``, ``EstimatorState``; ``steady_state`` and ``start_up`` (the filter's predicted
  errors from its own covariance: in steady state, and averaged over a flight from its first pose).
- ``Fault``, ``Health``: named fault flags and the health report.
- ``encoders``: the gimbal-angle rate map and the tracker design.
"""

from flightstack.estimator.estimator import Estimator, EstimatorConfig, EstimatorState, start_up, steady_state
from flightstack.estimator.health import DIVERGED, STALE, Fault, Health, fault_names

__all__ = [
    "Estimator",
    "EstimatorConfig",
    "EstimatorState",
    "start_up",
    "steady_state",
    "Fault",
    "Health",
    "fault_names",
    "DIVERGED",
    "STALE",
]
