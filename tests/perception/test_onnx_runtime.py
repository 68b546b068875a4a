"""The perception network on ONNX Runtime: the exported graphs give PyTorch's outputs (depth within
1 mm median, boxes within 1 px, scores within 1e-3), MC dropout's T passes in one call with the same masks give
torch's decoder's mean and variance, and the graph cache is keyed by the weights' bytes and the exporter
version."""

import time

import numpy as np
import pytest
import torch

import perception.infer as infer
import perception.onnx_runtime as ort_rt
from conventions.camera import Intrinsics
from perception.infer import SHIPPED, Perceptor, load_weights, resolve_runtime
from perception.models import build_model
from perception.train import export_weights

pytest.importorskip("onnxruntime")

H, W = 64, 96


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("UAVSCAN_ONNX_CACHE", str(tmp_path_factory.getbasetemp() / "onnx-cache"))


def _tiny(seed=0, detection=True):
    """An untrained tiny network with non-trivial outputs: a live last layer (zero-initialised over the prefill
    it would mute the depth and MC dropout) and BatchNorm statistics that folding has to carry."""
    torch.manual_seed(seed)
    m = build_model("tiny", detection=detection).eval()
    with torch.no_grad():
        torch.nn.init.normal_(m.decoder.final.weight, std=0.05)
        for bn in (x for x in m.modules() if isinstance(x, torch.nn.BatchNorm2d)):
            bn.running_mean.uniform_(-0.2, 0.2)
            bn.running_var.uniform_(0.5, 2.0)
    return m


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    d = tmp_path_factory.mktemp("w")
    return export_weights(_tiny(), d / "tiny.pt"), export_weights(_tiny(1, detection=False), d / "tiny_single.pt")


def _frame(seed=0, h=H, w=W):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    sp = np.where(rng.random((h, w)) < 0.02, rng.uniform(10, 20, (h, w)), 0).astype(np.float32)
    return rgb, sp, Intrinsics.from_hfov(w, h)


def _assert_same(a, b):
    """The issue's bars: depth within 1 mm median (and everywhere within 1 cm), boxes within 1 px, scores 1e-3."""
    assert np.median(np.abs(a.depth - b.depth)) < 1e-3 and np.abs(a.depth - b.depth).max() < 1e-2
    assert np.median(np.abs(a.raw_depth - b.raw_depth)) < 1e-3
    assert len(a.boxes) == len(b.boxes) and (a.labels == b.labels).all()
    if len(a.boxes):
        assert np.abs(a.boxes - b.boxes).max() <= 1.0 and np.abs(a.scores - b.scores).max() <= 1e-3


def test_onnx_matches_torch_multi_and_single_task(weights):
    multi, single = weights
    for w, config_detection in ((multi, True), (single, False)):
        pt = Perceptor(w, config="tiny", threads=1, detection=config_detection)
        po = Perceptor(w, config="tiny", threads=1, detection=config_detection, runtime="onnx")
        assert po.runtime == "onnx" and pt.runtime == "torch"
        for seed in (0, 1):
            a, b = pt.predict(*_frame(seed)), po.predict(*_frame(seed))
            _assert_same(a, b)
            assert float(a.depth.std()) > 0.1  # a network that does something: the comparison means something
            if config_detection:
                assert len(a.boxes) > 0  # untrained, but its detector still proposes: boxes are compared
        _assert_same(pt.predict(*_frame(), detect=False), po.predict(*_frame(), detect=False))
        # a batch runs as one call and gives each frame's own result; an odd size is padded and cropped back
        batch = po.predict_batch([_frame(0), _frame(1)])
        _assert_same(batch[1], pt.predict(*_frame(1)))
        _assert_same(po.predict(*_frame(2, 50, 70)), pt.predict(*_frame(2, 50, 70)))


def test_mc_graph_is_torchs_decoder_under_the_same_masks(weights):
    """The T passes batched in one graph with the per-channel masks as inputs = torch's decoder run T times with
    those masks put where its Dropout2d modules are."""
    T = 4
    po = Perceptor(weights[0], config="tiny", threads=1, mc_samples=T, runtime="onnx")
    model = po.model
    rgb, sp, _ = _frame()
    rgb_t = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    sp_t = torch.from_numpy(sp)[None, None]
    pf_t = torch.from_numpy(infer.complete(sp, model.cfg.prefill))[None, None]
    x, _ = model.prepare(rgb_t, sp_t, pf_t)
    masks = ort_rt.draw_masks(model, T, 1, np.random.default_rng(3))
    assert all(set(np.unique(m)) <= {0.0, np.float32(1 / 0.9)} for m in masks)
    sess = po._onnx.session(T, False)
    mean, var = sess.run(None, {"x": x.numpy(), **{f"mask_{k}": m for k, m in enumerate(masks)}})

    passes = []
    drops = [up[-1] for up in model.decoder.ups]
    with torch.no_grad():
        feats = model.encoder(x)
        for t in range(T):
            hooks = [d.register_forward_hook(lambda mod, inp, out, m=torch.from_numpy(masks[k][t]): out * m)
                     for k, d in enumerate(drops)]
            passes.append(model.decoder(feats, x.shape[-2:]) * model.cfg.depth_scale_m)
            for h in hooks:
                h.remove()
    d = torch.stack(passes)
    assert float(d.var(dim=0).mean()) > 1e-4  # the masks do make the passes differ
    np.testing.assert_allclose(mean, d.mean(dim=0).numpy(), atol=1e-4)
    np.testing.assert_allclose(var, d.var(dim=0).numpy(), atol=1e-4, rtol=1e-3)


