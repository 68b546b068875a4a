import numpy as np
import pytest

from planner.voxel.data import DataConfig, make_item
from planner.voxel.selective import (
    count_matches,
    keypoint_count,
    orb_descriptors,
    random_sample,
    selective_sample,
)


@pytest.fixture(scope="module")
def views():
    return make_item("chair", 11, DataConfig(views=16, outlier_share=0.0))["views"]


def test_orb_matches_self_and_not_blank(views):
    d = orb_descriptors(views[0])
    assert d is not None and len(d) > 20
    assert count_matches(d, d) > 10
    assert orb_descriptors(np.zeros((32, 32), np.uint8)) is None
    assert count_matches(d, None) == 0


def test_ordering_without_rejection(views):
    util = np.linspace(0.1, 0.9, len(views))[::-1].copy()
    np.random.default_rng(0).shuffle(util)
    sel = selective_sample(views, util, k=10, threshold=10 ** 6)
    assert sel.indices == list(np.argsort(-util)[:10])
    assert sel.admitted == 10 and not sel.filled


def test_threshold_respected(views):
    util = np.random.default_rng(1).random(len(views))
    threshold = 6
    sel = selective_sample(views, util, k=10, threshold=threshold)
    des = [orb_descriptors(v) for v in views]
    admitted = sel.indices[: sel.admitted]
    for n, i in enumerate(admitted):
        for j in admitted[:n]:
            assert count_matches(des[i], des[j]) < threshold
    # admitted views come in utility order
    assert all(util[a] >= util[b] for a, b in zip(admitted, admitted[1:], strict=False))
    # a skipped view ranked before an admitted one must have failed the test against an earlier admission
    order = list(np.argsort(-util))
    last = order.index(admitted[-1])
    for i in order[:last]:
        if i not in admitted:
            earlier = [j for j in admitted if order.index(j) < order.index(i)]
            assert max(count_matches(des[i], des[j]) for j in earlier) >= threshold


def test_duplicates_rejected_and_fallback_fill(views):
    dup = np.stack([views[0]] * 6 + [views[5]])
    util = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.1])
    des = [orb_descriptors(v) for v in dup]
    threshold = count_matches(des[6], des[0]) + 1  # view 5 passes, exact copies (many more matches) do not
    assert count_matches(des[1], des[0]) >= threshold
    sel = selective_sample(dup, util, k=3, threshold=threshold)
    assert sel.indices[:2] == [0, 6]  # the copies of view 0 match it and are skipped
    assert sel.admitted == 2 and sel.filled
    assert sel.indices[2] == 1  # filled with the best remaining view by utility
    with pytest.raises(ValueError):
        selective_sample(dup, util, k=8)


def test_random_sample_distinct():
    s = random_sample(40, 10, np.random.default_rng(0))
    assert len(set(s)) == 10 and all(0 <= i < 40 for i in s)


def test_bench_voxel_quick_contract(tmp_path):
    """The shipped SAE + VAE (planner/voxel/weights) on one unseen variant per class: selective sampling
    keeps the outlier views out and reconstructs better than random views (seeded: quick gives 0.351 vs
    0.326 IoU, outlier share 0.008 vs 0.167). An untrained or corrupted vae.pt scores IoU ≈ 0."""
    from planner.benchmarks.voxel import run
    from planner.voxel.train import WEIGHTS_DIR

    r = run(quick=True, meshes=[], out_dir=tmp_path, options={"cache": str(tmp_path / "cache")})
    assert r["weights"] == str(WEIGHTS_DIR)  # the shipped ones: --quick trains its own only when they are gone
    assert r["objects"] == len(r["classes"]) >= 12  # quick: one unseen variant per class, all 12 classes
    assert (tmp_path / "voxel_quick.png").stat().st_size > 10_000
    # the trained VAE reconstructs far better than the trivial empty prediction, and the SAE's utility ranks
    # views usefully on its own
    assert r["iou_random"] > 0.25 and r["sae_iou_mean"] > 0.2
    # what selective sampling is for: the ORB test rejects the outlier (close-up) views random draws keep,
    # and the views it picks reconstruct better
    assert r["outlier_share_selective"] < 0.5 * r["outlier_share_random"]
    assert r["iou_selective"] > r["iou_random"]
    assert r["classes_selective_better"] >= 5


