import numpy as np
import pytest
import torch

from perception.edge_refine import (
    DEFAULT_EDGE_REFINE,
    EdgeRefine,
    discontinuity_band,
    refine_edges,
    window_offsets,
)
from perception.infer import Perceptor
from perception.models import build_model


def _silhouette(h=60, w=80, edge=40, near=10.0, far=40.0, blur=3):
    """A near wall left of column ``edge`` against a far one, sharp in RGB; the depth blends the two over
    ``blur`` columns each side, as a stride-2 network trained on the RMSE predicts it."""
    rng = np.random.default_rng(0)
    gt = np.where(np.arange(w)[None] < edge, near, far).astype(np.float32).repeat(h, 0)
    rgb = np.where(gt[..., None] == near, np.array([180, 60, 40]), np.array([70, 110, 190])).astype(np.int16)
    rgb = np.clip(rgb + rng.integers(-4, 5, rgb.shape), 0, 255).astype(np.uint8)  # texture, not a flat fill
    t = np.clip((np.arange(w) - (edge - blur - 0.5)) / (2 * blur), 0, 1)
    pred = (near + (far - near) * t)[None].repeat(h, 0).astype(np.float32)
    return pred, gt, rgb


def test_blended_silhouette_snaps_to_the_side_its_colour_belongs_to():
    pred, gt, rgb = _silhouette()
    out = refine_edges(pred, rgb)
    band = discontinuity_band(pred, DEFAULT_EDGE_REFINE.band_px, DEFAULT_EDGE_REFINE.band_rel)
    assert band.any() and not band.all()
    rmse = lambda d: float(np.sqrt(((d - gt) ** 2).mean()))  # noqa: E731
    assert rmse(out) < 0.5 * rmse(pred)
    assert np.array_equal(out[~band], pred[~band])  # interior pixels are left exactly as they were
    # both sides of the silhouette come closer to their own wall
    for side in (band & (gt == 10.0), band & (gt == 40.0)):
        err = lambda d, side=side: float(np.sqrt(((d - gt)[side] ** 2).mean()))  # noqa: E731
        assert err(out) < 0.7 * err(pred)


def test_colour_blind_guide_does_not_sharpen():
    """With one colour everywhere the weights are spatial only: a blend stays a blend (no invented edge)."""
    pred, gt, _ = _silhouette()
    flat = np.full((*pred.shape, 3), 128, np.uint8)
    out = refine_edges(pred, flat)
    rmse = lambda d: float(np.sqrt(((d - gt) ** 2).mean()))  # noqa: E731
    assert rmse(out) > 0.8 * rmse(pred)


def test_pixels_without_depth_neither_move_nor_leak():
    pred, _, rgb = _silhouette()
    pred[:, 36:38] = 0.0  # a strip with no depth in the middle of the blend
    out = refine_edges(pred, rgb)
    assert (out[:, 36:38] == 0).all()
    assert out.min() >= 0 and (out[pred > 0] >= 10.0 - 1e-4).all()  # no average was pulled towards 0


def test_window_and_refusals():
    offs = window_offsets(6, 2)
    assert len(offs) == 57 and (0, 0) in offs and (1, 1) in offs and (1, 2) not in offs and (6, -6) in offs
    assert len(window_offsets(2, 1)) == 25
    with pytest.raises(ValueError, match="same size"):
        refine_edges(np.zeros((10, 12), np.float32), np.zeros((10, 11, 3), np.uint8))
    assert EdgeRefine(**DEFAULT_EDGE_REFINE.to_dict()) == DEFAULT_EDGE_REFINE


def test_perceptor_refines_every_prediction_and_keeps_the_networks_own():
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    torch.nn.init.normal_(model.decoder.final.weight, std=0.2)  # a decoder with something to say
    rng = np.random.default_rng(0)
    pred, _, rgb = _silhouette(64, 96, edge=48)
    sparse = np.where(rng.random(pred.shape) < 0.05, pred, 0).astype(np.float32)
    plain = Perceptor.from_model(model, threads=1, edge_refine=None).predict(rgb, sparse, detect=False)
    ref = Perceptor.from_model(model, threads=1).predict(rgb, sparse, detect=False)
    assert np.array_equal(plain.raw_depth, ref.raw_depth)
    band = discontinuity_band(plain.depth, DEFAULT_EDGE_REFINE.band_px, DEFAULT_EDGE_REFINE.band_rel)
    assert np.array_equal(ref.depth[~band], plain.depth[~band])
    assert np.allclose(ref.depth, refine_edges(plain.depth, rgb))
