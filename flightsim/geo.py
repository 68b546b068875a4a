"""Geodetic ⇄ local ENU about an origin (pymap3d, WGS84), and compass heading ⇄ ENU yaw."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # lat, lon, alt AMSL: the PX4 SITL default home


@dataclass(frozen=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL

    def to_dict(self) -> dict:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_m": self.alt_m}


class LocalFrame:
    """ENU metres about ``origin`` (the scene origin: the target's ground centre)."""

    def __init__(self, origin: GeoPoint):
        if not (-90.0 <= origin.lat_deg <= 90.0 and -180.0 <= origin.lon_deg <= 180.0
                and math.isfinite(origin.alt_m)):
            raise ValueError(f"origin out of range: {origin}")
        self.origin = origin

    @classmethod
    def from_home(cls, home: GeoPoint, home_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> LocalFrame:
        """The frame whose origin lies ``-home_enu`` from ``home``, so that ``home`` maps to ``home_enu``."""
        e, n, u = (float(v) for v in home_enu)
        lat, lon, alt = pymap3d.enu2geodetic(-e, -n, -u, home.lat_deg, home.lon_deg, home.alt_m)
        return cls(GeoPoint(float(lat), float(lon), float(alt)))

    def to_geodetic(self, enu) -> GeoPoint:
        e, n, u = (float(v) for v in enu)
        o = self.origin
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, o.lat_deg, o.lon_deg, o.alt_m)
        return GeoPoint(float(lat), float(lon), float(alt))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        o = self.origin
        return np.array(pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, o.lat_deg, o.lon_deg, o.alt_m), dtype=float)


def yaw_to_heading_deg(yaw: float) -> float:
    """ENU yaw (rad, CCW from east) → compass heading (deg, CW from north) in [0, 360)."""
    return (90.0 - math.degrees(yaw)) % 360.0


def heading_deg_to_yaw(heading_deg: float) -> float:
    """Compass heading (deg, CW from north) → ENU yaw (rad, CCW from east) in (-π, π]."""
    y = math.radians(90.0 - heading_deg)
    return math.atan2(math.sin(y), math.cos(y))
