"""`uavscan bench fusion`: TSDF integration speed (frames/s at 320×240, default voxel) and the full hemisphere
scan's metrics against the reference surface (perception.metrics.target_metrics: what the 288-view scan sees;
``coverage_all`` / ``chamfer_all_m`` against all of it).

Options (``--set``): ``scenes=tavern,…`` (default tavern), ``views=N`` (default 288; quick 24),
``use=depth|sparse|completed`` (completed: the perception network's completion of the sparse sensor with
MC-dropout σ, T = ``mc``, default 4, as the service runs it; ``weights=PATH`` another network), ``gate=on|off``
(completed depth through perception.gate's default gate, default on; ``gate.FIELD=V`` changes one of its
settings, e.g. ``gate.edge_mode=near``, ``gate.sigma_rel=none``), ``subset=K`` (also fuse K evenly spaced views of the scan, default
15 with completed depth: more views must not make it worse), ``voxel=V`` (metres; default bbox diagonal / 200).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from conventions.bench import finite, scene_list, scene_tag
from perception.benchmarks import LoadedFrames, fuse_loaded

KEYS = ("chamfer_m", "hausdorff_m", "coverage", "chamfer_rel", "hausdorff_rel", "fscore", "coverage_all",
        "chamfer_all_m")


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str],
        survey: Callable[[str, int, Path], Path]) -> dict:
    """``survey(scene, views, cache_dir)`` returns a hemisphere survey dataset directory of ``scene`` (the
    simulator makes it: service.benchmarks.simulated passes flightsim's)."""
    import open3d as o3d
    from rich.progress import Progress

    from conventions.frames import Dataset
    from perception.meshio import export_mesh, save_distance_png
    from perception.metrics import scan_reference_points
    from perception.tsdf import target_bbox_of

    views = int(options.get("views", 24 if quick else 288))
    use = options.get("use", "depth")
    if use not in ("depth", "sparse", "completed"):
        raise ValueError(f"use must be depth, sparse or completed, got {use!r}")
    voxel = float(options["voxel"]) if "voxel" in options else None
    scenes = scene_list(meshes, options, "tavern")
    perceptor, gate = None, None
    subset = int(options.get("subset", 15 if use == "completed" else 0))
    if use == "completed":
        from perception.gate import gate_from_options
        from perception.infer import Perceptor

        perceptor = Perceptor(options.get("weights"), threads=1, mc_samples=int(options.get("mc", 4)))
        gate = gate_from_options(options)
    per_scene: dict[str, dict] = {}
    with Progress() as bar:
        for scene in scenes:
            tag = scene_tag(scene)
            task = bar.add_task(f"{tag}: survey", total=None)
            ds = Dataset(survey(scene, views, out_dir / "datasets"))
            if use == "completed":
                bar.update(task, description=f"{tag}: completing depth")
            frames = LoadedFrames(ds, use=use, perceptor=perceptor)
            bbox = target_bbox_of(ds)
            fusion = frames.reconstructor(bbox, voxel_size=voxel, gate=gate)
            bar.update(task, description=f"{tag}: fusing", total=len(frames), completed=0)
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(len(frames)):
                fusion.add(frames.frame(i))
                bar.update(task, completed=i + 1)
            integrate_s = time.perf_counter() - t0
            # CPU seconds of all threads: the machine is shared, so wall time alone overstates the cost
            integrate_cpu_s = time.process_time() - c0
            t0 = time.perf_counter()
            mesh = fusion.mesh()
            extract_s = time.perf_counter() - t0
            bar.update(task, description=f"{tag}: metrics")
            ref = o3d.io.read_triangle_mesh(str(ds.reference_path))
            ref_pts = scan_reference_points(ref, fusion.voxel_size, bbox)
            m = fusion.metrics(ref, target_bbox=bbox, reference_pts=ref_pts)
            sub = None
            if 0 < subset < len(frames):
                idx = np.linspace(0, len(frames) - 1, subset).round().astype(int)
                sm = fuse_loaded(frames, bbox, idx, voxel, gate).metrics(ref, target_bbox=bbox,
                                                                         reference_pts=ref_pts)
                sub = {"views": subset, **{k: finite(sm[k]) for k in KEYS}}
            export_mesh(mesh, out_dir / f"{tag}_full.ply")
            save_distance_png(mesh, ref, out_dir / f"{tag}_full_distance.png",
                              title=f"{tag}: full {len(frames)}-view scan, distance to reference")
            per_scene[tag] = {
                "frames": len(frames), "frames_integrated": fusion.frames_integrated,
                "fps": len(frames) / integrate_s, "ms_per_frame": 1e3 * integrate_s / len(frames),
                "fps_cpu": len(frames) / integrate_cpu_s, "cpu_ms_per_frame": 1e3 * integrate_cpu_s / len(frames),
                "extract_s": extract_s, "voxel_m": fusion.voxel_size, "triangles": len(mesh.triangles),
                "width": ds.intrinsics.width, "height": ds.intrinsics.height,
                **{k: finite(m[k]) for k in KEYS}, **({"subset": sub} if sub else {})}
            bar.update(task, description=f"{tag}: done")
    n = len(per_scene)
    rows = list(per_scene.values())

    def mean(k: str) -> float | None:
        vals = [r[k] for r in rows if r[k] is not None]
        return sum(vals) / len(vals) if vals else None

    out = {"frames": sum(r["frames"] for r in rows), "fps": mean("fps"), "fps_cpu": mean("fps_cpu"),
           "use": use, "gate": None if gate is None else gate.to_dict(), "scenes": list(per_scene),
           **{k: mean(k) for k in KEYS}, "voxel_m": mean("voxel_m"), "per_scene": per_scene}
    out["fps_bar"] = 15.0
    out["fps_ok"] = bool(out["fps"] is not None and out["fps"] >= 15.0) if n else False
    return out
