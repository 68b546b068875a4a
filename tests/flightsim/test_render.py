import math

import cv2
import numpy as np
import pytest
import trimesh

from conventions.camera import Intrinsics, Viewpoint, look_at_pose, project, viewpoint_pose
from flightsim.render import Renderer
from flightsim.scenes import load_scene
from flightsim.sensors import PoseNoise, SparseDepthSensor


@pytest.fixture(scope="module")
def wall_scene(tmp_path_factory):
    p = tmp_path_factory.mktemp("wall") / "wall.stl"
    trimesh.creation.box(extents=(0.2, 60.0, 30.0)).export(p)
    return load_scene(p, clutter=False)


@pytest.mark.parametrize("d", [5.0, 12.5, 30.0])
def test_depth_of_a_wall_seen_head_on(wall_scene, d):
    # the wall's face is the plane x = -0.1; a camera d metres in front of it looking along +x
    eye = np.array([-0.1 - d, 0.0, 12.0])
    r = Renderer(wall_scene).render(look_at_pose(eye, eye + [1.0, 0, 0]))
    on = r.instance == 1
    assert on.mean() > 0.6
    np.testing.assert_allclose(r.depth[on], d, atol=2e-3 * d)
    assert np.all(r.classes[on] == 1)


def test_box_matches_projected_corners(tmp_path):
    p = tmp_path / "cube.ply"
    trimesh.creation.box(extents=(6.0, 4.0, 5.0)).export(p)
    s = load_scene(p, clutter=False)
    lo, hi = s.target_bbox
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    intr = Intrinsics.from_hfov()
    pose = viewpoint_pose(s.target_center, Viewpoint(20.0, 0.7, math.radians(30)))
    r = Renderer(s, intr).render(pose)
    assert len(r.boxes) == 1
    b = r.boxes[0]
    uv, z = project(corners, intr, pose)
    assert np.all(z > 0)
    # pixel (u, v) covers [u-0.5, u+0.5): the box spans the pixels whose centres lie inside the silhouette
    exp = [uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]
    got = [b.x0, b.y0, b.x1 - 1, b.y1 - 1]
    np.testing.assert_allclose(got, exp, atol=1.5)
    assert b.class_id == 1 and b.instance_id == 1


def test_render_outputs_shapes_sky_and_shadows():
    s = load_scene("tower", seed=2)
    intr = Intrinsics.from_hfov()
    pose = viewpoint_pose(s.target_center, Viewpoint(s.default_radius(), 1.0, math.radians(10)))
    r = Renderer(s, intr).render(pose)
    assert r.rgb.shape == (240, 320, 3) and r.rgb.dtype == np.uint8
    assert r.depth.dtype == np.float32 and r.instance.dtype == np.uint16 and r.classes.dtype == np.uint8
    sky = r.depth == 0
    assert sky[0].all() and not sky[-1].any()  # horizon view: sky at the top, ground at the bottom
    assert set(np.unique(r.classes)) <= {0, 3} and (r.classes == 3).sum() > 500
    no_shadow = Renderer(s, intr, shadows=False).render(pose)
    diff = r.rgb.astype(int).sum(2) - no_shadow.rgb.astype(int).sum(2)
    assert (diff < -30).sum() > 200 and (diff > 3).sum() == 0  # shadows only darken


def test_sift_finds_features_on_a_scene_view():
    s = load_scene("tavern", seed=5)
    pose = viewpoint_pose(s.target_center, Viewpoint(s.default_radius(), 2.0, math.radians(25)))
    rgb = Renderer(s).render(pose).rgb
    kp = cv2.SIFT_create().detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), None)
    assert len(kp) >= 200


def test_frame_carries_sparse_depth_and_noisy_pose():
    s = load_scene("ruin", seed=0)
    pose = viewpoint_pose(s.target_center, Viewpoint(s.default_radius(), 0.3, math.radians(35)))
    f = Renderer(s).frame(pose, sensor=SparseDepthSensor(seed=1), pose_noise=PoseNoise(1.0, 1.0, seed=2),
                          timestamp=3.5, viewpoint=Viewpoint(1.0, 2.0, 3.0))
    assert f.sparse_depth is not None and 0 < (f.sparse_depth > 0).sum() < 0.02 * f.depth.size
    assert np.all((f.sparse_depth == 0) | (f.depth > 0))
    np.testing.assert_array_equal(f.true_pose, pose)
    assert 0 < np.linalg.norm(f.pose[:3, 3] - pose[:3, 3]) < 8
    assert f.viewpoint == (1.0, 2.0, 3.0) and f.timestamp == 3.5 and f.boxes


def test_bench_render_reports_the_contract_keys(tmp_path):
    from flightsim.benchmarks.render import run

    res = run(quick=True, meshes=[], out_dir=tmp_path, options={"views": "2"})
    assert {"fps", "width", "height", "sift_median", "sift_median_per_scene", "ms_per_frame"} <= set(res)
    assert res["width"] == 320 and res["height"] == 240 and res["fps"] > 0
    assert len(res["sift_median_per_scene"]) == 6
    assert res["sift_median"] == min(res["sift_median_per_scene"].values())
    assert (tmp_path / "scenes.png").is_file()


def test_textured_mesh_file_keeps_its_texture(tmp_path):
    from PIL import Image

    img = np.zeros((64, 64, 3), np.uint8)
    img[:, :32] = (255, 0, 0)
    img[:, 32:] = (0, 0, 255)
    m = trimesh.creation.box(extents=(10, 10, 10))
    uv = np.zeros((len(m.vertices), 2))
    uv[:, 0] = (m.vertices[:, 0] > 0) * 0.9 + 0.05  # x < 0 samples the red half, x > 0 the blue half
    uv[:, 1] = 0.5
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(img))
    p = tmp_path / "tex.glb"
    m.export(p)
    s = load_scene(p, clutter=False)
    r = Renderer(s, shadows=False).render(look_at_pose(np.array([0, -30.0, 5]), np.array([0, 0, 5.0])))
    left, right = r.rgb[120, 140].astype(int), r.rgb[120, 180].astype(int)
    assert r.instance[120, 140] == 1 and r.instance[120, 180] == 1
    assert left[0] > 20 and left[1] == 0 and left[2] == 0
    assert right[2] > 20 and right[0] == 0 and right[1] == 0
