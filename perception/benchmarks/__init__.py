"""Benchmarks of the perception package; helpers for benches that fuse a dataset held in memory."""

from __future__ import annotations

import numpy as np


class LoadedFrames:
    """Depth, poses and RGB of a dataset held in memory, so timings measure fusion, not PNG decoding."""

    def __init__(self, ds, use: str = "depth"):
        self.ds = ds
        self.depth, self.rgb, self.poses = [], [], []
        for f in ds:
            self.depth.append(f.depth if use == "depth" else f.sparse_depth)
            self.rgb.append(f.rgb)
            self.poses.append(f.pose)

    def __len__(self) -> int:
        return len(self.poses)


def fuse_loaded(frames: LoadedFrames, bbox: np.ndarray, indices=None, voxel_size: float | None = None):
    from perception.tsdf import TSDFFusion

    fusion = TSDFFusion(bbox, voxel_size=voxel_size)
    for i in range(len(frames)) if indices is None else indices:
        fusion.integrate(frames.depth[i], frames.poses[i], frames.ds.intrinsics, frames.rgb[i])
    return fusion
