import pytest
import torch

from perception.losses import depth_consistency, detection_loss, smoothness, total_loss
from perception.models import CONFIGS, build_model, get_config
from perception.uncertainty import dropout_active, mc_depth


def _inputs(b=1, h=64, w=96):
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(b, 3, h, w, generator=g)
    sp = torch.zeros(b, 1, h, w)
    sp[..., ::7, ::9] = 15.0
    pf = torch.full((b, 1, h, w), 15.0)
    return rgb, sp, pf


@pytest.mark.parametrize("name", ["tiny", "default"])
def test_output_shapes_every_config(name):
    torch.manual_seed(0)
    m = build_model(name).eval()
    rgb, sp, pf = _inputs(2, 60, 90)  # not a multiple of any stride: padding and cropping must hold
    with torch.no_grad():
        out = m(rgb, sp, pf)
    assert out["depth"].shape == (2, 1, 60, 90)
    assert len(out["detections"]) == 2
    for d in out["detections"]:
        assert d["boxes"].shape[1] == 4 and len(d["labels"]) == len(d["scores"]) <= m.cfg.detections_per_img
        if len(d["boxes"]):
            assert float(d["boxes"][:, 2].max()) <= 90 and float(d["boxes"][:, 3].max()) <= 60


def test_resnet34_builds_full_resolution_first_stage():
    m = build_model("resnet34", detection=True).eval()
    assert m.encoder.strides[:2] == [1, 1]  # thesis / [76]: no stride-2 stem
    assert m.cfg.rgb_channels == 48 and m.cfg.depth_channels == 16 and m.cfg.blocks == (3, 4, 6, 3)
    rgb, sp, _ = _inputs(1, 32, 48)
    with torch.no_grad():
        out = m(rgb, sp)
    assert out["depth"].shape == (1, 1, 32, 48)


def test_single_task_twin_has_no_detector_and_same_depth_path():
    multi, single = build_model("tiny"), build_model("tiny", detection=False)
    assert single.detector is None and multi.detector is not None
    ks = {k for k in single.state_dict()}
    assert ks and ks <= set(multi.state_dict())  # the twin is the multi-task net minus its head
    single.eval()
    rgb, sp, pf = _inputs()
    with torch.no_grad():
        out = single(rgb, sp, pf)
    assert out["detections"] == [] and out["depth"].shape == (1, 1, 64, 96)


def test_configs_roundtrip_and_unknown():
    for c in CONFIGS.values():
        assert type(c).from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown network config"):
        get_config("resnet9000")


def test_losses_values():
    gt = torch.tensor([[[[1.0, 2.0], [0.0, 4.0]]]])
    pred = torch.tensor([[[[2.0, 2.0], [9.0, 4.0]]]])
    assert abs(float(depth_consistency(pred, gt)) - (1 / 3) ** 0.5) < 1e-4  # the gt=0 pixel is ignored
    ramp = torch.arange(10.0).view(1, 1, 1, 10).expand(1, 1, 5, 10)
    assert float(smoothness(ramp)) < 1e-6  # planes are free; curvature is penalised
    assert float(smoothness(ramp ** 2)) > 0.5
    with pytest.raises(ValueError):
        detection_loss({})


def test_tiny_overfit_decreases_losses():
    torch.manual_seed(0)
    m = build_model("tiny").train()
    rgb, sp, pf = _inputs(2)
    gt = pf + torch.linspace(-3, 3, 96).view(1, 1, 1, 96)
    tg = [{"boxes": torch.tensor([[20.0, 10.0, 60.0, 50.0]]), "labels": torch.tensor([1])}] * 2
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    first = last = None
    for _ in range(40):
        out = m(rgb, sp, pf, targets=tg)
        loss, parts = total_loss(out, gt, m.cfg.depth_scale_m)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first or parts
        last = parts
    assert last["depth_rmse"] < 0.5 * first["depth_rmse"]
    assert last["detection"] < first["detection"]


def test_mc_dropout_variance_and_determinism():
    torch.manual_seed(0)
    m = build_model("tiny").eval()
    rgb, sp, pf = _inputs()
    with torch.no_grad():
        a = m(rgb, sp, pf)
        b = m(rgb, sp, pf)
    assert torch.equal(a["depth"], b["depth"])  # eval: deterministic
    # the zero-initialised final layer would hide decoder noise; give it weights as training would
    torch.nn.init.normal_(m.decoder.final.weight, std=0.1)
    mean, var = mc_depth(m, a["feats"], (64, 96), pf, samples=6, generator_seed=1)
    assert var is not None and float(var.mean()) > 0
    d0, v0 = mc_depth(m, a["feats"], (64, 96), pf, samples=0)
    assert v0 is None and torch.equal(d0, m.depth_from(a["feats"], (64, 96), pf))
    # only dropout modules were switched, and switched back
    with dropout_active(m) as n:
        assert n == 5
        assert not any(x.training for x in m.modules() if isinstance(x, torch.nn.BatchNorm2d))
    assert not any(x.training for x in m.modules())


@pytest.mark.parametrize("folded", [False, True])
def test_decoder_reusing_its_skip_terms_is_the_same_decoder(folded):
    """MC dropout reuses each stage's share over the encoder skips (Decoder.skip_terms): the passes must be the
    plain decoder's, dropout masks included, with BatchNorm as trained or folded into the convs."""
    from perception.infer import fold_batchnorm

    torch.manual_seed(0)
    m = build_model("tiny").eval()
    for p in m.decoder.parameters():  # trained-looking weights everywhere (the final layer starts at zero)
        torch.nn.init.normal_(p, std=0.2)
    for bn in (x for x in m.decoder.modules() if isinstance(x, torch.nn.BatchNorm2d)):
        bn.running_mean.normal_(0, 0.3)
        bn.running_var.uniform_(0.5, 2.0)
    if folded:
        fold_batchnorm(m)
    rgb, sp, pf = _inputs(2, 60, 90)
    with torch.no_grad():
        feats = m(rgb, sp, pf, with_detections=False)["feats"]
        terms = m.decoder.skip_terms(feats)
        plain = m.depth_from(feats, (60, 90), pf)
        assert torch.allclose(m.depth_from(feats, (60, 90), pf, terms), plain, atol=1e-4)
        with dropout_active(m.decoder):
            torch.manual_seed(5)
            a = [m.depth_from(feats, (60, 90), pf) for _ in range(3)]
            torch.manual_seed(5)
            b = [m.depth_from(feats, (60, 90), pf, terms) for _ in range(3)]
    assert not torch.allclose(a[0], a[1])  # the masks differ from pass to pass …
    for x, y in zip(a, b, strict=True):  # … and are the same draws in both ways of computing a pass
        assert torch.allclose(x, y, atol=1e-4)
