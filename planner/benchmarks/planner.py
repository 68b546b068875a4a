"""`uavscan bench planner`: every planner flies every scene family at unseen seeds (or each ``--mesh``), and is
measured by ground-truth coverage after every view and by TSDF fusion at the end.

Modes (``--set mode=…``, the mission envelope of ``conventions.envelope``):
- ``inspection`` (default): 30 views; the camera may come down to the envelope's standoff from the target box
  and faces the wall; a surface sample counts as covered only when a view sees it in detail (≤ 5 cm/px at
  320×240, ≤ 60° incidence, line of sight by ray casting: planner/benchmarks/coverage.py). Scenes: the six
  classic families and the five that break an orbit (``flightsim.scenes.PLANNER_SCENES``), 3 seeds each
  (1000 + family index + 100·k: never trained on). ``coverage`` is that inspection coverage at the end;
  ``fused_coverage`` the TSDF one.
- ``thesis``: today's setting (the full-frame shell, 15 views, the six classic families at seed 1000 + index,
  ``coverage`` from TSDF fusion as before); curves count a sample once any view sees it.

Per planner: ``auc`` (mean coverage over views 1..B), ``coverage_at`` {5,10,15,30}, ``views_to_{95,90}`` and
``path_to_{95,90}_m`` (to 0.95× / 0.90× the full scan's coverage; null when never), and ``paired``: sac's AUC
minus each planner's, paired by scene and seed, with a 95 % bootstrap interval. ``oracle`` is greedy set cover
over the dense candidate set with ground-truth visibility (the ceiling); ``full`` flies that whole set in
inspection mode (the 288-view hemisphere in thesis mode).

Options (``--set K=V``): ``mode``; ``depth`` = dense | completed; ``pose_noise`` (m and deg σ on the fused
poses, default 0); ``budget``; ``planners``; ``scenes``; ``seeds``; ``samples`` (surface samples, 3000);
``points`` (fusion metric points). Decision time is the wall time per view in ``observe`` + ``next_view``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from conventions.camera import Intrinsics
from planner.benchmarks.report import bars, dissimilarity_views, summarise

KEYS = ("coverage", "chamfer_m", "hausdorff_m", "chamfer_rel", "hausdorff_rel", "path_m", "views", "decision_ms")
DEFAULT_PLANNERS = ("sac", "orbit", "structure_scan", "random", "ig", "oracle", "full")
THESIS_PLANNERS = DEFAULT_PLANNERS + ("sac_mixed",)
THESIS_TAVERN = {"chamfer_m": 0.0080, "hausdorff_m": 0.0278, "coverage": 0.946}


def scene_list(options: dict, quick: bool, mode: str, meshes: list[Path]) -> list[tuple[str, int]]:
    from flightsim.scenes import PLANNER_SCENES, SCENE_NAMES

    if meshes:
        return [(str(m), 0) for m in meshes]
    # the orbit-breaking families first: a run cut short has measured what the inspection mode is for
    default = SCENE_NAMES if mode == "thesis" else PLANNER_SCENES + SCENE_NAMES
    names = options.get("scenes", ("tavern" if mode == "thesis" else "cluster") if quick else ",".join(default))
    seeds = int(options.get("seeds", 1 if (quick or mode == "thesis") else 3))
    return [(n, 1000 + i + 100 * k) for k in range(seeds) for i, n in enumerate(names.split(",")) if n]


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from conventions.envelope import envelope
    from flightsim.scenes import load_scene
    from flightsim.survey import hemisphere_viewpoints
    from perception.metrics import reference_points
    from perception.tsdf import default_voxel
    from planner.benchmarks.coverage import CoverageCriterion, SceneCoverage, candidate_views, coverage_curve
    from planner.benchmarks.missions import Sensor, fly, fused_metrics
    from planner.benchmarks.stats import curve_figures
    from planner.env import scene_shell
    from planner.plots import dissimilarity_png, trajectories_png

    # the policy is tiny: on one torch thread it decides in ~5 ms; on two, its OpenMP team fights Open3D's
    # ray-casting threads between views and a decision took ~43 ms (measured, tavern, idle)
    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mode = options.get("mode", "inspection")
    env = envelope(mode)
    depth_mode = options.get("depth", "dense")
    pose_noise = float(options.get("pose_noise", 0.0))
    budget = int(options.get("budget", (12 if quick else 30) if mode == "inspection" else (8 if quick else 15)))
    planners = [p for p in options.get("planners", ",".join(
        THESIS_PLANNERS if mode == "thesis" else DEFAULT_PLANNERS)).split(",") if p]
    full_views = int(options.get("full_views", 48 if quick else 288))
    n_points = int(options.get("points", 4000 if quick else 12000))
    n_samples = int(options.get("samples", 1500 if quick else 3000))
    intr = Intrinsics.from_hfov(160, 120, 70) if quick else Intrinsics.from_hfov()
    scenes = scene_list(options, quick, mode, meshes)
    per_scene: dict[str, dict] = {}
    curves: dict[str, list[np.ndarray]] = {}
    traj_pngs, diss_png = [], None
    families_drawn: set[str] = set()
    t_start = time.perf_counter()
    with Progress(TextColumn("[bold]bench planner {task.fields[what]}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=False) as progress:
        task = progress.add_task("missions", total=len(scenes) * len(planners), what="")
        for scene_name, variant in scenes:
            # geometry from the scene's own seed; one texture atlas per seed replicate (1000, 1100, 1200: as
            # unseen as the geometry) instead of one per scene, since the atlas is ~95 % of a scene's build
            scene = load_scene(scene_name, variant, atlas_seed=None if meshes else 1000 + 100 * ((variant - 1000) // 100))
            label = Path(scene_name).stem if meshes else f"{scene_name}#{variant}"
            progress.update(task, what=f"{label} (ground truth)")
            ctx = scene_shell(scene, intr, budget, envelope=env)
            cov = SceneCoverage(scene, n_samples, CoverageCriterion(mode), seed=variant)
            sensor = Sensor(scene, intr, depth_mode, variant, cov, pose_noise)
            cands = candidate_views(ctx)
            cand_poses = [ctx.pose(v) for v in cands]
            if mode == "thesis":
                full_vps = hemisphere_viewpoints(scene, full_views, intrinsics=intr)
            else:
                full_vps = cands
            full_poses = [ctx.pose(v) for v in full_vps]
            # the reference: samples some view of the full scan has in line of sight (docs/design.md)
            cov.restrict_to(cov.covered(full_poses, CoverageCriterion("thesis")).any(axis=0))
            covers = cov.covered(cand_poses)
            full_cov = float(cov.covered(full_poses).any(axis=0).sum() / max(cov.n_reference, 1))
            voxel = default_voxel(scene.target_bbox)
            ref_pts = reference_points(scene.reference_mesh(), voxel, n_points, full_poses[:: max(1, len(full_poses)
                                                                                                // 96)],
                                       seed=0, intrinsics=intr, target_bbox=scene.target_bbox)
            runs: dict[str, dict] = {}
            res: dict[str, dict] = {}
            for name in planners:
                progress.update(task, what=f"{label} {name}")
                opts: dict[str, Any] = {}
                pname = name
                if name == "full":
                    opts["viewpoints"] = full_vps
                elif name == "oracle":
                    opts = {"candidates": cands, "covers": covers}
                elif name == "ig" and quick:  # its candidate scoring dominates a quick run
                    opts = {"candidates": 16, "rays": (16, 12)}
                elif name.startswith("sac_"):  # another shipped policy: sac_mixed, sac_tavern
                    pname, opts = "sac", {"weights": name[4:]}
                fuse = not (name == "full" and mode == "inspection")  # 600+ frames: the curve says enough
                r = fly(pname, ctx, sensor, seed=variant, options=opts, sense=fuse)
                runs[name] = r
                n = len(r["views"])
                curve = coverage_curve(cov.covered([f[3] for f in r["frames"]]), cov.n_reference)
                m = fused_metrics(r["frames"], scene.target_bbox, ref_pts, intr, voxel) if fuse else {}
                row = {k: m.get(k) for k in ("chamfer_m", "hausdorff_m", "chamfer_rel", "hausdorff_rel")}
                fused = m.get("coverage")
                row["coverage"] = float(curve[-1]) if mode == "inspection" and n else fused
                row[("fused_coverage" if mode == "inspection" else "visible_coverage")] = (
                    fused if mode == "inspection" else (float(curve[-1]) if n else 0.0))
                row.update(path_m=r["path_m"], views=n, decision_ms=r["decision_ms"], full_coverage=full_cov,
                           curve=[round(float(x), 4) for x in curve[:max(budget, 1)]])
                row.update(curve_figures(curve, r["legs_m"], budget, full_cov))
                res[name] = row
                if name != "full":
                    curves.setdefault(name, []).append(np.asarray(curve))
                progress.advance(task)
            per_scene[label] = res
            # a long run's finished scenes survive an interruption
            (out_dir / "per_scene.partial.json").write_text(json.dumps(per_scene))
            family = label.split("#")[0]
            if family not in families_drawn:
                families_drawn.add(family)
                surf = cov.points
                traj_pngs.append(str(trajectories_png(
                    out_dir / f"trajectories_{label.replace('#', '_')}.png", surf, ctx.center,
                    {k: np.array([ctx.position(v) for v in r["views"]]) for k, r in runs.items() if k != "full"},
                    title=f"{label}: planned views ({mode} envelope)")))
            if diss_png is None and "sac" in runs and any(f[2] is not None for f in runs["sac"]["frames"]):
                diss_png = str(dissimilarity_png(out_dir / f"bov_dissimilarity_{label.replace('#', '_')}.png",
                                                 dissimilarity_views(runs["sac"]),
                                                 title=f"sac on {label}: per-view BoV dissimilarity"))
    result = summarise(per_scene, planners, curves, budget, mode, depth_mode, out_dir, KEYS)
    result["bars"] = bars(result, per_scene, mode)
    result["pngs"].update(trajectories=traj_pngs, bov_dissimilarity=diss_png)
    result.update(pose_noise=pose_noise, thesis_tavern=THESIS_TAVERN,
                  seconds=round(time.perf_counter() - t_start, 1))
    return result
