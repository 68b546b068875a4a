"""The one reconstruction pipeline (perception/reconstruction.py): a rendered scan becomes a mesh of the
target, completions are gated, refined and weighted, and the reconstruction endpoint and the benchmarks'
path give the same mesh and figures for the same frames."""

import math
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from conventions.camera import Intrinsics, Viewpoint, look_at_pose, viewpoint_pose
from flightsim.render import Renderer
from flightsim.scenes import load_scene
from flightsim.sensors import SparseDepthSensor
from perception.baselines import complete
from perception.gate import DEFAULT_GATE
from perception.photo_refine import DEFAULT_PHOTO_REFINE
from perception.reconstruction import ReconFrame, Reconstructor, gate_frame, reconstruct_dataset

INTR = Intrinsics.from_hfov(320, 240, 70.0)


@pytest.fixture(scope="module")
def tower_scan():
    """Six views around the tower at 30° elevation: rendered depth, colour and the sensor's sparse returns."""
    scene = load_scene("tower", seed=2)
    ren, sensor = Renderer(scene, INTR), SparseDepthSensor(seed=0)
    r = scene.default_radius()
    out = []
    for az in np.linspace(0, 2 * math.pi, 7)[:-1]:
        pose = viewpoint_pose(scene.target_center, Viewpoint(r, float(az), math.radians(30)))
        f = ren.render(pose)
        out.append((f.depth.astype(np.float32), f.rgb, pose, sensor.sample(f.depth)))
    return scene, out


def _inside(mesh, bbox, pad):
    v = np.asarray(mesh.vertices)
    return bool(np.all(v >= bbox[0] - pad) and np.all(v <= bbox[1] + pad))


def test_a_rendered_scan_becomes_a_mesh_of_the_target(tower_scan):
    scene, views = tower_scan
    rec = Reconstructor(scene.target_bbox)
    for depth, rgb, pose, _ in views:
        rec.add(ReconFrame(depth, pose, INTR, rgb))
    assert rec.frames_integrated == 6  # measured depth is fused as it comes
    mesh = rec.mesh()
    assert len(mesh.triangles) > 1000 and _inside(mesh, rec.bbox, 6.01 * rec.voxel_size)
    m = rec.metrics(scene.reference_mesh())
    assert m["vertices"] == len(mesh.vertices) and m["frames_integrated"] == 6
    assert m["coverage"] > 0.9 and m["chamfer_rel"] < 0.01, m
    assert rec.photo_stats is None and rec.fusion.weight_per_frame == 0.0  # nothing to refine or support


def test_completions_are_gated_refined_and_weighted(tower_scan):
    scene, views = tower_scan
    rec = Reconstructor(scene.target_bbox)
    for _depth, rgb, pose, sparse in views:
        rec.add(ReconFrame(complete(sparse), pose, INTR, rgb, completed=True, sparse=sparse))
    assert rec.gated_frames == 6 and rec.frames_integrated == 0  # held for the refinement
    mesh = rec.mesh()
    assert rec.frames_integrated == 6 and len(mesh.triangles) > 100
    assert rec.photo_stats["neighbours"] == DEFAULT_PHOTO_REFINE.neighbours
    assert 0.0 < rec.photo_stats["moved"] <= 1.0
    assert rec.fusion.weight_per_frame == DEFAULT_GATE.weight_per_view
    assert rec.metrics(scene.reference_mesh())["coverage"] > 0.6
    # no refinement: the same gated frames are fused as they are added
    raw = Reconstructor(scene.target_bbox, photo=None)
    for _depth, rgb, pose, sparse in views:
        raw.add(ReconFrame(complete(sparse), pose, INTR, rgb, completed=True, sparse=sparse))
    assert raw.frames_integrated == 6 and raw.photo_stats is None
    # a frame gated at capture is not gated twice
    f = gate_frame(ReconFrame(complete(views[0][3]), views[0][2], INTR, completed=True, sparse=views[0][3]),
                   raw.bbox, DEFAULT_GATE)
    assert f.gated and gate_frame(f, raw.bbox, DEFAULT_GATE) is f


def test_a_dataset_dense_and_sparse(tmp_path):
    from conventions.frames import Dataset
    from flightsim.survey import orbit_viewpoints, run_survey

    scene = load_scene("tower", seed=2)
    ds = Dataset(run_survey(scene, orbit_viewpoints(scene, 12)[:3], tmp_path / "ds", progress=False))
    done = []
    rec = reconstruct_dataset(ds, voxel_size=0.08, progress=done.append)
    assert done == [1, 2, 3] and rec.frames_integrated == 3 and len(rec.mesh().triangles) > 1000
    assert len(rec.point_cloud().points) > 1000
    sparse = reconstruct_dataset(ds, indices=[0, 1], use="sparse", voxel_size=0.08)
    assert sparse.frames_integrated == 2
    with pytest.raises(ValueError, match="use"):
        reconstruct_dataset(ds, use="lidar")


