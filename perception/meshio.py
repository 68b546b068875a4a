"""Mesh export (PLY, GLB) and headless pictures of meshes coloured by their distance to a reference
(like the thesis's Fig. 2.9). Rendering is Open3D ray casting + matplotlib (no display, no OpenGL)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose

if TYPE_CHECKING:
    import open3d as o3d

CMAP = "turbo"


def export_mesh(mesh: o3d.geometry.TriangleMesh, path: Path) -> Path:
    """Writes ``mesh`` as PLY or GLB (by the suffix), vertex colours and normals included."""
    import open3d as o3d

    path = Path(path)
    if path.suffix.lower() not in (".ply", ".glb", ".gltf", ".obj"):
        raise ValueError(f"unsupported mesh format {path.suffix!r}: use .ply or .glb")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not mesh.has_vertex_normals():
        mesh.compute_vertex_normals()
    if not o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=False):
        raise OSError(f"Open3D could not write {path}")
    return path


def distance_colours(distances: np.ndarray, vmax: float, cmap: str = CMAP) -> np.ndarray:
    import matplotlib

    d = np.clip(np.asarray(distances, dtype=np.float64) / max(vmax, 1e-12), 0.0, 1.0)
    return matplotlib.colormaps[cmap](d)[:, :3]


def colour_by_distance(mesh: o3d.geometry.TriangleMesh, reference: o3d.geometry.TriangleMesh,
                       vmax: float | None = None) -> tuple[o3d.geometry.TriangleMesh, np.ndarray, float]:
    """A copy of ``mesh`` whose vertices are coloured by distance to ``reference``'s surface; returns
    (mesh, per-vertex distances, the colour scale's maximum — 95th percentile unless given)."""
    import copy

    import open3d as o3d

    from perception.metrics import point_to_surface_distance

    out = copy.deepcopy(mesh)
    if len(out.vertices) == 0:
        return out, np.zeros(0), float(vmax or 1.0)
    d = point_to_surface_distance(np.asarray(out.vertices), reference)
    scale = float(vmax) if vmax else float(max(np.percentile(d, 95), 1e-6))
    out.vertex_colors = o3d.utility.Vector3dVector(distance_colours(d, scale))
    return out, d, scale


def render_mesh(mesh: o3d.geometry.TriangleMesh, viewpoint: Viewpoint, width: int = 480, height: int = 360,
                hfov_deg: float = 45.0, centre: np.ndarray | None = None,
                background: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """H×W×3 float image of ``mesh`` seen from ``viewpoint`` about its centre: vertex colours (grey if none),
    Lambert shading from a head light. ``viewpoint.r`` ≤ 0 picks a distance that frames the whole mesh."""
    import open3d as o3d

    img = np.tile(np.asarray(background, dtype=np.float64), (height, width, 1))
    if len(mesh.triangles) == 0:
        return img
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    c = (lo + hi) / 2 if centre is None else np.asarray(centre, dtype=np.float64)
    r = viewpoint.r
    if r <= 0:
        r = 0.5 * float(np.linalg.norm(hi - lo)) / math.tan(math.radians(hfov_deg) / 2) * 1.0
    pose = viewpoint_pose(c, Viewpoint(r, viewpoint.azimuth, viewpoint.elevation))
    intr = Intrinsics.from_hfov(width, height, hfov_deg)
    tmesh = o3d.t.geometry.TriangleMesh.from_legacy(mesh)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tmesh)
    rays = scene.create_rays_pinhole(o3d.core.Tensor(intr.K), o3d.core.Tensor(np.linalg.inv(pose)), width, height)
    hit = scene.cast_rays(rays)
    prim = hit["primitive_ids"].numpy()
    ok = prim != o3d.t.geometry.RaycastingScene.INVALID_ID
    if not ok.any():
        return img
    tris = np.asarray(mesh.triangles)[prim[ok].astype(np.int64)]
    uv = hit["primitive_uvs"].numpy()[ok]
    w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    cols = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else np.full((len(mesh.vertices), 3), 0.7)
    rgb = np.einsum("nk,nkc->nc", w, cols[tris])
    normals = hit["primitive_normals"].numpy()[ok]
    ray_dir = rays.numpy()[..., 3:][ok]
    ray_dir /= np.linalg.norm(ray_dir, axis=1, keepdims=True)
    shade = 0.35 + 0.65 * np.abs(np.sum(normals * ray_dir, axis=1))  # two-sided: TSDF normals may face away
    img[ok] = np.clip(rgb * shade[:, None], 0, 1)
    return img


def save_distance_png(mesh: o3d.geometry.TriangleMesh, reference: o3d.geometry.TriangleMesh, path: Path,
                      vmax: float | None = None, title: str = "",
                      views: Sequence[tuple[float, float]] = ((math.radians(35), math.radians(30)),
                                                              (math.radians(215), math.radians(55)))) -> dict:
    """PNG of ``mesh`` coloured by distance to ``reference`` from a few (azimuth, elevation) views, with a
    colour bar in metres. Returns the distance summary it drew."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    coloured, d, scale = colour_by_distance(mesh, reference, vmax)
    centre = (reference.get_min_bound() + reference.get_max_bound()) / 2
    fig, axes = plt.subplots(1, len(views), figsize=(4.2 * len(views) + 0.8, 3.6), squeeze=False)
    for ax, (az, el) in zip(axes[0], views, strict=True):
        ax.imshow(render_mesh(coloured, Viewpoint(0.0, az, el), centre=centre))
        ax.set_axis_off()
    sm = plt.cm.ScalarMappable(cmap=CMAP, norm=matplotlib.colors.Normalize(0, scale))
    fig.colorbar(sm, ax=axes[0].tolist(), fraction=0.03, label="distance to reference (m)")
    if title:
        fig.suptitle(title, fontsize=10)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return {"vmax_m": scale, "mean_m": float(d.mean()) if len(d) else None,
            "p95_m": float(np.percentile(d, 95)) if len(d) else None}


def save_png_grid(cells: Sequence[tuple[str, o3d.geometry.TriangleMesh]], reference: o3d.geometry.TriangleMesh,
                  path: Path, vmax: float, ncols: int, viewpoint: tuple[float, float] = (math.radians(35),
                                                                                       math.radians(30))) -> Path:
    """A grid of meshes coloured on one shared distance scale (the size study's figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centre = (reference.get_min_bound() + reference.get_max_bound()) / 2
    nrows = math.ceil(len(cells) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols + 0.8, 2.7 * nrows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, (label, mesh) in zip(axes.ravel(), cells, strict=False):
        coloured, _, _ = colour_by_distance(mesh, reference, vmax)
        ax.imshow(render_mesh(coloured, Viewpoint(0.0, *viewpoint), width=320, height=240, centre=centre))
        ax.set_title(label, fontsize=8)
    sm = plt.cm.ScalarMappable(cmap=CMAP, norm=matplotlib.colors.Normalize(0, vmax))
    fig.colorbar(sm, ax=axes.ravel().tolist(), fraction=0.02, label="distance to reference (m)")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
