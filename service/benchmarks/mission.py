"""`uavscan bench mission`: the product's own figure. Missions flown end to end: `uavscan serve` (a process),
the MAVLink vehicle (flightsim's JSBSim F450 autopilot, wind on) that the service arms and flies view by
view over MAVSDK, the camera posting each frame over HTTP, network perception in the service, and the
vehicle flown home and landed. The missions are created in the ``inspection`` envelope (``--set
envelope=thesis`` for the thesis's shell) at ``gsd_m`` 0.05 and the 3 m standoff. Every planner flies every
scene; each mission is scored two ways. Its views' coverage under the envelope's rule (planner.inspection's
CoverageCriterion: range ≤ gsd × fx of the mission camera, incidence ≤ 60°, line of sight; the thesis
envelope: seen) out of the reference-surface samples the hemisphere scan has in line of sight, flown (the
frames' true poses: ``coverage``) and teleported (the same proposed views, the camera where the envelope
points it: ``teleport_coverage``): the gap is what flying costs. And its frames fused with the planner
benchmark's metric functions (perception.metrics against the scene's reference points visible from the
288-view hemisphere, TSDF fusion): dense depth at their true poses (``dense``), their completed depth as the
service stored it (``completed``), the teleported views (``teleport_dense``). In the thesis envelope
``coverage`` / ``teleport_coverage`` are the fused dense figures, as before envelopes existed.

Per planner: missions, envelope, coverage_rule, coverage, teleport_coverage, dense {coverage, chamfer_m},
chamfer_m (dense), completed {coverage, chamfer_m}, teleport_dense {coverage, chamfer_m}, teleport_chamfer_m,
path_m, flight_s (simulated, start to landing), frames (counted), capture_error_p95_m (p95 distance from each
frame to the view it answers), min_track_distance_m (the smallest distance from the flown track, the
vehicle's true position at every simulation tick from take-off to landing with the wind on, to the reference
surface: Open3D RaycastingScene.compute_distance; each mission in ``missions`` says where the closest
approach was and in which phase, ``mission`` or ``return`` to launch), coverage_estimate_mae (the planner's live
coverage_estimate after each view against that view's ground-truth coverage; null for planners that keep no
model), stale_frames, rtl_landed (missions whose vehicle landed at home).
``--set faults=1`` adds one mission with a server SIGKILL and restart, a 10 s link cut and one refused
frame upload: faults {missions, missions_completed, frames_lost (acknowledged, then missing), landed}.

Each scene's missions are one unit of work with their own service (``out_dir/<scene>/``): locally they run
one scene after another in one worker process; with ``--set ray=ADDRESS`` each scene is a Ray task
(service/benchmarks/ray_map.py), so the scenes fly at once on the cluster with the same JSON.

Bars: flown coverage within 0.05 of teleported, capture_error_p95_m ≤ 0.5 m, min_track_distance_m ≥ 1.5 m,
no stale frames, every vehicle landed.

Options: planners (nbv,structure_scan; quick nbv), scenes, views, envelope (inspection), gsd_m (0.05),
speedup (20), wind (E,N m/s: 3,1), turbulence (0.3), full_views (288; 48 quick), perception (auto), seed,
faults, ray_cpus (CPUs each scene's Ray task reserves: 2)."""

from __future__ import annotations

import logging
import math
import shutil
import time
from pathlib import Path

import httpx
import numpy as np

from conventions.bench import finite, scene_list
from service.benchmarks.mission_fly import Fault, World, fly_mission

DEFAULT_PLANNERS = "nbv,structure_scan"
QUICK_PLANNERS = "nbv"
DEFAULT_SCENES = "tavern,chalet"
BAR_CAPTURE_P95_M = 0.5
BAR_TRACK_DISTANCE_M = 1.5
BAR_FLOWN_VS_TELEPORT = 0.05
log = logging.getLogger(__name__)


def _p95(xs: list[float]) -> float | None:
    return round(float(np.percentile(xs, 95)), 3) if xs else None


def _mean(xs: list) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return round(float(np.mean(xs)), 4) if xs else None


def _fused(runs: list[dict], key: str) -> dict:
    return {"coverage": _mean([r[key].get("coverage") for r in runs]),
            "chamfer_m": _mean([r[key].get("chamfer_m") for r in runs])}


