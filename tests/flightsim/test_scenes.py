import numpy as np
import pytest

from conventions.frames import CLASS_NAMES
from flightsim.scenes import ALL_SCENES, PLANNER_SCENES, SCENE_NAMES, load_scene


@pytest.mark.parametrize("name", ALL_SCENES)
def test_every_scene_builds_with_annotated_target_and_reference(name):
    s = load_scene(name, seed=1)
    assert s.annotated, "no annotated object"
    assert all(o.class_name in CLASS_NAMES[1:] for o in s.annotated)
    assert any(o.class_name is None for o in s.objects), "no clutter"
    lo, hi = s.target_bbox
    size = hi - lo
    assert abs(lo[2]) < 0.05, "target must stand on the ground (z=0)"
    assert 5.0 <= size.max() <= 40.0, f"unrealistic size {size}"
    np.testing.assert_allclose(s.target_center, (lo + hi) / 2)
    ref = s.reference_mesh()
    v = np.asarray(ref.vertices)
    assert len(ref.triangles) > 100
    assert v[:, 2].min() >= -1e-6 and np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
    full = s.full_mesh()
    assert len(full.triangles) > len(ref.triangles)
    r0, r1 = s.shell()
    assert s.target_radius < r0 < r1
    m = s.meta()
    assert m["name"] == name and m["target"]["center"] == pytest.approx(list(s.target_center))
    import json
    json.dumps(m)


def test_classes_per_scene():
    assert load_scene("bridge", clutter=False).annotated[0].class_name == "bridge"
    assert load_scene("tower", clutter=False).annotated[0].class_name == "tower"
    assert load_scene("tavern", clutter=False).annotated[0].class_name == "building"


def test_seeds_vary_proportions_and_clutter():
    a, b = load_scene("tavern", seed=0), load_scene("tavern", seed=1)
    assert not np.allclose(a.target_bbox, b.target_bbox)
    ca = [o.bbox_min for o in a.objects if o.class_name is None]
    cb = [o.bbox_min for o in b.objects if o.class_name is None]
    assert len(ca) != len(cb) or not np.allclose(ca, cb)
    again = load_scene("tavern", seed=0)
    np.testing.assert_array_equal(a.arrays["vertices"], again.arrays["vertices"])


def test_unknown_scene_lists_known_names():
    with pytest.raises(ValueError) as e:
        load_scene("castle")
    for n in ALL_SCENES:
        assert n in str(e.value)


def test_perception_families_stay_six_and_planner_families_are_separate():
    # perception's split generation iterates SCENE_NAMES: the planner families must not change its data
    assert SCENE_NAMES == ("tavern", "chalet", "temple", "ruin", "bridge", "tower")
    assert not set(PLANNER_SCENES) & set(SCENE_NAMES) and len(PLANNER_SCENES) == 5


def _cast(scene, origins, dirs):
    import open3d as o3d

    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(scene.full_mesh()))
    rays = np.hstack([origins, dirs]).astype(np.float32)
    ans = rs.cast_rays(o3d.core.Tensor(rays))
    prim = ans["primitive_ids"].numpy().astype(np.int64)
    t = ans["t_hit"].numpy()
    return t, np.where(np.isfinite(t), scene.arrays["instance"][np.where(np.isfinite(t), prim, 0)], -1)


@pytest.mark.parametrize("seed", [0, 1000])
def test_courtyard_is_open_to_the_sky_at_its_centre_and_walled_around(seed):
    s = load_scene("courtyard", seed=seed, clutter=False)
    lo, hi = s.target_bbox
    c = s.target_center
    top = hi[2] + 5.0
    t, _ = _cast(s, np.array([[c[0], c[1], top]]), np.array([[0.0, 0.0, -1.0]]))
    assert top - t[0] < 1.0, "the courtyard's centre is roofed"
    # walking out from the centre at mid-height meets a wall (of the target) in most directions
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    d = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    t, inst = _cast(s, np.tile([c[0], c[1], 2.0], (16, 1)), d)
    assert np.mean(np.isfinite(t) & (inst == 1)) >= 0.6


def test_grove_trees_stand_close_to_the_house_and_cluster_has_several_buildings():
    g = load_scene("grove", seed=1000, clutter=False)
    lo, hi = g.target_bbox
    tall = g.arrays["instance"] == 0
    v = g.arrays["vertices"].reshape(-1, 3, 3)[tall].reshape(-1, 3)
    near = (v[:, 0] > lo[0] - 8) & (v[:, 0] < hi[0] + 8) & (v[:, 1] > lo[1] - 8) & (v[:, 1] < hi[1] + 8)
    assert v[near, 2].max() > hi[2] + 2.0, "no tree rises above the house within 8 m of it"
    c = load_scene("cluster", seed=1000, clutter=False)
    from scipy import ndimage

    # footprints at the ground, rasterised at 1 m: the alleys (≥ 2.5 m) keep the buildings apart
    p = np.asarray(c.reference_mesh().sample_points_uniformly(30000).points)
    p = p[p[:, 2] < 2.0]
    ij = np.floor(p[:, :2] - p[:, :2].min(axis=0)).astype(int)
    grid = np.zeros(ij.max(axis=0) + 1, bool)
    grid[ij[:, 0], ij[:, 1]] = True
    _, n = ndimage.label(ndimage.binary_closing(grid), structure=np.ones((3, 3)))
    assert 3 <= n <= 5, f"{n} buildings"


def test_missing_and_unreadable_mesh_files_are_named(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(FileNotFoundError, match="nope.obj"):
        load_scene(missing)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"this is not a ply file\x00\x01")
    with pytest.raises(ValueError, match="bad.ply"):
        load_scene(bad)


def _box_mesh(path, extent, up="z"):
    import trimesh

    m = trimesh.creation.box(extents=extent)
    m.export(path)
    return path


def test_mesh_file_units_up_axis_and_placement(tmp_path):
    # 8 m x 6 m x 12 m tall box written in centimetres, y up
    p = _box_mesh(tmp_path / "tall.stl", (800.0, 1200.0, 600.0))
    s = load_scene(p, up="y", clutter=False)
    lo, hi = s.target_bbox
    np.testing.assert_allclose(hi - lo, [8.0, 6.0, 12.0], atol=1e-6)
    assert lo[2] == pytest.approx(0.0) and np.allclose((lo[:2] + hi[:2]) / 2, 0.0)
    assert s.annotated[0].class_name == "building"
    assert s.meta()["mesh"]["unit_scale"] == pytest.approx(0.01)
    s2 = load_scene(_box_mesh(tmp_path / "m.obj", (10.0, 4.0, 5.0)), up="z", clutter=False)
    np.testing.assert_allclose(s2.target_bbox[1] - s2.target_bbox[0], [10.0, 4.0, 5.0], atol=1e-6)
