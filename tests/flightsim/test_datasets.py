import numpy as np
import pytest

from conventions.frames import Dataset
from flightsim.datasets import build_split, generate_variant, sample_pose, variant_seeds
from perception.data import variant_of


def test_split_seeds_never_overlap():
    tr, te = variant_seeds("train", 500), variant_seeds("test", 500)
    assert len(set(tr)) == 500 and not set(tr) & set(te)
    with pytest.raises(ValueError):
        variant_seeds("val", 1)


def test_generated_split_is_by_variant_and_cached(tmp_path):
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


def test_cache_key_follows_settings_and_code(tmp_path, monkeypatch, caplog):
    import json
    import logging

    import flightsim.datasets as fd

    d = tmp_path / "v"
    generate_variant(d, "tower", 5, 1)
    rec = json.loads((d / "generator.json").read_text())
    assert rec["code"] == fd.code_version() and rec["complete"] is True
    stamp = (d / "meta.json").stat().st_mtime_ns
    assert fd.generator_params("tower", 5, 2) != fd.generator_params("tower", 5, 1)  # a setting
    assert fd.generator_params("tower", 5, 1, ps=fd.PoseSampling(roll_deg=2.0)) != fd.generator_params(
        "tower", 5, 1)
    generate_variant(d, "tower", 5, 1)
    assert (d / "meta.json").stat().st_mtime_ns == stamp  # same settings, same code: reused
    monkeypatch.setattr(fd, "code_version", lambda: "other-renderer")
    assert fd.generator_params("tower", 5, 1)["code"] == "other-renderer"  # the key follows the code
    with caplog.at_level(logging.WARNING, logger="flightsim.datasets"):
        generate_variant(d, "tower", 5, 1)
    assert (d / "meta.json").stat().st_mtime_ns != stamp  # stale: rendered again
    assert json.loads((d / "generator.json").read_text())["code"] == "other-renderer"
    assert any("stale" in r.message and "code" in r.message for r in caplog.records)


def test_code_version_ignores_comments_but_not_code(tmp_path):
    from flightsim.datasets import source_hash

    f = tmp_path / "m.py"
    f.write_text('"""doc"""\nX = 1  # one\n')
    h = source_hash(["m.py"], root=tmp_path)
    f.write_text('"""other doc"""\n\nX = 1  # a different comment\n')
    assert source_hash(["m.py"], root=tmp_path) == h
    f.write_text('"""doc"""\nX = 2\n')
    assert source_hash(["m.py"], root=tmp_path) != h


def test_a_split_made_without_a_record_is_regenerated(tmp_path, caplog):
    import logging

    d = build_split(tmp_path, "test", 1, 1, scenes=["tower"])[0]
    (d / "generator.json").write_text('{"version": 1, "scene": "tower", "seed": 100000, "frames": 1}')
    stamp = (d / "meta.json").stat().st_mtime_ns
    with caplog.at_level(logging.WARNING, logger="flightsim.datasets"):
        again = build_split(tmp_path, "test", 1, 1, scenes=["tower"])[0]
    assert again == d and (d / "meta.json").stat().st_mtime_ns != stamp
    assert any("stale" in r.message for r in caplog.records)


def test_poses_follow_the_envelope_the_service_flies(monkeypatch):
    import math

    import flightsim.datasets as fd
    from conventions.envelope import DEFAULT, INSPECTION

    rng = np.random.default_rng(1)
    c = np.zeros(3)
    els = [math.degrees(sample_pose(c, (20.0, 40.0), rng)[1].elevation) for _ in range(400)]
    assert DEFAULT.el_min_deg <= min(els) < DEFAULT.el_min_deg + 3  # the whole band, as missions fly it
    assert DEFAULT.el_max_deg - 3 < max(els) <= DEFAULT.el_max_deg
    # the cache key follows the envelope the default resolves to
    before = fd.generator_params("tower", 5, 1)
    monkeypatch.setattr(fd, "DEFAULT_ENVELOPE", INSPECTION)
    assert fd.generator_params("tower", 5, 1) != before
