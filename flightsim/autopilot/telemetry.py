"""Telemetry: what the vehicle reports (position, attitude, landed state, GPS) computed from its state,
and the publisher that sends it through MAVSDK's TelemetryServer."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from conventions.geo import GeoPoint, LocalFrame, yaw_to_heading_deg
from flightsim.vehicle import VehicleState

# MAVSDK's LandedState names (MAV_LANDED_STATE in EXTENDED_SYS_STATE)
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = "ON_GROUND", "IN_AIR", "TAKING_OFF", "LANDING"


def landed_state(mode: str, rtl_phase: str, st: VehicleState) -> str:
    if mode == "TAKEOFF":
        return TAKING_OFF
    if st.on_ground:
        return ON_GROUND
    if mode == "LAND" or (mode == "RTL" and rtl_phase == "land"):
        return LANDING
    return IN_AIR


@dataclass
class Snapshot:
    """One telemetry sample, in the units the MAVLink messages carry."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    rel_alt_m: float
    vel_ned: tuple[float, float, float]
    heading_deg: float
    roll_deg: float
    pitch_deg: float
    time_us: int
    ground_speed: float
    landed: str


def snapshot(st: VehicleState, local: LocalFrame, home: GeoPoint, mode: str, rtl_phase: str) -> Snapshot:
    geo = local.to_geodetic(st.position)
    return Snapshot(geo.lat_deg, geo.lon_deg, geo.alt_m, float(geo.alt_m - home.alt_m),
                    (float(st.velocity[1]), float(st.velocity[0]), float(-st.velocity[2])),
                    yaw_to_heading_deg(st.yaw), math.degrees(st.roll), math.degrees(st.pitch),
                    int(st.time_s * 1e6), float(np.linalg.norm(st.velocity[:2])), landed_state(mode, rtl_phase, st))


class TelemetryPublisher:
    """Publishes a Snapshot through a MAVSDK TelemetryServerAsync; position/attitude/landed state every call,
    home and GPS every ``slow_every``-th call. SYS_STATUS and BATTERY_STATUS are gcs.py's: MAVSDK's would put
    the remaining charge in as a fraction (100 % arrives as 16 %)."""

    def __init__(self, server, home: GeoPoint, slow_every: int = 5):
        self.server, self.home, self.slow_every = server, home, slow_every
        self.n = 0

    async def publish(self, s: Snapshot) -> None:
        from mavsdk.plugins.telemetry_server import (
            AngularVelocityBody,
            EulerAngle,
            FixType,
            GpsInfo,
            Heading,
            LandedState,
            Position,
            RawGps,
            VelocityNed,
            VtolState,
        )

        tel = self.server
        await tel.publish_position(Position(s.lat_deg, s.lon_deg, s.alt_amsl_m, s.rel_alt_m), VelocityNed(*s.vel_ned),
                                   Heading(s.heading_deg))
        await tel.publish_attitude(EulerAngle(s.roll_deg, s.pitch_deg, s.heading_deg, s.time_us),
                                   AngularVelocityBody(0.0, 0.0, 0.0))
        await tel.publish_extended_sys_state(VtolState.MC, getattr(LandedState, s.landed))
        if self.n % self.slow_every == 0:
            await tel.publish_home(Position(self.home.lat_deg, self.home.lon_deg, self.home.alt_m, 0.0))
            await tel.publish_raw_gps(
                RawGps(s.time_us, s.lat_deg, s.lon_deg, s.alt_amsl_m, 0.5, 0.8, s.ground_speed, s.heading_deg,
                       s.alt_amsl_m, 0.5, 0.8, 0.3, 1.0, 0.0),
                GpsInfo(12, FixType.FIX_3D))
        self.n += 1
