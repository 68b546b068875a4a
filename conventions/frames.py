"""Frames and the on-disk dataset format every part reads and writes (documented in README §Dataset format).

A dataset is a directory::

    meta.json        format/version, scene, intrinsics, target (centre, bbox), depth_scale, class names
    frames.jsonl     one JSON object per frame: index, name, timestamp, pose (4x4), viewpoint, boxes
    rgb/NNNNNN.png       uint8 RGB
    depth/NNNNNN.png     uint16 dense ground-truth depth, millimetres, 0 = no return
    sparse/NNNNNN.png    uint16 sparse sensor depth, millimetres, 0 = no sample
    instance/NNNNNN.png  uint16 per-pixel instance id (0 = ground/sky/clutter without a label)
    class/NNNNNN.png     uint8 per-pixel class id (CLASS_NAMES index, 0 = none)
    reference.ply    reference surface of the target (for metrics), when known
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from conventions.camera import Intrinsics

FORMAT_NAME = "uavscan-dataset"
FORMAT_VERSION = 1
DEPTH_SCALE = 1000.0  # PNG units per metre: 16-bit millimetres, so 65.535 m is the farthest storable return
CLASS_NAMES = ("none", "building", "bridge", "tower")


@dataclass
class Box:
    """Axis-aligned 2D box of an annotated object, pixel coordinates (x0, y0) inclusive, (x1, y1) exclusive."""

    x0: float
    y0: float
    x1: float
    y1: float
    class_id: int
    instance_id: int

    def to_list(self) -> list:
        return [self.x0, self.y0, self.x1, self.y1, self.class_id, self.instance_id]

    @classmethod
    def from_list(cls, v: list) -> Box:
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]), int(v[4]), int(v[5]))


@dataclass
class Frame:
    rgb: np.ndarray  # H×W×3 uint8
    depth: np.ndarray | None  # H×W float32 metres, dense ground truth (0 = no return)
    pose: np.ndarray  # 4×4 world_from_camera
    intrinsics: Intrinsics
    sparse_depth: np.ndarray | None = None  # H×W float32 metres (0 = no sample)
    instance: np.ndarray | None = None  # H×W uint16
    classes: np.ndarray | None = None  # H×W uint8
    boxes: list[Box] = field(default_factory=list)
    timestamp: float = 0.0
    viewpoint: tuple[float, float, float] | None = None  # (r, az, el) about the target centre
    true_pose: np.ndarray | None = None  # the noise-free pose when ``pose`` carries simulated GPS/IMU error


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    mm = np.round(d * DEPTH_SCALE)
    mm[(mm < 0) | (mm > 65535)] = 0  # unrepresentable returns become "no return" rather than wrapping
    return mm.astype(np.uint16)


def png16_to_depth(mm: np.ndarray) -> np.ndarray:
    return mm.astype(np.float32) / np.float32(DEPTH_SCALE)


def write_png(path: Path, img: np.ndarray) -> None:
    """Atomic PNG write: a crash never leaves a half-written image behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    atomic_write(path, buf.tobytes())


def read_png(path: Path, rgb: bool = False) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    if rgb:
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    return img