def _last(curve: list[float]) -> float | None:
    return curve[-1] if curve else None


def summarise(runs: list[dict], envelope: str = "inspection", coverage_rule: str | None = None) -> dict:
    errs = [e for r in runs for e in r["capture_errors_m"]]
    dense, tele = _fused(runs, "dense"), _fused(runs, "teleport")
    if envelope == "inspection":  # the views' coverage under the inspection criterion, flown and teleported
        coverage = _mean([_last(r["view_coverage"]) for r in runs])
        teleport_coverage = _mean([_last(r["teleport_view_coverage"]) for r in runs])
    else:  # the thesis envelope: the fused dense figures, as before envelopes existed
        coverage, teleport_coverage = dense["coverage"], tele["coverage"]
    dists = [r["min_track_distance_m"] for r in runs if r.get("min_track_distance_m") is not None]
    est = [e for r in runs for e in r.get("estimate_errors", [])]
    return {
        "missions": len(runs), "completed_missions": sum(r["state"] == "completed" for r in runs),
        "envelope": envelope,
        "coverage_rule": coverage_rule if envelope == "inspection" else "fused dense depth (τ = 2 × voxel)",
        "coverage": coverage, "teleport_coverage": teleport_coverage,
        "dense": dense, "chamfer_m": dense["chamfer_m"], "completed": _fused(runs, "completed"),
        "teleport_dense": tele, "teleport_chamfer_m": tele["chamfer_m"],
        "path_m": _mean([r["path_m"] for r in runs]), "flight_s": _mean([r["flight_s"] for r in runs]),
        "frames": _mean([r["frames"] for r in runs]), "capture_error_p95_m": _p95(errs),
        "min_track_distance_m": round(min(dists), 3) if dists else None,
        "coverage_estimate_mae": round(float(np.mean(est)), 4) if est else None,
        "stale_frames": sum(r["stale_frames"] for r in runs), "rtl_landed": sum(r["landed"] for r in runs),
    }


