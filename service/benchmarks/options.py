"""The `--set` options of the service and mission benchmarks: what each one reads, its type and default
(the modules beside this one read them; ``uavscan bench`` checks a run's ``--set`` against these first)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from conventions.bench import BenchOptions, option


@dataclass(frozen=True)
class ServiceOptions(BenchOptions):
    # the served processes' perception is the service's own setting (perception=ray:…, with replicas); the
    # bench spreads no work over a process pool, so the global `ray` would connect and route nothing
    GLOBALS: ClassVar[tuple[str, ...]] = ()

    missions: int | None = option(None, "concurrent missions", quick=4, full=8)
    frames: int | None = option(None, "frames posted per mission and phase", quick=4, full=15)
    period_s: float = option(2.0, "paced phase: seconds between a mission's frames")
    planner: str | None = option(None, "planner of the missions (default: the service's)")
    scene: str = option("tavern", "scene the ground stations render (--mesh overrides)")
    perception: str = option("auto", "the served perception: auto, network, classical, ray:ADDRESS; with "
                             "replicas, ray puts every replica's perception on Ray actors")
    perception_mc_samples: int | None = option(None, "served MC-dropout passes per frame (default: the service's)")
    perception_threads: int | None = option(None, "served torch threads (default: the service's)")
    workers: int | None = option(None, "served frame-pipeline threads (default: the service's)")
    replicas: int | None = option(None, "also run the missions on this many `uavscan serve` replicas sharing a "
                                  "PostgreSQL server, beside the one process: the run is then "
                                  "service/benchmarks/service_scale.py's, and so is its JSON")
    database_url: str | None = option(None, "with replicas: their database (default: a throwaway local "
                                      "PostgreSQL server)")
    ray_address: str | None = option(None, "with replicas and perception=ray: the cluster (default: a throwaway "
                                     "loopback Ray head)")
    perception_replicas: int | None = option(None, "with replicas and perception=ray: Ray perception actors "
                                             "(default: replicas)")


@dataclass(frozen=True)
class MissionOptions(BenchOptions):
    planners: tuple[str, ...] | None = option(None, "planners flown", quick=("nbv",),
                                              full=("nbv", "structure_scan"))
    scenes: tuple[str, ...] | None = option(None, "built-in scenes (--mesh overrides)", quick=("tavern",),
                                            full=("tavern", "chalet"))
    views: int | None = option(None, "views per mission", quick=6, full=10)
    envelope: str = option("inspection", "the missions' envelope: inspection (3 m standoff, level at the wall, "
                           "coverage at the GSD) or thesis (the thesis's shell, fused coverage)",
                           choices=("inspection", "thesis"))
    gsd_m: float = option(0.05, "the missions' ground-sampling distance (m): the inspection coverage criterion")
    faults: bool = option(False, "add one mission with a server SIGKILL and restart, a 10 s link cut and one "
                          "refused frame upload")
    wind: tuple[float, ...] = option((3.0, 1.0), "steady wind E,N (m/s)", length=2)
    speedup: float = option(20.0, "simulated seconds per wall second")
    turbulence: float = option(0.3, "MIL-F-8785C turbulence: the wind speed at 20 ft (m/s; 0 off)")
    seed: int = option(0, "seed of the scenes and of the missions' planners")
    full_views: int | None = option(None, "views of the reference hemisphere scan", quick=48, full=288)
    perception: str = option("auto", "the served perception: auto, network, classical")
    ray_cpus: float = option(2.0, "with ray: CPUs each scene's Ray task reserves (service, vehicle, renderer)")
