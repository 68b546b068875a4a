"""The reconstruction pipeline, in one place: depth frames → gate → photometric refinement → weighted TSDF →
mesh → metrics. The reconstruction endpoint, the demo, `uavscan reconstruct`, the exports and every benchmark
fuse through :class:`Reconstructor`, so a figure measured by a benchmark is the figure a user gets.

What happens to a frame depends on what its depth is:

- **measured** depth (rendered ground truth, a dataset's depth, the sensor's sparse returns) is fused as it
  comes, unweighted;
- a **completion** (the network's dense depth from the sparse returns, ``completed=True``) is evidence only
  where the network is believable: :mod:`perception.gate` keeps those pixels (its range test drops what lies
  in front of or beyond the target's bounding sphere) and gives each a confidence; the kept depth of all the
  gated views is then re-estimated against the neighbouring views' colour (:mod:`perception.photo_refine`,
  which needs every view, so these frames are fused when the mesh is asked for); the confidence becomes
  integer TSDF weights, and the extraction asks for the gate's support across views
  (``CompletionGate.weight_per_view`` × frames fused).

Fusion itself (:class:`perception.tsdf.TSDFFusion`) crops every depth map to the target's box and the mesh to
the box above the ground. Metrics follow docs/design.md (:mod:`perception.metrics`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from conventions.camera import Intrinsics
from perception.gate import DEFAULT_GATE, CompletionGate, gate_completed, weight_per_frame
from perception.photo_refine import DEFAULT_PHOTO_REFINE, PhotoRefine, refine_views
from perception.tsdf import TSDFFusion, target_bbox_of

if TYPE_CHECKING:
    import open3d as o3d

    from conventions.frames import Dataset


@dataclass(frozen=True, eq=False)
class ReconFrame:
    """One view to fuse: ``depth`` H×W metres (0 = no depth; None: the frame has none), ``pose``
    world_from_camera, ``rgb`` its colour (used where it matches the depth's size). ``completed``: the depth
    is a completion, gated with its MC-dropout ``sigma`` (metres) and the sensor's ``sparse`` returns (either
    may be None: its test is skipped). ``confidence`` set: a completion already gated (:func:`gate_frame`)."""

    depth: np.ndarray | None
    pose: np.ndarray
    intrinsics: Intrinsics
    rgb: np.ndarray | None = None
    completed: bool = False
    sigma: np.ndarray | None = None
    sparse: np.ndarray | None = None
    confidence: np.ndarray | None = None

    @property
    def gated(self) -> bool:
        return self.confidence is not None


def gate_frame(frame: ReconFrame, bbox: np.ndarray, gate: CompletionGate | None) -> ReconFrame:
    """A completion through ``gate`` (None: fused as it comes): its depth with the rejected pixels set to 0
    and the kept pixels' confidence. Measured depth and frames already gated pass unchanged. Benchmarks that
    keep many frames call this at capture, so only the gated depth is held."""
    if not frame.completed or frame.gated or gate is None or frame.depth is None:
        return frame
    d, conf = gate_completed(frame.depth, frame.pose, frame.intrinsics, bbox, frame.sigma, frame.sparse, gate)
    return replace(frame, depth=d, confidence=conf, sigma=None, sparse=None)


class Reconstructor:
    """Fuses frames of one target into a mesh and measures it.

    ``target_bbox`` [[min xyz], [max xyz]] (ENU, metres); ``voxel_size`` default: the box diagonal / 200.
    ``gate``: the completion gate (None: completions are fused ungated). ``photo``: the photometric refinement
    of the gated completions (None: off). ``add`` the frames in order, then ``mesh()`` / ``point_cloud()`` /
    ``metrics(reference)``. Frames are integrated as they are added, except the gated completions (and
    whatever follows one), which wait for the refinement until the first extraction."""

    def __init__(self, target_bbox: np.ndarray, voxel_size: float | None = None,
                 gate: CompletionGate | None = DEFAULT_GATE,
                 photo: PhotoRefine | None = DEFAULT_PHOTO_REFINE):
        self.fusion = TSDFFusion(target_bbox, voxel_size=voxel_size)
        self.gate, self.photo = gate, photo
        self.frames_added = 0
        self.gated_frames = 0
        self.photo_stats: dict | None = None  # the refinement's settings, share of pixels moved, seconds
        self._pending: list[ReconFrame] = []
        self._mesh: o3d.geometry.TriangleMesh | None = None

    @property
    def bbox(self) -> np.ndarray:
        return self.fusion.bbox

    @property
    def voxel_size(self) -> float:
        return self.fusion.voxel_size

    @property
    def frames_integrated(self) -> int:
        return self.fusion.frames_integrated

    # ---- frames ----------------------------------------------------------------------------------------
    def add(self, frame: ReconFrame) -> None:
        frame = gate_frame(frame, self.bbox, self.gate)
        self.frames_added += 1
        self.gated_frames += frame.gated
        self._mesh = None
        if self._pending or (frame.gated and self.photo is not None):
            self._pending.append(frame)  # refined against the other views first; the order of fusion is kept
        else:
            self._integrate(frame)

    def _integrate(self, f: ReconFrame) -> bool:
        levels = self.gate.weight_levels if f.gated and self.gate is not None else 1
        matches = f.rgb is not None and f.depth is not None and f.rgb.shape[:2] == np.shape(f.depth)
        rgb = f.rgb if matches else None
        return self.fusion.integrate(f.depth, f.pose, f.intrinsics, rgb,
                                     confidence=f.confidence if levels > 1 else None, levels=levels)

    def _flush(self) -> None:
        if not self._pending:
            return
        frames, self._pending = self._pending, []
        refine = [i for i, f in enumerate(frames) if f.gated]
        if self.photo is not None and len(refine) > 1:
            t0 = time.perf_counter()
            views = [frames[i] for i in refine]
            depths, moved = refine_views([f.depth for f in views], [f.rgb for f in views],
                                         [f.pose for f in views], [f.intrinsics for f in views], self.photo)
            for i, d in zip(refine, depths, strict=True):
                frames[i] = replace(frames[i], depth=d)
            self.photo_stats = {**self.photo.to_dict(), "moved": round(moved, 4),
                                "s": round(time.perf_counter() - t0, 3)}
        for f in frames:
            self._integrate(f)

    # ---- results ---------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Refines and integrates the waiting frames, and sets the extraction's support across views (gated
        completions only: measured depth has no floaters)."""
        self._flush()
        self.fusion.weight_per_frame = weight_per_frame(self.gate) if self.gated_frames else 0.0

    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The fused surface, cropped to the target's box above the ground (extracted once per set of
        frames)."""
        if self._mesh is None:
            self.finish()
            self._mesh = self.fusion.mesh()
        return self._mesh

    def point_cloud(self) -> o3d.geometry.PointCloud:
        self.finish()
        return self.fusion.point_cloud()

    def metrics(self, reference: o3d.geometry.TriangleMesh | None = None, *,
                reference_pts: np.ndarray | None = None, target_bbox: np.ndarray | None = None) -> dict:
        """The mesh's metrics (docs/design.md). With a ``reference`` mesh: against the surface the 288-view
        hemisphere scan of ``target_bbox`` (default: the reference's own bounds) sees, plus ``coverage_all`` /
        ``chamfer_all_m`` against all of it (perception.metrics.target_metrics; ``reference_pts`` may hold
        that set, computed once). With ``reference_pts`` alone: against those points (a benchmark's own
        reference set), as many points sampled on the mesh. Also ``vertices`` / ``triangles`` /
        ``frames_integrated``."""
        from perception.metrics import reconstruction_metrics, target_metrics

        mesh = self.mesh()
        if reference is not None:
            m = target_metrics(mesh, reference, self.voxel_size, target_bbox=target_bbox,
                               reference_pts=reference_pts)
        elif reference_pts is not None:
            m = reconstruction_metrics(mesh, None, self.voxel_size, n_points=len(reference_pts),
                                       target_bbox=target_bbox, reference_pts=reference_pts)
        else:
            raise ValueError("metrics need a reference mesh or reference points")
        return {**m, "vertices": len(mesh.vertices), "triangles": len(mesh.triangles),
                "frames_integrated": self.frames_integrated}


def reconstruct_dataset(ds: Dataset, indices: Sequence[int] | None = None, use: str = "depth",
                        voxel_size: float | None = None, progress: Callable[[int], None] | None = None,
                        target_bbox: np.ndarray | None = None) -> Reconstructor:
    """A dataset's chosen frames (``use``: 'depth' = its dense depth, 'sparse' = the sensor's samples; both
    measured, fused as they come) in a Reconstructor cropped to ``target_bbox`` (default: the dataset's target
    box). ``progress``: optional callable taking the number of frames done."""
    if use not in ("depth", "sparse"):
        raise ValueError(f"use must be 'depth' or 'sparse', got {use!r}")
    rec = Reconstructor(target_bbox if target_bbox is not None else target_bbox_of(ds), voxel_size=voxel_size)
    for k, i in enumerate(range(len(ds)) if indices is None else indices):
        f = ds[int(i)]
        rec.add(ReconFrame(f.depth if use == "depth" else f.sparse_depth, f.pose, f.intrinsics, f.rgb))
        if progress is not None:
            progress(k + 1)
    return rec