def test_mc_dropout_through_perceptor(weights):
    a = Perceptor(weights[0], config="tiny", threads=1, mc_samples=4, runtime="onnx", seed=0)
    b = Perceptor(weights[0], config="tiny", threads=1, mc_samples=4, runtime="onnx", seed=0)
    pa, pb = a.predict(*_frame()), b.predict(*_frame())
    assert pa.variance is not None and pa.variance.shape == (H, W) and float(pa.variance.mean()) > 0
    np.testing.assert_array_equal(pa.depth, pb.depth)  # the seed fixes the masks
    assert not np.array_equal(a.predict(*_frame()).depth, pa.depth)  # and each call draws new ones
    torch_mc = Perceptor(weights[0], config="tiny", threads=1, mc_samples=4)
    det = Perceptor(weights[0], config="tiny", threads=1)
    # both runtimes' MC means scatter about the deterministic depth alike (the masks differ, not the model)
    ref = det.predict(*_frame()).raw_depth
    err_onnx = np.abs(pa.raw_depth - ref).mean()
    err_torch = np.abs(torch_mc.predict(*_frame()).raw_depth - ref).mean()
    assert 0 < err_onnx < 3 * err_torch + 1e-3 and err_torch < 3 * err_onnx + 1e-3
    empty = a.predict(_frame()[0], np.zeros((H, W), np.float32))
    assert not empty.depth.any() and not empty.variance.any()


def test_cache_keyed_by_the_weights_bytes_and_exporter_version(weights, tmp_path, monkeypatch):
    monkeypatch.setenv("UAVSCAN_ONNX_CACHE", str(tmp_path / "cache"))
    w = weights[0]
    p = Perceptor(w, config="tiny", threads=1, runtime="onnx")
    key = ort_rt.file_sha256(w)
    entry = tmp_path / "cache" / f"{key[:24]}-v{ort_rt.EXPORT_VERSION}"
    assert p._onnx.directory == entry
    assert sorted(f.name for f in entry.iterdir()) == ["depth-det.onnx", "depth.onnx"]  # built in the constructor
    (entry / "depth.onnx").write_bytes(b"not a graph")  # a damaged entry is built again
    _assert_same(Perceptor(w, config="tiny", threads=1, runtime="onnx").predict(*_frame(), detect=False),
                 p.predict(*_frame(), detect=False))

    def no_export(*a, **k):
        raise AssertionError("exported again although the cache holds the graph")

    monkeypatch.setattr(ort_rt, "export_graph", no_export)
    Perceptor(w, config="tiny", threads=1, runtime="onnx").predict(*_frame())  # same bytes: from the cache
    # other bytes (a copy with one weight changed) → another entry
    m = load_weights(w)
    with torch.no_grad():
        m.decoder.final.bias += 1.0
    w2 = export_weights(m, tmp_path / "other.pt")
    with pytest.raises(AssertionError, match="exported again"):
        Perceptor(w2, config="tiny", threads=1, runtime="onnx")
    # a new exporter version ignores the old entries
    monkeypatch.setattr(ort_rt, "EXPORT_VERSION", ort_rt.EXPORT_VERSION + 1)
    with pytest.raises(AssertionError, match="exported again"):
        Perceptor(w, config="tiny", threads=1, runtime="onnx")
    # a network handed over in memory is keyed by its tensors
    assert ort_rt.model_sha256(_tiny()) == ort_rt.model_sha256(_tiny()) != ort_rt.model_sha256(_tiny(1))


def test_runtime_setting(weights, monkeypatch):
    with pytest.raises(ValueError, match="runtime must be one of"):
        Perceptor(weights[0], config="tiny", threads=1, runtime="tensorrt")
    assert resolve_runtime(None) == infer.DEFAULT_RUNTIME and resolve_runtime("torch") == "torch"
    real = infer.importlib.util.find_spec
    monkeypatch.setattr(infer.importlib.util, "find_spec", lambda n, *a: None if n == "onnxruntime" else real(n, *a))
    assert resolve_runtime(None) == "torch"  # the default falls back where onnxruntime is not installed


