"""Angle conventions: wrapping, and ENU yaw (rad, CCW from east) ⇄ compass heading (deg, CW from north)."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return float(math.atan2(math.sin(a), math.cos(a)))


def yaw_to_heading_deg(yaw: float) -> float:
    """ENU yaw (rad, CCW from east) → compass heading (deg, CW from north) in [0, 360), as MAVLink wants it."""
    return (90.0 - math.degrees(yaw)) % 360.0


def heading_deg_to_yaw(heading_deg: float) -> float:
    """Compass heading (deg, CW from north) → ENU yaw (rad, CCW from east) in (-π, π]."""
    return wrap_angle(math.radians(90.0 - heading_deg))
