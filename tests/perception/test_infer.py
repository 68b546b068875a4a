import threading

import numpy as np
import pytest
import torch

from conventions.camera import Intrinsics
from perception.infer import Perceptor, complete_classical, load_weights
from perception.models import build_model
from perception.train import export_weights

H, W = 64, 96


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    return export_weights(build_model("tiny"), tmp_path_factory.mktemp("w") / "tiny.pt")


def _frame(seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    sp = np.where(rng.random((H, W)) < 0.02, rng.uniform(10, 20, (H, W)), 0).astype(np.float32)
    return rgb, sp, Intrinsics.from_hfov(W, H)


def test_predict_outputs_and_fp16_roundtrip(weights):
    p = Perceptor(weights, config="tiny", threads=1)
    rgb, sp, k = _frame()
    out = p.predict(rgb, sp, k)
    assert out.depth.shape == (H, W) and out.depth.dtype == np.float32 and (out.depth >= 0).all()
    assert out.variance is None
    assert out.boxes.shape[1] == 4 and len(out.labels) == len(out.scores) == len(out.boxes)
    # the file holds fp16 weights; loading restores an fp32 network equal to them
    m = load_weights(weights)
    assert all(v.dtype == torch.float32 for v in m.state_dict().values() if v.is_floating_point())
    batch = p.predict_batch([_frame(0), _frame(1)])
    assert np.allclose(batch[0].depth, out.depth, atol=1e-4)


def test_mc_samples_give_variance(weights):
    p = Perceptor(weights, config="tiny", threads=1, mc_samples=4)
    torch.nn.init.normal_(p.model.decoder.final.weight, std=0.1)  # zero-init final layer would mute dropout
    out = p.predict(*_frame())
    assert out.variance is not None and out.variance.shape == (H, W) and float(out.variance.mean()) > 0


def test_empty_sparse_map_is_defined(weights):
    p = Perceptor(weights, config="tiny", threads=1, mc_samples=3)
    rgb, _, k = _frame()
    out = p.predict(rgb, np.zeros((H, W), np.float32), k)
    assert not out.depth.any() and not out.variance.any()  # all "no return"
    assert out.boxes.shape[1] == 4


@pytest.mark.parametrize("mutate, msg", [
    (lambda r, s, k: (r[..., :2], s, k), "H×W×3"),
    (lambda r, s, k: (r.astype(np.float32), s, k), "uint8"),
    (lambda r, s, k: (r, s[None], k), "H×W"),
    (lambda r, s, k: (r, (s * 1000).astype(np.uint16), k), "float metres"),
    (lambda r, s, k: (r, s[:, :-1], k), "same size"),
    (lambda r, s, k: (r, np.where(s > 0, np.nan, s).astype(np.float32), k), "NaN"),
    (lambda r, s, k: (r, np.full_like(s, np.inf), k), "inf"),
    (lambda r, s, k: (r, -s, k), "negative"),
    (lambda r, s, k: (r, s, Intrinsics.from_hfov(320, 240)), "intrinsics"),
    (lambda r, s, k: (r.tolist(), s, k), "numpy array"),
])
def test_input_validation(weights, mutate, msg):
    p = Perceptor(weights, config="tiny", threads=1)
    with pytest.raises(ValueError, match=msg):
        p.predict(*mutate(*_frame()))
    with pytest.raises(ValueError, match=msg):
        complete_classical(*mutate(*_frame()))


def test_constructor_errors(weights, tmp_path):
    with pytest.raises(ValueError, match="holds config"):
        Perceptor(weights, config="default")
    with pytest.raises(FileNotFoundError):
        Perceptor(tmp_path / "nope.pt", config="tiny")
    with pytest.raises(ValueError, match="no shipped weights"):
        Perceptor(config="tiny")
    with pytest.raises(ValueError, match="mc_samples"):
        Perceptor(weights, config="tiny", mc_samples=-1)


def test_thread_safe_concurrent_calls(weights):
    p = Perceptor(weights, config="tiny", threads=1)
    ref = p.predict(*_frame(3)).depth
    res, errs = [], []

    def work():
        try:
            res.append(p.predict(*_frame(3)).depth)
        except Exception as e:  # noqa: BLE001 - collected and asserted below
            errs.append(e)

    ts = [threading.Thread(target=work) for _ in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errs and len(res) == 4 and all(np.allclose(r, ref, atol=1e-5) for r in res)


def test_complete_classical():
    rgb, sp, k = _frame()
    for method in ("ipbasic", "nearest"):
        d = complete_classical(rgb, sp, k, method=method)
        assert d.shape == (H, W) and (d > 0).mean() > 0.99


def test_batchnorm_is_folded_into_a_copy_with_the_same_outputs(weights):
    m = load_weights(weights)
    with torch.no_grad():  # non-trivial running statistics, so that folding has something to fold
        for bn in (x for x in m.modules() if isinstance(x, torch.nn.BatchNorm2d)):
            bn.running_mean.uniform_(-0.2, 0.2)
            bn.running_var.uniform_(0.5, 2.0)
    p = Perceptor.from_model(m, threads=1)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in p.model.modules())
    assert any(isinstance(x, torch.nn.BatchNorm2d) for x in m.modules())  # the caller's model is untouched
    rgb, sp, k = _frame(3)
    from perception.baselines import complete

    with torch.no_grad():
        ref = m(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255, torch.from_numpy(sp)[None, None],
                torch.from_numpy(complete(sp, m.cfg.prefill))[None, None], with_detections=False)["depth"]
    np.testing.assert_allclose(p.predict(rgb, sp, k, detect=False).raw_depth, ref.clamp_min(0)[0, 0].numpy(), atol=1e-4)
