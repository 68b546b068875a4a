import math

import numpy as np
import pytest
import trimesh

from conventions.camera import Viewpoint
from planner.voxel.data import (
    FILL,
    HFOV_DEG,
    MIN_ELEVATION,
    DataConfig,
    ViewSpec,
    build,
    make_item,
    normalise,
    render_views,
    sample_views,
    variant_seeds,
    voxelize,
)
from planner.voxel.shapes import OBJECT_CLASSES, make_object


@pytest.mark.parametrize("cls", OBJECT_CLASSES)
def test_object_grid_shape_and_occupancy(cls):
    item = make_item(cls, 5, DataConfig(views=4))
    g = item["grid"]
    assert g.shape == (64, 64, 64) and g.dtype == np.uint8
    assert 0.003 < g.mean() < 0.4
    occ = np.argwhere(g)
    assert occ[:, 2].min() <= 1  # rests on the grid floor
    extent = occ.max(0) - occ.min(0) + 1
    assert abs(extent.max() - FILL * 64) <= 2  # largest extent spans FILL of the grid
    assert item["views"].shape == (4, 32, 32)


def test_voxelize_solid_box_is_full_and_tight():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    g = voxelize(normalise(box))
    occ = np.argwhere(g)
    lo, hi = occ.min(0), occ.max(0)
    extent = hi - lo + 1
    for got, want in zip(extent, FILL * 64 * np.array([1.0, 0.5, 0.25]), strict=True):
        assert want - 0.5 <= got <= want + 2
    # solid, not a shell: all of its bounding range but the (chamfered) outer edges is occupied
    assert g[lo[0] + 1:hi[0], lo[1] + 1:hi[1], lo[2] + 1:hi[2]].all()
    assert 0.9 * np.prod(extent) < g.sum() <= np.prod(extent)


def test_variants_differ_and_are_deterministic():
    a, b = make_object("chair", 1), make_object("chair", 2)
    assert not np.allclose(a.bounds, b.bounds)
    assert np.allclose(make_object("chair", 1).vertices, a.vertices)


def test_no_view_below_horizon_and_outlier_share():
    mesh = normalise(make_object("table", 3))
    specs = sample_views(mesh, 200, np.random.default_rng(0), outlier_share=0.15)
    el = np.array([s.viewpoint.elevation for s in specs])
    assert el.min() >= MIN_ELEVATION > 0
    assert el.max() < math.pi / 2
    assert sum(s.outlier for s in specs) == 30
    # outliers are the extra-zoomed ones: narrower field of view
    assert max(s.hfov_deg for s in specs if s.outlier) < min(s.hfov_deg for s in specs if not s.outlier)


def test_render_shading_is_distinct_and_background_black():
    mesh = normalise(trimesh.creation.box(extents=(1, 1, 1)))
    c = tuple((mesh.bounds[0] + mesh.bounds[1]) / 2)
    spec = ViewSpec(Viewpoint(2.5, math.radians(30), math.radians(35)), HFOV_DEG, c, False)
    v = render_views(mesh, [spec], np.array([1.0, 0.3, 0.8]))[0]
    assert v.shape == (32, 32)
    assert v[0, 0] == 0 and v[-1, -1] == 0  # corners miss the object
    # three faces seen (+x, +y, top), each with its own Lambert shade under the one light
    shades = np.unique(v[v > 0])
    peaks = [s for s in shades if np.sum(v == s) > 20]
    assert len(peaks) == 3 and max(peaks) - min(peaks) > 60


def test_split_has_no_variant_overlap(tmp_path):
    cfg = DataConfig(classes=("tent", "bookshelf"), train_variants=3, test_variants=2, views=3, seed=4)
    for cls in cfg.classes:
        tr, te = variant_seeds(cfg, cls)
        assert len(tr) == 3 and len(te) == 2 and not set(tr) & set(te)
    d = build(cfg, tmp_path, progress=False)
    tr = set(zip(d["train"].labels, d["train"].variants, strict=True))
    te = set(zip(d["test"].labels, d["test"].variants, strict=True))
    assert len(tr) == 6 and len(te) == 4 and not tr & te
    again = build(cfg, tmp_path, progress=False)  # served from the cache, identical
    assert np.array_equal(again["test"].grids, d["test"].grids)
    assert np.array_equal(again["train"].views, d["train"].views)


def test_structure_geometry_equals_scene_generator():
    from flightsim.scenes import load_scene
    from planner.voxel.shapes import _structure_mesh

    ours = _structure_mesh("bridge", 12)
    ref = load_scene("bridge", 12, clutter=False).reference_mesh()
    assert np.array_equal(np.asarray(ours.vertices), np.asarray(ref.vertices))
    assert np.array_equal(np.asarray(ours.triangles), np.asarray(ref.triangles))
    g = make_item("bridge", 12, DataConfig(classes=("bridge",), views=2))["grid"]
    assert 0.003 < g.mean() < 0.4
