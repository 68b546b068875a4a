"""Geodetic ⇄ local ENU about an origin (pymap3d, WGS84): the one geodesy module of every part."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from conventions.angles import heading_deg_to_yaw, yaw_to_heading_deg  # noqa: F401 - re-exported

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


Origin = GeoPoint | dict  # a dict with lat_deg, lon_deg, alt_m (the service's stored target origin)


def _origin(o: Origin) -> GeoPoint:
    return o if isinstance(o, GeoPoint) else GeoPoint(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))


def enu_to_geodetic(enu, origin: Origin) -> tuple[float, float, float]:
    """ENU metres about ``origin`` → (lat_deg, lon_deg, alt_m AMSL)."""
    g = LocalFrame(_origin(origin)).to_geodetic(enu)
    return g.lat_deg, g.lon_deg, g.alt_m


def geodetic_to_enu(lat: float, lon: float, alt: float, origin: Origin) -> np.ndarray:
    return LocalFrame(_origin(origin)).to_enu(lat, lon, alt)


def origin_offset(frame_origin: Origin | None, mission_origin: Origin) -> np.ndarray:
    """ENU position of a client's origin in the mission frame. The two tangent planes' rotation differs by
    ~1e-5 rad per 100 m of separation, far below pose noise, so only the translation is applied."""
    if frame_origin is None:
        return np.zeros(3)
    o = _origin(frame_origin)
    return geodetic_to_enu(o.lat_deg, o.lon_deg, o.alt_m, mission_origin)
