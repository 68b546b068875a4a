"""Triangle-soup builder for procedural scenes: primitives with a material, instance id and tint per triangle.

UVs are planar per triangle in metres (u horizontal along the face, v up the face), measured from a
primitive's own origin so windows and boards line up with the part they belong to; ``finish`` scales them
to texels of each material. Winding is not kept consistent: the renderer shades both sides.
"""

from __future__ import annotations

import math

import numpy as np

_BOX_FACES = np.array([
    [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
    [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
], np.int64)


def planar_uv(tri: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(T,3,3) triangles → (T,3,2) UVs in metres: u along the horizontal of the face, v along its up-slope."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    up = np.array([0.0, 0.0, 1.0])
    u = np.cross(up, n)
    flat = np.linalg.norm(u, axis=1) < 1e-3
    u[flat] = np.array([1.0, 0.0, 0.0])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    v[v[:, 2] < -1e-6] *= -1  # v points up the face, so rows of bricks/tiles run horizontally
    rel = tri - origin
    return np.stack([np.einsum("tkc,tc->tk", rel, u), np.einsum("tkc,tc->tk", rel, v)], axis=2)


def triplanar_uv(tri: np.ndarray) -> np.ndarray:
    """(T,3,3) → (T,3,2) UVs in metres from the two world axes across the normal's dominant axis: continuous over
    the facets of a curved surface (a planar frame per facet would restart the pattern on every facet)."""
    n = np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    dom = np.argmax(n, axis=1)
    axes = np.array([[1, 2], [0, 2], [0, 1]])[dom]  # x-facing: (y, z); y-facing: (x, z); z-facing: (x, y)
    t = np.arange(len(tri))
    return np.stack([tri[t[:, None], :, axes[:, 0][:, None]][:, 0], tri[t[:, None], :, axes[:, 1][:, None]][:, 0]],
                    axis=2)


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class MeshBuilder:
    def __init__(self, materials: dict[str, int]):
        self.materials = materials
        self._tris: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._mat: list[np.ndarray] = []
        self._inst: list[np.ndarray] = []
        self._tint: list[np.ndarray] = []
        self._uv_unit: list[np.ndarray] = []  # True: UVs in metres (scaled later); False: already texels

    # --- core -------------------------------------------------------------------------------------------
    def add(self, verts: np.ndarray, faces: np.ndarray, material: str, instance: int = 0,
            tint: tuple[float, float, float] = (1.0, 1.0, 1.0), uv_origin: np.ndarray | None = None,
            uv: np.ndarray | None = None, triplanar: bool = False) -> None:
        tri = np.asarray(verts, np.float64)[np.asarray(faces, np.int64)]
        if uv is None and triplanar:
            uv = triplanar_uv(tri)
            metres = True
        elif uv is None:
            origin = np.zeros(3) if uv_origin is None else np.asarray(uv_origin, np.float64)
            uv = planar_uv(tri, origin)
            metres = True
        else:
            metres = False
        n = len(tri)
        self._tris.append(tri)
        self._uv.append(np.asarray(uv, np.float64))
        self._mat.append(np.full(n, self.materials[material], np.int32))
        self._inst.append(np.full(n, instance, np.int32))
        self._tint.append(np.tile(np.asarray(tint, np.float32), (n, 1)))
        self._uv_unit.append(np.full(n, metres))

    def finish(self, texels_per_metre: np.ndarray) -> dict[str, np.ndarray]:
        tris = np.concatenate(self._tris)
        uv = np.concatenate(self._uv)
        mat = np.concatenate(self._mat)
        metres = np.concatenate(self._uv_unit)
        uv[metres] *= np.asarray(texels_per_metre)[mat[metres]][:, None, None]
        # texel density per triangle (mip selection): sqrt of UV area over world area, whatever made the UVs
        a_w = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
        e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        a_uv = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        tpm = np.sqrt(a_uv / np.maximum(a_w, 1e-12))
        return {
            "vertices": tris.reshape(-1, 3), "triangles": np.arange(len(tris) * 3, dtype=np.int32).reshape(-1, 3),
            "uv": uv.astype(np.float32), "material": mat, "instance": np.concatenate(self._inst),
            "tint": np.concatenate(self._tint), "tpm": tpm.astype(np.float32),
        }

    def mark(self) -> int:
        """Position in the primitive list; ``transform_since(mark, ...)`` moves what was added after it."""
        return len(self._tris)

    def transform_since(self, mark: int, R: np.ndarray, t: np.ndarray) -> None:
        for i in range(mark, len(self._tris)):
            self._tris[i] = self._tris[i] @ np.asarray(R).T + np.asarray(t)

    def bounds_since(self, mark: int, instance: int | None = None) -> np.ndarray:
        pts = np.concatenate([t.reshape(-1, 3) for t, i in zip(self._tris[mark:], self._inst[mark:], strict=True)
                              if instance is None or (len(i) and i[0] == instance)])
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    # --- primitives -------------------------------------------------------------------------------------
    def box(self, lo, hi, material: str, instance: int = 0, tint=(1.0, 1.0, 1.0), yaw: float = 0.0,
            pivot=None, uv_origin=None) -> None:
        """Axis-aligned box lo..hi, optionally rotated by ``yaw`` about the vertical through ``pivot``."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
                      [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]])
        origin = lo if uv_origin is None else np.asarray(uv_origin, float)
        if yaw:
            p = (lo + hi) / 2 if pivot is None else np.asarray(pivot, float)
            R = rot_z(yaw)
            c = (c - p) @ R.T + p
            origin = (origin - p) @ R.T + p
        self.add(c, _BOX_FACES, material, instance, tint, uv_origin=origin)

    def beam(self, p0, p1, width: float, depth: float, material: str, instance: int = 0, tint=(1.0, 1.0, 1.0),
             normal=None) -> None:
        """A square-ish beam from p0 to p1; ``normal`` is the direction of its ``depth`` side (e.g. a wall's)."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        a = p1 - p0
        length = np.linalg.norm(a)
        a /= length
        nrm = np.array([0.0, 0.0, 1.0]) if normal is None else np.asarray(normal, float)
        nrm = nrm - a * (nrm @ a)
        if np.linalg.norm(nrm) < 1e-6:
            nrm = np.cross(a, [1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.cross(a, [0.0, 1.0, 0.0])
        nrm /= np.linalg.norm(nrm)
        b = np.cross(a, nrm)
        corners = []
        for s in (0.0, length):
            for dn, db in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                corners.append(p0 + a * s + nrm * dn * depth / 2 + b * db * width / 2)
        c = np.array(corners)
        # reorder to the _BOX_FACES layout: bottom ring = first end, top ring = second end
        self.add(c, _BOX_FACES, material, instance, tint, uv_origin=p0)

    def prism(self, profile: np.ndarray, y0: float, y1: float, material: str, instance: int = 0,
              tint=(1.0, 1.0, 1.0), yaw: float = 0.0, pivot=None, caps: bool = True) -> None:
        """Extrudes a convex polygon given in the x-z plane (K,2) from y0 to y1."""
        prof = np.asarray(profile, float)
        k = len(prof)
        front = np.column_stack([prof[:, 0], np.full(k, y0), prof[:, 1]])
        back = np.column_stack([prof[:, 0], np.full(k, y1), prof[:, 1]])
        v = np.vstack([front, back])
        faces = []
        for i in range(k):
            j = (i + 1) % k
            faces += [[i, j, k + j], [i, k + j, k + i]]
        if caps:
            for i in range(1, k - 1):
                faces += [[0, i, i + 1], [k, k + i + 1, k + i]]
        if yaw:
            p = v.mean(axis=0) if pivot is None else np.asarray(pivot, float)
            v = (v - p) @ rot_z(yaw).T + p
        self.add(v, np.array(faces), material, instance, tint)

    def cylinder(self, center, z0: float, z1: float, r0: float, r1: float | None = None, segments: int = 12,
                 material: str = "stone", instance: int = 0, tint=(1.0, 1.0, 1.0), caps: bool = True,
                 phase: float = 0.0) -> None:
        """Vertical cylinder (or frustum/cone when r1 differs) about ``center`` (x, y)."""
        r1 = r0 if r1 is None else r1
        a = phase + np.arange(segments) * 2 * np.pi / segments
        cx, cy = float(center[0]), float(center[1])
        bot = np.column_stack([cx + r0 * np.cos(a), cy + r0 * np.sin(a), np.full(segments, z0)])
        top = np.column_stack([cx + r1 * np.cos(a), cy + r1 * np.sin(a), np.full(segments, z1)])
        v = np.vstack([bot, top, [[cx, cy, z0], [cx, cy, z1]]])
        faces = []
        for i in range(segments):
            j = (i + 1) % segments
            faces += [[i, j, segments + j], [i, segments + j, segments + i]]
            if caps:
                faces += [[2 * segments, j, i], [2 * segments + 1, segments + i, segments + j]]
        self.add(v, np.array(faces), material, instance, tint)

    def blob(self, center, radii, material: str, rng: np.random.Generator, instance: int = 0,
             tint=(1.0, 1.0, 1.0), roughness: float = 0.25, subdiv: int = 1) -> None:
        """A lumpy ellipsoid (tree crown, rock): an icosphere with seeded radial noise."""
        v, f = icosphere(subdiv)
        scale = 1 + roughness * rng.uniform(-1, 1, len(v))
        v = v * scale[:, None] * np.asarray(radii, float) + np.asarray(center, float)
        self.add(v, f, material, instance, tint)

    def arch_span(self, x0: float, x1: float, y0: float, y1: float, z_spring: float, z_top: float,
                  rise: float, material: str, instance: int = 0, tint=(1.0, 1.0, 1.0), segments: int = 16,
                  intrados_material: str | None = None) -> None:
        """The solid wall between two piers above a segmental arch: springs at z_spring, crown at
        z_spring + rise, filled up to z_top; open below the arch."""
        xs = np.linspace(x0, x1, segments + 1)
        half = (x1 - x0) / 2
        mid = (x0 + x1) / 2
        # circular segment through (x0, zs), (mid, zs + rise), (x1, zs)
        R = (half * half + rise * rise) / (2 * rise)
        zc = z_spring + rise - R
        za = zc + np.sqrt(np.maximum(R * R - (xs - mid) ** 2, 0))
        for y in (y0, y1):
            v = np.concatenate([np.column_stack([xs, np.full_like(xs, y), za]),
                                np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, z_top)])])
            n = len(xs)
            faces = [[i, i + 1, n + i + 1] for i in range(segments)] + [[i, n + i + 1, n + i] for i in range(segments)]
            self.add(v, np.array(faces), material, instance, tint)
        v = np.concatenate([np.column_stack([xs, np.full_like(xs, y0), za]),
                            np.column_stack([xs, np.full_like(xs, y1), za])])
        n = len(xs)
        faces = [[i, i + 1, n + i + 1] for i in range(segments)] + [[i, n + i + 1, n + i] for i in range(segments)]
        self.add(v, np.array(faces), intrados_material or material, instance, tint)

    def quad(self, p0, p1, p2, p3, material: str, instance: int = 0, tint=(1.0, 1.0, 1.0), uv_origin=None) -> None:
        self.add(np.array([p0, p1, p2, p3], float), np.array([[0, 1, 2], [0, 2, 3]]), material, instance, tint,
                 uv_origin=uv_origin)

    def window(self, center, width: float, height: float, yaw: float, instance: int, out: float = 0.04,
               frame_material: str = "beam", sill: bool = True, tint=(1.0, 1.0, 1.0), shutters: str | None = None,
               shutter_tint=(1.0, 1.0, 1.0)) -> None:
        """A window on a wall facing direction ``yaw`` (outward normal (cos, sin, 0)): glass pane whose UVs span
        exactly one glass tile, a frame, optional sill and shutters."""
        from flightsim.materials import TILE

        c = np.asarray(center, float)
        nrm = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        t = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        p = c + nrm * out
        corners = [p - t * width / 2 - up * height / 2, p + t * width / 2 - up * height / 2,
                   p + t * width / 2 + up * height / 2, p - t * width / 2 + up * height / 2]
        uv = np.array([[[0, TILE - 1e-3], [TILE - 1e-3, TILE - 1e-3], [TILE - 1e-3, 0]],
                       [[0, TILE - 1e-3], [TILE - 1e-3, 0], [0, 0]]], float)
        # u runs along +t; keep image row 0 at the top of the window
        self.add(np.array(corners), np.array([[0, 1, 2], [0, 2, 3]]), "glass", instance, tint, uv=uv)
        fw = 0.08
        for a, b in ((corners[0], corners[1]), (corners[3], corners[2]), (corners[0], corners[3]),
                     (corners[1], corners[2])):
            self.beam(a, b, fw, 0.1, frame_material, instance, normal=nrm)
        if sill:
            lo = c - t * (width / 2 + 0.08) - up * (height / 2 + 0.1)
            self.beam(lo + nrm * 0.05, lo + t * (width + 0.16) + nrm * 0.05, 0.08, 0.22, "stone", instance,
                      normal=nrm)
        if shutters:
            for side in (-1, 1):
                sc = c + t * side * (width / 2 + width / 4 + 0.05) + nrm * 0.06
                self.beam(sc - up * height / 2, sc + up * height / 2, width / 2, 0.05, shutters, instance,
                          tint=shutter_tint, normal=nrm)


def icosphere(subdiv: int = 1) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdiv)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
