"""The Scene: a triangle soup with per-triangle material/UV/instance, the annotated objects, and lighting."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conventions.camera import Intrinsics
from conventions.frames import CLASS_NAMES
from flightsim.materials import MaterialAtlas

# Fraction of the image height the target's bounding sphere should span at the ends of the viewing shell.
FILL_NEAR, FILL_FAR, FILL_DEFAULT = 0.9, 0.4, 0.75


@dataclass
class SceneObject:
    instance_id: int  # > 0 for annotated objects; 0 for clutter (it renders as "no label")
    class_name: str | None  # building | bridge | tower; None for clutter
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    kind: str = ""  # what it is ("tree", "rock", "tavern", "mesh"…), informational

    def to_dict(self) -> dict:
        return {"instance_id": self.instance_id, "class_name": self.class_name, "kind": self.kind,
                "bbox_min": [float(x) for x in self.bbox_min], "bbox_max": [float(x) for x in self.bbox_max]}


@dataclass
class Scene:
    name: str
    seed: int
    arrays: dict[str, np.ndarray]  # vertices (3T,3), triangles (T,3), uv (T,3,2), material, instance, tint, tpm
    atlas: MaterialAtlas
    objects: list[SceneObject]
    sun_direction: np.ndarray  # unit vector towards the sun (ENU)
    ambient: float
    source: str = "procedural"
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.sun_direction = np.asarray(self.sun_direction, np.float64)
        self.sun_direction /= np.linalg.norm(self.sun_direction)
        targets = self.annotated
        if not targets:
            raise ValueError(f"scene {self.name!r} has no annotated target object")
        lo = np.min([o.bbox_min for o in targets], axis=0)
        hi = np.max([o.bbox_max for o in targets], axis=0)
        self.target_bbox = np.stack([lo, hi]).astype(np.float64)
        self.target_center = self.target_bbox.mean(axis=0)
        self._fill_cache: dict = {}

    @property
    def annotated(self) -> list[SceneObject]:
        return [o for o in self.objects if o.class_name is not None and o.instance_id > 0]

    def class_id_of_instance(self) -> np.ndarray:
        """Lookup table instance id → CLASS_NAMES index (0 for unlabelled)."""
        n = max([o.instance_id for o in self.objects] + [int(self.arrays["instance"].max())]) + 1
        lut = np.zeros(n, np.uint8)
        for o in self.annotated:
            lut[o.instance_id] = CLASS_NAMES.index(o.class_name)
        return lut

    # --- geometry ---------------------------------------------------------------------------------------
    def _mesh(self, keep: np.ndarray):
        import open3d as o3d

        tri = self.arrays["triangles"][keep]
        verts = self.arrays["vertices"]
        used, inv = np.unique(tri.ravel(), return_inverse=True)
        m = o3d.geometry.TriangleMesh()
        m.vertices = o3d.utility.Vector3dVector(verts[used].astype(np.float64))
        m.triangles = o3d.utility.Vector3iVector(inv.reshape(-1, 3).astype(np.int32))
        mean = np.asarray(self.atlas.mean_colour)[self.arrays["material"][keep]] * self.arrays["tint"][keep]
        cols = np.zeros((len(used), 3))
        cols[inv.reshape(-1, 3)] = np.clip(mean, 0, 1)[:, None, :]
        m.vertex_colors = o3d.utility.Vector3dVector(cols)
        m.compute_triangle_normals()
        return m

    def full_mesh(self):
        """Everything: ground, target(s) and clutter, with per-vertex material colours."""
        return self._mesh(np.ones(len(self.arrays["triangles"]), bool))

    def reference_mesh(self):
        """The annotated target(s) only (no ground, no clutter): the surface reconstruction is measured against."""
        ids = [o.instance_id for o in self.annotated]
        return self._mesh(np.isin(self.arrays["instance"], ids))

    # --- viewing geometry -------------------------------------------------------------------------------
    @property
    def target_radius(self) -> float:
        """Radius of the target's bounding sphere (half the bbox diagonal)."""
        return float(np.linalg.norm(self.target_bbox[1] - self.target_bbox[0]) / 2)

    def radius_for_fill(self, fill: float, intrinsics: Intrinsics | None = None) -> float:
        """Radius at which the target's projected bounding box fills ``fill`` of the frame (the larger of its
        width and height fractions), averaged over views all around the hemisphere."""
        intr = intrinsics or Intrinsics.from_hfov()
        key = (round(fill, 6), intr)
        cache = self._fill_cache
        if key not in cache:
            cache[key] = _radius_for_fill(self.target_bbox, self.target_center, fill, intr)
        return cache[key]

    def shell(self, intrinsics: Intrinsics | None = None) -> tuple[float, float]:
        """(r_min, r_max): viewpoint radii at which the target fills 90 % … 40 % of the frame."""
        return self.radius_for_fill(FILL_NEAR, intrinsics), self.radius_for_fill(FILL_FAR, intrinsics)

    def default_radius(self, intrinsics: Intrinsics | None = None) -> float:
        return self.radius_for_fill(FILL_DEFAULT, intrinsics)

    def target_meta(self) -> dict:
        lo, hi = self.target_bbox
        classes = sorted({o.class_name for o in self.annotated})
        return {"center": self.target_center.tolist(), "bbox_min": lo.tolist(), "bbox_max": hi.tolist(),
                "bbox": [lo.tolist(), hi.tolist()], "diagonal": float(np.linalg.norm(hi - lo)),
                "class_name": classes[0] if len(classes) == 1 else classes,
                "instance_ids": [o.instance_id for o in self.annotated], "shell": list(self.shell())}

    def meta(self) -> dict:
        return {"name": self.name, "seed": self.seed, "source": self.source, "ground_z": 0.0,
                "sun_direction": self.sun_direction.tolist(), "ambient": self.ambient,
                "triangles": int(len(self.arrays["triangles"])), "target": self.target_meta(),
                "objects": [o.to_dict() for o in self.objects], **self.extra}


def _radius_for_fill(bbox: np.ndarray, center: np.ndarray, fill: float, intr: Intrinsics) -> float:
    from conventions.camera import radius_for_fill

    return radius_for_fill(bbox, fill, intr, center)
