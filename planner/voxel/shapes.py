"""Procedural object classes for the voxel tool (stand-ins for the thesis's ModelNet classes, §2.4.2) and the
structure classes of the scene generator. Every generator is a pure function of its seed (the *variant*).

An object is returned as one trimesh mesh resting on z = 0 (parts may overlap; voxelization handles it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import trimesh
from trimesh.creation import box, cone, cylinder

OBJECT_CLASSES = ("airplane", "bathtub", "bookshelf", "chair", "table", "tent")
STRUCTURE_CLASSES = ("tavern", "chalet", "temple", "ruin", "bridge", "tower")


def _box(extents: tuple[float, float, float], center: tuple[float, float, float]) -> trimesh.Trimesh:
    m = box(extents=extents)
    m.apply_translation(center)
    return m


def _cyl(radius: float, height: float, center: tuple[float, float, float], axis: str = "z",
         sections: int = 16) -> trimesh.Trimesh:
    m = cylinder(radius=radius, height=height, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    m.apply_translation(center)
    return m


def _legs(rng: np.random.Generator, w: float, d: float, h: float, inset: float, round_legs: bool,
          t: float) -> list[trimesh.Trimesh]:
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (w / 2 - inset), sy * (d / 2 - inset), h / 2)
            parts.append(_cyl(t / 2, h, c) if round_legs else _box((t, t, h), c))
    return parts


def table(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    w, d = rng.uniform(1.0, 2.0), rng.uniform(0.6, 1.2)
    h, top = rng.uniform(0.6, 0.9), rng.uniform(0.04, 0.1)
    t = rng.uniform(0.05, 0.12)
    parts = _legs(rng, w, d, h, rng.uniform(0.05, 0.2), bool(rng.random() < 0.5), t)
    if rng.random() < 0.3:  # round top
        parts.append(_cyl(max(w, d) / 2, top, (0, 0, h + top / 2), sections=32))
    else:
        parts.append(_box((w, d, top), (0, 0, h + top / 2)))
    return parts


def chair(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    w, d = rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)
    h, seat = rng.uniform(0.4, 0.5), rng.uniform(0.04, 0.1)
    t = rng.uniform(0.03, 0.07)
    parts = _legs(rng, w, d, h, t / 2, bool(rng.random() < 0.4), t)
    parts.append(_box((w, d, seat), (0, 0, h + seat / 2)))
    back_h, back_t = rng.uniform(0.3, 0.6), rng.uniform(0.03, 0.08)
    parts.append(_box((w, back_t, back_h), (0, d / 2 - back_t / 2, h + seat + back_h / 2)))
    if rng.random() < 0.4:  # armrests
        for sx in (-1, 1):
            parts.append(_box((t, d, t), (sx * (w / 2 - t / 2), 0, h + seat + 0.2)))
            parts.append(_box((t, t, 0.2), (sx * (w / 2 - t / 2), -d / 2 + t, h + seat + 0.1)))
    return parts


def tent(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    if rng.random() < 0.35:  # conical / pyramid tent
        sections = int(rng.choice([4, 6, 8, 24]))
        r, h = rng.uniform(0.8, 1.4), rng.uniform(0.8, 1.6)
        return [cone(radius=r, height=h, sections=sections)]
    w, length, h = rng.uniform(1.0, 2.0), rng.uniform(1.5, 3.0), rng.uniform(0.7, 1.4)
    ridge_off = rng.uniform(-0.15, 0.15) * w
    pts = [(x, y, z) for y in (-length / 2, length / 2) for x, z in ((-w / 2, 0.0), (w / 2, 0.0), (ridge_off, h))]
    prism = trimesh.Trimesh(vertices=np.array(pts)).convex_hull  # a triangular prism along y
    parts = [prism]
    if rng.random() < 0.5:  # porch flap
        parts.append(_box((w * 0.6, length * 0.2, 0.02), (0, -length / 2 - length * 0.1, 0.01)))
    return parts


def bookshelf(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    w, d, h = rng.uniform(0.6, 1.6), rng.uniform(0.25, 0.45), rng.uniform(1.0, 2.2)
    t = rng.uniform(0.02, 0.05)
    parts = [_box((t, d, h), (-w / 2 + t / 2, 0, h / 2)), _box((t, d, h), (w / 2 - t / 2, 0, h / 2)),
             _box((w, d, t), (0, 0, t / 2)), _box((w, d, t), (0, 0, h - t / 2))]
    if rng.random() < 0.7:
        parts.append(_box((w, t, h), (0, d / 2 - t / 2, h / 2)))  # back panel
    n = int(rng.integers(2, 6))
    for i in range(1, n):
        parts.append(_box((w, d, t), (0, 0, h * i / n)))
    return parts


def airplane(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    length, r = rng.uniform(2.0, 3.0), rng.uniform(0.12, 0.22)
    z0 = rng.uniform(0.3, 0.6)  # on its landing gear
    parts = [_cyl(r, length, (0, 0, z0), axis="x"),
             _cyl(r * 0.7, length * 0.15, (length / 2 + length * 0.05, 0, z0), axis="x")]
    nose = cone(radius=r, height=length * 0.12, sections=16)
    nose.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [0, 1, 0]))
    nose.apply_translation((-length / 2, 0, z0))
    parts.append(nose)
    span, chord = rng.uniform(2.0, 3.2), rng.uniform(0.3, 0.55)
    wing_x = rng.uniform(-0.15, 0.1) * length
    wing_z = z0 + rng.choice([-0.6, 0.0, 0.6]) * r
    parts.append(_box((chord, span, 0.05), (wing_x, 0, wing_z)))
    tail_x = length / 2 - 0.15
    parts.append(_box((chord * 0.6, span * rng.uniform(0.3, 0.45), 0.04), (tail_x, 0, z0)))
    fin_h = rng.uniform(0.3, 0.6)
    parts.append(_box((chord * 0.6, 0.04, fin_h), (tail_x, 0, z0 + r + fin_h / 2 - 0.05)))
    for sy in (-1, 1):  # gear struts
        parts.append(_box((0.04, 0.04, z0), (wing_x, sy * span * 0.15, z0 / 2)))
    if rng.random() < 0.5:  # engines under the wing
        for sy in (-1, 1):
            parts.append(_cyl(r * 0.45, chord * 0.9, (wing_x - 0.05, sy * span * 0.25, wing_z - r * 0.5),
                              axis="x"))
    return parts


def bathtub(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    w, d, h = rng.uniform(1.4, 2.0), rng.uniform(0.6, 0.9), rng.uniform(0.4, 0.65)
    t = rng.uniform(0.04, 0.1)
    parts = [_box((w, d, t), (0, 0, t / 2)),
             _box((t, d, h), (-w / 2 + t / 2, 0, h / 2)), _box((t, d, h), (w / 2 - t / 2, 0, h / 2)),
             _box((w, t, h), (0, -d / 2 + t / 2, h / 2)), _box((w, t, h), (0, d / 2 - t / 2, h / 2))]
    if rng.random() < 0.4:  # clawfoot legs lift the tub
        lift = rng.uniform(0.08, 0.15)
        for p in parts:
            p.apply_translation((0, 0, lift))
        parts += _legs(rng, w, d, lift, 0.12, True, 0.06)
    return parts


OBJECT_GENERATORS: dict[str, Callable[[np.random.Generator], list[trimesh.Trimesh]]] = {
    "airplane": airplane, "bathtub": bathtub, "bookshelf": bookshelf, "chair": chair, "table": table,
    "tent": tent,
}


def structures_available() -> bool:
    """Whether the scene generator (``flightsim.scenes.load_scene``) can be imported in this build."""
    try:
        from flightsim.scenes import load_scene  # noqa: F401
    except ImportError:
        return False
    return True


def _structure_mesh(cls: str, variant: int):
    """``load_scene(cls, variant, clutter=False).reference_mesh()``: the world's structure, target only, built
    with the seed-0 texture atlas (geometry is unaffected; tests/planner/test_voxel_data.py checks that)."""
    from flightsim.scenes import load_scene

    return load_scene(cls, variant, clutter=False, atlas_seed=0).reference_mesh()


def make_object(cls: str, variant: int) -> trimesh.Trimesh:
    """The mesh of variant ``variant`` of class ``cls``, randomly yawed, resting on z = 0 (not normalised)."""
    rng = np.random.default_rng([variant, sum(map(ord, cls))])
    if cls in OBJECT_GENERATORS:
        mesh = trimesh.util.concatenate(OBJECT_GENERATORS[cls](rng))
    elif cls in STRUCTURE_CLASSES:
        o3d_mesh = _structure_mesh(cls, variant)
        mesh = trimesh.Trimesh(np.asarray(o3d_mesh.vertices), np.asarray(o3d_mesh.triangles), process=False)
    else:
        raise ValueError(f"unknown class {cls!r}; known: {OBJECT_CLASSES + STRUCTURE_CLASSES}")
    mesh.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * math.pi), [0, 0, 1]))
    mesh.apply_translation((0, 0, -mesh.bounds[0, 2]))
    return mesh
