"""Any mesh file as a scene: trimesh reads OBJ/PLY/STL/GLB/OFF…, we keep its texture (UVs + image) when it
has one, otherwise give it a procedural material, fix units and up axis, and stand it on textured ground.

Units: a structure is assumed to be metres when its largest extent is at most 300 units. Larger models are
taken as centimetres or millimetres, whichever gives a largest extent closest (in log scale) to a typical
15 m structure (e.g. 3 000 → 30 m as cm, 40 000 → 40 m as mm). ``scale`` overrides the guess.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flightsim.materials import MaterialAtlas, build_atlas
from flightsim.scenes.builder import MeshBuilder
from flightsim.scenes.procedural import TARGET_ID, apron, clutter, ground
from flightsim.scenes.scene import Scene, SceneObject

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off", ".dae", ".3mf")
METRES_MAX_EXTENT = 300.0
TYPICAL_EXTENT = 15.0


def guess_unit_scale(extent: float) -> float:
    if extent <= METRES_MAX_EXTENT:
        return 1.0
    return min((0.01, 0.001), key=lambda f: abs(math.log(extent * f / TYPICAL_EXTENT)))


def _read(path: Path) -> list:
    """The file's meshes (scene graphs flattened with their transforms applied)."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise ValueError(f"cannot read mesh file {path}: {e}") from e
    if isinstance(loaded, trimesh.Scene):
        meshes = list(loaded.dump())
    else:
        meshes = [loaded]
    meshes = [m for m in meshes if isinstance(m, trimesh.Trimesh) and len(m.faces) > 0]
    if not meshes:
        raise ValueError(f"mesh file {path} contains no triangles")
    return meshes


def _texture(mesh) -> tuple[np.ndarray, np.ndarray] | None:
    """(per-vertex UV (V,2), RGB uint8 image) when the mesh carries a texture."""
    vis = getattr(mesh, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "texture" or getattr(vis, "uv", None) is None:
        return None
    mat = vis.material
    img = getattr(mat, "image", None)
    if img is None:
        img = getattr(mat, "baseColorTexture", None)
    if img is None:
        return None
    arr = np.asarray(img.convert("RGB"))
    uv = np.asarray(vis.uv, np.float64)
    if len(uv) != len(mesh.vertices):
        return None
    return uv, arr


def load_mesh_scene(path: Path, seed: int = 0, up: str = "z", clutter_on: bool = True,
                    scale: float | None = None) -> Scene:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if up not in ("z", "y"):
        raise ValueError(f"up must be 'z' or 'y', got {up!r}")
    meshes = _read(path)
    # y-up files (glTF, most OBJ exporters): rotate +90° about x so +y becomes +z
    R = np.eye(3) if up == "z" else np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    verts = [np.asarray(m.vertices, np.float64) @ R.T for m in meshes]
    allv = np.concatenate(verts)
    if not np.all(np.isfinite(allv)):
        raise ValueError(f"mesh file {path} has non-finite vertex coordinates")
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0:
        raise ValueError(f"mesh file {path} is degenerate (zero extent)")
    f = guess_unit_scale(extent) if scale is None else float(scale)
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) * f

    atlas = _copy_atlas(build_atlas(seed))
    mats = {n: i for i, n in enumerate(atlas.names)}
    b = MeshBuilder(mats)
    rng = np.random.default_rng([seed, 4242])
    ground(b, rng)
    m0 = b.mark()
    fallback = str(rng.choice(["plaster", "stone", "concrete"]))
    for k, (mesh, v) in enumerate(zip(meshes, verts, strict=True)):
        v = v * f + shift
        faces = np.asarray(mesh.faces, np.int64)
        tex = _texture(mesh)
        if tex is not None:
            uv, img = tex
            name = f"mesh_texture_{k}"
            mid = atlas.add(name, img, 1.0)
            mats[name] = mid
            side = atlas_side(atlas, mid)
            # image rows run top→bottom while UV v runs bottom→top
            uvt = np.stack([uv[:, 0] * side, (1.0 - uv[:, 1]) * side], axis=1)[faces]
            b.add(v, faces, name, TARGET_ID, uv=uvt)
        else:
            tint = _vertex_tint(mesh)
            b.add(v, faces, fallback, TARGET_ID, tint=tint, triplanar=True)
    bb = b.bounds_since(m0)
    apron(b, bb[0, 0] - 1.5, bb[1, 0] + 1.5, bb[0, 1] - 1.5, bb[1, 1] + 1.5, "gravel")
    objects = [SceneObject(TARGET_ID, "building", bb[0], bb[1], "mesh")]
    if clutter_on:
        probe = Scene(path.stem, seed, {"instance": np.zeros(1, np.int32)}, atlas, objects, np.array([0, 0, 1.0]), 0.3)
        clutter(b, rng, float(np.linalg.norm(bb[1, :2] - bb[0, :2]) / 2), *probe.shell(), objects)
    arrays = b.finish(np.asarray(atlas.texels_per_metre))
    az, el = rng.uniform(0, 2 * np.pi), math.radians(rng.uniform(35, 60))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return Scene(name=path.stem, seed=seed, arrays=arrays, atlas=atlas, objects=objects, sun_direction=sun,
                 ambient=0.38, source=str(path),
                 extra={"mesh": {"path": str(path), "up": up, "unit_scale": f, "raw_extent": extent}})


def _vertex_tint(mesh) -> tuple[float, float, float]:
    """A single tint from the mesh's colours, when it has any, so a coloured PLY keeps its hue."""
    try:
        vc = np.asarray(mesh.visual.vertex_colors, np.float64)[:, :3] / 255.0
    except Exception:  # visuals without vertex colours raise differently per kind
        return (1.0, 1.0, 1.0)
    if vc.size == 0 or np.allclose(vc, vc[0]) and np.allclose(vc[0], 102 / 255, atol=0.02):
        return (1.0, 1.0, 1.0)  # trimesh's default grey means "no colour"
    mean = vc.mean(axis=0)
    return tuple(float(x) for x in np.clip(mean / max(mean.mean(), 1e-3), 0.3, 2.0))


def atlas_side(atlas: MaterialAtlas, mid: int) -> int:
    return 1 << atlas._log2size[mid]


def _copy_atlas(a: MaterialAtlas) -> MaterialAtlas:
    """The seed's atlas is cached and shared: a mesh scene adds its own textures to a copy."""
    return MaterialAtlas(names=list(a.names), texels_per_metre=list(a.texels_per_metre),
                         mean_colour=list(a.mean_colour), _chunks=list(a._chunks),
                         _offsets=[list(o) for o in a._offsets], _log2size=list(a._log2size), _size=a._size)
