"""One scene of `uavscan bench planner`: ground truth, every planner's mission, its curve and fused metrics.

A scene is measured in a worker process (``measure_scene`` takes and returns only plain data), so the benchmark
can run two scenes at once on a 2-core machine; in one process it is the same function. Within a scene the
dense candidate set's coverage matrix is computed once and reused for the full scan's coverage and for every
mission whose poses are candidates (the oracle, the full scan), instead of ray casting them again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from conventions.camera import Intrinsics

# the ig planner's candidate scoring is ~80 % of its decision; 24 candidates of 24×18 rays instead of its 48 of
# 32×24 (its defaults, kept for missions) cut the benchmark's largest cost ~5× (docs/planner.md)
IG_BENCH = {"candidates": 24, "rays": (24, 18)}
IG_QUICK = {"candidates": 16, "rays": (16, 12)}


@dataclass
class SceneSpec:
    """Everything a worker needs to measure one scene (picklable)."""

    name: str
    variant: int
    label: str
    mesh: bool
    up: str
    mode: str
    depth_mode: str
    pose_noise: float
    budget: int
    planners: list[str]
    full_views: int
    n_points: int
    n_samples: int
    intr: tuple[int, int, float]  # width, height, hfov (degrees)
    fuse_intr: tuple[int, int, float] | None  # the fused depth's (None: the camera's)
    quick: bool
    out_dir: str
    ig_options: dict = field(default_factory=dict)
    draw_trajectories: bool = False
    draw_dissimilarity: bool = False
    cache_dir: str | None = None  # the ground-truth cache (planner/benchmarks/scene_cache.py); None: off
    gate: Any = None  # depth=completed: a perception.gate.CompletionGate (None: the service's default)
    photo: bool = True  # depth=completed: the service's multi-view photometric refinement before fusion


def planner_variant(name: str) -> tuple[str, dict[str, str]]:
    """``NAME:KEY=VALUE:…`` (``nbv:travel_weight=0.4``) → the planner and the options it flies with beyond the
    benchmark's own: variants of one planner sit side by side in a run, each paired with the others."""
    pname, *pairs = name.split(":")
    opts = {}
    for kv in pairs:
        key, eq, value = kv.partition("=")
        if not eq or not key:
            raise ValueError(f"planner {name!r}: options are KEY=VALUE after the name, got {kv!r}")
        opts[key] = value
    return pname, opts


def _pose_key(pose: np.ndarray) -> bytes:
    return np.round(np.asarray(pose, np.float64)[:3, :], 6).tobytes()


def pin_worker(cores: Any) -> None:
    """Pool initializer: numpy's BLAS on one thread (planner.threads), and each scene worker on its own core when
    ``cores`` are given. Open3D's ray casts and TSDF integration spread over every core they see; two workers
    doing so on a loaded 2-core machine spent ~2× the CPU per frame (measured: a 320×240 depth cast 95 ms of CPU
    unpinned vs 50 ms pinned, load 7)."""
    import os

    from planner.threads import one_blas_thread

    one_blas_thread()
    cores = sorted(cores)
    ident = mp_identity()
    if hasattr(os, "sched_setaffinity") and cores:
        os.sched_setaffinity(0, {cores[ident % len(cores)]})


def mp_identity() -> int:
    import multiprocessing as mp

    ident = getattr(mp.current_process(), "_identity", ())
    return int(ident[0]) - 1 if ident else 0


