import math

import cv2
import numpy as np
import pytest

from conventions.camera import Viewpoint
from planner.bov import BagOfViews


def textured(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    r = np.random.default_rng(seed)
    im = np.full((h, w, 3), 90, np.uint8)
    for _ in range(60):
        c = tuple(int(v) for v in r.integers(0, 255, 3))
        cv2.circle(im, (int(r.integers(0, w)), int(r.integers(0, h))), int(r.integers(3, 20)), c, -1)
        cv2.line(im, (int(r.integers(0, w)), int(r.integers(0, h))), (int(r.integers(0, w)), int(r.integers(0, h))),
                 c, 2)
    return im


VP = Viewpoint(20.0, 0.3, 0.4)


def test_range_id_azimuth_and_elevation_bins():
    b = BagOfViews(n_ranges=8)
    assert b.range_id(Viewpoint(10, 0.0, 0.0)) == 0
    assert b.range_id(Viewpoint(10, math.pi / 4 + 1e-6, 0.0)) == 1
    assert b.range_id(Viewpoint(10, 2 * math.pi - 1e-9, 0.0)) == 7
    assert b.range_id(Viewpoint(10, -0.1, 0.0)) == 7  # azimuth wraps
    be = BagOfViews(n_ranges=4, elevation_bins=2)
    assert be.n_vocabularies == 8
    assert be.range_id(Viewpoint(10, 0.1, 0.1)) == 0
    assert be.range_id(Viewpoint(10, 0.1, 1.2)) == 4


def test_pose_at_target_centre_raises():
    b = BagOfViews()
    with pytest.raises(ValueError, match="centre"):
        b.range_id(Viewpoint(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        b.update(textured(0), Viewpoint(0.0, 1.0, 0.2))
    with pytest.raises(ValueError):
        b.range_id(Viewpoint(10.0, float("nan"), 0.0))


def test_features_shapes_and_empty_images():
    b = BagOfViews()
    d = b.features(textured(1))
    assert d.dtype == np.float32 and d.shape[1] == 128 and len(d) > 50
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    for img in (np.zeros((240, 320, 3), np.uint8), np.zeros((0, 0, 3), np.uint8), np.full((240, 320), 200, np.uint8)):
        assert b.features(img).shape == (0, 128)
    assert b.features(None).shape == (0, 128)


def test_featureless_view_rejected_and_forced_changes_nothing():
    b = BagOfViews()
    u = b.update(np.zeros((240, 320, 3), np.uint8), VP)
    assert not u.accepted and u.utility == 0.0 and u.reward == -1.0 and u.n_features == 0
    before = b.to_bytes()
    u = b.update(np.zeros((240, 320, 3), np.uint8), VP, force=True)
    assert u.accepted and u.reward == -1.0
    assert b.range_stats()[u.range_id]["descriptors_held"] == 0
    assert len(b.to_bytes()) == len(before)


def test_first_view_kept_and_duplicate_rejected():
    b = BagOfViews(words=20)
    img = textured(2)
    first = b.update(img, VP)
    assert first.accepted and first.utility == first.n_features > 0
    assert first.reward == pytest.approx(20 - 1)  # every new word is 1 away from an empty vocabulary
    again = b.update(img, VP)
    assert not again.accepted and again.utility < 0 and again.reward == -1.0
    # the same image in another range meets an empty vocabulary there
    other = b.update(img, Viewpoint(20.0, math.pi, 0.4))
    assert other.accepted and other.range_id != first.range_id


def test_utility_matches_algorithm1_and_dissimilarity():
    b = BagOfViews(words=10)
    b.update(textured(3), VP)
    img = textured(4)
    dis = b.dissimilarity(img, VP)
    d = b.features(img)
    cb = b.codebook(b.range_id(VP))
    expect = np.sum(1 - 2 * np.clip((d @ cb.T).max(axis=1), -1, 1))
    assert b.utility(img, VP) == pytest.approx(float(expect), rel=1e-5)
    assert dis.shape == (len(d),) and np.all(dis >= 0) and np.all(dis <= 2)
    assert b.utility(img, VP) == pytest.approx(float(np.sum(2 * dis - 1)), rel=1e-4)


def test_forced_update_reward_is_vocabulary_change_minus_one():
    b = BagOfViews(words=10)
    b.update(textured(5), VP)
    rid = b.range_id(VP)
    before = b.codebook(rid)
    u = b.update(textured(6), VP, force=True)
    after = b.codebook(rid)
    assert u.accepted
    expect = np.sum(1 - np.clip((after @ before.T).max(axis=1), -1, 1)) - 1
    assert u.reward == pytest.approx(float(expect), rel=1e-5)
    assert len(after) == 10


def test_reservoir_bounds_descriptors_and_cost():
    b = BagOfViews(n_ranges=1, words=10, max_descriptors_per_range=300)
    for i in range(12):
        b.update(textured(10 + i), VP, force=True)
    st = b.range_stats()[0]
    assert st["descriptors_held"] == 300 and st["descriptors_seen"] > 1000 and st["views"] == 12
    assert b.range_utilities()[0] == pytest.approx(1.0)
    # the reservoir holds descriptors from late views too, not only the first ones
    late = b.features(textured(21))
    held = b._ranges[0].held
    assert np.any(np.isclose(held @ late.T, 1.0, atol=1e-6))


def test_orb_binary_descriptors_as_pm1():
    b = BagOfViews(extractor="orb", words=10)
    d = b.features(textured(7))
    assert d.shape[1] == 256 and len(d) > 10
    vals = np.unique(np.round(d * np.sqrt(256), 4))
    assert set(vals.tolist()) <= {-1.0, 1.0}
    assert b.update(textured(7), VP).accepted
    with pytest.raises(ValueError):
        BagOfViews(extractor="nope")


def test_serialisation_round_trip_bit_for_bit():
    b = BagOfViews(n_ranges=4, words=10, max_descriptors_per_range=200, seed=3)
    for i in range(5):
        b.update(textured(30 + i), Viewpoint(20.0, 0.5 * i, 0.3), force=True)
    blob = b.to_bytes()
    c = BagOfViews.from_bytes(blob)
    assert c.to_bytes() == blob
    # identical behaviour afterwards, including the reservoir's random draws and K-means seeds
    for i in range(3):
        img, vp = textured(40 + i), Viewpoint(20.0, 0.5 * i, 0.3)
        ub, uc = b.update(img, vp, force=True), c.update(img, vp, force=True)
        assert (ub.accepted, ub.utility, ub.reward) == (uc.accepted, uc.utility, uc.reward)
    assert b.to_bytes() == c.to_bytes()
    with pytest.raises(ValueError):
        BagOfViews.from_bytes(b"garbage")
    with pytest.raises(ValueError):
        BagOfViews.from_bytes(blob[:-4])
