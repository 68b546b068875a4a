import json

import numpy as np
import pytest
import torch

from planner.voxel.data import VoxelSet
from planner.voxel.models import MultiViewVAE, SingleViewSAE, iou, vae_loss
from planner.voxel.train import TrainConfig, checkpoint_path, export_weights, load_weights, train


def test_output_shapes():
    torch.manual_seed(0)
    vae = MultiViewVAE()
    logits, mu, logvar = vae(torch.rand(2, 10, 32, 32))
    assert logits.shape == (2, 64, 64, 64) and mu.shape == (2, 128) and logvar.shape == (2, 128)
    sae = SingleViewSAE()
    logits, code = sae(torch.rand(3, 32, 32))
    assert logits.shape == (3, 64, 64, 64) and code.shape == (3, 128)
    assert code.min() >= 0 and code.max() <= 1
    assert [m.out_channels for m in (vae.conv1, vae.conv2, vae.conv3)] == [64, 32, 32]
    d = vae.decoder
    assert [m.out_channels for m in (d.up1, d.up2, d.up3)] == [128, 64, 1]
    assert vae.pool.kernel_size == (1, 3, 3)


def test_iou_known_grids():
    a = np.zeros((64, 64, 64))
    b = np.zeros((64, 64, 64))
    a[:32] = 1.0
    b[16:48] = 1.0
    assert iou(a, a) == 1.0
    assert iou(a, b) == pytest.approx(16 / 48)
    assert iou(a * 0.3, a, theta=0.5) == 0.0  # below θ nothing is predicted
    assert iou(a * 0.3, a, theta=0.2) == 1.0
    assert iou(np.zeros_like(a), np.zeros_like(a)) == 1.0
    assert iou(np.stack([a, b]), np.stack([a, a])) == pytest.approx([1.0, 16 / 48])


def test_vae_loss_kl_zero_at_prior():
    logits = torch.zeros(1, 64, 64, 64)
    target = torch.zeros(1, 64, 64, 64)
    loss, parts = vae_loss(logits, target, torch.zeros(1, 128), torch.zeros(1, 128))
    assert parts["kl"] == pytest.approx(0.0, abs=1e-6)
    assert parts["bce"] == pytest.approx(np.log(2), rel=1e-4)


def _tiny_set(n: int = 4, views: int = 12) -> VoxelSet:
    rng = np.random.default_rng(0)
    grids = np.zeros((n, 64, 64, 64), np.uint8)
    vs = np.zeros((n, views, 32, 32), np.uint8)
    for i in range(n):
        x0, y0 = rng.integers(4, 20, 2)
        grids[i, x0:x0 + 30, y0:y0 + 20, : 10 + 10 * i] = 1
        vs[i, :, 8:8 + 4 * i + 4, 6:26] = 200
        vs[i] += rng.integers(0, 30, vs[i].shape, dtype=np.uint8)
    return VoxelSet(grids, vs, np.zeros((n, views), bool), np.zeros((n, views, 3), np.float32),
                    np.array(["a", "b", "a", "b"][:n]), np.arange(n))


@pytest.mark.parametrize("name", ["sae", "vae"])
def test_loss_decreases_on_tiny_overfit(tmp_path, name):
    data = _tiny_set()
    cfg = TrainConfig(model=name, epochs=8, batch=4, samples_per_object=4)
    losses = []
    train(cfg, data, tmp_path, progress=False, on_epoch=lambda m: losses.append(m["loss"]))
    assert len(losses) == 8
    assert losses[-1] < 0.6 * losses[0]


def test_resume_continues_from_checkpoint(tmp_path):
    torch.set_num_threads(1)
    data = _tiny_set()
    cfg = TrainConfig(model="sae", epochs=3, batch=4, samples_per_object=1)
    straight = tmp_path / "straight"
    train(cfg, data, straight, progress=False)
    broken = tmp_path / "broken"
    train(TrainConfig(**{**cfg.__dict__, "epochs": 2}), data, broken, progress=False)
    assert torch.load(checkpoint_path(broken, "sae"), weights_only=False)["epoch"] == 2
    seen = []
    train(cfg, data, broken, resume=True, progress=False, on_epoch=lambda m: seen.append(m["epoch"]))
    assert seen == [3]  # only the missing epoch ran
    log = [json.loads(line) for line in (broken / "sae_metrics.jsonl").read_text().splitlines()]
    assert [m["epoch"] for m in log] == [1, 2, 3]
    a = torch.load(checkpoint_path(straight, "sae"), weights_only=False)["model"]
    b = torch.load(checkpoint_path(broken, "sae"), weights_only=False)["model"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-5), k
    with pytest.raises(ValueError):  # a checkpoint of another configuration is refused
        train(TrainConfig(**{**cfg.__dict__, "lr": 0.5}), data, broken, resume=True, progress=False)


def test_export_round_trip(tmp_path):
    model = SingleViewSAE(grid=32)
    export_weights(model, tmp_path / "sae.pt", {"model": "sae", "theta": 0.3})
    loaded, meta = load_weights(tmp_path / "sae.pt")
    assert meta["theta"] == 0.3 and meta["grid"] == 32
    x = torch.rand(1, 32, 32)
    model.eval()
    assert torch.allclose(torch.sigmoid(model(x)[0]), torch.sigmoid(loaded(x)[0]), atol=2e-2)


def test_cli_train_voxel_quick_writes_weights_and_resumes(tmp_path):
    from typer.testing import CliRunner

    from service.cli import app

    out, cache = tmp_path / "out", tmp_path / "cache"
    args = ["train", "voxel", "--quick", "--seed", "3", "--out", str(out), "--cache", str(cache)]
    r = CliRunner().invoke(app, args + ["--model", "sae"])
    assert r.exit_code == 0, r.output
    result = json.loads(r.output.strip().splitlines()[-1])
    assert result["sae"]["epoch"] == 2 and 0.0 < result["sae"]["theta"] < 1.0
    model, meta = load_weights(out / "sae.pt")
    assert meta["train"]["seed"] == 3 and meta["orb_threshold"] >= 1
    r = CliRunner().invoke(app, args + ["--model", "sae", "--epochs", "3", "--resume"])
    assert r.exit_code == 0, r.output
    lines = (out / "sae_metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [1, 2, 3]
