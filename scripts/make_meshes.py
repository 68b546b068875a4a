"""Writes the building meshes the planner benchmark is checked on beside its scene families
(``uavscan bench planner --mesh out/meshes``, every file of the folder): shapes no family resembles,
made of Open3D boxes, cylinders and a sphere, z up, metres.

- ``stepped.ply``: a stepped block, three tiers set back towards one end, 20 × 12 m at the ground, 14 m tall.
- ``broken_ring.ply``: four 8 m tall wings round a 10 m yard, one corner left open, a 12 m mast in the yard
  off its centre — walls that face inwards, seen only from above the ring or through the gap.
- ``overhang.ply``: a 14 × 8 m, 5 m tall base under a 14 × 14 m upper storey that juts 6 m out on one side —
  an 84 m² soffit that faces the ground, seen only from low views under its edge.
- ``tanks.ply``: three round tanks (3 m radius; 12, 9 and 6 m tall) in a row 3 m apart, joined by a pipe
  bridge at 7 m — curved walls and narrow gaps between them.
- ``domed_hall.ply``: a round hall (7 m radius, 6 m wall) under a hemispherical dome, with a 6 × 4 m porch —
  a surface whose normal turns through every elevation.

``--undersides`` writes a second set instead, of surfaces that face the ground, to check a change made for the
overhang on shapes it was not made on (``out/meshes_undersides`` by default):

- ``canopy.ply``: a 12 × 8 m, 6 m tall block with a 0.4 m canopy slab jutting 5 m from one long side at 3.6 m.
- ``deck_bridge.ply``: a 20 × 5 m deck, 1 m thick, 5 m up on two 2 × 4 m piers 12 m apart.
- ``tee.ply``: a 6 × 6 m, 9 m tall core under an 18 × 6 m, 4 m deep block that juts 6 m out on both sides.

Usage: ``.venv/bin/python scripts/make_meshes.py [--undersides] [OUT_DIR]`` (default ``out/meshes``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import open3d as o3d


def box(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(x1 - x0, y1 - y0, z1 - z0)
    m.translate((x0, y0, z0))
    return m


def stepped() -> o3d.geometry.TriangleMesh:
    m = box(-10, -6, 0, 10, 6, 6)
    m += box(-10, -4.5, 6, 4, 4.5, 10)
    m += box(-10, -3, 10, -2, 3, 14)
    return m


def broken_ring() -> o3d.geometry.TriangleMesh:
    t, h, yard = 4.0, 8.0, 10.0  # wing depth, height, yard side
    a, b = yard / 2, yard / 2 + t
    m = box(-b, -b, 0, b, -a, h)     # south wing, full length
    m += box(-b, -a, 0, -a, b, h)    # west wing
    m += box(-a, a, 0, a, b, h)      # north wing, stops short of the north-east corner
    m += box(a, -a, 0, b, a, h)      # east wing: the north-east corner stays open
    m += box(1.0, -3.0, 0, 2.0, -2.0, 12.0)  # the mast
    return m


def cylinder(x: float, y: float, r: float, h: float) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=h, resolution=48, split=max(1, round(h / 3)))
    m.translate((x, y, h / 2))  # Open3D centres it on the origin
    return m


def overhang() -> o3d.geometry.TriangleMesh:
    return box(-7, -4, 0, 7, 4, 5) + box(-7, -4, 5, 7, 10, 10)


def tanks() -> o3d.geometry.TriangleMesh:
    m = cylinder(-9, 0, 3, 12) + cylinder(0, 0, 3, 9) + cylinder(9, 0, 3, 6)
    return m + box(-9, -0.5, 7, 9, 0.5, 8)


def domed_hall() -> o3d.geometry.TriangleMesh:
    r, wall = 7.0, 6.0
    dome = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=40)
    # keep the upper half: the lower one would lie inside the hall, where no view reaches
    z = np.asarray(dome.vertices)[:, 2]
    dome.remove_triangles_by_mask((z[np.asarray(dome.triangles)] < -1e-6).any(axis=1))
    dome.remove_unreferenced_vertices()
    dome.translate((0, 0, wall))
    return cylinder(0, 0, r, wall) + dome + box(-3, -r - 4, 0, 3, -r + 1, 4)


MESHES = {"stepped": stepped, "broken_ring": broken_ring, "overhang": overhang, "tanks": tanks,
          "domed_hall": domed_hall}


def canopy() -> o3d.geometry.TriangleMesh:
    return box(-6, -4, 0, 6, 4, 6) + box(-6, 4, 3.6, 6, 9, 4.0)


def deck_bridge() -> o3d.geometry.TriangleMesh:
    return box(-10, -2.5, 5, 10, 2.5, 6) + box(-7, -2, 0, -5, 2, 5) + box(5, -2, 0, 7, 2, 5)


def tee() -> o3d.geometry.TriangleMesh:
    return box(-3, -3, 0, 3, 3, 9) + box(-9, -3, 9, 9, 3, 13)


UNDERSIDE_MESHES = {"canopy": canopy, "deck_bridge": deck_bridge, "tee": tee}


def main(out: Path, meshes: dict = MESHES) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, make in meshes.items():
        mesh = make()
        mesh.compute_vertex_normals()
        path = out / f"{name}.ply"
        o3d.io.write_triangle_mesh(str(path), mesh)
        print(path)


if __name__ == "__main__":
    args = sys.argv[1:]
    undersides = "--undersides" in args
    args = [a for a in args if a != "--undersides"]
    default = "out/meshes_undersides" if undersides else "out/meshes"
    main(Path(args[0] if args else default), UNDERSIDE_MESHES if undersides else MESHES)
