"""Multi-view photometric refinement of completed depth (perception/photo_refine.py), on rendered views of a
real scene: a depth a few per cent off is pulled back onto the surface the colours agree on, a right depth
stays put, views without texture or colour change nothing."""

import math

import cv2
import numpy as np
import pytest

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from flightsim.render import Renderer
from flightsim.scenes import load_scene
from perception.photo_refine import (
    DEFAULT_PHOTO_REFINE,
    PhotoRefine,
    grey,
    neighbours_of,
    refine_view,
    refine_views,
)

INTR = Intrinsics.from_hfov(320, 240, 70.0)  # the bench and the service fly 320 × 240


@pytest.fixture(scope="module")
def views():
    """Three views 23° apart on one side of the tower (the 15-view missions' spacing), depth on the target only
    (as the completion gate leaves it: the far ground has next to no parallax)."""
    scene = load_scene("tower", seed=2)
    ren = Renderer(scene, INTR)
    r = scene.default_radius()
    b = np.asarray(scene.target_bbox)
    half = 0.5 * float(np.linalg.norm(b[1] - b[0]))
    out = []
    for az in (-0.4, 0.0, 0.4):
        pose = viewpoint_pose(scene.target_center, Viewpoint(r, az, math.radians(25)))
        f = ren.render(pose)
        out.append((f.rgb, np.where(np.abs(f.depth - r) < half, f.depth, 0).astype(np.float32), pose))
    return out


def _blob_error(shape, amplitude, seed):
    """A smooth relative error field (±amplitude): the completion's errors are correlated, not pixel noise."""
    n = cv2.GaussianBlur(np.random.default_rng(seed).standard_normal(shape).astype(np.float32), (0, 0), 6)
    return amplitude * n / np.abs(n).max()


def _others(views, skip):
    return [(grey(rgb), pose, INTR) for i, (rgb, _, pose) in enumerate(views) if i != skip]


def test_a_depth_a_few_percent_off_comes_back_to_the_surface(views):
    rgb, truth, pose = views[1]
    v = truth > 0
    # 2 % too far with a smooth ±1 % on top: the completion's errors are correlated, not pixel noise
    wrong = np.where(v, truth * (1.02 + _blob_error(truth.shape, 0.01, 0)), 0).astype(np.float32)
    out, moved = refine_view(wrong, grey(rgb), pose, INTR, _others(views, 1))
    assert moved[v].mean() > 0.8
    before = np.median(np.abs(wrong - truth)[v] / truth[v])
    after = np.median(np.abs(out - truth)[v] / truth[v])
    assert before > 0.015 and after < 0.3 * before, (before, after)
    assert np.all(out[~v] == 0)  # no depth stays no depth


def test_a_right_depth_stays_put_and_untextured_views_change_nothing(views):
    rgb, truth, pose = views[1]
    out, _ = refine_view(truth, grey(rgb), pose, INTR, _others(views, 1))
    v = truth > 0
    assert np.median(np.abs(out - truth)[v] / truth[v]) < DEFAULT_PHOTO_REFINE.step_rel  # within one step
    flat = np.full(truth.shape, 128.0, np.float32)  # no texture: no correlation, the network's depth is kept
    wrong = (truth * 1.02).astype(np.float32)
    out, moved = refine_view(wrong, flat, pose, INTR, [(flat, p, INTR) for _, _, p in (views[0], views[2])])
    assert not moved.any() and np.array_equal(out, wrong)


def test_refine_views_picks_neighbours_and_passes_views_without_colour_or_depth(views):
    depths = [d * np.float32(1.02) for _, d, _ in views] + [None]
    rgbs = [rgb for rgb, _, _ in views] + [views[0][0]]
    poses = [p for _, _, p in views] + [views[0][2]]
    out, share = refine_views(depths, rgbs, poses, INTR, PhotoRefine(neighbours=2), workers=3)
    assert out[3] is None and 0.3 < share <= 1.0
    done = []  # one thread gives the same depths, bit for bit, and reports every view in order
    serial, share1 = refine_views(depths, rgbs, poses, INTR, PhotoRefine(neighbours=2), progress=done.append,
                                  workers=1)
    assert share1 == share and done == [1, 2, 3]
    assert all(np.array_equal(a, b) for a, b in zip(out[:3], serial[:3], strict=True))
    for (_, truth, _), before, after in zip(views, depths, out, strict=False):
        v = truth > 0
        assert np.median(np.abs(after - truth)[v]) < np.median(np.abs(before - truth)[v])
    rgbs[1] = None  # no colour: passed through, and nobody's neighbour
    out, _ = refine_views(depths, rgbs, poses, INTR)
    assert out[1] is depths[1]
    assert neighbours_of(np.array([[0.0, 0, 0], [5, 0, 0], [1, 0, 0]]), 0, 1) == [2]
    with pytest.raises(ValueError):
        refine_views(depths, rgbs[:2], poses, INTR)
    with pytest.raises(ValueError):
        refine_view(views[0][1], np.zeros((10, 10), np.float32), views[0][2], INTR, [])
    assert DEFAULT_PHOTO_REFINE.to_dict()["steps"] == DEFAULT_PHOTO_REFINE.steps
