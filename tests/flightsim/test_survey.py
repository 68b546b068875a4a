import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from conventions.camera import viewpoint_position
from conventions.frames import Dataset
from flightsim.scenes import load_scene
from flightsim.survey import hemisphere_viewpoints, orbit_viewpoints, run_survey


@pytest.fixture(scope="module")
def ruin():
    return load_scene("ruin", seed=3)


@pytest.mark.parametrize("n", [1, 2, 7, 50, 288])
def test_hemisphere_has_exactly_n_views_on_rings_at_one_radius(ruin, n):
    vps = hemisphere_viewpoints(ruin, n, min_el_deg=5, max_el_deg=80)
    assert len(vps) == n
    assert len({round(v.r, 9) for v in vps}) == 1
    els = np.degrees([v.elevation for v in vps])
    assert els.min() >= 5 - 1e-9 and els.max() <= 80 + 1e-9
    if n >= 50:
        rings, counts = np.unique(np.round(els, 6), return_counts=True)
        assert len(rings) >= 3
        assert counts[0] > counts[-1]  # low rings are longer: more views
        r0, r1 = ruin.shell()
        assert r0 < vps[0].r < r1
        pos = np.array([viewpoint_position(ruin.target_center, v) for v in vps])
        assert len(np.unique(pos.round(3), axis=0)) == n


def test_orbit(ruin):
    vps = orbit_viewpoints(ruin, 8, radius=25.0, elevation=math.radians(30))
    assert len(vps) == 8 and all(v.r == 25.0 for v in vps)
    np.testing.assert_allclose(np.diff([v.azimuth for v in vps]), 2 * math.pi / 8)
    with pytest.raises(ValueError):
        orbit_viewpoints(ruin, 0)


def test_survey_writes_a_readable_dataset(ruin, tmp_path):
    vps = hemisphere_viewpoints(ruin, 4)
    out = run_survey(ruin, vps, tmp_path / "ds", progress=False)
    ds = Dataset(out)
    assert len(ds) == 4
    f = ds[2]
    assert f.rgb.shape == (240, 320, 3) and f.depth is not None and f.sparse_depth is not None
    assert f.instance is not None and f.classes is not None and f.boxes
    assert (f.sparse_depth > 0).sum() > 0
    np.testing.assert_allclose(f.viewpoint, vps[2].as_array())
    np.testing.assert_allclose(ds.target["center"], ruin.target_center)
    assert ds.meta["scene"]["name"] == "ruin" and ds.reference_path is not None
    for name in ("contact_sheet.png", "trajectory.png"):
        assert (out / name).stat().st_size > 1000
    with pytest.raises(FileExistsError):
        run_survey(ruin, vps, out, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temporary leftovers


def test_survey_pose_noise_records_true_pose(ruin, tmp_path):
    from flightsim.sensors import PoseNoise

    out = run_survey(ruin, hemisphere_viewpoints(ruin, 2), tmp_path / "n", pose_noise=PoseNoise(1.0, 0.5, seed=1),
                     progress=False)
    ds = Dataset(out)
    f = ds[0]
    assert f.true_pose is not None and 0 < np.linalg.norm(f.pose[:3, 3] - f.true_pose[:3, 3]) < 8
    assert json.loads((out / "meta.json").read_text())["scene"]["survey"]["pose_noise"]["pos_sigma_m"] == 1.0


def _cli(args):
    from service.cli import app

    return CliRunner().invoke(app, args)


@pytest.mark.parametrize("args,needle", [
    (["--scene", "castle"], "known scenes"),
    (["--views", "0"], "at least 1"),
    (["--mesh", "missing.obj"], "missing.obj"),
    (["--pattern", "spiral"], "hemisphere"),
])
def test_cli_rejects_bad_input_without_writing(tmp_path, args, needle):
    out = tmp_path / "ds"
    r = _cli(["sim", "survey", "--out", str(out), *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output.replace("\n", " ").replace("│", " ") or needle in " ".join(r.output.split())
    assert not out.exists()


def test_cli_survey_orbit(tmp_path):
    out = tmp_path / "orbit"
    r = _cli(["sim", "survey", "--scene", "tower", "--pattern", "orbit", "--views", "3", "--out", str(out),
              "--pose-noise", "0.3", "--sparse-fraction", "0.01"])
    assert r.exit_code == 0, r.output
    ds = Dataset(out)
    assert len(ds) == 3 and ds[0].true_pose is not None
    assert ds.meta["scene"]["survey"]["sparse"]["fraction"] == 0.01


def test_fly_survey_renders_at_the_vehicles_true_position(ruin, tmp_path):
    vps = orbit_viewpoints(ruin, 2, elevation=math.radians(15))
    ds = Dataset(run_survey(ruin, vps, tmp_path / "fly", teleport=False, progress=False))
    assert len(ds) == 2 and ds.meta["scene"]["survey"]["mode"] == "fly"
    for i, vp in enumerate(vps):
        goal = viewpoint_position(ruin.target_center, vp)
        pos = ds.pose(i)[:3, 3]
        assert np.linalg.norm(pos - goal) < 1.5  # within the acceptance radius (+ settling drift)
        assert not np.allclose(pos, goal, atol=1e-6)  # a flown position, not the commanded one
    assert ds.records[1]["timestamp"] > ds.records[0]["timestamp"] > 0


def test_cached_survey_is_reused_only_when_made_by_the_same_code(tmp_path, monkeypatch, caplog):
    import logging

    import flightsim.datasets as fd
    from flightsim.survey import cached_hemisphere_survey

    out = cached_hemisphere_survey("tower", 2, tmp_path)
    assert len(Dataset(out)) == 2 and (out / "reference.ply").is_file()
    rec = json.loads((out / "generator.json").read_text())
    assert rec["code"] == fd.code_version() and rec["views"] == 2
    stamp = (out / "meta.json").stat().st_mtime_ns
    assert cached_hemisphere_survey("tower", 2, tmp_path) == out
    assert (out / "meta.json").stat().st_mtime_ns == stamp  # same settings and code: reused
    monkeypatch.setattr(fd, "code_version", lambda: "changed-shell-code")
    with caplog.at_level(logging.WARNING, logger="flightsim.datasets"):
        assert cached_hemisphere_survey("tower", 2, tmp_path) == out
    assert (out / "meta.json").stat().st_mtime_ns != stamp  # the frame count matched, yet it was re-rendered
    assert json.loads((out / "generator.json").read_text())["code"] == "changed-shell-code"
    assert any("stale" in r.message for r in caplog.records)
