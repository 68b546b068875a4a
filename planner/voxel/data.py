"""Voxel-tool data (thesis §2.4.2): 64³ occupancy grids + 32×32 grayscale shaded views per object variant.

Every object is normalised into the unit grid cube: centred in x/y, resting on the grid floor (objects lie on
the ground, so no view comes from below), scaled so its largest extent spans ``FILL`` of the grid.

Views come from a tiny Lambert renderer written here on Open3D's RaycastingScene rather than from
``flightsim.render``: these 32×32 grey thumbnails on a black background are the thesis's ModelNet-style
inputs to the voxel tool, not the product camera (no textures, no sky, no ground), and one shared
directional light per object gives the distinct shading §2.4.2 asks for.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import logging
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage

from conventions.camera import Intrinsics, Viewpoint, look_at_pose, viewpoint_position
from planner.voxel.shapes import OBJECT_CLASSES, STRUCTURE_CLASSES, make_object, structures_available

GRID = 64
VIEW = 32
FILL = 0.94
SUPERSAMPLE = 3  # rays per pixel side; box-filtered down so silhouettes are anti-aliased
HFOV_DEG = 40.0
MIN_ELEVATION = math.radians(5.0)
MAX_ELEVATION = math.radians(65.0)
log = logging.getLogger(__name__)
# the code a cached split depends on besides DataConfig: these voxel modules and the scene generator that
# builds the structure classes (read as files: this module may not import the simulator)
CODE_SOURCES = ("planner/voxel/data.py", "planner/voxel/shapes.py", "flightsim/scenes/*.py")
_ROOT = Path(__file__).resolve().parents[2]


@functools.cache
def code_version() -> str:
    """Hash of the syntax trees (docstrings dropped) of CODE_SOURCES: comment edits keep the cache, code
    changes drop it. Computed once per process."""
    h = hashlib.sha1()
    for pat in CODE_SOURCES:
        for path in sorted(_ROOT.glob(pat)):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                body = getattr(node, "body", None)
                if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                        and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
                    node.body = body[1:] or [ast.Pass()]
            h.update(path.relative_to(_ROOT).as_posix().encode() + ast.dump(tree).encode())
    return h.hexdigest()[:16]


def normalise(mesh: trimesh.Trimesh, grid: int = GRID) -> trimesh.Trimesh:
    """Copy of ``mesh`` in grid units [0, 1]³: centred in x/y, bottom on z = 0, largest extent = FILL."""
    m = mesh.copy()
    lo, hi = m.bounds
    m.apply_translation((-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]))
    m.apply_scale(FILL / float(np.max(hi - lo)))
    m.apply_translation((0.5, 0.5, 0.5 / grid))  # half a voxel of floor margin
    return m


def _o3d_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def voxelize(mesh: trimesh.Trimesh, grid: int = GRID) -> np.ndarray:
    """Solid occupancy (grid³ bool, index [x, y, z]) of a normalised mesh.

    Surface voxels (centre within half a voxel of a triangle) and then enclosed cavities filled: this
    is robust to the overlapping, non-watertight part unions the generators produce, where ray-parity
    inside tests fail.
    """
    c = (np.arange(grid, dtype=np.float32) + 0.5) / grid
    pts = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1).reshape(-1, 3)
    dist = _o3d_scene(mesh).compute_distance(o3d.core.Tensor(pts)).numpy().reshape(grid, grid, grid)
    surface = dist <= 0.5 / grid + 1e-6  # half a voxel: enough for any plane to leave a 6-tight wall
    return ndimage.binary_fill_holes(surface)


def downsample(grids: np.ndarray, grid: int) -> np.ndarray:
    """(…, G, G, G) occupancy → (…, grid, grid, grid) by max-pooling G/grid blocks."""
    g = grids.shape[-1]
    if g == grid:
        return grids
    if g % grid:
        raise ValueError(f"cannot pool a {g}³ grid to {grid}³")
    f = g // grid
    shaped = grids.reshape(grids.shape[:-3] + (grid, f, grid, f, grid, f))
    n = len(grids.shape) - 3
    return shaped.max(axis=(n + 1, n + 3, n + 5))


@dataclass(frozen=True)
class ViewSpec:
    viewpoint: Viewpoint  # about the object's bbox centre, in grid units
    hfov_deg: float
    look_at: tuple[float, float, float]
    outlier: bool


def sample_views(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator, outlier_share: float) -> list[ViewSpec]:
    """Random positions (azimuth uniform, elevation 5°–65°: never below the horizon) at random zoom (distance
    1.0–1.7 × the framing distance); a share of extra-zoomed outliers looking at a random surface point with a
    4–6× narrower field of view."""
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    frame_r = radius / math.sin(math.radians(HFOV_DEG) / 2)
    n_out = int(round(n * outlier_share))
    is_out = np.zeros(n, bool)
    is_out[rng.choice(n, n_out, replace=False)] = True
    surf = mesh.sample(max(n_out, 1), seed=int(rng.integers(2 ** 31)))
    specs = []
    for i in range(n):
        vp = Viewpoint(float(frame_r * rng.uniform(0.75, 1.3)), float(rng.uniform(0, 2 * math.pi)),
                       float(rng.uniform(MIN_ELEVATION, MAX_ELEVATION)))
        if is_out[i]:
            target = tuple(float(v) for v in surf[int(np.sum(is_out[:i]))])
            specs.append(ViewSpec(vp, HFOV_DEG / float(rng.uniform(4.0, 6.0)), target, True))
        else:
            specs.append(ViewSpec(vp, HFOV_DEG, tuple(float(v) for v in centre), False))
    return specs


def render_views(mesh: trimesh.Trimesh, specs: list[ViewSpec], light_dir: np.ndarray,
                 size: int = VIEW) -> np.ndarray:
    """(n, size, size) uint8 grey views: ambient 0.2 + 0.8·Lambert, black background."""
    scene = _o3d_scene(mesh)
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2
    s = size * SUPERSAMPLE
    rays = []
    for sp in specs:
        pos = viewpoint_position(centre, sp.viewpoint)
        pose = look_at_pose(pos, np.asarray(sp.look_at))
        K = Intrinsics.from_hfov(s, s, sp.hfov_deg).K
        rays.append(scene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(pose)), s, s))
    ans = scene.cast_rays(o3d.core.concatenate(rays, 0) if len(rays) > 1 else rays[0])
    hit = np.isfinite(ans["t_hit"].numpy()).reshape(len(specs), s, s)
    normals = ans["primitive_normals"].numpy().reshape(len(specs), s, s, 3)
    dirs = np.concatenate([r.numpy() for r in rays], 0).reshape(len(specs), s, s, 6)[..., 3:]
    # two-sided surfaces: face the normal towards the camera before shading
    flip = np.sum(normals * dirs, axis=-1, keepdims=True) > 0
    normals = np.where(flip, -normals, normals)
    shade = 0.2 + 0.8 * np.clip(normals @ (light_dir / np.linalg.norm(light_dir)), 0.0, 1.0)
    img = np.where(hit, shade, 0.0).reshape(len(specs), size, SUPERSAMPLE, size, SUPERSAMPLE).mean((2, 4))
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


@dataclass
class DataConfig:
    classes: tuple[str, ...] = OBJECT_CLASSES + STRUCTURE_CLASSES
    train_variants: int = 20
    test_variants: int = 5
    views: int = 40
    outlier_share: float = 0.15
    seed: int = 0
    grid: int = GRID
    extra: dict = field(default_factory=dict)

    def key(self) -> str:
        """Names the cache: the settings and the code version, so a split made by other code is never reused."""
        blob = json.dumps({**asdict(self), "code": code_version()}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]


@dataclass
class VoxelSet:
    """Objects in one split. ``grids`` (N, G, G, G) uint8 occupancy, ``views`` (N, V, 32, 32) uint8,
    ``outlier`` (N, V) bool, ``viewpoints`` (N, V, 3) (r, az, el), ``labels`` class names, ``variants`` seeds."""

    grids: np.ndarray
    views: np.ndarray
    outlier: np.ndarray
    viewpoints: np.ndarray
    labels: np.ndarray
    variants: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)

    def subset(self, idx: np.ndarray | list[int]) -> VoxelSet:
        idx = np.asarray(idx)
        return VoxelSet(self.grids[idx], self.views[idx], self.outlier[idx], self.viewpoints[idx],
                        self.labels[idx], self.variants[idx])

    def at_resolution(self, grid: int) -> VoxelSet:
        """Same objects with occupancy max-pooled to ``grid``³ (a coarse voxel is occupied if any fine one is)."""
        return replace(self, grids=downsample(self.grids, grid))

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, grids=np.packbits(self.grids, axis=-1), views=self.views, outlier=self.outlier,
                            viewpoints=self.viewpoints, labels=self.labels, variants=self.variants)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> VoxelSet:
        z = np.load(path, allow_pickle=False)
        return cls(np.unpackbits(z["grids"], axis=-1), z["views"], z["outlier"], z["viewpoints"],
                   z["labels"], z["variants"])


def variant_seeds(cfg: DataConfig, cls: str) -> tuple[list[int], list[int]]:
    """Disjoint variant seeds for (train, test) of one class: test objects are variants never seen in training."""
    base = int(np.random.default_rng([cfg.seed, sum(map(ord, cls))]).integers(1_000_000)) * 1000
    seeds = [base + i for i in range(cfg.train_variants + cfg.test_variants)]
    return seeds[:cfg.train_variants], seeds[cfg.train_variants:]


def make_item(cls: str, variant: int, cfg: DataConfig) -> dict[str, np.ndarray]:
    mesh = normalise(make_object(cls, variant), cfg.grid)
    rng = np.random.default_rng([cfg.seed, variant, 7])
    specs = sample_views(mesh, cfg.views, rng, cfg.outlier_share)
    light_az, light_el = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(30), math.radians(70))
    light = np.array([math.cos(light_el) * math.cos(light_az), math.cos(light_el) * math.sin(light_az),
                      math.sin(light_el)])
    return {
        "grid": voxelize(mesh, cfg.grid).astype(np.uint8),
        "views": render_views(mesh, specs, light),
        "outlier": np.array([s.outlier for s in specs]),
        "viewpoints": np.array([s.viewpoint.as_array() for s in specs], np.float32),
    }


def _stack(items: list[dict], labels: list[str], variants: list[int]) -> VoxelSet:
    return VoxelSet(np.stack([i["grid"] for i in items]), np.stack([i["views"] for i in items]),
                    np.stack([i["outlier"] for i in items]), np.stack([i["viewpoints"] for i in items]),
                    np.array(labels), np.array(variants, np.int64))


def default_cache_dir() -> Path:
    return Path("data") / "voxel"


def usable_classes(classes: tuple[str, ...]) -> tuple[str, ...]:
    """``classes`` without the scene generator's structures when flightsim.scenes is not importable."""
    if structures_available():
        return classes
    return tuple(c for c in classes if c not in STRUCTURE_CLASSES)


