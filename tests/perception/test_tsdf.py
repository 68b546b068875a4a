import math

import numpy as np
import open3d as o3d
import pytest

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from conventions.frames import Dataset, DatasetWriter, Frame
from perception.metrics import reconstruction_metrics
from perception.reconstruction import reconstruct_dataset
from perception.tsdf import TSDFFusion

INTR = Intrinsics.from_hfov(160, 120, 70)
CENTRE = np.array([0.0, 0.0, 2.0])
BBOX = np.array([[-2.0, -1.5, 0.0], [2.0, 1.5, 4.0]])


def scene_meshes():
    box = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 4.0)
    box.translate((-2.0, -1.5, 0.0))
    ground = o3d.geometry.TriangleMesh.create_box(80.0, 80.0, 0.1)
    ground.translate((-40.0, -40.0, -0.1))
    return box, ground


def raycast(meshes, pose, intr=INTR):
    sc = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    rays = sc.create_rays_pinhole(o3d.core.Tensor(intr.K), o3d.core.Tensor(np.linalg.inv(pose)),
                                  intr.width, intr.height)
    d = sc.cast_rays(rays)["t_hit"].numpy()
    d[~np.isfinite(d)] = 0
    return d.astype(np.float32)


def ring_poses(n=16, r=9.0, elevations=(0.35, 0.8)):
    return [viewpoint_pose(CENTRE, Viewpoint(r, 2 * math.pi * i / n, elevations[i % len(elevations)]))
            for i in range(n)]


def test_defaults_follow_target_size():
    f = TSDFFusion(BBOX)
    diag = float(np.linalg.norm(BBOX[1] - BBOX[0]))
    assert f.voxel_size == pytest.approx(diag / 200)
    assert f.trunc == pytest.approx(4 * f.voxel_size)
    with pytest.raises(ValueError):
        TSDFFusion(np.array([[0, 0, 0], [0, 1, 1.0]]))


def test_fusion_reconstructs_box_and_crops_ground():
    box, ground = scene_meshes()
    f = TSDFFusion(BBOX, voxel_size=0.05)
    for T in ring_poses():
        assert f.integrate(raycast([box, ground], T), T, INTR)
    mesh = f.mesh()
    assert len(mesh.triangles) > 1000
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    assert lo[2] >= BBOX[0][2] + f.voxel_size - 1e-6 and np.all(lo >= BBOX[0] - f.margin - 1e-6) and np.all(hi <= BBOX[1] + f.margin + 1e-6)
    m = reconstruction_metrics(mesh, box, voxel_size=0.05, n_points=5000, visible_only_poses=ring_poses(),
                               intrinsics=INTR, target_bbox=BBOX)
    assert m["chamfer_m"] < 0.05 and m["coverage"] > 0.9
    pc = f.point_cloud()
    assert len(pc.points) > 1000


def test_surface_seen_by_one_frame_is_extracted():
    box, ground = scene_meshes()
    f = TSDFFusion(BBOX, voxel_size=0.05)
    T = ring_poses()[0]
    assert f.integrate(raycast([box, ground], T), T, INTR)
    assert len(f.mesh().triangles) > 500 and len(f.point_cloud().points) > 500


def test_weight_per_frame_drops_a_floater_no_other_view_confirms():
    """One frame of 16 carries a wrong plane 1 m in front of the box: with the threshold fixed it stays in the
    mesh as a floater; with ``weight_per_frame`` the extraction asks for more than one frame's weight."""
    box, ground = scene_meshes()
    poses = ring_poses()
    room = BBOX + np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 0.0]])  # the floater lies inside the target's box
    meshes = {}
    for wpf in (0.0, 0.1):
        f = TSDFFusion(room, voxel_size=0.05, weight_per_frame=wpf)
        for i, T in enumerate(poses):
            d = raycast([box, ground], T)
            if i == 0:
                d = np.where(d > 0, np.maximum(d - 1.0, 0.1), 0.0).astype(np.float32)
            assert f.integrate(d, T, INTR)
        assert f.extraction_threshold == pytest.approx(max(0.5, wpf * 16))
        meshes[wpf] = f.mesh()
    ref = o3d.t.geometry.RaycastingScene()
    ref.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))

    def far(mesh):  # vertices more than 0.5 m from the box's surface
        q = o3d.core.Tensor(np.asarray(mesh.vertices, np.float32))
        return int((ref.compute_distance(q).numpy() > 0.5).sum())

    assert far(meshes[0.0]) > 100
    assert far(meshes[0.1]) == 0 and len(meshes[0.1].triangles) > 1000
    with pytest.raises(ValueError):
        TSDFFusion(BBOX, weight_per_frame=-1.0)


def test_frames_without_depth_are_skipped():
    f = TSDFFusion(BBOX)
    T = ring_poses()[0]
    assert not f.integrate(None, T, INTR)
    assert not f.integrate(np.zeros((120, 160), np.float32), T, INTR)
    away = np.full((120, 160), 200.0, np.float32)  # every return far outside the target box
    assert not f.integrate(away, T, INTR)
    assert f.frames_skipped == 3 and f.frames_integrated == 0
    assert len(f.mesh().triangles) == 0 and len(f.point_cloud().points) == 0
    with pytest.raises(ValueError):
        f.integrate(np.zeros((10, 10), np.float32), T, INTR)


def test_a_few_isolated_pixels_neither_abort_nor_lose_the_frame():
    """Open3D allocates blocks from every few pixels only: a confidence level (or a whole gated frame) of a
    handful of isolated pixels touches no block, and Open3D aborts the integration with an error."""
    box, ground = scene_meshes()
    T = ring_poses()[0]
    d = raycast([box, ground], T)
    conf = np.full(d.shape, 0.2, np.float32)
    conf[61, 81] = 1.0  # the only pixel of the upper weight levels, off Open3D's sampling grid
    f = TSDFFusion(BBOX, voxel_size=0.05)
    assert f.integrate(d, T, INTR, confidence=conf, levels=3)
    assert f.frames_integrated == 1 and len(f.mesh().triangles) > 500
    lone = np.zeros_like(d)
    lone[61, 81] = d[61, 81]
    g = TSDFFusion(BBOX, voxel_size=0.05)
    assert not g.integrate(lone, T, INTR)  # nothing allocated: skipped, not an error
    assert g.frames_skipped == 1


def test_reconstruct_dataset_dense_and_sparse(tmp_path):
    box, ground = scene_meshes()
    w = DatasetWriter(tmp_path / "ds", INTR, scene={"name": "box"},
                      target={"center": CENTRE.tolist(), "bbox": BBOX.tolist()})
    rng = np.random.default_rng(0)
    for i, T in enumerate(ring_poses(8)):
        d = raycast([box, ground], T)
        sparse = np.where(rng.random(d.shape) < 0.05, d, 0).astype(np.float32)
        w.add(Frame(rgb=np.zeros((120, 160, 3), np.uint8), depth=None if i == 3 else d, pose=T,
                    intrinsics=INTR, sparse_depth=sparse))
    ds = Dataset(tmp_path / "ds")
    f = reconstruct_dataset(ds, voxel_size=0.08).fusion
    assert f.frames_integrated == 7 and f.frames_skipped == 1
    fs = reconstruct_dataset(ds, indices=[0, 1, 2], use="sparse", voxel_size=0.08)
    assert fs.frames_integrated == 3
    with pytest.raises(ValueError):
        reconstruct_dataset(ds, use="lidar")

