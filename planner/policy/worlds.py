"""Stand-in worlds for tests and smoke runs: a textured box on a ground plane, ray-cast with Open3D; and the
planning context of any world (the training env, its evaluation and the planner benchmark use the same)."""

from __future__ import annotations

from typing import Any

import numpy as np

from conventions.camera import Intrinsics
from conventions.envelope import Envelope
from planner.base import PlanContext


def scene_shell(world: Any, intrinsics: Intrinsics, budget_views: int | None = None,
                envelope: Envelope | str | dict | None = None) -> PlanContext:
    """The planning context of a world or flightsim Scene in a mission envelope (default: the service's):
    the envelope's radii rule about the target box, centred on the target centre."""
    return PlanContext.from_bbox(world.target_bbox, intrinsics, center=world.target_center,
                                 envelope=envelope, budget_views=budget_views)


class BoxWorld:
    """A textured box on a ground plane, ray-cast with Open3D: a stand-in world for tests and smoke runs that
    need no flightsim scene (the checker texture gives SIFT something to find)."""

    def __init__(self, size: tuple[float, float, float] = (10.0, 8.0, 8.0), intrinsics: Intrinsics | None = None,
                 seed: int = 0) -> None:
        import open3d as o3d

        self.intrinsics = intrinsics or Intrinsics.from_hfov()
        sx, sy, sz = size
        self.target_bbox = np.array([[-sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, sz]])
        self.target_center = self.target_bbox.mean(axis=0)
        box = o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, 0.0))
        ground = o3d.geometry.TriangleMesh.create_box(400.0, 400.0, 0.1).translate((-200.0, -200.0, -0.1))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ground))
        self._phase = np.random.default_rng(seed).uniform(0, 6.28, 3)
        self._box = (np.asarray(box.vertices), np.asarray(box.triangles))
        gv, gf = np.asarray(ground.vertices), np.asarray(ground.triangles)
        self._all = (np.concatenate([self._box[0], gv]), np.concatenate([self._box[1], gf + len(self._box[0])]))

    def coverage_meshes(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """(target mesh, whole scene mesh) as (vertices, triangles), for ground-truth coverage."""
        return self._box, self._all

    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import open3d as o3d

        i = self.intrinsics
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(i.K), o3d.core.Tensor(np.linalg.inv(pose)), i.width, i.height)
        ans = self._scene.cast_rays(rays)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        r = rays.numpy()
        p = r[..., :3] + r[..., 3:] * np.where(hit, t, 0)[..., None]
        n = np.abs(ans["primitive_normals"].numpy())
        # face-aligned checker of varying scale + shading by normal: distinct, SIFT-friendly appearance
        c = (np.floor(p[..., 0] * 1.3 + self._phase[0]) + np.floor(p[..., 1] * 0.9 + self._phase[1])
             + np.floor(p[..., 2] * 1.7 + self._phase[2])) % 2
        g = (60 + 120 * c + 60 * np.sin(p[..., 0] * 0.7 + p[..., 2] * 1.1)) * (0.5 + 0.5 * n.max(axis=-1))
        g = np.where(hit, g, 200.0)
        rgb = np.stack([g, 0.9 * g + 20 * n[..., 0], 0.8 * g + 30 * n[..., 2]], axis=-1)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        return np.clip(rgb, 0, 255).astype(np.uint8), depth


def box_world_factory(name: str, seed: int, intrinsics: Intrinsics) -> BoxWorld:
    """``world_factory`` for ViewPlanningEnv building BoxWorlds (``name`` "box" or "box:SX,SY,SZ")."""
    size = (10.0, 8.0, 8.0)
    if ":" in name:
        size = tuple(float(x) for x in name.split(":", 1)[1].split(","))
    return BoxWorld(size, intrinsics, seed)
