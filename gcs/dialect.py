"""The MAVLink dialect every gcs module speaks: MAVLink 2, pymavlink's "common" messages.

Importing this module sets MAVLINK20=1 (unless set) and selects pymavlink's "common" dialect for
mavutil, process-wide: MAVLink 2 is what PX4 (and the tricopter) speak. The other gcs modules take
``mavutil`` and ``mavlink`` from here, so the dialect is chosen before pymavlink is first used.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

__all__ = ["mavutil", "mavlink"]