def fly_scene(scene: str, planners: list[str], views: int, cfg: dict, out_dir: Path, env: dict[str, str],
              fault: bool) -> dict:
    """One scene's missions, one unit of work: its own `uavscan serve` (data under ``out_dir/<scene>/``), the
    scene's World, every planner's mission in turn, then the fault mission when ``fault``. Runs in a process
    pool's worker (or a Ray task): everything it returns is plain data."""
    from service.serve_process import ServeProcess

    logging.getLogger("httpx").setLevel(logging.WARNING)
    scene_dir = Path(out_dir) / scene
    data_dir = scene_dir / "service-data"
    shutil.rmtree(data_dir, ignore_errors=True)
    data_dir.mkdir(parents=True)
    svc = ServeProcess(data_dir, scene_dir / "service.log", env)
    runs: list[dict] = []
    fault_runs: list[dict] = []
    try:
        health = svc.start()
        with httpx.Client(base_url=svc.base, timeout=60) as c:
            known = c.get("/v1/planners").json()["planners"]
        bad = [p for p in planners if p not in known]
        if bad:
            raise ValueError(f"planners {bad} are not served; available: {known}")
        world = World(scene, cfg["seed"], cfg["full_views"], cfg["envelope"], cfg["gsd_m"])
        for p in planners:
            r = fly_mission(svc, world, p, views, cfg, scene_dir, None)
            log.info("mission %s on %s: %s", p, scene, {k: r[k] for k in ("state", "frames", "landed")})
            runs.append(r)
        if fault:
            fault_runs.append(fly_mission(svc, world, planners[0], max(views, 8), cfg, scene_dir, Fault()))
    finally:
        svc.stop()
    return {"scene": scene, "perception": health.get("perception"), "runs": runs, "fault_runs": fault_runs,
            "coverage_rule": world.coverage_rule}


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from service.benchmarks.ray_map import process_pool

    logging.getLogger("httpx").setLevel(logging.WARNING)
    out_dir = Path(out_dir).resolve()  # a Ray task's working directory is not this one
    out_dir.mkdir(parents=True, exist_ok=True)
    planners = [p for p in options.get("planners", QUICK_PLANNERS if quick else DEFAULT_PLANNERS).split(",") if p]
    scenes = scene_list(meshes, options, "tavern" if quick else DEFAULT_SCENES)
    views = int(options.get("views", 6 if quick else 10))
    faults = options.get("faults", "0") not in ("0", "", "false")
    wind = tuple(float(x) for x in options.get("wind", "3,1").split(","))[:2]
    envelope = options.get("envelope", "inspection")
    if envelope not in ("inspection", "thesis"):
        raise ValueError(f"envelope must be inspection or thesis, got {envelope!r}")
    cfg = {"speedup": float(options.get("speedup", 20.0)), "wind_enu": (*wind, 0.0),
           "envelope": envelope, "gsd_m": float(options.get("gsd_m", 0.05)),
           "turbulence": float(options.get("turbulence", 0.3)), "seed": int(options.get("seed", 0)),
           "full_views": int(options.get("full_views", 48 if quick else 288))}
    env = {"UAVSCAN_PERCEPTION": options.get("perception", "auto"), "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    # one worker: locally the missions fly one at a time (real time at speedup 20 needs the CPU); on Ray
    # (--set ray=…) the scenes fly at once, each task reserving ray_cpus (service + vehicle + renderer)
    with process_pool(1, ray_cpus=float(options.get("ray_cpus", 2))) as pool:
        futures = [pool.submit(fly_scene, s, planners, views, cfg, out_dir, env, faults and i == 0)
                   for i, s in enumerate(scenes)]
        done = [f.result() for f in futures]
    per: dict[str, list[dict]] = {p: [r for d in done for r in d["runs"] if r["planner"] == p] for p in planners}
    fault_runs = [r for d in done for r in d["fault_runs"]]
    health = {"perception": done[0]["perception"]} if done else {}
    rule = (done[0]["coverage_rule"] if done else None) if envelope == "inspection" else \
        "fused dense depth (τ = 2 × voxel)"
    result: dict = {
        "planners": {p: summarise(rs, envelope, rule) for p, rs in per.items()},
        "envelope": envelope, "gsd_m": cfg["gsd_m"], "coverage_rule": rule,
        "scenes": scenes, "views": views, "perception": health.get("perception"),
        "speedup": cfg["speedup"], "wind_enu": list(cfg["wind_enu"]), "full_views": cfg["full_views"],
        "seconds": round(time.perf_counter() - t0, 1),
        "missions": [{k: r[k] for k in ("planner", "scene", "state", "end_reason", "frames", "stale_frames",
                                         "landed", "link", "from_pad_m", "min_track_distance_m", "closest_track_enu",
                                         "closest_phase", "min_distance_by_phase_m",
                                         "track_samples", "view_coverage",
                                         "teleport_view_coverage", "coverage_estimates", "vehicle_events")
                      if k in r} for rs in per.values() for r in rs],
    }
    if faults:
        result["faults"] = {
            "missions": len(fault_runs), "missions_completed": sum(r["state"] == "completed" for r in fault_runs),
            "frames_lost": sum(r["frames_lost"] for r in fault_runs), "landed": sum(r["landed"] for r in fault_runs),
            "stale_frames": sum(r["stale_frames"] for r in fault_runs),
            "events": [r["fault_log"] for r in fault_runs],
            "runs": [{k: r[k] for k in ("state", "frames", "landed", "link", "from_pad_m", "vehicle_events") if k in r}
                     for r in fault_runs],
        }
    rows = result["planners"].values()
    result["bars"] = {
        "flown_within_0.05_of_teleport": all(
            s["coverage"] is not None and s["teleport_coverage"] is not None
            and abs(s["coverage"] - s["teleport_coverage"]) <= BAR_FLOWN_VS_TELEPORT for s in rows),
        "capture_error_p95_le_0.5m": all(s["capture_error_p95_m"] is not None
                                         and s["capture_error_p95_m"] <= BAR_CAPTURE_P95_M for s in rows),
        "min_track_distance_ge_1.5m": all(s["min_track_distance_m"] is not None
                                          and s["min_track_distance_m"] >= BAR_TRACK_DISTANCE_M for s in rows),
        "no_stale_frames": all(s["stale_frames"] == 0 for s in rows),
        "all_landed": all(s["rtl_landed"] == s["missions"] for s in rows),
    }
    return _finite(result)


def _finite(o):
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite(v) for v in o]
    if isinstance(o, float):
        return finite(o)
    return o
