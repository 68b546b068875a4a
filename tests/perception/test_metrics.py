import math

import numpy as np
import open3d as o3d
import pytest

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from perception.metrics import reconstruction_metrics, sample_mesh


def sphere(r=1.0, shift=(0.0, 0.0, 0.0)):
    m = o3d.geometry.TriangleMesh.create_sphere(r, resolution=40)
    m.translate(shift)
    return m


def test_identical_geometry_is_near_zero():
    ref = sphere()
    m = reconstruction_metrics(sphere(), ref, voxel_size=0.05, n_points=5000)
    assert m["chamfer_m"] < 0.03 and m["coverage"] > 0.99 and m["fscore"] > 0.97  # sampling floor at 5000 points
    assert m["chamfer_rel"] == pytest.approx(m["chamfer_m"] / m["bbox_diagonal_m"])


def test_shift_gives_known_distances():
    ref = sphere()
    m = reconstruction_metrics(sphere(shift=(0.3, 0, 0)), ref, voxel_size=0.05, n_points=5000)
    # the one-sided means lie between 0 and the shift; the worst point is the shift away
    assert 0.05 < m["chamfer_m"] < 0.3
    assert m["hausdorff_m"] == pytest.approx(0.3, abs=0.03)
    assert m["coverage"] < 0.5


def test_half_reconstruction_has_half_coverage_and_point_cloud_input():
    ref = sphere()
    pts = sample_mesh(np.asarray(ref.vertices), np.asarray(ref.triangles), 40000, np.random.default_rng(1))
    half = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[pts[:, 0] > 0]))
    m = reconstruction_metrics(half, ref, voxel_size=0.05, n_points=8000)
    assert m["coverage"] == pytest.approx(0.5, abs=0.05)
    assert m["precision"] > 0.95
    assert m["hausdorff_m"] > 1.0  # the far side of the sphere is ~1 m or more from any kept point


def test_visible_only_poses_excludes_unseen_faces():
    ref = sphere()
    pts = sample_mesh(np.asarray(ref.vertices), np.asarray(ref.triangles), 40000, np.random.default_rng(2))
    half = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[pts[:, 0] > 0]))
    intr = Intrinsics.from_hfov(80, 60, 70)
    poses = [viewpoint_pose(np.zeros(3), Viewpoint(5.0, a, 0.0)) for a in (-0.3, 0.0, 0.3)]  # all from +x
    m = reconstruction_metrics(half, ref, voxel_size=0.05, n_points=8000, visible_only_poses=poses,
                               intrinsics=intr)
    assert m["coverage"] > 0.95


def test_empty_reconstruction_and_deterministic_seed():
    ref = sphere()
    m = reconstruction_metrics(o3d.geometry.PointCloud(), ref, voxel_size=0.05, n_points=1000)
    assert m["coverage"] == 0.0 and m["chamfer_m"] is None
    a = reconstruction_metrics(sphere(shift=(0.05, 0, 0)), ref, voxel_size=0.05, n_points=3000, seed=4)
    b = reconstruction_metrics(sphere(shift=(0.05, 0, 0)), ref, voxel_size=0.05, n_points=3000, seed=4)
    assert a == b
    with pytest.raises(ValueError):
        reconstruction_metrics(ref, o3d.geometry.TriangleMesh(), voxel_size=0.05)
    assert not math.isnan(a["hausdorff_m"])


def _reordered(mesh: o3d.geometry.TriangleMesh, seed: int) -> o3d.geometry.TriangleMesh:
    """The same surface with its vertices permuted, its triangles shuffled and each rotated (orientation kept):
    what Open3D's TSDF extraction emits on another thread count."""
    rng = np.random.default_rng(seed)
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    perm = rng.permutation(len(v))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    t = inv[t][rng.permutation(len(t))]
    shift = rng.integers(0, 3, len(t))
    t = np.stack([t[np.arange(len(t)), (shift + k) % 3] for k in range(3)], axis=1)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v[perm]), o3d.utility.Vector3iVector(t))


def test_metrics_do_not_depend_on_the_order_of_vertices_triangles_or_points():
    ref = sphere()
    recon = sphere(r=1.05, shift=(0.1, 0.0, 0.0))
    a = reconstruction_metrics(recon, ref, voxel_size=0.05, n_points=3000, seed=2)
    b = reconstruction_metrics(_reordered(recon, 1), _reordered(ref, 2), voxel_size=0.05, n_points=3000, seed=2)
    assert a == b  # exactly: the order is the only difference
    pts = np.asarray(recon.vertices)
    cloud = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)) for p in (pts, pts[::-1].copy())]
    assert (reconstruction_metrics(cloud[0], ref, voxel_size=0.05, n_points=300, seed=2)
            == reconstruction_metrics(cloud[1], ref, voxel_size=0.05, n_points=300, seed=2))
