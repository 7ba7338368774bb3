"""Moved to :mod:`flightstack.trajectory.pose`; this name is kept only until its last importers
follow, then deleted."""

from flightstack.trajectory.pose import *  # noqa: F403
from flightstack.trajectory.pose import __all__  # noqa: F401
