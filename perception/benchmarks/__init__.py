"""Benchmarks of the perception package; frames held in memory for benches that fuse a dataset many ways."""

from __future__ import annotations

import numpy as np


class LoadedFrames:
    """Depth, poses and RGB of a dataset held in memory, so timings measure fusion, not PNG decoding.
    ``use``: ``depth`` (rendered ground truth), ``sparse`` (the sensor's returns) or ``completed`` (the
    perception network's completion of the sparse returns with MC-dropout σ, as the service runs it:
    ``perceptor`` is a perception.infer.Perceptor with ``mc_samples`` > 1). They are fused through
    perception.reconstruction.Reconstructor, as everywhere."""

    def __init__(self, ds, use: str = "depth", perceptor=None):
        if use not in ("depth", "sparse", "completed"):
            raise ValueError(f"use must be depth, sparse or completed, got {use!r}")
        if use == "completed" and perceptor is None:
            raise ValueError("use=completed needs a perceptor")
        self.ds = ds
        self.use = use
        self.depth, self.rgb, self.poses, self.sigma, self.sparse = [], [], [], [], []
        for f in ds:
            if use == "completed":
                p = perceptor.predict(f.rgb, f.sparse_depth, f.intrinsics, detect=False)
                self.depth.append(p.depth)
                self.sigma.append(None if p.variance is None else np.sqrt(p.variance))
                self.sparse.append(f.sparse_depth)
            else:
                self.depth.append(f.depth if use == "depth" else f.sparse_depth)
            self.rgb.append(f.rgb)
            self.poses.append(f.pose)

    def __len__(self) -> int:
        return len(self.poses)

    def frame(self, i: int):
        """Frame ``i`` as a perception.reconstruction.ReconFrame."""
        from perception.reconstruction import ReconFrame

        completed = self.use == "completed"
        return ReconFrame(self.depth[i], self.poses[i], self.ds.intrinsics, self.rgb[i], completed=completed,
                          sigma=self.sigma[i] if completed else None,
                          sparse=self.sparse[i] if completed else None)

    def reconstructor(self, bbox: np.ndarray, voxel_size: float | None = None, gate=None, photo=None):
        """A Reconstructor for these frames: completions through ``gate`` (perception.gate.CompletionGate;
        None: ungated), and no photometric refinement unless ``photo`` (perception.photo_refine.PhotoRefine)
        is given: the fusion benchmark measures the gate's own steps."""
        from perception.reconstruction import Reconstructor

        return Reconstructor(bbox, voxel_size=voxel_size, gate=gate, photo=photo)


def fuse_loaded(frames: LoadedFrames, bbox: np.ndarray, indices=None, voxel_size: float | None = None,
                gate=None, photo=None):
    """A Reconstructor holding the chosen frames (default all); see LoadedFrames.reconstructor."""
    rec = frames.reconstructor(bbox, voxel_size=voxel_size, gate=gate, photo=photo)
    for i in range(len(frames)) if indices is None else indices:
        rec.add(frames.frame(int(i)))
    return rec
