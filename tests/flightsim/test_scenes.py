import numpy as np
import pytest

from conventions.frames import CLASS_NAMES
from flightsim.scenes import SCENE_NAMES, load_scene


@pytest.mark.parametrize("name", SCENE_NAMES)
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
    for n in SCENE_NAMES:
        assert n in str(e.value)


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
