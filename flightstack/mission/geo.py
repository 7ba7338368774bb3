"""Geodetic <-> local conversions about the stack's global origin and home (pymap3d, WGS84).

The stack's local frame is the paper's inertial ENU frame; its origin is the ground point of the
global origin (GPS_GLOBAL_ORIGIN), default PX4 SITL's 47.397742 N, 8.545594 E, 488 m AMSL. ENU z = 0
is the ground there (the vehicle's CM rests at z = 0.0965 m on its gear). Home (HOME_POSITION) is a
ground point in that frame, by default the origin itself; relative altitudes count from home.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from flightstack.mission.items import MavFrame

__all__ = ["GeoFrame", "PX4_SITL_ORIGIN"]

#: PX4 SITL's default home (lat [deg], lon [deg], alt AMSL [m])
PX4_SITL_ORIGIN = (47.397742, 8.545594, 488.0)


@dataclass
class GeoFrame:
    """Origin (lat, lon [deg], alt AMSL [m]) of the local ENU frame and the home point (ENU, m).

    Thread-safe: home may be moved (DO_SET_HOME) while another thread converts.
    """

    lat0: float = PX4_SITL_ORIGIN[0]
    lon0: float = PX4_SITL_ORIGIN[1]
    alt0: float = PX4_SITL_ORIGIN[2]
    home_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.home_enu = np.array(self.home_enu, dtype=float)

    # ------------------------------------------------------------------------------ conversions
    def enu_from_geodetic(self, lat: float, lon: float, alt_amsl: float) -> np.ndarray:
        """(3,) local ENU [m] of a geodetic point (deg, deg, m AMSL)."""
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt_amsl, self.lat0, self.lon0, self.alt0)
        return np.array([float(e), float(n), float(u)])

    def geodetic_from_enu(self, x_enu: np.ndarray) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of a local ENU point (3,) [m]."""
        lat, lon, alt = pymap3d.enu2geodetic(
            float(x_enu[0]), float(x_enu[1]), float(x_enu[2]), self.lat0, self.lon0, self.alt0
        )
        return float(lat), float(lon), float(alt)

    @property
    def home_geodetic(self) -> tuple[float, float, float]:
        with self._lock:
            h = self.home_enu.copy()
        return self.geodetic_from_enu(h)

    @property
    def home_alt_amsl(self) -> float:
        return self.home_geodetic[2]

    def set_home_enu(self, x_enu: np.ndarray) -> None:
        """Move home to a local point (its z is taken as given: the ground height there)."""
        with self._lock:
            self.home_enu = np.array(x_enu, dtype=float)

    def set_home_geodetic(self, lat: float, lon: float, alt_amsl: float) -> None:
        self.set_home_enu(self.enu_from_geodetic(lat, lon, alt_amsl))

    def relative_alt(self, x_enu: np.ndarray) -> float:
        """Altitude above home [m] of a local point (geodetic, so it matches GLOBAL_RELATIVE_ALT)."""
        return self.geodetic_from_enu(x_enu)[2] - self.home_alt_amsl

    def item_to_enu(self, frame: int, x: float, y: float, z: float) -> np.ndarray:
        """(3,) ENU [m] of a mission item's position (see flightstack.mission.items for the units).

        LOCAL_NED: x north, y east, z down [m]; LOCAL_ENU: x east, y north, z up;
        GLOBAL(_INT): lat, lon [deg], z AMSL [m]; GLOBAL_RELATIVE_ALT(_INT): z above home [m].
        """
        f = int(frame)
        if f == MavFrame.LOCAL_NED:
            return np.array([float(y), float(x), -float(z)])
        if f == MavFrame.LOCAL_ENU:
            return np.array([float(x), float(y), float(z)])
        if f in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
            return self.enu_from_geodetic(x, y, z)
        if f in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT):
            return self.enu_from_geodetic(x, y, self.home_alt_amsl + float(z))
        raise ValueError(f"frame {f} has no position")

    def enu_to_item(self, frame: int, x_enu: np.ndarray) -> tuple[float, float, float]:
        """Inverse of :meth:`item_to_enu`: (x, y, z) of an item in ``frame``."""
        f = int(frame)
        if f == MavFrame.LOCAL_NED:
            return float(x_enu[1]), float(x_enu[0]), -float(x_enu[2])
        if f == MavFrame.LOCAL_ENU:
            return float(x_enu[0]), float(x_enu[1]), float(x_enu[2])
        lat, lon, alt = self.geodetic_from_enu(x_enu)
        if f in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
            return lat, lon, alt
        if f in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT):
            return lat, lon, alt - self.home_alt_amsl
        raise ValueError(f"frame {f} has no position")
