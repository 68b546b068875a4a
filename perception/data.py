"""Training/test data: aerial RGB + sparse depth + dense ground truth + boxes rendered by flightsim from random
drone-like poses around randomised scene variants, and the torch dataset that feeds them to the network.

Splits are by variant: a variant is ``(scene name, seed)`` and the test split's seeds never occur in the train
split, so evaluation is on structures the model never saw. Each variant is cached on disk as one dataset in
the perception.frames format under ``root/<split>/<scene>-<seed>/``, with ``generator.json`` recording the
parameters it was made with; a complete cached variant with the same parameters is reused, anything else is
regenerated.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from perception.baselines import complete
from perception.camera import Intrinsics, Viewpoint, look_at_pose, viewpoint_position
from perception.frames import Dataset, DatasetWriter, Frame

TRAIN_SEED_BASE = 0
TEST_SEED_BASE = 100_000  # far from any train seed: the splits cannot share a variant
MIN_BOX_SIDE = 6.0  # px; slivers at the image border are not annotated objects a detector can be asked for
GENERATOR_VERSION = 1


@dataclass(frozen=True)
class PoseSampling:
    """Drone-like viewpoints: inside the scene's shell, above the ground, looking at (near) the target."""

    el_min_deg: float = 8.0
    el_max_deg: float = 60.0
    look_jitter: float = 0.12  # look-at point jitter, as a fraction of the shell's inner radius
    roll_deg: float = 4.0  # gimbal / attitude imperfection


def variant_seeds(split: str, count: int) -> list[int]:
    if split == "train":
        return [TRAIN_SEED_BASE + i for i in range(count)]
    if split == "test":
        return [TEST_SEED_BASE + i for i in range(count)]
    raise ValueError(f"split must be 'train' or 'test', got {split!r}")


def sample_pose(center: np.ndarray, shell: tuple[float, float], rng: np.random.Generator,
                ps: PoseSampling = PoseSampling()) -> tuple[np.ndarray, Viewpoint]:
    r_min, r_max = shell
    vp = Viewpoint(float(rng.uniform(r_min, r_max)), float(rng.uniform(0.0, 2.0 * math.pi)),
                   math.radians(float(rng.uniform(ps.el_min_deg, ps.el_max_deg))))
    pos = viewpoint_position(center, vp)
    look = np.asarray(center, np.float64) + rng.normal(0.0, ps.look_jitter * r_min, 3)
    pose = look_at_pose(pos, look)
    a = math.radians(float(rng.normal(0.0, ps.roll_deg)))
    roll = np.eye(4)
    roll[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]  # about the optical axis
    return pose @ roll, vp


def generate_variant(out: Path, scene_name: str, seed: int, frames: int, intr: Intrinsics | None = None,
                     ps: PoseSampling = PoseSampling()) -> Path:
    """Renders ``frames`` views of variant (scene_name, seed) into the dataset directory ``out`` (cached)."""
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    intr = intr or Intrinsics.from_hfov()
    params = {"version": GENERATOR_VERSION, "scene": scene_name, "seed": seed, "frames": frames,
              "intrinsics": intr.to_dict(), "poses": asdict(ps)}
    marker = out / "generator.json"
    if marker.is_file():
        try:
            if json.loads(marker.read_text()) == {**params, "complete": True}:
                return out
        except json.JSONDecodeError:
            pass
    if out.exists():
        shutil.rmtree(out)
    scene = load_scene(scene_name, seed)
    center = np.asarray(scene.target_center, np.float64)
    shell = scene.shell()
    renderer = Renderer(scene, intr)
    rng = np.random.default_rng([seed, 7919, _name_code(scene_name)])
    sensor = SparseDepthSensor(seed=int(rng.integers(2**31)))
    w = DatasetWriter(out, intr, scene={**scene.meta(), "name": scene_name, "seed": seed},
                      target=scene.target_meta())
    for i in range(frames):
        pose, vp = sample_pose(center, shell, rng, ps)
        f = renderer.frame(pose, sensor)
        f.viewpoint = (vp.r, vp.azimuth, vp.elevation)
        f.timestamp = float(i)
        w.add(f)
    marker.write_text(json.dumps({**params, "complete": True}))
    return out


def _name_code(name: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(name))


def build_split(root: Path, split: str, variants_per_scene: int, frames_per_variant: int,
                scenes: Iterable[str] | None = None, intr: Intrinsics | None = None,
                progress: Callable[[str], None] | None = None) -> list[Path]:
    """Generates (or reuses) every variant of one split; returns the variant dataset directories."""
    if scenes is None:
        from flightsim.scenes import SCENE_NAMES
        scenes = SCENE_NAMES
    dirs = []
    for seed in variant_seeds(split, variants_per_scene):
        for name in scenes:
            d = Path(root) / split / f"{name}-{seed:06d}-n{frames_per_variant}"
            generate_variant(d, name, seed, frames_per_variant, intr)
            dirs.append(d)
            if progress is not None:
                progress(d.name)
    return dirs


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
    from perception.frames import Box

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
