"""Geodetic ⇄ local ENU about a mission's origin (pymap3d) and the MAVLink angle conventions."""

from __future__ import annotations

import math

import numpy as np
import pymap3d


def enu_to_geodetic(enu: np.ndarray, origin: dict) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.enu2geodetic(float(enu[0]), float(enu[1]), float(enu[2]),
                                         origin["lat_deg"], origin["lon_deg"], origin["alt_m"])
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(lat: float, lon: float, alt: float, origin: dict) -> np.ndarray:
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, origin["lat_deg"], origin["lon_deg"], origin["alt_m"])
    return np.array([float(e), float(n), float(u)])


def origin_offset(frame_origin: dict | None, mission_origin: dict) -> np.ndarray:
    """ENU position of a client's origin in the mission frame. The two tangent planes' rotation differs by
    ~1e-5 rad per 100 m of separation, far below pose noise, so only the translation is applied."""
    if frame_origin is None:
        return np.zeros(3)
    return geodetic_to_enu(frame_origin["lat_deg"], frame_origin["lon_deg"], frame_origin["alt_m"], mission_origin)


def enu_yaw_to_heading_deg(yaw: float) -> float:
    """ENU yaw (rad, CCW from east) → compass heading (deg, CW from north) as MAVLink wants it."""
    return (90.0 - math.degrees(yaw)) % 360.0
