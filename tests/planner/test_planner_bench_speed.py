"""What made `bench planner` fast must not change what it measures: ig's vectorised ray sampling equals a plain
per-ray walk, and scenes measured in two worker processes give the same figures as in one process."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import open3d as o3d

from planner.benchmarks.planner import run
from planner.planners.ig import OccupancyGrid


def _per_ray_information(g: OccupancyGrid, origins: np.ndarray, dirs: np.ndarray, group: np.ndarray,
                         n_groups: int) -> np.ndarray:
    """Isler et al.'s visible information, one ray and one step at a time (the definition, slowly)."""
    p_all = np.clip(g.occupancy().astype(np.float64), 1e-6, 1 - 1e-6)
    out = np.zeros(n_groups)
    for o, d, k in zip(origins, dirs, group, strict=True):
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (g.lo - o) / d, (g.hi - o) / d
        t_near = max(float(np.nanmax(np.minimum(t0, t1))), 0.0)
        t_far = float(np.nanmin(np.maximum(t0, t1)))
        vis, t = 1.0, t_near
        while t < t_far:
            ijk = np.clip(np.floor((o + d * t - g.lo) / g.voxel).astype(int), 0, np.array(g.shape) - 1)
            p = p_all[tuple(ijk)]
            out[k] += vis * -(p * math.log2(p) + (1 - p) * math.log2(1 - p))
            vis *= 1 - p
            t += g.voxel
    return out


def test_ig_information_equals_the_per_ray_walk() -> None:
    rng = np.random.default_rng(3)
    g = OccupancyGrid(np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 3.0]), 0.25)
    g.logodds[:] = rng.normal(0, 1.5, g.shape).astype(np.float32)
    origins = np.repeat(rng.uniform(-8, 8, (6, 3)) + [0, 0, 4], 20, axis=0)
    dirs = (np.array([0.0, 0.0, 1.5]) - origins) + rng.normal(0, 1.0, origins.shape)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    group = np.repeat(np.arange(6), 20)
    fast = g.visible_information(origins, dirs, group, 6)
    np.testing.assert_allclose(fast, _per_ray_information(g, origins, dirs, group, 6), rtol=1e-4, atol=1e-6)
    assert fast.min() > 0


def test_two_workers_measure_what_one_process_does(tmp_path: Path) -> None:
    meshes = []
    for name, (w, d, h) in (("block_a", (8, 5, 6)), ("block_b", (6, 6, 9))):
        mesh = o3d.geometry.TriangleMesh.create_box(w, d, h).translate((-w / 2, -d / 2, 0))
        mesh.compute_vertex_normals()
        o3d.io.write_triangle_mesh(str(tmp_path / f"{name}.ply"), mesh)
        meshes.append(tmp_path / f"{name}.ply")
    opts = {"budget": "4", "planners": "orbit,random,oracle", "samples": "400", "points": "600"}
    two = run(quick=True, meshes=meshes, out_dir=tmp_path / "b", options={**opts, "workers": "2"})
    one = run(quick=True, meshes=meshes[:1], out_dir=tmp_path / "a", options={**opts, "workers": "1"})
    assert one["workers"] == 1 and two["workers"] == 2
    assert two["scenes"] == ["block_a", "block_b"] and one["scenes"] == ["block_a"]
    for name in ("orbit", "random", "oracle"):
        a, b = one["per_scene"]["block_a"][name], two["per_scene"]["block_a"][name]
        assert a["curve"] == b["curve"] and a["path_m"] == b["path_m"] and a["auc"] == b["auc"], name
        assert a["full_coverage"] == b["full_coverage"] > 0, name
