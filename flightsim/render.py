"""Camera rendering by Open3D raycasting (CPU): RGB with procedural materials, sun + ambient light and cast
shadows, z-depth, per-pixel instance/class ids and 2D boxes of the annotated objects.

Shading is vectorised numpy over the hit pixels: texel lookup from per-triangle UVs interpolated with the
ray's barycentric coordinates, mip level from distance and slant, Lambert sun term times a shadow ray
(``test_occlusions``) for sunlit pixels, a sky gradient where rays miss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flightsim.scenes import Scene
from flightsim.sensors import PoseNoise, SparseDepthSensor
from perception.camera import Intrinsics, Viewpoint
from perception.frames import Box, Frame

SKY_ZENITH = np.array([0.38, 0.55, 0.85], np.float32)
SKY_HORIZON = np.array([0.80, 0.86, 0.93], np.float32)
SUN_COLOUR = np.array([1.0, 0.97, 0.9], np.float32)
SKY_COLOUR = np.array([0.86, 0.92, 1.04], np.float32)  # tint of the ambient (skylight) term
MIN_BOX_PIXELS = 12  # fewer visible pixels than this and an object gets no 2D box (a sliver is not a detection)


@dataclass
class Render:
    rgb: np.ndarray  # H×W×3 uint8
    depth: np.ndarray  # H×W float32 metres (z-depth), 0 = miss
    instance: np.ndarray  # H×W uint16 (0 = ground, sky, clutter)
    classes: np.ndarray  # H×W uint8 index into perception.frames.CLASS_NAMES
    boxes: list[Box] = field(default_factory=list)


class Renderer:
    def __init__(self, scene: Scene, intrinsics: Intrinsics | None = None, shadows: bool = True,
                 nthreads: int = 0):
        import open3d as o3d

        self.scene = scene
        self.intrinsics = intrinsics or Intrinsics.from_hfov()
        self.shadows = shadows
        self.nthreads = nthreads
        a = scene.arrays
        self._rs = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(a["vertices"].astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(a["triangles"].astype(np.int32))
        self._rs.add_triangles(mesh)
        self._uv0 = a["uv"][:, 0].astype(np.float32)
        self._e1 = (a["uv"][:, 1] - a["uv"][:, 0]).astype(np.float32)
        self._e2 = (a["uv"][:, 2] - a["uv"][:, 0]).astype(np.float32)
        self._mat = a["material"].astype(np.int64)
        self._tint = a["tint"].astype(np.float32)
        self._inst = a["instance"].astype(np.uint16)
        self._cls_lut = scene.class_id_of_instance()
        # mip bias per triangle: level = log2(texels per pixel) = log2(depth / slant · tpm / f)
        self._lbias = np.log2(np.maximum(a["tpm"], 1e-6) / self.intrinsics.fx).astype(np.float32)
        self._sun = scene.sun_direction.astype(np.float32)
        self._ids = [o.instance_id for o in scene.annotated]
        self._annot_cls = {o.instance_id: int(self._cls_lut[o.instance_id]) for o in scene.annotated}
        scene.atlas.tables()  # build the flat atlas once, not on the first frame

    def _rays(self, pose: np.ndarray) -> np.ndarray:
        import open3d as o3d

        intr = self.intrinsics
        extr = np.linalg.inv(np.asarray(pose, np.float64))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(intr.K), o3d.core.Tensor(extr), intr.width, intr.height)
        return rays

    def render(self, pose: np.ndarray) -> Render:
        """Renders the view of the camera at ``pose`` (world_from_camera, OpenCV axes)."""
        import open3d as o3d

        intr = self.intrinsics
        H, W = intr.height, intr.width
        rays_t = self._rays(pose)
        ans = self._rs.cast_rays(rays_t, nthreads=self.nthreads)
        t = ans["t_hit"].numpy().reshape(-1)
        rays = rays_t.numpy().reshape(-1, 6)
        hit = np.isfinite(t)
        idx = np.flatnonzero(hit)
        th = t[idx]
        prim = ans["primitive_ids"].numpy().reshape(-1)[idx].astype(np.int64)
        bary = ans["primitive_uvs"].numpy().reshape(-1, 2)[idx]
        nrm = ans["primitive_normals"].numpy().reshape(-1, 3)[idx]
        d = rays[idx, 3:]
        dn = d / np.linalg.norm(d, axis=1, keepdims=True)
        cosv = np.einsum("ij,ij->i", nrm, dn)
        nrm = np.where(cosv[:, None] > 0, -nrm, nrm)  # both sides shade alike: face the camera
        slant = np.maximum(np.abs(cosv), 0.15)

        # texture: UV from barycentrics (p = (1-u-v)·v0 + u·v1 + v·v2), mip from texel footprint
        uv = self._uv0[prim] + bary[:, :1] * self._e1[prim] + bary[:, 1:] * self._e2[prim]
        dist = th * np.linalg.norm(d, axis=1)
        level = np.log2(dist / slant) + self._lbias[prim] + 0.5
        level = np.clip(level, 0, 9).astype(np.int64)
        mat = self._mat[prim]
        albedo = self.scene.atlas.sample(mat, uv[:, 0], uv[:, 1], level).astype(np.float32) * (
            self._tint[prim] * np.float32(1.0 / 255.0))

        # light: ambient skylight + sun (Lambert), the sun term zeroed where a shadow ray is blocked
        ndl = nrm @ self._sun
        lit = ndl > 0
        if self.shadows and lit.any():
            li = np.flatnonzero(lit)
            p = rays[idx[li], :3] + d[li] * th[li, None]
            orig = p + nrm[li] * (0.01 + 0.002 * th[li, None])
            srays = np.concatenate([orig, np.broadcast_to(self._sun, orig.shape)], axis=1).astype(np.float32)
            occ = self._rs.test_occlusions(o3d.core.Tensor(srays), nthreads=self.nthreads).numpy().astype(bool)
            ndl[li[occ]] = 0.0
        ndl = np.maximum(ndl, 0.0)
        amb = np.float32(self.scene.ambient)
        light = amb * SKY_COLOUR[None, :] * (0.75 + 0.25 * nrm[:, 2:3]) + (1 - amb) * 1.1 * ndl[:, None] * SUN_COLOUR
        col = albedo * light

        rgb = np.empty((H * W, 3), np.float32)
        miss = np.flatnonzero(~hit)
        if len(miss):
            dz = rays[miss, 5] / np.linalg.norm(rays[miss, 3:], axis=1)
            k = np.clip(dz, 0, 1)[:, None] ** 0.6
            rgb[miss] = SKY_HORIZON * (1 - k) + SKY_ZENITH * k
        rgb[idx] = col
        rgb8 = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(H, W, 3)

        depth = np.zeros(H * W, np.float32)
        depth[idx] = th
        inst = np.zeros(H * W, np.uint16)
        inst[idx] = self._inst[prim]
        inst = inst.reshape(H, W)
        classes = self._cls_lut[inst]
        return Render(rgb=rgb8, depth=depth.reshape(H, W), instance=inst, classes=classes,
                      boxes=self._boxes(inst))

    def _boxes(self, inst: np.ndarray) -> list[Box]:
        boxes = []
        for i in self._ids:
            m = inst == i
            if m.sum() < MIN_BOX_PIXELS:
                continue
            rows = np.flatnonzero(m.any(axis=1))
            cols = np.flatnonzero(m.any(axis=0))
            boxes.append(Box(float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1),
                             self._annot_cls[i], int(i)))
        return boxes

    def frame(self, pose: np.ndarray, sensor: SparseDepthSensor | None = None, pose_noise: PoseNoise | None = None,
              timestamp: float = 0.0, viewpoint: Viewpoint | tuple | None = None) -> Frame:
        """A dataset frame rendered at the true ``pose``; with ``pose_noise`` the frame reports a noisy pose and
        keeps the true one in ``true_pose``."""
        r = self.render(pose)
        pose = np.asarray(pose, np.float64)
        reported = pose_noise.apply(pose) if pose_noise is not None else pose
        vp = None
        if viewpoint is not None:
            vp = tuple(float(x) for x in (viewpoint.as_array() if isinstance(viewpoint, Viewpoint) else viewpoint))
        return Frame(rgb=r.rgb, depth=r.depth, pose=reported, intrinsics=self.intrinsics,
                     sparse_depth=sensor.sample(r.depth) if sensor is not None else None,
                     instance=r.instance, classes=r.classes, boxes=r.boxes, timestamp=float(timestamp),
                     viewpoint=vp, true_pose=pose if pose_noise is not None else None)
