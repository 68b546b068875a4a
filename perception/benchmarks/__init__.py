"""Benchmarks of the perception package; helpers for benches that fuse a dataset held in memory."""

from __future__ import annotations

import numpy as np


class LoadedFrames:
    """Depth, poses and RGB of a dataset held in memory, so timings measure fusion, not PNG decoding.
    ``use``: ``depth`` (rendered ground truth), ``sparse`` (the sensor's returns) or ``completed`` (the
    perception network's completion of the sparse returns with MC-dropout σ, as the service runs it:
    ``perceptor`` is a perception.infer.Perceptor with ``mc_samples`` > 1)."""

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

    def weight_per_frame(self, gate=None) -> float:
        """The TSDFFusion ``weight_per_frame`` for these frames fused through ``gate``."""
        from perception.gate import weight_per_frame

        return weight_per_frame(gate) if self.use == "completed" else 0.0

    def integrate(self, fusion, i: int, gate=None) -> bool:
        """Fuses frame ``i``; completed depth goes through ``gate`` (perception.gate.CompletionGate) first."""
        if self.use != "completed" or gate is None:
            return fusion.integrate(self.depth[i], self.poses[i], self.ds.intrinsics, self.rgb[i])
        from perception.gate import gate_completed

        d, conf = gate_completed(self.depth[i], self.poses[i], self.ds.intrinsics, fusion.bbox, self.sigma[i],
                                 self.sparse[i], gate)
        return fusion.integrate(d, self.poses[i], self.ds.intrinsics, self.rgb[i],
                                confidence=conf if gate.weight_levels > 1 else None, levels=gate.weight_levels)


def fuse_loaded(frames: LoadedFrames, bbox: np.ndarray, indices=None, voxel_size: float | None = None, gate=None):
    from perception.tsdf import TSDFFusion

    fusion = TSDFFusion(bbox, voxel_size=voxel_size, weight_per_frame=frames.weight_per_frame(gate))
    for i in range(len(frames)) if indices is None else indices:
        frames.integrate(fusion, i, gate)
    return fusion
