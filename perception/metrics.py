"""Reconstruction metrics, defined once (docs/design.md §Conventions) so results compare across versions.

Which reference surface counts: :func:`target_metrics` is the definition every figure uses (points the 288-view
hemisphere scan of the target's shell can see, conventions.hemisphere; ``coverage_all`` etc. against all of it);
:func:`reconstruction_metrics` is the machinery, with the reference set given.

Points: ``n_points`` (20 000) sampled uniformly by area on the reference surface (cropped to the target's box
when one is given; with ``visible_only_poses``, surface no camera could see is excluded — tested per sample
point, not per face, because one large face glimpsed through a window would otherwise count whole). The reconstruction is
taken densely: a mesh gives all its vertices (voxel-spaced, from TSDF) plus ``n_points`` area samples, a point
cloud all its points (at most 10 × ``n_points``). Why: 20 000 random points on a building-sized surface lie about
one τ apart, so a perfect reconstruction sampled that sparsely would score coverage ≈ 0.96, not 1.
Chamfer = mean of the two one-sided mean nearest-neighbour distances (eq. 2.8, not squared); Hausdorff = max of
the two one-sided maxima (eq. 2.9); coverage = fraction of reference points with a reconstructed point within
τ = 2 × voxel; precision = fraction of reconstructed points within τ of the reference; F-score = their harmonic
mean. Each distance is also reported ÷ the target's bounding-box diagonal (the reference's without a box) (``*_rel``). With ``target_bbox`` the
reference and the reconstruction are cropped to the box grown by 2 voxels, except at the bottom, where
everything below one voxel above the box's floor (the ground the target stands on) is cut away from both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from conventions.camera import Intrinsics
from conventions.hemisphere import SCAN_VIEWS, reference_scan_poses

if TYPE_CHECKING:
    import open3d as o3d

N_POINTS = 20000


def sample_mesh(vertices: np.ndarray, triangles: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Area-weighted uniform samples on a triangle mesh (by hand: Open3D's sampler ignores our seed)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0 or n <= 0:
        return np.zeros((0, 3))
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0:
        return np.zeros((0, 3))
    tri = rng.choice(len(t), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    return w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]


def visible_points(points: np.ndarray, mesh: o3d.geometry.TriangleMesh, poses: Sequence[np.ndarray],
                   intrinsics: Intrinsics | None = None, tol: float = 0.05) -> np.ndarray:
    """Boolean mask of the points on ``mesh`` that some camera of ``poses`` sees: inside its image, in front,
    and within ``tol`` of the depth ray-cast against the mesh at that pixel (self-occlusion respected)."""
    import open3d as o3d

    from conventions.camera import project

    intr = intrinsics or Intrinsics.from_hfov()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    K = o3d.core.Tensor(intr.K)
    seen = np.zeros(len(points), dtype=bool)
    for pose in poses:
        pose = np.asarray(pose, dtype=np.float64)
        rays = scene.create_rays_pinhole(K, o3d.core.Tensor(np.linalg.inv(pose)), intr.width, intr.height)
        depth = scene.cast_rays(rays)["t_hit"].numpy()
        todo = ~seen
        uv, z = project(points[todo], intr, pose)
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        hit = np.zeros(len(z), dtype=bool)
        hit[ok] = np.abs(depth[v[ok], u[ok]] - z[ok]) <= tol
        seen[np.nonzero(todo)[0][hit]] = True
    return seen


def _box(bbox: np.ndarray, margin: float, floor: float | None) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(bbox, dtype=np.float64)[0] - margin, np.asarray(bbox, dtype=np.float64)[1] + margin
    if floor is not None:  # the target stands on the ground at the box's bottom: crop the ground away
        lo[2] = float(np.asarray(bbox)[0][2]) + floor
    return lo, hi


def _crop(points: np.ndarray, bbox: np.ndarray | None, margin: float, floor: float | None) -> np.ndarray:
    if bbox is None or len(points) == 0:
        return points
    lo, hi = _box(bbox, margin, floor)
    return points[np.all((points >= lo) & (points <= hi), axis=1)]


def canonical_mesh(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with its vertices in lexicographic order (coincident ones merged) and its triangles likewise
    (each rotated to start at its smallest index, orientation kept). Open3D's TSDF extraction emits the same
    vertex set in an order that follows its thread count, and seeded sampling follows the order: canonical
    order makes every metric the same on one thread (a Ray task) as on many."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0:
        return v, t
    # np.unique sorts the rows and merges coincident vertices, so ties cannot carry the input order through
    v, rank = np.unique(v, axis=0, return_inverse=True)
    t = rank.reshape(-1)[t]
    first = np.argmin(t, axis=1)
    t = np.stack([t[np.arange(len(t)), (first + k) % 3] for k in range(3)], axis=1)
    return v, t[np.lexsort(t.T[::-1])]


def canonical_points(points: np.ndarray) -> np.ndarray:
    """Points in lexicographic order, coincident ones merged (see :func:`canonical_mesh`: a seeded subsample
    follows the order)."""
    return np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)


def _geometry_points(geom, n: int, rng: np.random.Generator, bbox, margin, keep_tris=None,
                     dense: bool = False, floor: float | None = None) -> np.ndarray:
    import open3d as o3d

    if isinstance(geom, o3d.geometry.TriangleMesh) and len(geom.triangles):
        tris = np.asarray(geom.triangles)
        verts = np.asarray(geom.vertices)
        if keep_tris is not None:
            tris = tris[keep_tris]
        if bbox is not None:  # keep triangles with their centroid in the box (the target, not the ground)
            cen = verts[tris].mean(axis=1)
            lo, hi = _box(bbox, margin, floor)
            tris = tris[np.all((cen >= lo) & (cen <= hi), axis=1)]
        verts, tris = canonical_mesh(verts, tris)
        pts = sample_mesh(verts, tris, n, rng)
        if dense and len(tris):
            pts = np.concatenate([pts, verts[np.unique(tris)]], axis=0)
        return pts
    pts = np.asarray(geom.points if hasattr(geom, "points") else geom.vertices, dtype=np.float64)
    pts = canonical_points(_crop(pts, bbox, margin, floor))
    cap = 10 * n if dense else n
    if len(pts) > cap:
        pts = pts[rng.choice(len(pts), size=cap, replace=False)]
    return pts


def _nn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import open3d as o3d

    pa = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a))
    pb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b))
    return np.asarray(pa.compute_point_cloud_distance(pb))


def reference_points(
    reference,
    voxel_size: float,
    n_points: int = N_POINTS,
    visible_only_poses: Sequence[np.ndarray] | None = None,
    seed: int = 0,
    intrinsics: Intrinsics | None = None,
    target_bbox: np.ndarray | None = None,
    tau: float | None = None,
) -> np.ndarray:
    """The reference side of the metrics (n×3): compute once to compare many reconstructions of one scene."""
    import open3d as o3d

    if voxel_size <= 0:
        raise ValueError("voxel_size must be positive")
    rng = np.random.default_rng(seed)
    tau = float(tau) if tau else 2.0 * float(voxel_size)
    margin = 2.0 * float(voxel_size)
    if visible_only_poses is not None and isinstance(reference, o3d.geometry.TriangleMesh):
        cand = _geometry_points(reference, 4 * n_points, rng, target_bbox, margin, floor=float(voxel_size))
        ref_pts = cand[visible_points(cand, reference, visible_only_poses, intrinsics, tol=tau)][:n_points]
    else:
        ref_pts = _geometry_points(reference, n_points, rng, target_bbox, margin, floor=float(voxel_size))
    if len(ref_pts) == 0:
        raise ValueError("the reference has no surface to sample (empty, or nothing visible / inside the box)")
    return ref_pts


def reconstruction_metrics(
    recon,
    reference,
    voxel_size: float,
    n_points: int = N_POINTS,
    visible_only_poses: Sequence[np.ndarray] | None = None,
    seed: int = 0,
    intrinsics: Intrinsics | None = None,
    target_bbox: np.ndarray | None = None,
    tau: float | None = None,
    reference_pts: np.ndarray | None = None,
) -> dict:
    """Metrics of ``recon`` (mesh or point cloud) against ``reference`` (reference mesh, or another
    reconstruction; or precomputed ``reference_pts`` from :func:`reference_points`). Distances in metres; an
    empty reconstruction gets coverage 0 and distances ``None``."""
    if voxel_size <= 0:
        raise ValueError("voxel_size must be positive")
    tau = float(tau) if tau else 2.0 * float(voxel_size)
    margin = 2.0 * float(voxel_size)
    ref_pts = reference_pts if reference_pts is not None else reference_points(
        reference, voxel_size, n_points, visible_only_poses, seed, intrinsics, target_bbox, tau)
    rec_pts = _geometry_points(recon, n_points, np.random.default_rng(seed + 1), target_bbox, margin, dense=True,
                               floor=float(voxel_size))
    if target_bbox is not None:
        diag = float(np.linalg.norm(np.asarray(target_bbox)[1] - np.asarray(target_bbox)[0]))
    else:
        diag = float(np.linalg.norm(ref_pts.max(axis=0) - ref_pts.min(axis=0)))
    out: dict = {"n_reference_points": int(len(ref_pts)), "n_recon_points": int(len(rec_pts)), "tau_m": tau,
                 "bbox_diagonal_m": diag}
    if len(rec_pts) == 0:
        out.update(chamfer_m=None, hausdorff_m=None, accuracy_m=None, completeness_m=None, coverage=0.0,
                   precision=0.0, fscore=0.0, chamfer_rel=None, hausdorff_rel=None)
        return out
    d_rp = _nn(rec_pts, ref_pts)  # accuracy: reconstruction → reference
    d_pr = _nn(ref_pts, rec_pts)  # completeness: reference → reconstruction
    chamfer = 0.5 * (float(d_rp.mean()) + float(d_pr.mean()))
    hausdorff = max(float(d_rp.max()), float(d_pr.max()))
    coverage = float(np.mean(d_pr < tau))
    precision = float(np.mean(d_rp < tau))
    f = 0.0 if coverage + precision == 0 else 2 * coverage * precision / (coverage + precision)
    out.update(chamfer_m=chamfer, hausdorff_m=hausdorff, accuracy_m=float(d_rp.mean()),
               completeness_m=float(d_pr.mean()), coverage=coverage, precision=precision, fscore=f,
               chamfer_rel=chamfer / diag, hausdorff_rel=hausdorff / diag)
    return out


def scan_reference_points(reference, voxel_size: float, target_bbox: np.ndarray | None = None,
                          intrinsics: Intrinsics | None = None, n_points: int = N_POINTS,
                          seed: int = 0) -> np.ndarray:
    """The reference set of docs/design.md's metrics: points of the reference surface in the target's box
    (default: the reference's own bounds) that the 288-view hemisphere scan of the target's shell
    (conventions.hemisphere) can see — one set per target, whatever views a mission took."""
    bbox = _bounds(reference) if target_bbox is None else np.asarray(target_bbox, np.float64).reshape(2, 3)
    return reference_points(reference, voxel_size, n_points, reference_scan_poses(bbox, intrinsics), seed,
                            intrinsics, bbox)


def target_metrics(recon, reference, voxel_size: float, target_bbox: np.ndarray | None = None,
                   intrinsics: Intrinsics | None = None, n_points: int = N_POINTS, seed: int = 0,
                   reference_pts: np.ndarray | None = None, with_all: bool = True) -> dict:
    """:func:`reconstruction_metrics` against :func:`scan_reference_points` (the one definition every
    benchmark, the demo, the reconstruction endpoint and ``uavscan reconstruct`` report as ``coverage`` /
    ``chamfer_m``), plus — with ``with_all`` — ``coverage_all`` / ``chamfer_all_m`` / ``fscore_all`` against
    all the reference surface in the box, surfaces no shell view can see included."""
    bbox = _bounds(reference) if target_bbox is None else np.asarray(target_bbox, np.float64).reshape(2, 3)
    pts = reference_pts if reference_pts is not None else scan_reference_points(
        reference, voxel_size, bbox, intrinsics, n_points, seed)
    m = reconstruction_metrics(recon, None, voxel_size, n_points, seed=seed, target_bbox=bbox, reference_pts=pts)
    m["reference_set"] = f"hemisphere{SCAN_VIEWS}"
    if with_all:
        a = reconstruction_metrics(recon, reference, voxel_size, n_points, seed=seed, target_bbox=bbox)
        m.update(coverage_all=a["coverage"], chamfer_all_m=a["chamfer_m"], fscore_all=a["fscore"],
                 n_reference_points_all=a["n_reference_points"])
    return m


def _bounds(mesh) -> np.ndarray:
    ab = mesh.get_axis_aligned_bounding_box()
    return np.array([ab.get_min_bound(), ab.get_max_bound()], np.float64)


def point_to_surface_distance(points: np.ndarray, reference: o3d.geometry.TriangleMesh) -> np.ndarray:
    """Unsigned distance of each point to the reference surface (for distance-coloured meshes)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(reference))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy().astype(np.float64)
