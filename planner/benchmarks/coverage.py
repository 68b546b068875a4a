"""Ground-truth coverage of a target's surface, computed once per scene and shared by every planner.

A scene's reference surface is sampled once (area-uniform points with their face normals). A view *sees* a
sample when the sample projects into its image, lies in front of it, and a ray from the camera reaches it
without hitting anything else of the scene (ground, clutter, trees and the target itself all occlude). In
``inspection`` mode a seen sample is *covered* only when it is seen in detail: ground sampling distance
≤ ``gsd_max_m`` at the mission camera (320×240, 70°: range ≤ 0.05 × fx ≈ 11.4 m) and incidence ≤ 60°
between the surface normal and the ray. In ``thesis`` mode seen is covered (the full-frame shell).

Everything is a boolean matrix views × samples, so a coverage curve is a running ``any`` and the oracle's
greedy set cover is a few numpy reductions. Rays are cast only for samples that pass the cheap tests
(frustum, range, incidence), which keeps a dense candidate set of ~600 views under a second or two.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from conventions.camera import Intrinsics

# the criterion and the candidate set are the planners' too: defined in planner.inspection, re-exported here
from planner.inspection import (  # noqa: F401
    GSD_MAX_M,
    INCIDENCE_MAX_DEG,
    MISSION_CAMERA,
    CoverageCriterion,
    candidate_views,
)


class SceneCoverage:
    """Surface samples of one scene's target + a ray caster over the whole scene."""

    def __init__(self, scene, n_samples: int = 4000, criterion: CoverageCriterion | None = None,
                 seed: int = 0) -> None:
        import open3d as o3d

        self.criterion = criterion or CoverageCriterion()
        ref = scene.reference_mesh()
        ref.compute_triangle_normals()
        tri = np.asarray(ref.triangles)
        v = np.asarray(ref.vertices)
        a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        rng = np.random.default_rng(seed)
        # oversample, then drop what lies on the ground (z ≈ 0 faces under the target are never seen)
        k = rng.choice(len(tri), size=2 * n_samples, p=area / area.sum())
        r1, r2 = rng.random(len(k)), rng.random(len(k))
        s = np.sqrt(r1)
        pts = (1 - s)[:, None] * a[k] + (s * (1 - r2))[:, None] * b[k] + (s * r2)[:, None] * c[k]
        keep = pts[:, 2] > 0.05
        self.points = pts[keep][:n_samples]
        self.normals = np.asarray(ref.triangle_normals)[k][keep][:n_samples]
        self.rs = o3d.t.geometry.RaycastingScene()
        full = scene.arrays
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(full["vertices"].astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(full["triangles"].astype(np.int32))
        self.rs.add_triangles(mesh)
        self.reference = np.ones(len(self.points), bool)  # restricted by restrict_to()
        self._pixel_rays: dict[tuple, np.ndarray] = {}

    def _candidates(self, pose: np.ndarray, criterion: CoverageCriterion) -> tuple[np.ndarray, np.ndarray]:
        """Indices of samples passing frustum / range / incidence for one pose, and their camera distances."""
        intr = MISSION_CAMERA
        R, t = pose[:3, :3], pose[:3, 3]
        d = self.points - t
        pc = d @ R  # camera frame (R's columns are the camera axes in the world)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = intr.fx * pc[:, 0] / z + intr.cx
            v = intr.fy * pc[:, 1] / z + intr.cy
        dist = np.linalg.norm(d, axis=1)
        ok = (z > 0.1) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height) & (dist <= criterion.max_range_m)
        if criterion.min_cos > -1.0:
            cos = np.abs(np.einsum("ij,ij->i", self.normals, d)) / np.maximum(dist, 1e-9)
            ok &= cos >= criterion.min_cos
        idx = np.flatnonzero(ok)
        return idx, dist[idx]

    def covered(self, poses: Sequence[np.ndarray], criterion: CoverageCriterion | None = None) -> np.ndarray:
        """(len(poses), n_samples) bool: which samples each pose covers (line of sight checked by ray casts)."""
        import open3d as o3d

        crit = criterion or self.criterion
        out = np.zeros((len(poses), len(self.points)), bool)
        rows, cols, rays = [], [], []
        for i, pose in enumerate(poses):
            pose = np.asarray(pose, np.float64)
            idx, dist = self._candidates(pose, crit)
            if not len(idx):
                continue
            origin = pose[:3, 3]
            r = np.empty((len(idx), 6), np.float32)
            r[:, :3] = origin
            r[:, 3:] = (self.points[idx] - origin) / dist[:, None]
            rows.append(np.full(len(idx), i))
            cols.append(idx)
            rays.append((r, dist))
        if not rays:
            return out
        r = np.concatenate([x[0] for x in rays])
        dist = np.concatenate([x[1] for x in rays])
        t = self.rs.cast_rays(o3d.core.Tensor.from_numpy(r))["t_hit"].numpy()
        # the first hit must be the sample itself: within 3 cm + 0.3 % of the range (float32 rays)
        vis = t >= dist - (0.03 + 3e-3 * dist)
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        out[rows_a[vis], cols_a[vis]] = True
        return out & self.reference

    def restrict_to(self, seen: np.ndarray) -> None:
        """Keep as the reference only the samples ``seen`` (e.g. by some view of the full scan, at any range)."""
        self.reference = np.asarray(seen, bool).copy()

    @property
    def n_reference(self) -> int:
        return int(self.reference.sum())

    def depth(self, pose: np.ndarray, intr: Intrinsics) -> np.ndarray:
        """Ground-truth z-depth image of the whole scene (0 = miss): what a planner that fuses needs, without
        the renderer's shading."""
        import open3d as o3d

        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        d = self._pixel_rays.get(key)
        if d is None:  # the camera-frame rays of an image are the same for every pose: built once
            vv, uu = np.mgrid[0:intr.height, 0:intr.width].astype(np.float32)
            d = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)], -1).reshape(-1, 3)
            self._pixel_rays[key] = d
        rays = np.empty((len(d), 6), np.float32)
        rays[:, :3] = pose[:3, 3]
        np.matmul(d, np.asarray(pose[:3, :3], np.float32).T, out=rays[:, 3:])
        t = self.rs.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
        t[~np.isfinite(t)] = 0.0
        return t.reshape(intr.height, intr.width).astype(np.float32)


def coverage_curve(cov: np.ndarray, n_reference: int) -> np.ndarray:
    """Coverage after each view (running union of the rows), as a share of the reference samples."""
    if len(cov) == 0:
        return np.zeros(0)
    return np.logical_or.accumulate(cov, axis=0).sum(axis=1) / max(n_reference, 1)
