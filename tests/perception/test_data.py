import numpy as np
import pytest

from perception.data import (
    FrameSet,
    build_split,
    collate,
    frame_targets,
    generate_variant,
    sample_pose,
    to_sample,
    variant_of,
    variant_seeds,
    write_synthetic,
)
from perception.frames import Dataset


def test_split_seeds_never_overlap():
    tr, te = variant_seeds("train", 500), variant_seeds("test", 500)
    assert len(set(tr)) == 500 and not set(tr) & set(te)
    with pytest.raises(ValueError):
        variant_seeds("val", 1)


def test_generated_split_is_by_variant_and_cached(tmp_path):
    pytest.importorskip("open3d")
    tr = build_split(tmp_path, "train", 1, 2, scenes=["tower"])
    te = build_split(tmp_path, "test", 1, 2, scenes=["tower"])
    assert {variant_of(d) for d in tr}.isdisjoint({variant_of(d) for d in te})
    ds = Dataset(tr[0])
    assert len(ds) == 2
    f = ds[0]
    assert f.rgb.shape == (240, 320, 3) and f.depth.shape == (240, 320)
    valid = f.depth > 0
    frac = (f.sparse_depth > 0).sum() / valid.sum()
    assert 0.004 < frac < 0.01  # ~0.7% of the valid pixels
    assert all(b.class_id == 3 for b in f.boxes)  # a tower scene annotates towers only
    assert f.classes is not None and (f.classes > 0).any()
    stamp = (tr[0] / "meta.json").stat().st_mtime_ns
    generate_variant(tr[0], "tower", variant_of(tr[0])[1], 2)
    assert (tr[0] / "meta.json").stat().st_mtime_ns == stamp  # reused, not re-rendered
    again = generate_variant(tmp_path / "copy", "tower", variant_of(tr[0])[1], 2)
    assert np.array_equal(Dataset(again)[1].rgb, ds[1].rgb)  # seeded: identical re-render


def test_sample_pose_looks_at_target_from_shell():
    rng = np.random.default_rng(0)
    c = np.array([1.0, 2.0, 5.0])
    for _ in range(20):
        pose, vp = sample_pose(c, (20.0, 40.0), rng)
        assert 20.0 <= vp.r <= 40.0 and vp.elevation > 0
        to_c = c - pose[:3, 3]
        cosang = float(pose[:3, 2] @ to_c / np.linalg.norm(to_c))
        assert cosang > 0.95  # optical axis points (nearly) at the target


def test_flip_mirrors_boxes_and_frameset_batches(tmp_path):
    d = write_synthetic(tmp_path / "s", 3, seed=0)
    f = Dataset(d)[0]
    a, b = to_sample(f, "nearest"), to_sample(f, "nearest", flip=True)
    w = f.rgb.shape[1]
    assert np.allclose(b["target"]["boxes"][0, [0, 2]].numpy(), [w - a["target"]["boxes"][0, 2], w - a["target"]["boxes"][0, 0]])
    assert np.array_equal(b["rgb"].numpy(), a["rgb"].numpy()[:, :, ::-1])
    fs = FrameSet([d], flip=True, seed=1)
    batch = collate([fs[i] for i in range(3)])
    assert batch["rgb"].shape == (3, 3, 64, 96) and len(batch["targets"]) == 3
    boxes, labels = frame_targets(f)
    assert boxes.shape == (1, 4) and labels.tolist() == [1]
