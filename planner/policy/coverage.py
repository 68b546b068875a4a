"""Ground-truth surface coverage for training: what only a simulator can know, used as the privileged reward
(the policy still observes only images and view locations at flight time, as the thesis requires).

``SurfaceSamples`` holds area-weighted points (with normals) on the target's triangles, sampled once per world,
and the whole scene as an Open3D ray-casting scene for occlusion. ``visible(pose)`` says which samples one
view covers under a ``CoverageRule``: in the frustum, unoccluded, at no more than ``max_incidence_deg`` from
the surface normal and no farther than ``max_range_m``. The inspection rule asks the detail a full-frame view
from the thesis shell does not give: ≤ 5 cm/px on the mission camera (320 px over 70°: within ~11.4 m) at
≤ 60° incidence. Cost: one ray per candidate sample (~2000) per view, a few ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from conventions.camera import Intrinsics, look_at_pose
from conventions.envelope import Envelope

GSD_M = 0.05  # inspection detail: metres per pixel of the mission camera


@dataclass(frozen=True)
class CoverageRule:
    max_range_m: float = math.inf
    max_incidence_deg: float = 75.0

    @classmethod
    def for_envelope(cls, env: Envelope, mission: Intrinsics | None = None, gsd_m: float = GSD_M) -> CoverageRule:
        if env.mode == "inspection":
            intr = mission or Intrinsics.from_hfov()
            return cls(max_range_m=gsd_m * float(intr.fx), max_incidence_deg=60.0)
        return cls()


class SurfaceSamples:
    """Target surface samples + an occlusion scene. ``target``/``scene`` are (vertices (N,3), triangles (T,3))."""

    def __init__(self, target: tuple[np.ndarray, np.ndarray], scene: tuple[np.ndarray, np.ndarray],
                 n: int = 2000, seed: int = 0, rule: CoverageRule | None = None, reachable: bool = True) -> None:
        import open3d as o3d

        v, f = (np.asarray(a) for a in target)
        tri = v[f.astype(np.int64)].astype(np.float64)  # (T, 3, 3)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        keep = area > 1e-9
        tri, cross, area = tri[keep], cross[keep], area[keep]
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(tri), size=int(n), p=area / area.sum())
        a, b = rng.random((2, int(n)))
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        t = tri[pick]
        self.points = (t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0]))
        self.normals = cross[pick] / np.linalg.norm(cross[pick], axis=1, keepdims=True)
        self.rule = rule or CoverageRule()
        sv, sf = (np.asarray(x) for x in scene)
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(sv.astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(sf.astype(np.int32))
        self._rs = o3d.t.geometry.RaycastingScene()
        self._rs.add_triangles(mesh)
        if reachable:
            self._keep_reachable()

    def _keep_reachable(self) -> None:
        """Drops samples no view could ever see (slab bottoms, faces inside walls, the footprint on the
        ground): 144 views at any range round the target, from the standoff shell out to the thesis shell,
        as the benchmark keeps only what its full scan sees. Coverage is then a share of the reachable surface."""
        lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        c, half = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        intr = Intrinsics.from_hfov(64, 48, 70.0)
        seen = np.zeros(len(self.points), bool)
        loose = CoverageRule(max_range_m=math.inf, max_incidence_deg=85.0)
        for r in (half + 3.0, 2.2 * half):
            for el in np.radians([3.0, 20.0, 40.0, 60.0, 80.0, 89.0]):
                for az in np.linspace(0, 2 * math.pi, 12, endpoint=False):
                    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
                    for aim in (c, np.array([c[0], c[1], np.clip(c[2] + r * d[2], lo[2], hi[2])])):
                        pose = look_at_pose(c + r * d, aim)
                        seen |= self.visible(pose, intr, loose)
        self.points, self.normals = self.points[seen], self.normals[seen]

    def __len__(self) -> int:
        return len(self.points)

    def visible(self, pose: np.ndarray, intr: Intrinsics, rule: CoverageRule | None = None) -> np.ndarray:
        """Boolean mask of the samples this view (world_from_camera ``pose``) covers."""
        import open3d as o3d

        rule = rule or self.rule
        pose = np.asarray(pose, np.float64)
        c = pose[:3, 3]
        rel = self.points - c
        cam = rel @ pose[:3, :3]  # camera coordinates (OpenCV: z forward)
        z = cam[:, 2]
        dist = np.linalg.norm(rel, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = intr.fx * cam[:, 0] / z + intr.cx
            v = intr.fy * cam[:, 1] / z + intr.cy
            cos_inc = np.abs(np.einsum("ij,ij->i", self.normals, rel)) / np.maximum(dist, 1e-9)
        ok = ((z > 0.1) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height) & (dist <= rule.max_range_m)
              & (cos_inc >= math.cos(math.radians(rule.max_incidence_deg))))
        out = np.zeros(len(self.points), bool)
        idx = np.flatnonzero(ok)
        if len(idx):
            d = rel[idx] / dist[idx, None]
            rays = np.concatenate([np.broadcast_to(c, d.shape), d], axis=1).astype(np.float32)
            t = self._rs.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=1)["t_hit"].numpy()
            out[idx] = t >= dist[idx] - (0.05 + 0.005 * dist[idx])
        return out


class CoverageTracker:
    """Samples covered so far in one mission; ``add`` returns the fraction newly covered by a view."""

    def __init__(self, samples: SurfaceSamples, intr: Intrinsics, rule: CoverageRule | None = None) -> None:
        self.samples, self.intr, self.rule = samples, intr, rule
        self.seen = np.zeros(len(samples), bool)
        self.curve: list[float] = []

    def add(self, pose: np.ndarray) -> float:
        before = int(self.seen.sum())
        self.seen |= self.samples.visible(pose, self.intr, self.rule)
        self.curve.append(self.coverage)
        return (int(self.seen.sum()) - before) / max(1, len(self.seen))

    @property
    def coverage(self) -> float:
        return float(self.seen.mean()) if len(self.seen) else 0.0


def world_meshes(world: object) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(target mesh, whole scene mesh) of a flightsim-backed world (``.scene``) or any world that defines
    ``coverage_meshes()``."""
    if hasattr(world, "coverage_meshes"):
        return world.coverage_meshes()
    scene = getattr(world, "scene", None)
    if scene is None:
        raise TypeError(f"{type(world).__name__} gives no meshes for ground-truth coverage")
    a = scene.arrays
    ids = [o.instance_id for o in scene.annotated]
    keep = np.isin(a["instance"], ids)
    return (a["vertices"], a["triangles"][keep]), (a["vertices"], a["triangles"])
