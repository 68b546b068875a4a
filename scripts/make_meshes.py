"""Writes the two building meshes the planner benchmark is checked on beside its scene families
(``uavscan bench planner --mesh stepped.ply --mesh broken_ring.ply``): shapes no family resembles, made of
Open3D boxes, z up, metres.

- ``stepped.ply``: a stepped block, three tiers set back towards one end, 20 × 12 m at the ground, 14 m tall.
- ``broken_ring.ply``: four 8 m tall wings round a 10 m yard, one corner left open, a 12 m mast in the yard
  off its centre — walls that face inwards, seen only from above the ring or through the gap.

Usage: ``.venv/bin/python scripts/make_meshes.py [OUT_DIR]`` (default ``out/meshes``).
"""

from __future__ import annotations

import sys
from pathlib import Path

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


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("stepped", stepped()), ("broken_ring", broken_ring())):
        mesh.compute_vertex_normals()
        path = out / f"{name}.ply"
        o3d.io.write_triangle_mesh(str(path), mesh)
        print(path)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "out/meshes"))
