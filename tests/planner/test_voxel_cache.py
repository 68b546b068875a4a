"""The voxel data cache is keyed by its settings and by the code that makes the data: a split
made by other code is dropped (logged) and rebuilt, never read."""

import logging

import planner.voxel.data as vd


def _cfg() -> vd.DataConfig:
    return vd.DataConfig(classes=("chair",), train_variants=1, test_variants=1, views=2, grid=16)


def test_key_follows_settings_and_code(monkeypatch):
    k = _cfg().key()
    assert vd.DataConfig(classes=("chair",), train_variants=1, test_variants=1, views=3, grid=16).key() != k
    monkeypatch.setattr(vd, "code_version", lambda: "other")
    assert _cfg().key() != k


def test_split_made_by_other_code_is_rebuilt(tmp_path, monkeypatch, caplog):
    first = vd.build(_cfg(), tmp_path, progress=False, splits=("test",))["test"]
    old_key = _cfg().key()
    assert (tmp_path / f"{old_key}_test.npz").is_file()
    again = vd.build(_cfg(), tmp_path, progress=False, splits=("test",))["test"]
    assert (again.grids == first.grids).all()  # same code: read back
    monkeypatch.setattr(vd, "code_version", lambda: "changed-shapes")
    with caplog.at_level(logging.WARNING, logger="planner.voxel.data"):
        vd.build(_cfg(), tmp_path, progress=False, splits=("test",))
    assert not (tmp_path / f"{old_key}_test.npz").exists()  # the stale split is gone
    assert (tmp_path / f"{_cfg().key()}_test.npz").is_file()
    assert any("stale voxel cache" in r.message for r in caplog.records)