def _featureless() -> np.ndarray:
    """A smooth grey ramp: like an extra-zoomed close-up of a flat, evenly lit patch."""
    y, x = np.mgrid[0:32, 0:32]
    return (90 + 2 * x + y).astype(np.uint8)


def test_featureless_view_not_admitted_ahead_of_textured(views):
    flat = _featureless()
    assert keypoint_count(orb_descriptors(flat)) < 5 < 20 < keypoint_count(orb_descriptors(views[3]))
    pool = np.stack([flat, views[3], views[7]])
    util = np.array([0.9, 0.8, 0.1])  # the featureless view ranks first by utility
    # the plain match-count test admits it first: it matches nothing, so it always passes
    assert selective_sample(pool, util, k=1, threshold=13).indices == [0]
    sel = selective_sample(pool, util, k=2, threshold=10 ** 6, min_keypoints=20)
    assert sel.indices == [1, 2] and sel.admitted == 2 and sel.featureless == 1
    # when only it is left it can still enter, but as fill, not as an admitted distinct view
    sel = selective_sample(pool, util, k=3, threshold=10 ** 6, min_keypoints=20)
    assert sel.indices == [1, 2, 0] and sel.admitted == 2 and sel.filled


def test_all_featureless_is_filled_not_crashing():
    pool = np.stack([_featureless()] * 3)
    sel = selective_sample(pool, np.array([0.3, 0.2, 0.1]), k=2, min_keypoints=5)
    assert sel.admitted == 0 and sel.indices == [0, 1] and sel.max_matches == [0, 0]


def test_calibrate_min_keypoints_from_ordinary_views():
    from planner.voxel.selective import calibrate_min_keypoints

    cfg = DataConfig(views=12, outlier_share=0.25)
    items = [make_item(c, v, cfg) for c, v in (("chair", 3), ("table", 4))]
    sets, outs = [i["views"] for i in items], [i["outlier"] for i in items]
    floor = calibrate_min_keypoints(sets, outs)
    ordinary = [keypoint_count(orb_descriptors(v)) for s, o in zip(sets, outs, strict=True)
                for v, x in zip(s, o, strict=True) if not x]
    assert keypoint_count(orb_descriptors(_featureless())) < floor <= np.median(ordinary)
    assert np.mean(np.array(ordinary) >= floor) >= 0.85  # ~90% of ordinary views clear the floor
    # outliers play no part: flagging every view as an outlier leaves nothing to calibrate on
    assert calibrate_min_keypoints(sets, [np.ones_like(o) for o in outs]) == 0


def test_threshold_calibration_bounds_false_rejection():
    from planner.voxel.selective import calibrate_threshold

    cfg = DataConfig(views=24, outlier_share=0.0)
    items = [make_item(c, s, cfg) for c, s in (("chair", 1), ("table", 2), ("tent", 3))]
    views = [i["views"] for i in items]
    az = [i["viewpoints"][:, 1] for i in items]
    out = [i["outlier"] for i in items]
    t = calibrate_threshold(views, az, out, false_reject=0.05, pairs_per_set=200)
    # recount the pairs it saw: at most 5 % of the different-side pairs reach the threshold, and one less
    # would exceed 5 % (the smallest such count)
    rng = np.random.default_rng(0)
    counts = []
    for v, a, o in zip(views, az, out, strict=True):
        des = [orb_descriptors(x) for x in v]
        for _ in range(200):
            i, j = rng.choice(len(v), 2, replace=False)
            d = abs((a[i] - a[j] + np.pi) % (2 * np.pi) - np.pi)
            if not (o[i] or o[j]) and d > np.radians(90):
                counts.append(count_matches(des[i], des[j]))
    c = np.asarray(counts)
    assert len(c) > 50
    assert np.mean(c >= t) <= 0.05
    assert t <= 1 or np.mean(c >= t - 1) > 0.05
    assert calibrate_threshold(views, az, out, false_reject=0.5, pairs_per_set=200) < t
