"""Camera rendering by Open3D raycasting (CPU): RGB with procedural materials, sun + ambient light and cast
shadows, z-depth, per-pixel instance/class ids and 2D boxes of the annotated objects.

Shading is vectorised numpy over the hit pixels: texel lookup from per-triangle UVs interpolated with the
ray's barycentric coordinates, mip level from distance and slant, Lambert sun term times a shadow ray
(``test_occlusions``) for sunlit pixels, a sky gradient where rays miss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conventions.camera import Intrinsics, Viewpoint
from conventions.frames import Box, Frame
from flightsim.scenes import Scene
from flightsim.sensors import PoseNoise, SparseDepthSensor

SKY_ZENITH = np.array([0.38, 0.55, 0.85], np.float32)
SKY_HORIZON = np.array([0.80, 0.86, 0.93], np.float32)
SUN_COLOUR = np.array([1.0, 0.97, 0.9], np.float32)
SKY_COLOUR = np.array([0.86, 0.92, 1.04], np.float32)  # tint of the ambient (skylight) term
# Camera response: a gentle gamma lifts shadowed surfaces out of the bottom few grey levels, as a real camera's
# tone curve does (without it, texture in shade is quantised away).
TONE_GAMMA = 0.8
_TONE_LUT = (np.linspace(0.0, 1.0, 256) ** TONE_GAMMA * 255 + 0.5).astype(np.uint8)
MIN_BOX_PIXELS = 12  # fewer visible pixels than this and an object gets no 2D box (a sliver is not a detection)


@dataclass
class Render:
    rgb: np.ndarray  # H×W×3 uint8
    depth: np.ndarray  # H×W float32 metres (z-depth), 0 = miss
    instance: np.ndarray  # H×W uint16 (0 = ground, sky, clutter)
    classes: np.ndarray  # H×W uint8 index into conventions.frames.CLASS_NAMES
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
        uv = a["uv"].astype(np.float32)
        # one packed per-triangle table, so each hit pixel costs one gather instead of seven:
        # uv0 (2), uv edge 1 (2), uv edge 2 (2), mip bias, tint (3), material id
        # mip bias: level = log2(texels per pixel) = log2(distance / slant · texels-per-metre / f)
        self._tri = np.concatenate([
            uv[:, 0], uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0],
            np.log2(np.maximum(a["tpm"], 1e-6) / self.intrinsics.fx)[:, None] + 0.5,
            a["tint"] * np.float32(1.0 / 255.0), a["material"][:, None],
        ], axis=1).astype(np.float32)
        self._inst = a["instance"].astype(np.uint16)
        self._cls_lut = scene.class_id_of_instance()
        self._sun = scene.sun_direction.astype(np.float32)
        self._ids = [o.instance_id for o in scene.annotated]
        self._annot_cls = {o.instance_id: int(self._cls_lut[o.instance_id]) for o in scene.annotated}
        intr = self.intrinsics
        # camera-frame ray directions with z = 1 (so t_hit is z-depth); their lengths do not depend on the pose
        vv, uu = np.mgrid[0:intr.height, 0:intr.width].astype(np.float32)
        self._dirs_cam = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)],
                                  axis=-1).reshape(-1, 3).astype(np.float32)
        self._d2 = (self._dirs_cam ** 2).sum(axis=1)
        self._dlen = np.sqrt(self._d2)
        amb = np.float32(scene.ambient)
        self._amb = (amb * SKY_COLOUR).astype(np.float32)
        self._sun_rgb = ((1 - amb) * 1.1 * SUN_COLOUR).astype(np.float32)
        scene.atlas.tables()  # build the flat atlas once, not on the first frame

    def rays(self, pose: np.ndarray) -> np.ndarray:
        """(H·W, 6) float32 rays [origin, direction] of the camera at ``pose``, directions with camera z = 1."""
        pose = np.asarray(pose, np.float64)
        rays = np.empty((len(self._dirs_cam), 6), np.float32)
        rays[:, :3] = pose[:3, 3]
        rays[:, 3:] = self._dirs_cam @ pose[:3, :3].T.astype(np.float32)
        return rays

    def render(self, pose: np.ndarray) -> Render:
        """Renders the view of the camera at ``pose`` (world_from_camera, OpenCV axes)."""
        import open3d as o3d

        intr = self.intrinsics
        H, W = intr.height, intr.width
        rays = self.rays(pose)
        ans = self._rs.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t = ans["t_hit"].numpy().reshape(-1)
        hit = np.isfinite(t)
        idx = np.flatnonzero(hit)
        th = t[idx]
        prim = ans["primitive_ids"].numpy().reshape(-1)[idx]
        bary = ans["primitive_uvs"].numpy().reshape(-1, 2)[idx]
        nrm = ans["primitive_normals"].numpy().reshape(-1, 3)[idx]
        d = rays[idx, 3:]
        cosd = np.einsum("ij,ij->i", nrm, d)
        nrm *= np.where(cosd > 0, np.float32(-1), np.float32(1))[:, None]  # shade both sides: face the camera
        tri = self._tri[prim]

        # texture: UV from barycentrics (p = (1-u-v)·v0 + u·v1 + v·v2), mip level from the texel footprint
        u = tri[:, 0] + bary[:, 0] * tri[:, 2] + bary[:, 1] * tri[:, 4]
        v = tri[:, 1] + bary[:, 0] * tri[:, 3] + bary[:, 1] * tri[:, 5]
        # texel footprint ~ distance / sqrt(slant): between isotropic and fully slant-aware mip selection, so
        # grazing ground keeps some detail (a cheap stand-in for anisotropic filtering)
        slant = np.maximum(np.abs(cosd) / self._dlen[idx], 0.05)
        foot = th * self._dlen[idx] / np.sqrt(slant)
        level = np.clip(np.log2(foot) + tri[:, 6], 0, 9).astype(np.int32)
        albedo = self.scene.atlas.sample(tri[:, 10].astype(np.int32), u, v, level) * tri[:, 7:10]

        # light: ambient skylight + sun (Lambert), the sun term zeroed where a shadow ray is blocked
        ndl = nrm @ self._sun
        lit = np.flatnonzero(ndl > 0)
        if self.shadows and len(lit):
            srays = np.empty((len(lit), 6), np.float32)
            # hit point = camera centre + t·d (all rays share the origin), nudged off the surface
            srays[:, :3] = rays[0, :3] + d[lit] * th[lit, None] + nrm[lit] * (0.01 + 0.002 * th[lit, None])
            srays[:, 3:] = self._sun
            occ = self._rs.test_occlusions(o3d.core.Tensor.from_numpy(srays), nthreads=self.nthreads).numpy()
            ndl[lit[occ.astype(bool)]] = 0.0
        np.maximum(ndl, 0.0, out=ndl)
        light = self._amb * (0.75 + 0.25 * nrm[:, 2:3]) + ndl[:, None] * self._sun_rgb
        col = albedo * light
        np.clip(col, 0.0, 1.0, out=col)

        rgb8 = np.empty((H * W, 3), np.uint8)
        if len(idx) < H * W:
            miss = np.flatnonzero(~hit)
            k = np.clip(rays[miss, 5] / self._dlen[miss], 0, 1)[:, None] ** 0.6
            rgb8[miss] = ((SKY_HORIZON * (1 - k) + SKY_ZENITH * k) * 255 + 0.5).astype(np.uint8)
        rgb8[idx] = _TONE_LUT[(col * 255 + 0.5).astype(np.uint8)]
        rgb8 = rgb8.reshape(H, W, 3)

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
