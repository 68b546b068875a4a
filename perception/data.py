"""The torch side of the training/test data: frames of dataset directories (conventions.frames format) as
network tensors and detection targets. The simulator makes those directories (flightsim.datasets); this
module only reads them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from conventions.camera import Intrinsics
from conventions.frames import Dataset, DatasetWriter, Frame
from perception.baselines import complete

MIN_BOX_SIDE = 6.0  # px; slivers at the image border are not annotated objects a detector can be asked for


def variant_of(dataset_dir: Path) -> tuple[str, int]:
    meta = json.loads((Path(dataset_dir) / "meta.json").read_text())
    return str(meta["scene"]["name"]), int(meta["scene"]["seed"])


def frame_targets(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """Annotated boxes (N×4 x0y0x1y1) and class ids, slivers dropped."""
    boxes = [(b.x0, b.y0, b.x1, b.y1) for b in frame.boxes
             if b.class_id > 0 and b.x1 - b.x0 >= MIN_BOX_SIDE and b.y1 - b.y0 >= MIN_BOX_SIDE]
    labels = [b.class_id for b in frame.boxes
              if b.class_id > 0 and b.x1 - b.x0 >= MIN_BOX_SIDE and b.y1 - b.y0 >= MIN_BOX_SIDE]
    return np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(labels, np.int64)


def object_mask(frame: Frame) -> np.ndarray:
    """Pixels of annotated objects (class map > 0)."""
    if frame.classes is None:
        raise ValueError("frame has no class map: object-pixel metrics need one")
    return frame.classes > 0


class FrameSet(torch.utils.data.Dataset):
    """Frames of several variant datasets as network tensors: rgb 3×H×W in [0,1], sparse/prefill/depth 1×H×W
    metres, and a torchvision detection target. ``flip`` mirrors half the samples (seeded per index+epoch)."""

    def __init__(self, dirs: Iterable[Path], prefill: str = "nearest", flip: bool = False, seed: int = 0):
        self.sets = [Dataset(Path(d)) for d in dirs]
        self.index = [(k, i) for k, ds in enumerate(self.sets) for i in range(len(ds))]
        self.prefill = prefill
        self.flip = flip
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.index)

    def frame(self, j: int) -> Frame:
        k, i = self.index[j]
        return self.sets[k][i]

    def __getitem__(self, j: int) -> dict:
        f = self.frame(j)
        do_flip = self.flip and np.random.default_rng([self.seed, self.epoch, j]).random() < 0.5
        return to_sample(f, self.prefill, do_flip)


def to_sample(f: Frame, prefill: str, flip: bool = False, sparse: np.ndarray | None = None) -> dict:
    rgb, gt = f.rgb, f.depth
    sp = f.sparse_depth if sparse is None else sparse
    if sp is None or gt is None:
        raise ValueError("training frames need sparse and dense depth")
    boxes, labels = frame_targets(f)
    if flip:
        w = rgb.shape[1]
        rgb, gt, sp = rgb[:, ::-1], gt[:, ::-1], sp[:, ::-1]
        boxes = np.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], 1) if len(boxes) else boxes
    pf = complete(sp, prefill) if prefill != "none" else np.zeros_like(sp)
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0,
        "sparse": torch.from_numpy(np.ascontiguousarray(sp, np.float32))[None],
        "prefill": torch.from_numpy(np.ascontiguousarray(pf, np.float32))[None],
        "depth": torch.from_numpy(np.ascontiguousarray(gt, np.float32))[None],
        "target": {"boxes": torch.from_numpy(np.ascontiguousarray(boxes, np.float32)).reshape(-1, 4),
                   "labels": torch.from_numpy(labels)},
    }


def collate(samples: list[dict]) -> dict:
    return {
        "rgb": torch.stack([s["rgb"] for s in samples]),
        "sparse": torch.stack([s["sparse"] for s in samples]),
        "prefill": torch.stack([s["prefill"] for s in samples]),
        "depth": torch.stack([s["depth"] for s in samples]),
        "targets": [s["target"] for s in samples],
    }


def write_synthetic(root: Path, frames: int, seed: int, width: int = 96, height: int = 64,
                    fraction: float = 0.03) -> Path:
    """A toy dataset without the renderer (unit tests): a sloped ground with one box-shaped "building" in
    front of it, textured RGB, sparse samples, class map and box. Not used for the shipped weights."""
    from conventions.frames import Box

    rng = np.random.default_rng(seed)
    intr = Intrinsics.from_hfov(width, height)
    w = DatasetWriter(Path(root), intr, scene={"name": "synthetic", "seed": seed})
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    for i in range(frames):
        ground = 30.0 - 12.0 * yy / height + rng.uniform(-2, 2)
        depth = ground.astype(np.float32)
        bw, bh = int(rng.integers(width // 4, width // 2)), int(rng.integers(height // 3, height // 2 + 8))
        x0, y0 = int(rng.integers(0, width - bw)), int(rng.integers(0, height - bh))
        zb = float(rng.uniform(8, 16))
        depth[y0:y0 + bh, x0:x0 + bw] = zb
        cls = np.zeros((height, width), np.uint8)
        cls[y0:y0 + bh, x0:x0 + bw] = 1
        rgb = np.empty((height, width, 3), np.uint8)
        rgb[...] = (90, 140, 70)
        rgb[cls > 0] = (180, 90, 60)
        rgb = np.clip(rgb + rng.normal(0, 8, rgb.shape), 0, 255).astype(np.uint8)
        mask = rng.random((height, width)) < fraction
        sparse = np.where(mask, depth * (1 + 0.01 * rng.standard_normal(depth.shape)), 0).astype(np.float32)
        w.add(Frame(rgb=rgb, depth=depth, pose=np.eye(4), intrinsics=intr, sparse_depth=sparse,
                    instance=cls.astype(np.uint16), classes=cls,
                    boxes=[Box(x0, y0, x0 + bw, y0 + bh, 1, 1)], timestamp=float(i)))
    return Path(root)
