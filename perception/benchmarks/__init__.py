"""Benchmarks of the perception package; shared helpers for benches that need survey datasets."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def scene_list(meshes: list[Path], options: dict[str, str], default: str) -> list[str]:
    """The scenes a bench runs on: ``--mesh`` files if given, else ``--set scenes=a,b``, else ``default``."""
    if meshes:
        return [str(m) for m in meshes]
    return [s.strip() for s in options.get("scenes", default).split(",") if s.strip()]


def scene_tag(scene: str) -> str:
    return Path(scene).stem if any(c in scene for c in "/.\\") else scene


def survey_dataset(scene: str, views: int, cache_dir: Path, seed: int = 0) -> Path:
    """A hemisphere survey of ``scene`` with ``views`` views (flightsim.survey, teleporting camera), cached in
    ``cache_dir``; the reference surface of the target is written beside it as reference.ply."""
    import open3d as o3d

    from flightsim.scenes import load_scene
    from flightsim.survey import hemisphere_viewpoints, run_survey

    out = Path(cache_dir) / f"{scene_tag(scene)}_s{seed}_hemisphere{views}"
    meta = out / "meta.json"
    if meta.is_file() and (out / "reference.ply").is_file():
        try:
            if json.loads(meta.read_text()).get("frames") == views:
                return out
        except json.JSONDecodeError:
            pass
    sc = load_scene(scene, seed=seed)
    run_survey(sc, hemisphere_viewpoints(sc, views), out, overwrite=True, progress=False)
    if not (out / "reference.ply").is_file():
        o3d.io.write_triangle_mesh(str(out / "reference.ply"), sc.reference_mesh())
    return out


class LoadedFrames:
    """Depth, poses and RGB of a dataset held in memory, so timings measure fusion, not PNG decoding."""

    def __init__(self, ds, use: str = "depth"):
        self.ds = ds
        self.depth, self.rgb, self.poses = [], [], []
        for f in ds:
            self.depth.append(f.depth if use == "depth" else f.sparse_depth)
            self.rgb.append(f.rgb)
            self.poses.append(f.pose)

    def __len__(self) -> int:
        return len(self.poses)


def fuse_loaded(frames: LoadedFrames, bbox: np.ndarray, indices=None, voxel_size: float | None = None):
    from perception.tsdf import TSDFFusion

    fusion = TSDFFusion(bbox, voxel_size=voxel_size)
    for i in range(len(frames)) if indices is None else indices:
        fusion.integrate(frames.depth[i], frames.poses[i], frames.ds.intrinsics, frames.rgb[i])
    return fusion


def finite(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)
