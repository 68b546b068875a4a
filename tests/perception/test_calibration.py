import numpy as np
import pytest
import torch

from perception.calibration import CalibrationFit, DepthCalibration, calibrate_frames, fit_calibration
from perception.data import write_synthetic
from perception.infer import Perceptor, load_weights
from perception.models import build_model
from perception.train import calibrate_weights, export_weights


def _pairs(offset_of, n=6, seed=0):
    """Predictions biased by ``offset_of(depth)`` plus symmetric noise and a few silhouette outliers."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        gt = rng.uniform(5, 60, (60, 80)).astype(np.float32)
        pred = gt + offset_of(gt) + rng.normal(0, 0.3, gt.shape).astype(np.float32)
        out = rng.random(gt.shape) < 0.03
        pred[out] += rng.choice([-8.0, 8.0, 20.0], int(out.sum())).astype(np.float32)  # flying pixels, skewed
        yield pred.astype(np.float32), gt


def test_fit_recovers_a_depth_dependent_bias_and_apply_removes_it():
    cal = fit_calibration(_pairs(lambda d: 0.3 - 0.004 * d), min_pixels=200)
    assert cal.frames == 6 and cal.pixels > 20_000
    for k, o in zip(cal.knots_m, cal.offsets_m, strict=True):
        assert o == pytest.approx(0.3 - 0.004 * k, abs=0.06)  # the median is not dragged by the outliers
    pred, gt = next(_pairs(lambda d: 0.3 - 0.004 * d, n=1, seed=9))
    inlier = np.abs(pred - gt) < 2
    before = np.median((pred - gt)[inlier])
    after = np.median((cal.apply(pred) - gt)[inlier])
    assert abs(before) > 0.1 and abs(after) < 0.03


def test_apply_keeps_no_return_and_never_reaches_the_camera():
    cal = DepthCalibration((10.0, 50.0), (5.0, 5.0))
    d = np.array([[0.0, 2.0, 30.0]], np.float32)
    out = cal.apply(d)
    assert out[0, 0] == 0 and 0 < out[0, 1] < 2 and out[0, 2] == pytest.approx(25.0)
    assert DepthCalibration((), ()).apply(d) is not None


def test_masked_fit_only_sees_the_mask_and_refuses_empty_bins():
    fit = CalibrationFit(min_pixels=100)
    gt = np.full((20, 20), 20.0, np.float32)
    pred = gt + 0.5
    mask = np.zeros(gt.shape, bool)
    mask[:10] = True
    pred[~mask] = gt[~mask] - 3.0
    fit.add(pred, gt, mask)
    assert fit.result().offsets_m == pytest.approx((0.5,))
    with pytest.raises(ValueError, match="supervised pixels"):
        CalibrationFit(min_pixels=10_000).result()
    with pytest.raises(ValueError, match="one shape"):
        fit.add(pred, gt[:5])
    with pytest.raises(ValueError, match="strictly increasing"):
        DepthCalibration.from_dict({"knots_m": [2, 1], "offsets_m": [0, 0]})


def test_weights_carry_the_calibration_and_every_prediction_gets_it(tmp_path):
    torch.manual_seed(0)
    w = export_weights(build_model("tiny"), tmp_path / "tiny.pt")
    rgb = np.random.default_rng(0).integers(0, 255, (64, 96, 3), dtype=np.uint8)
    sp = np.zeros((64, 96), np.float32)
    sp[::5, ::7] = 15.0
    raw = Perceptor(w, config="tiny", threads=1).predict(rgb, sp).depth
    assert load_weights(w).calibration == {}  # written before calibrating: predicts uncalibrated
    train_dir = write_synthetic(tmp_path / "train", 6, seed=0)
    cal = calibrate_weights(w, [train_dir], tmp_path / "cal.pt", threads=1, every=1)
    assert set(cal) <= {"structure", "scene"} and "scene" in cal
    m = load_weights(tmp_path / "cal.pt")
    assert m.calibration["scene"] == cal["scene"]
    base = Perceptor(tmp_path / "cal.pt", config="tiny", threads=1, calibration="none").predict(rgb, sp).depth
    np.testing.assert_allclose(base, raw, atol=1e-5)  # the network itself is untouched
    scene = Perceptor(tmp_path / "cal.pt", config="tiny", threads=1, calibration="scene").predict(rgb, sp).depth
    np.testing.assert_allclose(scene, cal["scene"].apply(raw), atol=1e-4)
    mc = Perceptor(tmp_path / "cal.pt", config="tiny", threads=1, mc_samples=3, calibration="scene")
    assert mc.calibration == cal["scene"]
    with pytest.raises(ValueError, match="calibration must be one of"):
        Perceptor(w, config="tiny", threads=1, calibration="sky")
    with pytest.raises(ValueError, match="uncalibrated"):
        calibrate_frames(Perceptor(tmp_path / "cal.pt", config="tiny", threads=1, calibration="scene"), [])


def test_cli_refuses_a_file_that_is_not_weights(tmp_path):
    import typer
    from typer.testing import CliRunner

    from service.commands import calibrate_perception

    groups = {"train": typer.Typer()}  # the command as service/cli.py registers it, without every other command
    calibrate_perception.register(typer.Typer(), groups)
    bad = tmp_path / "notes.pt"
    bad.write_text("not a checkpoint")
    r = CliRunner().invoke(groups["train"], ["--weights", str(bad)])  # a one-command Typer runs it directly
    text = " ".join(r.output.replace("│", " ").split())  # rich wraps the message in a box
    assert r.exit_code == 2 and "not a perception weights file" in text


def test_fit_is_of_the_networks_own_depth_not_of_its_refined_edges(tmp_path):
    """A calibration is applied to the network's depth before the edge refinement, so it is fitted on that."""
    from conventions.frames import Dataset
    from perception.edge_refine import refine_edges

    torch.manual_seed(0)
    model = build_model("tiny").eval()
    torch.nn.init.normal_(model.decoder.final.weight, std=0.2)
    frames = list(Dataset(write_synthetic(tmp_path / "train", 6, seed=0)))
    on = Perceptor.from_model(model, threads=1, calibration="none")
    off = Perceptor.from_model(model, threads=1, calibration="none", edge_refine=None)
    f = frames[0]
    d = off.predict(f.rgb, f.sparse_depth, detect=False).depth
    assert not np.array_equal(refine_edges(d, f.rgb), d)  # the refinement has edges to work on here
    a, b = calibrate_frames(on, frames), calibrate_frames(off, frames)
    assert a.keys() == b.keys() and a
    for k in a:
        assert a[k] == b[k]