def build(cfg: DataConfig, cache_dir: Path | None = None, progress: bool = True,
          splits: tuple[str, ...] = ("train", "test")) -> dict[str, VoxelSet]:
    """The requested splits by variant, cached as ``<cache>/<key>_<split>.npz`` (key = hash of cfg)."""
    cache = default_cache_dir() if cache_dir is None else cache_dir
    _drop_stale(cache, cfg)
    result: dict[str, VoxelSet] = {}
    for split in splits:
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        path = cache / f"{cfg.key()}_{split}.npz"
        if path.exists():
            result[split] = VoxelSet.load(path)
            continue
        jobs = [(cls, v) for cls in cfg.classes for v in variant_seeds(cfg, cls)[split == "test"]]
        from rich.progress import Progress

        items = []
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"voxel data ({split})", total=len(jobs))
            for cls, v in jobs:
                items.append(make_item(cls, v, cfg))
                bar.advance(task)
        result[split] = _stack(items, [c for c, _ in jobs], [v for _, v in jobs])
        result[split].save(path)
        (cache / f"{cfg.key()}_config.json").write_text(json.dumps({**asdict(cfg), "code": code_version()},
                                                                  indent=1))
    return result


def _drop_stale(cache: Path, cfg: DataConfig) -> None:
    """Deletes (and logs) cached splits of the same settings made by other code: they would never be read
    again, and a reader of the cache directory must not mistake them for current."""
    want = json.loads(json.dumps(asdict(cfg)))
    for conf in Path(cache).glob("*_config.json"):
        key = conf.name[: -len("_config.json")]
        if key == cfg.key():
            continue
        try:
            old = json.loads(conf.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        if {k: v for k, v in old.items() if k != "code"} == want:
            log.warning("stale voxel cache %s (made by code %s, now %s): regenerating as %s", key,
                        old.get("code", "unrecorded"), code_version(), cfg.key())
            for f in Path(cache).glob(f"{key}_*"):
                f.unlink(missing_ok=True)
