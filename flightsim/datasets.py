"""Perception training/test data: aerial RGB + sparse depth + dense ground truth + boxes rendered from random
drone-like poses around randomised scene variants, written as dataset directories (conventions.frames) that
perception reads.

Splits are by variant: a variant is ``(scene name, seed)`` and the test split's seeds never occur in the train
split, so evaluation is on structures the model never saw. Each variant is cached on disk as one dataset under
``root/<split>/<scene>-<seed>/``, with ``generator.json`` recording what made it: the generator's settings and
:func:`code_version`, a hash of the scene, material, render, sensor, camera and envelope code. A complete
cached variant with the same record is reused; anything else is regenerated, and the regeneration is logged
with the fields that differ (a hand-bumped version number was never bumped, so a split rendered before a
renderer change was reused and scored a model against images no user sees).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import logging
import math
import shutil
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from conventions.camera import Intrinsics, Viewpoint, look_at_pose, viewpoint_position
from conventions.envelope import DEFAULT as DEFAULT_ENVELOPE
from conventions.envelope import Envelope
from conventions.envelope import envelope as get_envelope
from conventions.frames import DatasetWriter
from flightsim.render import Renderer
from flightsim.scenes import ALL_SCENES, load_scene
from flightsim.sensors import SparseDepthSensor

TRAIN_SEED_BASE = 0
# Perception learns every family a mission may fly, the planner benchmark's five included: a detector trained
# on six families met the inspection scenes unseen.
PERCEPTION_SCENES: tuple[str, ...] = ALL_SCENES
TEST_SEED_BASE = 100_000  # far from any train seed: the splits cannot share a variant
log = logging.getLogger(__name__)
# What a rendered frame depends on besides the generator's own settings (paths from the repository root);
# globs are expanded at hashing time so a new scene module counts too.
GENERATOR_SOURCES = ("flightsim/scenes/*.py", "flightsim/render.py", "flightsim/sensors.py",
                     "flightsim/materials.py", "flightsim/datasets.py", "conventions/camera.py",
                     "conventions/frames.py", "conventions/envelope.py")
_ROOT = Path(__file__).resolve().parents[1]


def source_hash(patterns: Iterable[str], root: Path = _ROOT) -> str:
    """Hash of the code in the files matching ``patterns`` under ``root``: each file's syntax tree without
    docstrings, so comment, docstring and formatting edits keep the caches while any code change drops them."""
    h = hashlib.sha1()
    for pat in patterns:
        for path in sorted(root.glob(pat)):
            h.update(path.relative_to(root).as_posix().encode())
            h.update(_code_of(path.read_text()).encode())
    return h.hexdigest()[:16]


def _code_of(src: str) -> str:
    tree = ast.parse(src)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


@functools.cache
def code_version() -> str:
    """The version of the code that makes simulator data sets (computed once per process)."""
    return source_hash(GENERATOR_SOURCES)


@dataclass(frozen=True)
class PoseSampling:
    """Drone-like viewpoints drawn the way missions fly them: radius, elevation band and look-at point from the
    mission envelope (conventions.envelope; ``envelope`` names it, default the one the service flies), then
    the pose noise of a real gimbal: look-at jitter and a roll about the optical axis."""

    envelope: str = "default"  # "default" = conventions.envelope.DEFAULT, else a name in ENVELOPES
    look_jitter: float = 0.12  # look-at point jitter, as a fraction of the shell's inner radius
    roll_deg: float = 4.0  # gimbal / attitude imperfection

    @property
    def mission_envelope(self) -> Envelope:
        return DEFAULT_ENVELOPE if self.envelope == "default" else get_envelope(self.envelope)

    def record(self) -> dict:
        """What the cache key holds: the fields and the envelope they resolve to (a changed default envelope
        changes the key)."""
        return {**asdict(self), "resolved": self.mission_envelope.to_dict()}


def variant_seeds(split: str, count: int) -> list[int]:
    if split == "train":
        return [TRAIN_SEED_BASE + i for i in range(count)]
    if split == "test":
        return [TEST_SEED_BASE + i for i in range(count)]
    raise ValueError(f"split must be 'train' or 'test', got {split!r}")


def sample_pose(center: np.ndarray, shell: tuple[float, float], rng: np.random.Generator,
                ps: PoseSampling = PoseSampling(), bbox: np.ndarray | None = None) -> tuple[np.ndarray, Viewpoint]:
    """A view in ``shell`` (r_min, r_max) and the envelope's elevation band, looking at the envelope's look-at
    point (``bbox``: the target box, needed by inspection envelopes) plus jitter, rolled."""
    env = ps.mission_envelope
    r_min, r_max = shell
    az = float(rng.uniform(0.0, 2.0 * math.pi))
    el = math.radians(float(rng.uniform(env.el_min_deg, env.el_max_deg)))
    box = np.stack([np.asarray(center, np.float64)] * 2) if bbox is None else np.asarray(bbox, np.float64)
    lo = min(env.inner_radius(box, center, r_min, az, el), r_max)
    vp = Viewpoint(float(rng.uniform(lo, r_max)), az, el)
    pos = viewpoint_position(center, vp)
    look = env.look_at_point(box, center, pos) + rng.normal(0.0, ps.look_jitter * r_min, 3)
    pose = look_at_pose(pos, look)
    a = math.radians(float(rng.normal(0.0, ps.roll_deg)))
    roll = np.eye(4)
    roll[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]  # about the optical axis
    return pose @ roll, vp


def generate_variant(out: Path, scene_name: str, seed: int, frames: int, intr: Intrinsics | None = None,
                     ps: PoseSampling = PoseSampling()) -> Path:
    """Renders ``frames`` views of variant (scene_name, seed) into the dataset directory ``out`` (cached)."""
    intr = intr or Intrinsics.from_hfov()
    params = generator_params(scene_name, seed, frames, intr, ps)
    if cached(out / "generator.json", params, what=str(out)):
        return out
    if out.exists():
        shutil.rmtree(out)
    scene = load_scene(scene_name, seed)
    center = np.asarray(scene.target_center, np.float64)
    shell = ps.mission_envelope.radii(scene.target_bbox, intr, center)
    renderer = Renderer(scene, intr)
    rng = np.random.default_rng([seed, 7919, _name_code(scene_name)])
    sensor = SparseDepthSensor(seed=int(rng.integers(2**31)))
    w = DatasetWriter(out, intr, scene={**scene.meta(), "name": scene_name, "seed": seed},
                      target=scene.target_meta())
    for i in range(frames):
        pose, vp = sample_pose(center, shell, rng, ps, scene.target_bbox)
        f = renderer.frame(pose, sensor)
        f.viewpoint = (vp.r, vp.azimuth, vp.elevation)
        f.timestamp = float(i)
        w.add(f)
    (out / "generator.json").write_text(json.dumps({**params, "complete": True}))
    return out


def generator_params(scene_name: str, seed: int, frames: int, intr: Intrinsics | None = None,
                     ps: PoseSampling = PoseSampling()) -> dict:
    """What one variant is made of: the key its cache is checked against."""
    intr = intr or Intrinsics.from_hfov()
    return {"code": code_version(), "scene": scene_name, "seed": seed, "frames": frames,
            "intrinsics": intr.to_dict(), "poses": ps.record()}


def cached(marker: Path, params: dict, what: str) -> bool:
    """Whether ``marker`` records a complete build from exactly ``params``; a different record is logged as
    stale (with the fields that differ) and False is returned, so the caller regenerates."""
    if not marker.is_file():
        if marker.parent.is_dir() and any(marker.parent.iterdir()):
            log.warning("stale cache %s (no record of what made it): regenerating", what)
        return False
    try:
        old = json.loads(marker.read_text())
    except (json.JSONDecodeError, OSError):
        old = {}
    if old == {**params, "complete": True}:
        return True
    diff = sorted(k for k in {**params, "complete": True}.keys() | old.keys()
                  if old.get(k) != {**params, "complete": True}.get(k))
    log.warning("stale cache %s (differs in %s): regenerating", what, ", ".join(diff) or "format")
    return False


def _name_code(name: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(name))


def build_split(root: Path, split: str, variants_per_scene: int, frames_per_variant: int,
                scenes: Iterable[str] | None = None, intr: Intrinsics | None = None,
                progress: Callable[[str], None] | None = None) -> list[Path]:
    """Generates (or reuses) every variant of one split; returns the variant dataset directories."""
    if scenes is None:
        scenes = PERCEPTION_SCENES
    dirs = []
    for seed in variant_seeds(split, variants_per_scene):
        for name in scenes:
            d = Path(root) / split / f"{name}-{seed:06d}-n{frames_per_variant}"
            generate_variant(d, name, seed, frames_per_variant, intr)
            dirs.append(d)
            if progress is not None:
                progress(d.name)
    return dirs


def variants_for(frames: int, frames_per_variant: int) -> int:
    """Variants per scene that hold at least ``frames`` frames over all scenes (whole variants, at least one)."""
    return max(1, math.ceil(frames / (len(PERCEPTION_SCENES) * frames_per_variant)))


def training_splits(root: Path, frames: int, test_frames: int, frames_per_variant: int,
                    say: Callable[[str], None] = print) -> tuple[list[Path], list[Path]]:
    """The train and test variant directories holding at least ``frames`` / ``test_frames`` frames over all
    scenes (rounded up to whole variants)."""
    n_train = variants_for(frames, frames_per_variant)
    n_test = variants_for(test_frames, frames_per_variant)
    say(f"data: {n_train} train / {n_test} test variants per scene under {root}")
    tr = build_split(root, "train", n_train, frames_per_variant, progress=lambda n: say(f"  {n}"))
    te = build_split(root, "test", n_test, frames_per_variant, progress=lambda n: say(f"  {n}"))
    return tr, te