def atomic_write(path: Path, data: bytes) -> None:
    """Write-then-rename, so a kill never leaves a torn file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class DatasetWriter:
    """Writes frames one at a time; meta.json is rewritten after every frame so a partial dataset stays readable."""

    def __init__(self, root: Path, intrinsics: Intrinsics, scene: dict | None = None, target: dict | None = None):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.intrinsics = intrinsics
        self.scene = scene or {}
        self.target = target or {}
        self.count = 0
        (self.root / "frames.jsonl").write_text("")
        self._write_meta()

    def _write_meta(self) -> None:
        meta = {
            "format": FORMAT_NAME, "version": FORMAT_VERSION, "frames": self.count,
            "intrinsics": self.intrinsics.to_dict(), "depth_scale": DEPTH_SCALE,
            "class_names": list(CLASS_NAMES), "scene": self.scene, "target": self.target,
        }
        atomic_write(self.root / "meta.json", json.dumps(meta, indent=2).encode())

    def add(self, frame: Frame) -> str:
        name = f"{self.count:06d}"
        write_png(self.root / "rgb" / f"{name}.png", frame.rgb)
        if frame.depth is not None:
            write_png(self.root / "depth" / f"{name}.png", depth_to_png16(frame.depth))
        if frame.sparse_depth is not None:
            write_png(self.root / "sparse" / f"{name}.png", depth_to_png16(frame.sparse_depth))
        if frame.instance is not None:
            write_png(self.root / "instance" / f"{name}.png", frame.instance.astype(np.uint16))
        if frame.classes is not None:
            write_png(self.root / "class" / f"{name}.png", frame.classes.astype(np.uint8))
        rec = {
            "index": self.count, "name": name, "timestamp": frame.timestamp,
            "pose": np.asarray(frame.pose).tolist(),
            "viewpoint": list(frame.viewpoint) if frame.viewpoint is not None else None,
            "boxes": [b.to_list() for b in frame.boxes],
        }
        if frame.true_pose is not None:
            rec["true_pose"] = np.asarray(frame.true_pose).tolist()
        with open(self.root / "frames.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        self.count += 1
        self._write_meta()
        return name


class Dataset:
    """Random-access reader of the dataset format; frames load lazily."""

    def __init__(self, root: Path):
        self.root = Path(root)
        meta_path = self.root / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{self.root} is not a uavscan dataset: {meta_path} is missing")
        try:
            self.meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{meta_path} is not valid JSON: {e}") from e
        if self.meta.get("format") != FORMAT_NAME:
            raise ValueError(f"{meta_path}: format is {self.meta.get('format')!r}, expected {FORMAT_NAME!r}")
        self.intrinsics = Intrinsics.from_dict(self.meta["intrinsics"])
        lines = (self.root / "frames.jsonl").read_text().splitlines()
        self.records = [json.loads(line) for line in lines if line.strip()]

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    @property
    def target(self) -> dict:
        return self.meta.get("target", {})

    @property
    def reference_path(self) -> Path | None:
        p = self.root / "reference.ply"
        return p if p.is_file() else None

    def pose(self, i: int) -> np.ndarray:
        return np.asarray(self.records[i]["pose"], dtype=np.float64)

    def _opt(self, sub: str, name: str) -> np.ndarray | None:
        p = self.root / sub / f"{name}.png"
        return read_png(p) if p.is_file() else None

    def __getitem__(self, i: int) -> Frame:
        rec = self.records[i]
        name = rec["name"]
        depth = self._opt("depth", name)
        sparse = self._opt("sparse", name)
        return Frame(
            rgb=read_png(self.root / "rgb" / f"{name}.png", rgb=True),
            depth=png16_to_depth(depth) if depth is not None else None,
            sparse_depth=png16_to_depth(sparse) if sparse is not None else None,
            instance=self._opt("instance", name),
            classes=self._opt("class", name),
            pose=np.asarray(rec["pose"], dtype=np.float64),
            intrinsics=self.intrinsics,
            boxes=[Box.from_list(b) for b in rec.get("boxes", [])],
            timestamp=float(rec.get("timestamp", 0.0)),
            viewpoint=tuple(rec["viewpoint"]) if rec.get("viewpoint") else None,
            true_pose=np.asarray(rec["true_pose"]) if rec.get("true_pose") else None,
        )


def write_subset(src: Dataset, indices: list[int], dst: Path) -> Path:
    """Copies the chosen frames of ``src`` into a new dataset at ``dst`` (same format), e.g. a refined set."""
    w = DatasetWriter(dst, src.intrinsics, scene=src.meta.get("scene"), target=src.target)
    for i in indices:
        w.add(src[i])
    if src.reference_path is not None:
        (Path(dst) / "reference.ply").write_bytes(src.reference_path.read_bytes())
    return Path(dst)