# ---- the endpoint and the benchmarks' path ---------------------------------------------------------------
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))


@pytest.fixture
def box_world(tmp_path):
    """An 8 × 8 × 6 m box on the ground at the origin: the reference surface is exactly the box that the
    service's explicit target (svc_helpers.TARGET: radius 4 m, height 6 m) describes."""
    box = o3d.geometry.TriangleMesh.create_box(8.0, 8.0, 6.0).translate((-4.0, -4.0, 0.0))
    path = tmp_path / "box.ply"
    o3d.io.write_triangle_mesh(str(path), box)
    scene = load_scene(path, seed=1, clutter=False)
    return scene, path


def test_the_endpoint_and_the_benchmark_give_the_same_mesh(tmp_path, box_world):
    from fastapi.testclient import TestClient
    from svc_helpers import INTR as SVC_INTR
    from svc_helpers import mission_body, wait_reconstruction

    from conventions.frames import Frame, png16_to_depth, read_png
    from conventions.wire import encode_frame
    from perception.metrics import N_POINTS, scan_reference_points
    from perception.tsdf import default_voxel
    from planner.benchmarks.missions import fused_metrics
    from service.app import create_app
    from service.config import Settings

    scene, ref_path = box_world
    ren, sensor = Renderer(scene, SVC_INTR), SparseDepthSensor(seed=0)
    settings = Settings(data_dir=tmp_path / "data", perception="classical", perception_threads=1,
                        max_upload_bytes=2_000_000)
    with TestClient(create_app(settings)) as c:
        assert c.put("/v1/reference-meshes/box.ply", content=ref_path.read_bytes(),
                     headers={"content-type": "application/octet-stream"}).status_code in (200, 201)
        m = c.post("/v1/missions", json=mission_body(reference_mesh="box.ply")).json()
        mid, bbox = m["id"], np.asarray(m["target"]["bbox_enu"], np.float64)
        assert np.array_equal(bbox, [[-4, -4, 0], [4, 4, 6]])  # the scene's frame is the mission's
        center = np.asarray(m["target"]["center_enu"])
        c.post(f"/v1/missions/{mid}/start")
        posted = {}
        for i in range(6):  # the ground-station loop, each view rendered where the service asks
            v = c.get(f"/v1/missions/{mid}/next-view").json()["view"]
            if v is None:
                break
            f = ren.frame(look_at_pose(np.asarray(v["enu"]), center), sensor, timestamp=float(i))
            frame = Frame(rgb=f.rgb, depth=None, pose=f.pose, intrinsics=SVC_INTR,
                          sparse_depth=f.sparse_depth, timestamp=float(i))
            files, data = encode_frame(frame, {"mission_seq": i})
            r = c.post(f"/v1/missions/{mid}/frames", files=files, data=data)
            assert r.status_code == 200, r.text
            posted[r.json()["seq"]] = frame
        assert c.post(f"/v1/missions/{mid}/reconstruction", json={}).status_code == 202
        job = wait_reconstruction(c, mid)
        assert job["state"] == "completed", job
        endpoint = job["metrics"]

        # the benchmarks' path (bench mission): the stored completions, gated at capture, then fused_metrics
        def png(seq, kind):
            (tmp_path / "d.png").write_bytes(c.get(f"/v1/missions/{mid}/frames/{seq}/{kind}.png").content)
            return png16_to_depth(read_png(tmp_path / "d.png")).astype(np.float32)

        frames = []
        for fr in c.get(f"/v1/missions/{mid}/frames").json()["frames"]:
            if fr["stale"] or "completed" not in fr["files"]:
                continue
            src = posted[fr["seq"]]
            sigma = png(fr["seq"], "uncertainty") if "uncertainty" in fr["files"] else None
            g = gate_frame(ReconFrame(png(fr["seq"], "completed"), src.pose, SVC_INTR, src.rgb,
                                      completed=True, sigma=sigma, sparse=png(fr["seq"], "sparse")),
                           bbox, DEFAULT_GATE)
            frames.append((g.depth, src.pose, src.rgb, src.pose, g.confidence))
    assert len(frames) == endpoint["frames_integrated"] >= 4
    voxel = default_voxel(bbox)
    ref_pts = scan_reference_points(scene.reference_mesh(), voxel, bbox)
    assert len(ref_pts) == N_POINTS  # the endpoint samples as many points on the mesh
    bench = fused_metrics(frames, bbox, ref_pts, SVC_INTR, voxel)
    assert bench["vertices"] == endpoint["vertices"] > 100
    assert bench["triangles"] == endpoint["triangles"]
    for k in ("coverage", "chamfer_m", "hausdorff_m", "fscore", "n_reference_points", "n_recon_points"):
        assert bench[k] == pytest.approx(endpoint[k], rel=1e-9, abs=1e-12), k
    assert endpoint["coverage"] > 0.3
