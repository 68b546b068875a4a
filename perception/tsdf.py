"""TSDF fusion of depth frames into a mesh / point cloud of the target (Open3D): the fusion step of
perception.reconstruction.Reconstructor, which every reconstruction goes through.

Defaults follow the target's size: voxel = bbox diagonal / 200, truncation = 4 voxels. Depth is cropped to the
target before integration (pixels whose back-projected point lies outside the target's box grown by a margin
are dropped), because integration cost follows the number of touched voxels, not the image size.

Backend: Open3D's tensor ``VoxelBlockGrid`` on the CPU. The legacy ``ScalableTSDFVolume`` of open3d 0.20 as
installed here extracts nothing (0 points / 0 triangles after integrating frames that ``UniformTSDFVolume`` and
the tensor grid fuse fine), so it is not offered. Frames without depth (``None``, empty, or no valid pixel on the
target) are skipped.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from conventions.camera import Intrinsics

if TYPE_CHECKING:
    import open3d as o3d

    from conventions.frames import Dataset

VOXELS_PER_DIAGONAL = 200.0
TRUNC_VOXELS = 4.0


class TSDFFusion:
    def __init__(
        self,
        target_bbox: np.ndarray,
        voxel_size: float | None = None,
        trunc: float | None = None,
        depth_max: float | None = None,
        margin: float | None = None,
        weight_threshold: float = 0.5,
        ground_clearance: float | None = None,
        weight_per_frame: float = 0.0,
    ):
        import open3d as o3d

        bbox = np.asarray(target_bbox, dtype=np.float64).reshape(2, 3)
        if not np.all(np.isfinite(bbox)) or np.any(bbox[1] <= bbox[0]):
            raise ValueError(f"target_bbox must be [[min xyz], [max xyz]] with max > min, got {bbox.tolist()}")
        self.bbox = bbox
        self.diagonal = float(np.linalg.norm(bbox[1] - bbox[0]))
        self.voxel_size = float(voxel_size) if voxel_size else self.diagonal / VOXELS_PER_DIAGONAL
        if self.voxel_size <= 0:
            raise ValueError("voxel_size must be positive")
        self.trunc = float(trunc) if trunc else TRUNC_VOXELS * self.voxel_size
        self.depth_max = float(depth_max) if depth_max else None
        self.margin = float(margin) if margin is not None else self.trunc + 2.0 * self.voxel_size
        # Open3D keeps voxels with weight > threshold and one frame adds weight 1: 0.5 keeps surfaces seen once
        # (its default 3.0, or 1.0, silently drops everything a small refined view set saw only once)
        self.weight_threshold = float(weight_threshold)
        # a gated completion's floaters carry little weight next to a surface many views confirm: the threshold
        # can grow with the frames fused (perception.gate.CompletionGate.weight_per_view)
        if weight_per_frame < 0:
            raise ValueError("weight_per_frame must be >= 0")
        self.weight_per_frame = float(weight_per_frame)
        # extraction cuts everything below the box's floor + this (the ground the target stands on)
        self.ground_clearance = float(ground_clearance) if ground_clearance is not None else self.voxel_size
        self.frames_integrated = 0
        self.frames_skipped = 0
        self._vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3d.core.float32,) * 3,
            attr_channels=((1), (1), (3)), voxel_size=self.voxel_size, block_resolution=8,
            block_count=2000, device=o3d.core.Device("CPU:0"))  # start small: the CPU hash map grows by itself

    # ---- integration ----------------------------------------------------------------------------------------
    def crop_depth(self, depth: np.ndarray, pose: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """Depth with every pixel whose point falls outside the target box (+ margin) set to 0."""
        d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        rays = self._rays(intrinsics)
        R, t = pose[:3, :3], pose[:3, 3]
        pw = (rays * d[..., None]) @ R.T.astype(np.float32) + t.astype(np.float32)
        lo, hi = self.bbox[0] - self.margin, self.bbox[1] + self.margin
        inside = np.all((pw >= lo) & (pw <= hi), axis=-1) & (d > 0)
        if self.depth_max is not None:
            inside &= d <= self.depth_max
        return np.where(inside, d, 0.0).astype(np.float32)

    def _rays(self, intr: Intrinsics) -> np.ndarray:
        """Per-pixel camera rays with z = 1 (cached per intrinsics: the same for every frame)."""
        if getattr(self, "_rays_for", None) != intr:
            v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float32)
            self._rays_cache = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
            self._rays_for = intr
        return self._rays_cache

    def integrate(self, depth: np.ndarray | None, pose: np.ndarray, intrinsics: Intrinsics,
                  rgb: np.ndarray | None = None, confidence: np.ndarray | None = None, levels: int = 3) -> bool:
        """Fuses one frame (depth float32 metres, 0 = none; pose world_from_camera). Returns False when the
        frame was skipped for having no usable depth. ``confidence`` (H×W in [0, 1], perception.gate) weights
        the frame per pixel: Open3D's integration adds weight 1 per call, so the pixels with confidence above
        k / ``levels`` are integrated once more for each k — integer weights 1 … ``levels`` (the running
        average of repeated identical observations is the weighted average)."""
        if depth is None or np.asarray(depth).size == 0:
            self.frames_skipped += 1
            return False
        depth = np.asarray(depth)
        if depth.shape != (intrinsics.height, intrinsics.width):
            raise ValueError(f"depth is {depth.shape}, intrinsics say {(intrinsics.height, intrinsics.width)}")
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError("pose must be a finite 4x4 world_from_camera matrix")
        d = self.crop_depth(depth, pose, intrinsics)
        valid = d > 0
        if not valid.any():
            self.frames_skipped += 1
            return False
        d_max = float(d[valid].max()) + self.trunc + self.voxel_size
        color = np.zeros((*d.shape, 3), np.uint8) if rgb is None else np.ascontiguousarray(rgb[..., :3], np.uint8)
        extrinsic = np.linalg.inv(pose)
        if confidence is None:
            touched = self._integrate(d, color, extrinsic, intrinsics, d_max) is not None
        else:
            conf = np.asarray(confidence, np.float32)
            if conf.shape != d.shape:
                raise ValueError(f"confidence is {conf.shape}, depth is {d.shape}")
            touched = False
            blocks = None
            for k in range(max(1, int(levels))):
                dk = np.where(conf > k / max(1, int(levels)), d, 0.0).astype(np.float32)
                if not (dk > 0).any():
                    break
                # each level is a subset of the first: its blocks are already allocated
                blocks = self._integrate(dk, color, extrinsic, intrinsics, d_max, blocks)
                if blocks is None:
                    break
                touched = True
        if not touched:
            self.frames_skipped += 1
            return False
        self.frames_integrated += 1
        return True

    def _integrate(self, d, color, extrinsic, intr: Intrinsics, d_max: float, blocks=None):
        """Integrates one depth map; returns the touched blocks, or None when Open3D found none (it samples
        the depth every few pixels for allocation, so a handful of isolated pixels can touch nothing)."""
        import open3d as o3d

        K = o3d.core.Tensor(intr.K, o3d.core.float64)
        E = o3d.core.Tensor(extrinsic, o3d.core.float64)
        depth_t = o3d.t.geometry.Image(o3d.core.Tensor(d))
        color_t = o3d.t.geometry.Image(o3d.core.Tensor(color.astype(np.float32) / 255.0))
        if blocks is None:
            try:
                blocks = self._vbg.compute_unique_block_coordinates(depth_t, K, E, 1.0, d_max,
                                                                    self.trunc / self.voxel_size)
            except RuntimeError as e:
                if "No block is touched" in str(e):
                    return None
                raise
        self._vbg.integrate(blocks, depth_t, color_t, K, K, E, 1.0, d_max, self.trunc / self.voxel_size)
        return blocks

    # ---- extraction -----------------------------------------------------------------------------------------
    @property
    def extraction_threshold(self) -> float:
        """The weight a voxel needs to be extracted: ``weight_threshold``, or ``weight_per_frame`` × frames
        fused where that is higher."""
        return max(self.weight_threshold, self.weight_per_frame * self.frames_integrated)

    def _crop_box(self):
        import open3d as o3d

        lo = self.bbox[0] - self.margin
        lo[2] = self.bbox[0][2] + self.ground_clearance
        return o3d.geometry.AxisAlignedBoundingBox(lo, self.bbox[1] + self.margin)

    def mesh(self, crop: bool = True) -> o3d.geometry.TriangleMesh:
        import open3d as o3d

        if self.frames_integrated == 0:
            return o3d.geometry.TriangleMesh()
        m = self._vbg.extract_triangle_mesh(weight_threshold=self.extraction_threshold).to_legacy()
        if crop and len(m.vertices):
            m = m.crop(self._crop_box())
        m.compute_vertex_normals()
        return m

    def point_cloud(self, crop: bool = True) -> o3d.geometry.PointCloud:
        import open3d as o3d

        if self.frames_integrated == 0:
            return o3d.geometry.PointCloud()
        pc = self._vbg.extract_point_cloud(weight_threshold=self.extraction_threshold).to_legacy()
        if crop and len(pc.points):
            pc = pc.crop(self._crop_box())
        return pc


def target_bbox_of(ds: Dataset) -> np.ndarray:
    """The target's box from a dataset's meta.json (``target.bbox``), else the reference mesh's bounds."""
    t = ds.target or {}
    if t.get("bbox") is not None:
        return np.asarray(t["bbox"], dtype=np.float64).reshape(2, 3)
    if ds.reference_path is not None:
        import open3d as o3d

        m = o3d.io.read_triangle_mesh(str(ds.reference_path))
        return np.stack([m.get_min_bound(), m.get_max_bound()])
    raise ValueError(f"{ds.root}: meta.json has no target.bbox and there is no reference.ply")


def default_voxel(target_bbox: np.ndarray) -> float:
    b = np.asarray(target_bbox, dtype=np.float64).reshape(2, 3)
    return float(np.linalg.norm(b[1] - b[0])) / VOXELS_PER_DIAGONAL if math.isfinite(b.sum()) else math.nan
