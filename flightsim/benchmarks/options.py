"""The `--set` options of the flightsim benchmarks (render, flight, link): what each one reads, its type and
default. Kept apart from the benchmark modules so `uavscan bench --help` lists them without importing
OpenCV or JSBSim."""

from __future__ import annotations

from dataclasses import dataclass

from conventions.bench import BenchOptions, option


@dataclass(frozen=True)
class RenderOptions(BenchOptions):
    views: int | None = option(None, "hemisphere views rendered per scene", quick=8, full=48)
    seed: int = option(0, "seed of the scenes' clutter, ground and texture")
    up: str = option("z", "up axis of the --mesh files (set by --up)", choices=("z", "y"))


@dataclass(frozen=True)
class FlightOptions(BenchOptions):
    radius: float = option(20.0, "orbit radius (m)")
    alt: float = option(10.0, "hover and orbit altitude (m)")
    waypoints: int = option(8, "orbit waypoints")
    speed: float = option(5.0, "cruise speed between waypoints (m/s)")
    acceptance: float = option(1.0, "waypoint acceptance radius (m)")
    turbulence: float = option(0.0, "MIL-F-8785C turbulence: the wind speed at 20 ft (m/s; 0 off)")
    wind: tuple[float, ...] = option((0.0, 0.0, 0.0), "steady wind E,N,U (m/s)", length=3)
    dt: float = option(0.01, "simulation step (s)")
    seed: int = option(0, "seed of the turbulence")


@dataclass(frozen=True)
class LinkOptions(BenchOptions):
    speedup: float | None = option(None, "simulated seconds per wall second", quick=40.0, full=10.0)
    scene: str | None = option(None, "scene the camera renders (empty: synthetic frames; --mesh overrides)",
                               quick="", full="tavern")
    items: int = option(10, "mission items uploaded and flown")
