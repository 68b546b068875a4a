"""`uavscan bench refine`: Algorithm 1 dataset refinement of 288-view hemisphere surveys versus the full set and
versus random subsets of the same size (mean of 5 seeds), all TSDF-fused and measured against the reference
surface (and, as the thesis does, against the full scan's reconstruction).

Options (``--set``): ``scenes=tavern,chalet`` (≥ 2 built-in scenes by default), ``views=N`` (288; quick 36),
``ranges=N`` (8), ``words=W`` (50), ``extractor=sift|orb|…``, ``elevation_bins=B`` (1),
``centre=0|1`` (centre descriptors before cosine; default 0), ``random_seeds=K`` (5),
``study=1`` (also the N ∈ {4, 8, 16} × W ∈ {10, 50, 100} size study with its PNG grid).
Bars: kept ≤ 35 % of views, Chamfer ≤ 1.1 × and coverage ≥ 0.97 × the full set's, and better than random.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from conventions.bench import finite, scene_list, scene_tag
from flightsim.survey import cached_hemisphere_survey
from perception.benchmarks import LoadedFrames, fuse_loaded

METRIC_KEYS = ("chamfer_m", "hausdorff_m", "coverage", "fscore", "chamfer_rel", "hausdorff_rel")
STUDY_RANGES = (4, 8, 16)
STUDY_WORDS = (10, 50, 100)


def _metrics(fusion, ref_pts, bbox, voxel: float, full_pts=None) -> tuple[dict, object]:
    from perception.metrics import reconstruction_metrics

    mesh = fusion.mesh()
    m = reconstruction_metrics(mesh, None, voxel, target_bbox=bbox, reference_pts=ref_pts)
    out = {k: finite(m[k]) for k in METRIC_KEYS}
    if full_pts is not None:
        mf = reconstruction_metrics(mesh, None, voxel, target_bbox=bbox, reference_pts=full_pts)
        out.update({f"{k}_vs_full": finite(mf[k]) for k in ("chamfer_m", "hausdorff_m", "coverage")})
    return out, mesh


def _refine(frames: LoadedFrames, ranges: int, words: int, extractor: str, elevation_bins: int, centre: bool,
            seed: int = 0, descriptors: list | None = None) -> dict:
    """Algorithm 1 in dataset order; with ``descriptors`` (cached from an earlier pass) extraction is skipped
    and ``bov_update_ms`` excludes it."""
    from planner.bov import BagOfViews
    from planner.refine import viewpoint_of

    bov = BagOfViews(n_ranges=ranges, words=words, extractor=extractor, elevation_bins=elevation_bins, seed=seed,
                     centre_descriptors=centre)
    kept, ms, cpu_ms, utils = [], [], [], []
    for i in range(len(frames)):
        vp = viewpoint_of(frames.ds, i)
        c0 = time.process_time()
        u = bov.update(frames.rgb[i], vp) if descriptors is None else bov.update_descriptors(descriptors[i], vp)
        cpu_ms.append((time.process_time() - c0) * 1e3)  # CPU time: what the update costs without contention
        ms.append(u.ms)
        utils.append(u.utility)
        if u.accepted:
            kept.append(i)
    start = 200 if len(ms) > 200 else len(ms) // 2  # the per-view cost once the BoV is mature
    late = ms[start:]
    return {"kept": kept, "update_ms": ms, "bov_update_ms": float(np.mean(late)),
            "bov_update_cpu_ms": float(np.mean(cpu_ms[start:])),
            "bov_update_ms_p95": float(np.percentile(late, 95)), "utilities": utils}


def _scene_bench(scene: str, views: int, out_dir: Path, opts: dict, bar, study: bool) -> dict:
    import open3d as o3d

    from conventions.frames import Dataset
    from perception.meshio import save_distance_png, save_png_grid
    from perception.metrics import reference_points
    from perception.tsdf import target_bbox_of

    tag = scene_tag(scene)
    task = bar.add_task(f"{tag}: survey", total=None)
    ds = Dataset(cached_hemisphere_survey(scene, views, out_dir / "datasets"))
    frames = LoadedFrames(ds)
    bbox = target_bbox_of(ds)
    ref = o3d.io.read_triangle_mesh(str(ds.reference_path))
    bar.update(task, description=f"{tag}: full fusion")
    full = fuse_loaded(frames, bbox)
    voxel = full.voxel_size
    # one reference sample for every subset of a scene: visibility from the *full* survey's poses
    ref_pts = reference_points(ref, voxel, visible_only_poses=frames.poses, intrinsics=ds.intrinsics,
                               target_bbox=bbox)
    m_full, full_mesh = _metrics(full, ref_pts, bbox, voxel)
    full_pts = reference_points(full_mesh, voxel, target_bbox=bbox)  # the thesis's yardstick: the full scan

    bar.update(task, description=f"{tag}: Algorithm 1")
    t0 = time.perf_counter()
    r = _refine(frames, opts["ranges"], opts["words"], opts["extractor"], opts["elevation_bins"], opts["centre"])
    refine_s = time.perf_counter() - t0
    kept = r["kept"]
    m_kept, kept_mesh = _metrics(fuse_loaded(frames, bbox, kept), ref_pts, bbox, voxel, full_pts)

    bar.update(task, description=f"{tag}: random subsets")
    rand = []
    for s in range(opts["random_seeds"]):
        idx = sorted(np.random.default_rng(1000 + s).choice(len(frames), size=max(1, len(kept)),
                                                             replace=False).tolist())
        rand.append(_metrics(fuse_loaded(frames, bbox, idx), ref_pts, bbox, voxel, full_pts)[0])

    def rmean(k: str) -> float | None:
        vals = [x[k] for x in rand if x[k] is not None]
        return float(np.mean(vals)) if vals else None

    vmax = 4.0 * voxel
    save_distance_png(full_mesh, ref, out_dir / f"{tag}_full_distance.png", vmax=vmax,
                      title=f"{tag}: full set ({len(frames)} views)")
    save_distance_png(kept_mesh, ref, out_dir / f"{tag}_kept_distance.png", vmax=vmax,
                      title=f"{tag}: BoV N={opts['ranges']} W={opts['words']} ({len(kept)} views)")
    res = {
        "views_full": len(frames), "views_kept": len(kept), "kept_fraction": len(kept) / len(frames),
        "voxel_m": voxel, "refine_s": refine_s, "bov_update_ms": r["bov_update_ms"],
        "bov_update_cpu_ms": r["bov_update_cpu_ms"],
        "bov_update_ms_p95": r["bov_update_ms_p95"],
        **{f"{k.removesuffix('_m')}_full{'_m' if k.endswith('_m') else ''}": v for k, v in m_full.items()},
        **{f"{k.removesuffix('_m')}_kept{'_m' if k.endswith('_m') else ''}": v for k, v in m_kept.items()
           if not k.endswith("_vs_full")},
        "chamfer_kept_vs_full_m": m_kept["chamfer_m_vs_full"], "hausdorff_kept_vs_full_m": m_kept["hausdorff_m_vs_full"],
        "coverage_kept_vs_full": m_kept["coverage_vs_full"],
        "chamfer_random_m": rmean("chamfer_m"), "hausdorff_random_m": rmean("hausdorff_m"),
        "coverage_random": rmean("coverage"), "chamfer_random_vs_full_m": rmean("chamfer_m_vs_full"),
        "random_runs": rand, "kept": kept,
    }
    res.update(_bars(res))
    if study:
        from planner.bov import BagOfViews

        fx = BagOfViews(extractor=opts["extractor"], centre_descriptors=opts["centre"])
        descriptors = [fx.features(im) for im in frames.rgb]  # independent of N and W: extract once
        cells, grid = [], []
        for n in STUDY_RANGES:
            for w in STUDY_WORDS:
                bar.update(task, description=f"{tag}: study N={n} W={w}")
                rs = _refine(frames, n, w, opts["extractor"], opts["elevation_bins"], opts["centre"],
                             descriptors=descriptors)
                mc, mesh = _metrics(fuse_loaded(frames, bbox, rs["kept"]), ref_pts, bbox, voxel, full_pts)
                cells.append({"ranges": n, "words": w, "views_kept": len(rs["kept"]),
                              "kept_fraction": len(rs["kept"]) / len(frames), **mc,
                              "bov_update_ms_excl_features": rs["bov_update_ms"]})
                grid.append((f"N={n} W={w}: {len(rs['kept'])} views", mesh))
        save_png_grid(grid, ref, out_dir / f"{tag}_study_grid.png", vmax=vmax, ncols=len(STUDY_WORDS))
        res["study"] = cells
    bar.update(task, description=f"{tag}: done")
    return res


def _bars(r: dict) -> dict:
    ok = r["chamfer_kept_m"] is not None and r["chamfer_full_m"] is not None
    return {
        "bar_kept_fraction_ok": r["kept_fraction"] <= 0.35,
        "bar_chamfer_ok": bool(ok and r["chamfer_kept_m"] <= 1.1 * r["chamfer_full_m"]),
        "bar_coverage_ok": bool(r["coverage_kept"] >= 0.97 * r["coverage_full"]),
        "bar_beats_random_ok": bool(ok and r["chamfer_random_m"] is not None
                                    and r["chamfer_kept_m"] < r["chamfer_random_m"]
                                    and r["coverage_kept"] >= r["coverage_random"]),
    }


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from rich.progress import Progress

    opts = {"ranges": int(options.get("ranges", 8)), "words": int(options.get("words", 50)),
            "extractor": options.get("extractor", "sift"), "elevation_bins": int(options.get("elevation_bins", 1)),
            "centre": options.get("centre", "0") in ("1", "true", "yes"),
            "random_seeds": int(options.get("random_seeds", 2 if quick else 5))}
    views = int(options.get("views", 36 if quick else 288))
    study = options.get("study", "0") in ("1", "true", "yes")
    scenes = scene_list(meshes, options, "tavern" if quick else "tavern,chalet")
    per_scene = {}
    with Progress() as bar:
        for scene in scenes:
            per_scene[scene_tag(scene)] = _scene_bench(scene, views, out_dir, opts, bar, study)
    rows = list(per_scene.values())
    scalar = [k for k, v in rows[0].items() if isinstance(v, int | float) and not isinstance(v, bool)]
    out: dict = {"scenes": list(per_scene), **{k: v for k, v in opts.items()}}
    for k in scalar:
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    out["views_full"] = int(sum(r["views_full"] for r in rows) / len(rows))
    out["views_kept"] = float(np.mean([r["views_kept"] for r in rows]))
    for b in ("bar_kept_fraction_ok", "bar_chamfer_ok", "bar_coverage_ok", "bar_beats_random_ok"):
        out[b] = all(r[b] for r in rows)
    out["thesis"] = {"views_reduction": 0.706, "kept_fraction": 0.294, "error_reduction_vs_full": 0.335}
    out["per_scene"] = {k: {kk: vv for kk, vv in v.items() if kk not in ("random_runs", "kept")}
                        for k, v in per_scene.items()}
    if study:
        out["study"] = _study_means(rows)
    (out_dir / "refine_detail.json").write_text(json.dumps(per_scene, default=float))
    return out


def _study_means(rows: list[dict]) -> list[dict]:
    cells = []
    for i, c in enumerate(rows[0]["study"]):
        agg = {"ranges": c["ranges"], "words": c["words"]}
        for k in ("kept_fraction", "views_kept", "chamfer_m", "hausdorff_m", "coverage", "chamfer_m_vs_full",
                  "hausdorff_m_vs_full", "bov_update_ms_excl_features"):
            vals = [r["study"][i][k] for r in rows if r["study"][i].get(k) is not None]
            agg[k] = float(np.mean(vals)) if vals else math.nan
        cells.append(agg)
    return cells