@pytest.mark.parametrize("env, expect", [("onnx", "onnx"), ("torch", "torch"), (None, infer.DEFAULT_RUNTIME)])
def test_service_engine_reads_the_setting(weights, monkeypatch, env, expect):
    from service.engines import PerceptionEngine

    if env is None:
        monkeypatch.delenv("UAVSCAN_PERCEPTION_RUNTIME", raising=False)
    else:
        monkeypatch.setenv("UAVSCAN_PERCEPTION_RUNTIME", env)
    e = PerceptionEngine(mode="network", threads=1, mc_samples=4, weights=weights[0], config="tiny")
    try:
        assert e.method == "network" and e._net.runtime == expect
        rgb, sp, k = _frame()
        out = e.perceive(rgb, sp, k, detect=False)
        assert out.depth.shape == (H, W) and out.variance is not None
    finally:
        e.close()


def test_shipped_multitask_weights_export_matches_torch():
    """The shipped network at the camera's 320×240 (default config): the deterministic detection pass and the
    service's T = 4 graph against torch (the latter with the all-keep masks: mean = the eval depth, variance 0)."""
    t0 = time.perf_counter()
    pt = Perceptor(threads=1)
    po = Perceptor(threads=1, runtime="onnx")
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:240, :320].astype(np.float32)
    dense = 12 + 6 * xx / 320 + 4 * yy / 240
    dense[60:180, 100:220] = 9.0  # a block in front of a slope
    rgb = np.full((240, 320, 3), (90, 140, 70), np.uint8)
    rgb[60:180, 100:220] = (170, 150, 140)
    rgb = np.clip(rgb + rng.normal(0, 10, rgb.shape), 0, 255).astype(np.uint8)
    sp = np.where(rng.random((240, 320)) < 0.007, dense, 0).astype(np.float32)
    k = Intrinsics.from_hfov(320, 240)
    _assert_same(pt.predict(rgb, sp, k), po.predict(rgb, sp, k))
    assert po.weights == SHIPPED[("default", True)]
    net = ort_rt.OnnxNet(po.model, ort_rt.file_sha256(po.weights), threads=1)
    sess = net.session(4, False)
    x, _ = po.model.prepare(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
                            torch.from_numpy(sp)[None, None], torch.from_numpy(infer.complete(sp, "nearest"))[None, None])
    ones = {f"mask_{i}": np.ones((4, 1, up[0].weight.shape[1], 1, 1), np.float32)
            for i, up in enumerate(po.model.decoder.ups)}
    mean, var = sess.run(None, {"x": x.numpy(), **ones})
    with torch.no_grad():
        ref = po.model.decoder(po.model.encoder(x), x.shape[-2:]) * po.model.cfg.depth_scale_m
    assert np.median(np.abs(mean - ref.numpy())) < 1e-3 and float(np.abs(var).max()) < 1e-6
    assert time.perf_counter() - t0 < 60  # ≈ 15 s on the shared 2-core machine, the export included


def test_bench_times_every_runtime_side_by_side(weights):
    from types import SimpleNamespace

    from perception.benchmarks.perception import _runtime_bars, _runtime_list, _timing_pass

    assert _runtime_list({}) == list(infer.RUNTIMES) and _runtime_list({"runtimes": "onnx"}) == ["torch", "onnx"]
    assert _runtime_list({"runtimes": "torch"}) == ["torch"]
    with pytest.raises(ValueError, match="unknown tensorrt"):
        _runtime_list({"runtimes": "onnx,tensorrt"})
    frames = []
    for s in range(2):
        rgb, sp, k = _frame(s)
        frames.append(SimpleNamespace(rgb=rgb, sparse_depth=sp, intrinsics=k, depth=np.where(sp > 0, sp, 12.0)))
    multi = Perceptor(weights[0], config="tiny", threads=1)
    others = {"onnx": (Perceptor(weights[0], config="tiny", threads=1, runtime="onnx"),
                       Perceptor(weights[0], config="tiny", threads=1, runtime="onnx", mc_samples=4, seed=0))}
    r = _timing_pass(multi, frames, threads=1, others=others)
    assert r["timed_frames"] == 2 and set(r["runtimes"]) == {"torch", "onnx"}
    for v in r["runtimes"].values():
        assert v["ms_per_frame"] > 0 and v["ms_per_frame_mc4"] > 0 and v["rmse_mc4_m"] > 0
    assert (r["ms_per_frame"], r["ms_per_frame_mc4"]) == (r["runtimes"]["torch"]["ms_per_frame"],
                                                          r["runtimes"]["torch"]["ms_per_frame_mc4"])
    res = {"runtimes": {k: {**v, "map50": 0.9, "rmse_m": 1.0} for k, v in r["runtimes"].items()}}
    bars = _runtime_bars(res)
    assert res["runtime_default"] == infer.DEFAULT_RUNTIME
    assert bars["default_runtime_map50_within_0.005"] and bars["default_runtime_rmse_within_1pct"]