def measure_scene(spec: SceneSpec, progress: Any = None) -> dict:
    """Flies every planner of ``spec`` on its scene; returns {"label", "res", "curves", "pngs"}. ``progress``
    (optional) is called with a short status string before each step."""
    from conventions.envelope import envelope
    from flightsim.scenes import load_scene
    from flightsim.survey import hemisphere_viewpoints
    from perception.metrics import reference_points
    from perception.tsdf import default_voxel
    from planner.benchmarks.coverage import CoverageCriterion, SceneCoverage, candidate_views, coverage_curve
    from planner.benchmarks.missions import Sensor, fly, fused_metrics
    from planner.benchmarks.report import dissimilarity_views
    from planner.benchmarks.scene_cache import SceneCache, cache_key
    from planner.benchmarks.stats import curve_figures
    from planner.env import scene_shell
    from planner.plots import dissimilarity_png, trajectories_png

    # the policy is tiny: on one torch thread it decides in ~5 ms; on two, its OpenMP team fights Open3D's
    # ray-casting threads between views and a decision took ~43 ms (measured, tavern, idle)
    if any(n.startswith("sac") for n in spec.planners) or spec.depth_mode == "completed":
        import torch

        torch.set_num_threads(1)
    say = progress or (lambda _s: None)
    mode, budget, label = spec.mode, spec.budget, spec.label
    env = envelope(mode)
    intr = Intrinsics.from_hfov(spec.intr[0], spec.intr[1], spec.intr[2])
    out_dir = Path(spec.out_dir)
    say(f"{label} (ground truth)")
    # geometry from the scene's own seed; one texture atlas per seed replicate (1000, 1100, 1200: as unseen as
    # the geometry) instead of one per scene, since the atlas is ~95 % of a scene's build
    if spec.mesh:
        scene = load_scene(Path(spec.name), spec.variant, up=spec.up)
    else:
        scene = load_scene(spec.name, spec.variant, atlas_seed=1000 + 100 * ((spec.variant - 1000) // 100))
    ctx = scene_shell(scene, intr, budget, envelope=env)
    cov = SceneCoverage(scene, spec.n_samples, CoverageCriterion(mode), seed=spec.variant)
    fuse_intr = Intrinsics.from_hfov(*spec.fuse_intr) if spec.fuse_intr else intr
    sensor = Sensor(scene, intr, spec.depth_mode, spec.variant, cov, spec.pose_noise, fuse_intr=fuse_intr,
                    gate=spec.gate)
    fuse_intr = sensor.fuse_intr
    cands = candidate_views(ctx)
    cand_poses = [ctx.pose(v) for v in cands]
    full_vps = hemisphere_viewpoints(scene, spec.full_views, intrinsics=intr) if mode == "thesis" else cands
    full_poses = [ctx.pose(v) for v in full_vps] if full_vps is not cands else cand_poses
    voxel = default_voxel(scene.target_bbox)
    ref_poses = full_poses[:: max(1, len(full_poses) // 96)]
    cache = SceneCache(spec.cache_dir) if spec.cache_dir else None
    key = cache_key(scene, cov, [cand_poses, full_poses], {
        "criterion": [mode, cov.criterion.gsd_max_m, cov.criterion.incidence_max_deg], "voxel": voxel,
        "n_points": spec.n_points, "fuse_intr": [fuse_intr.width, fuse_intr.height, fuse_intr.fx, fuse_intr.cx],
        "bbox": np.asarray(scene.target_bbox).tolist()}) if cache else ""
    truth = cache.load(key) if cache else None
    cached = truth is not None
    if truth is None:
        # the reference: samples some view of the full scan has in line of sight (docs/design.md)
        cov.restrict_to(cov.covered(full_poses, CoverageCriterion("thesis")).any(axis=0))
        truth = {"reference": cov.reference, "covers": cov.covered(cand_poses)}
        if full_vps is not cands:
            truth["full_covers"] = cov.covered(full_poses)
        truth["ref_pts"] = reference_points(scene.reference_mesh(), voxel, spec.n_points, ref_poses, seed=0,
                                            intrinsics=fuse_intr, target_bbox=scene.target_bbox)
        if cache:
            cache.save(key, **truth)
    cov.restrict_to(truth["reference"])
    covers, ref_pts = truth["covers"], truth["ref_pts"]
    full_covers = truth.get("full_covers", covers)
    row_of = {_pose_key(p): i for i, p in enumerate(cand_poses)}
    full_cov = float(full_covers.any(axis=0).sum() / max(cov.n_reference, 1))

    def covered(poses: list[np.ndarray]) -> np.ndarray:
        """cov.covered(poses), with the candidate set's rows reused where a pose is a candidate."""
        idx = [row_of.get(_pose_key(p)) for p in poses]
        out = np.zeros((len(poses), covers.shape[1]), bool)
        hit = [i for i, r in enumerate(idx) if r is not None]
        if hit:
            out[hit] = covers[[idx[i] for i in hit]]
        miss = [i for i, r in enumerate(idx) if r is None]
        if miss:
            out[miss] = cov.covered([poses[i] for i in miss])
        return out

    runs: dict[str, dict] = {}
    res: dict[str, dict] = {}
    curves: dict[str, list[float]] = {}
    for name in spec.planners:
        say(f"{label} {name}")
        opts: dict[str, Any] = {}
        pname, extra = planner_variant(name)
        if pname == "full":
            opts["viewpoints"] = full_vps
        elif pname == "oracle":
            opts = {"candidates": cands, "covers": covers}
        elif pname == "ig":
            opts = dict(spec.ig_options)
        elif pname == "nbv":  # the benchmark's own criterion, stated at the mission camera whatever is rendered
            opts = {"range_m": cov.criterion.max_range_m, "incidence_deg": cov.criterion.incidence_max_deg}
        elif pname.startswith("sac_"):  # another shipped policy: sac_mixed, sac_tavern
            pname, opts = "sac", {"weights": pname[4:]}
        opts.update(extra)
        fuse = not (pname == "full" and mode == "inspection")  # 600+ frames: the curve says enough
        r = fly(pname, ctx, sensor, seed=spec.variant, options=opts, sense=fuse)
        runs[name] = r
        n = len(r["views"])
        curve = coverage_curve(covered([f[3] for f in r["frames"]]), cov.n_reference)
        m = fused_metrics(r["frames"], scene.target_bbox, ref_pts, fuse_intr, voxel,
                          gate=sensor.gate, photo=spec.photo) if fuse else {}
        row = {k: m.get(k) for k in ("chamfer_m", "hausdorff_m", "chamfer_rel", "hausdorff_rel")}
        fused = m.get("coverage")
        row["coverage"] = float(curve[-1]) if mode == "inspection" and n else fused
        row[("fused_coverage" if mode == "inspection" else "visible_coverage")] = (
            fused if mode == "inspection" else (float(curve[-1]) if n else 0.0))
        row.update(path_m=r["path_m"], views=n, decision_ms=r["decision_ms"], full_coverage=full_cov,
                   curve=[round(float(x), 4) for x in curve[:max(budget, 1)]])
        row.update(curve_figures(curve, r["legs_m"], budget, full_cov))
        if r["estimates"] and full_cov > 0:
            # the planner's live estimate (share of what it can reach that it has covered) against the truth
            # (share of what the full scan covers), after the same views
            err = [abs(e - curve[k - 1] / full_cov) for k, e in r["estimates"] if 0 < k <= len(curve)]
            row["estimate_mae"] = float(np.mean(err)) if err else None
            row["estimate_final"] = float(r["estimates"][-1][1])
        res[name] = row
        if name != "full":
            curves[name] = [float(x) for x in curve]
        if name != "sac":  # only sac's frames are kept (its RGB feeds the dissimilarity figure)
            r["frames"] = []
    pngs: dict[str, str] = {}
    slug = label.replace("#", "_")
    planned = {k: np.array([ctx.position(v) for v in r["views"]]) for k, r in runs.items() if k != "full"}
    if spec.draw_trajectories and planned:  # `--set planners=full` alone plans nothing to draw
        # 1200 surface points draw the shape; the full sample set made the figure ~8 s per scene
        pts = cov.points[np.random.default_rng(0).permutation(len(cov.points))[:1200]]
        pngs["trajectories"] = str(trajectories_png(out_dir / f"trajectories_{slug}.png", pts, ctx.center, planned,
                                                    title=f"{label}: planned views ({mode} envelope)"))
    if spec.draw_dissimilarity and "sac" in runs and any(f[2] is not None for f in runs["sac"]["frames"]):
        pngs["bov_dissimilarity"] = str(dissimilarity_png(out_dir / f"bov_dissimilarity_{slug}.png",
                                                          dissimilarity_views(runs["sac"]),
                                                          title=f"sac on {label}: per-view BoV dissimilarity"))
    target = None
    if spec.mesh:  # what the loader made of a user's file: its up axis and unit guess decide the target's shape
        m = (getattr(scene, "extra", None) or {}).get("mesh", {})
        lo, hi = np.asarray(scene.target_bbox, np.float64)
        target = {"path": m.get("path", spec.name), "up": m.get("up", spec.up), "unit_scale": m.get("unit_scale"),
                  "target_size_m": [round(float(x), 3) for x in hi - lo]}
    return {"label": label, "res": json.loads(json.dumps(res, default=float)), "curves": curves, "pngs": pngs,
            "target": target, "cached": cached}
