"""`uavscan bench planner`: every planner flies every built-in scene (unseen variants, seeds 1000+) or each
``--mesh`` at a 15-view budget; each mission's depth is TSDF-fused and measured against the target's reference
mesh (docs/design.md metrics; reference points restricted to what the full 288-view scan can see, the same set for
every planner of a scene).

Options (``--set K=V``): ``depth`` = dense (rendered depth, default: isolates the planner, as the thesis did)
| completed (perception's completion of the sparse sensor); ``budget`` (15); ``planners`` (comma list;
default all, plus ``sac_mixed``: the policy trained on all scenes; ``sac`` is the default tavern-only policy,
the thesis's generalisation test); ``scenes``.
Decision time is the wall time a planner spends per view in ``observe`` + ``next_view`` (IG's map update
included, since its decision needs it; rendering and fusion excluded).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from conventions.camera import Intrinsics, viewpoint_pose
from planner.base import Observation, PlanContext, make_planner, path_length_m

KEYS = ("coverage", "chamfer_m", "hausdorff_m", "chamfer_rel", "hausdorff_rel", "path_m", "views", "decision_ms")
DEFAULT_PLANNERS = ("sac", "orbit", "structure_scan", "random", "ig", "full", "sac_mixed")
THESIS_TAVERN = {"chamfer_m": 0.0080, "hausdorff_m": 0.0278, "coverage": 0.946}


class _Sensor:
    """Renders a viewpoint and returns the depth the mission would fuse (dense, or completed from sparse)."""

    def __init__(self, scene: Any, intr: Intrinsics, depth_mode: str, seed: int) -> None:
        from flightsim.render import Renderer

        self.renderer = Renderer(scene, intr)
        self.intr = intr
        self.depth_mode = depth_mode
        if depth_mode == "completed":
            from flightsim.sensors import SparseDepthSensor
            from perception.infer import Perceptor

            self.sparse = SparseDepthSensor(seed=seed)
            self.perceptor = Perceptor(threads=1)
        elif depth_mode != "dense":
            raise ValueError(f"depth must be dense or completed, got {depth_mode!r}")
        self.cache: dict[tuple, tuple] = {}

    def capture(self, center: np.ndarray, vp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = (round(vp.r, 6), round(vp.azimuth, 6), round(vp.elevation, 6))
        if key in self.cache:
            return self.cache[key]
        pose = viewpoint_pose(center, vp)
        f = self.renderer.render(pose)
        depth = f.depth
        if self.depth_mode == "completed":
            depth = self.perceptor.predict(f.rgb, self.sparse.sample(f.depth), self.intr).depth
        out = (f.rgb, depth.astype(np.float32), pose)
        if len(self.cache) < 400:
            self.cache[key] = out
        return out


def _fly(name: str, ctx: PlanContext, sensor: _Sensor, seed: int, options: dict) -> dict:
    p = make_planner(name, ctx, seed=seed, **options)
    views, frames, dec = [], [], []
    t0 = time.perf_counter()
    init = p.initial_views()
    dec_init = time.perf_counter() - t0
    for vp in init:
        rgb, depth, pose = sensor.capture(ctx.center, vp)
        t = time.perf_counter()
        p.observe(Observation(rgb, depth, pose, vp))
        dec_init += time.perf_counter() - t
        views.append(vp)
        frames.append((depth, pose, rgb))
    while True:
        t = time.perf_counter()
        vp = p.next_view()
        dt = time.perf_counter() - t
        if vp is None:
            break
        rgb, depth, pose = sensor.capture(ctx.center, vp)
        t = time.perf_counter()
        p.observe(Observation(rgb, depth, pose, vp))
        dec.append(dt + time.perf_counter() - t)
        views.append(vp)
        frames.append((depth, pose, rgb))
    return {"views": views, "frames": frames, "decision_ms": 1e3 * float(np.mean(dec)) if dec else 0.0,
            "init_ms": 1e3 * dec_init, "path_m": path_length_m(ctx, views)}


def _metrics(frames: list, k: int, bbox: np.ndarray, reference, visible_poses, intr: Intrinsics, voxel: float,
             n_points: int) -> dict:
    from perception.metrics import reconstruction_metrics
    from perception.tsdf import TSDFFusion

    fusion = TSDFFusion(bbox, voxel_size=voxel)
    for depth, pose, rgb in frames[:k]:
        fusion.integrate(depth, pose, intr, rgb)
    m = reconstruction_metrics(fusion.point_cloud(), reference, voxel, n_points=n_points,
                               visible_only_poses=visible_poses, intrinsics=intr, target_bbox=bbox)
    return m


def _curve_points(n: int, budget: int) -> list[int]:
    if n > 3 * budget:  # the full scan: log-spaced
        return sorted({min(n, int(round(x))) for x in np.geomspace(5, n, 6)} | {budget})
    return sorted({k for k in (5, 10, budget, n) if 1 <= k <= n})


def _dissimilarity_views(run: dict, ctx: PlanContext, max_views: int = 10) -> list[dict]:
    """Fig. 4.5-style data: a thesis-default BoV fed the mission's frames in order; for each view after the
    initialisation, its keypoints with 1 − max cos to the vocabulary it falls in, before the update."""
    import cv2

    from planner.bov import BagOfViews

    bov = BagOfViews()
    sift = cv2.SIFT_create(nfeatures=bov.max_features)
    out = []
    for i, (vp, (_, _, rgb)) in enumerate(zip(run["views"], run["frames"], strict=True)):
        if i >= 5 and len(out) < max_views:
            gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            kps, _ = sift.detectAndCompute(gray, None)
            d = bov.dissimilarity(rgb, vp)
            kp = np.array([k.pt for k in kps]) if kps else np.zeros((0, 2))
            upd = bov.update(rgb, vp)
            out.append({"rgb": rgb, "keypoints": kp, "dissimilarity": d,
                        "label": f"view {i + 1}: az {math.degrees(vp.azimuth):.0f}° el "
                                 f"{math.degrees(vp.elevation):.0f}°\nmean dissim {float(np.mean(d)) if len(d) else 0:.2f}"
                                 f" reward {upd.reward:.1f}"})
        else:
            bov.update(rgb, vp, force=i < 5)
    return out


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from flightsim.scenes import SCENE_NAMES, load_scene
    from flightsim.survey import hemisphere_viewpoints
    from planner.env import scene_shell
    from planner.plots import coverage_curves_png, dissimilarity_png, trajectories_png

    # the policy is tiny: on one torch thread it decides in ~5 ms; on two, its OpenMP team fights Open3D's
    # ray-casting threads between views and a decision took ~43 ms (measured, tavern, idle)
    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    depth_mode = options.get("depth", "dense")
    budget = int(options.get("budget", 8 if quick else 15))
    planners = [p for p in options.get("planners", ",".join(DEFAULT_PLANNERS)).split(",") if p]
    full_views = int(options.get("full_views", 48 if quick else 288))
    n_points = int(options.get("points", 4000 if quick else 20000))
    intr = Intrinsics.from_hfov(160, 120, 70) if quick else Intrinsics.from_hfov()
    if meshes:
        scenes = [(str(m), 0) for m in meshes]
    else:
        names = options.get("scenes", "tavern" if quick else ",".join(SCENE_NAMES)).split(",")
        scenes = [(n, 1000 + i) for i, n in enumerate(names)]
    per_scene: dict[str, dict] = {}
    curves: dict[str, dict[int, list[float]]] = {}
    traj_pngs, diss_png = [], None
    t_start = time.perf_counter()
    with Progress(TextColumn("[bold]bench planner {task.fields[what]}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task("missions", total=len(scenes) * len(planners), what="")
        for scene_name, variant in scenes:
            scene = load_scene(scene_name, variant)
            label = Path(scene_name).stem if meshes else f"{scene_name}#{variant}"
            sensor = _Sensor(scene, intr, depth_mode, seed=variant)
            ctx = scene_shell(scene, intr, budget)
            bbox = scene.target_bbox
            from perception.tsdf import default_voxel

            voxel = default_voxel(bbox)
            reference = scene.reference_mesh()
            runs: dict[str, dict] = {}
            order = ["full"] + [p for p in planners if p != "full"]  # the full scan's poses define visibility
            visible_poses = None
            res: dict[str, dict] = {}
            for name in order:
                bar.update(task, what=f"{label} {name}")
                opts: dict[str, Any] = {}
                pname = name
                if name == "full":  # the thesis's baseline scan, as flightsim's survey flies it
                    opts["viewpoints"] = hemisphere_viewpoints(scene, full_views, intrinsics=intr)
                if name.startswith("sac_"):  # another shipped policy: sac_mixed, sac_tavern
                    pname, opts = "sac", {"weights": name[4:]}
                if name not in planners and name != "full":
                    continue
                r = _fly(pname, ctx, sensor, seed=variant, options=opts)
                runs[name] = r
                if name == "full":
                    visible_poses = [f[1] for f in r["frames"]]
                    if "full" not in planners:
                        continue
                n = len(r["frames"])
                m = _metrics(r["frames"], n, bbox, reference, visible_poses, intr, voxel, n_points)
                res[name] = {"coverage": m["coverage"], "chamfer_m": m["chamfer_m"], "hausdorff_m": m["hausdorff_m"],
                             "chamfer_rel": m["chamfer_rel"], "hausdorff_rel": m["hausdorff_rel"],
                             "path_m": r["path_m"], "views": n, "decision_ms": r["decision_ms"]}
                curve = curves.setdefault(name, {})
                for k in _curve_points(n, budget):
                    cov = m["coverage"] if k == n else _metrics(r["frames"], k, bbox, reference, visible_poses,
                                                                 intr, voxel, max(2000, n_points // 4))["coverage"]
                    curve.setdefault(k, []).append(float(cov))
                bar.advance(task)
            per_scene[label] = res
            surf = np.asarray(reference.sample_points_uniformly(3000).points)
            traj_pngs.append(str(trajectories_png(
                out_dir / f"trajectories_{label.replace('#', '_')}.png", surf, ctx.center,
                {k: np.array([ctx.position(v) for v in r["views"]]) for k, r in runs.items()
                 if k in planners}, title=f"{label}: planned views ({depth_mode} depth)")))
            if diss_png is None and "sac" in runs:
                diss_png = str(dissimilarity_png(out_dir / f"bov_dissimilarity_{label.replace('#', '_')}.png",
                                                 _dissimilarity_views(runs["sac"], ctx),
                                                 title=f"sac on {label}: per-view BoV dissimilarity"))
    means: dict[str, dict] = {}
    for name in planners:
        rows = [per_scene[s][name] for s in per_scene if name in per_scene[s]]
        means[name] = {k: (float(np.mean([r[k] for r in rows if r[k] is not None]))
                           if any(r[k] is not None for r in rows) else None) for k in KEYS}
    cov_png = coverage_curves_png(out_dir / "coverage_vs_views.png",
                                  {n: [(k, float(np.mean(v))) for k, v in c.items()] for n, c in curves.items()},
                                  title=f"mean over {len(per_scene)} scene(s), {depth_mode} depth")
    result = {"budget": budget, "scenes": list(per_scene), "depth": depth_mode, "planners": means,
              "per_scene": per_scene, "bars": _bars(means, per_scene),
              "pngs": {"coverage_vs_views": str(cov_png), "trajectories": traj_pngs, "bov_dissimilarity": diss_png},
              "thesis_tavern": THESIS_TAVERN, "seconds": round(time.perf_counter() - t_start, 1)}
    return result


def _bars(means: dict, per_scene: dict) -> dict:
    """The issue's bars, evaluated (never tuned): sac coverage ≥ 0.95 × full's; sac Chamfer better than orbit
    and random on ≥ 4/6 scenes (or all given meshes when fewer); sac decision ≤ 0.1 × ig's."""
    out: dict[str, Any] = {}
    s, f = means.get("sac"), means.get("full")
    if s and f and s["coverage"] is not None and f["coverage"]:
        out["coverage_ratio_vs_full"] = s["coverage"] / f["coverage"]
        out["coverage_ok"] = out["coverage_ratio_vs_full"] >= 0.95
    wins = 0
    for res in per_scene.values():
        sc = res.get("sac", {}).get("chamfer_m")
        others = [res.get(b, {}).get("chamfer_m") for b in ("orbit", "random")]
        if sc is not None and all(o is not None and sc < o for o in others):
            wins += 1
    out["chamfer_wins_vs_orbit_and_random"] = wins
    out["chamfer_ok"] = wins >= min(4, len(per_scene))
    if s and means.get("ig") and means["ig"]["decision_ms"]:
        out["decision_ratio_vs_ig"] = s["decision_ms"] / means["ig"]["decision_ms"]
        out["decision_ok"] = out["decision_ratio_vs_ig"] <= 0.1
    return out
