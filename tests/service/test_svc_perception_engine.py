"""The service's perception engine: one network thread, frames that queue up are batched, a batch gives the
same depth as frame-by-frame inference, and one frame's bad input fails only that frame."""

import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import pytest
import torch

from conventions.camera import Intrinsics
from perception.models import build_model
from perception.train import export_weights
from service.engines import PerceptionEngine

H, W = 64, 96
K = Intrinsics(fx=60.0, fy=60.0, cx=W / 2 - 0.5, cy=H / 2 - 0.5, width=W, height=H)


def _frame(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    sparse = np.zeros((H, W), np.float32)
    idx = rng.integers(0, H * W, 300)
    sparse.flat[idx] = rng.uniform(5.0, 40.0, 300).astype(np.float32)
    return rgb, sparse


@pytest.fixture
def engine(tmp_path):
    torch.manual_seed(0)
    w = export_weights(build_model("tiny"), tmp_path / "tiny.pt")
    e = PerceptionEngine("network", threads=1, mc_samples=0, weights=w, config="tiny", max_batch=4)
    yield e
    e.close()


def test_network_runs_on_its_own_thread(engine):
    assert engine.method == "network"
    seen = []
    orig = engine._net.predict_batch
    engine._net.predict_batch = lambda items, **kw: (seen.append(threading.current_thread().name), orig(items, **kw))[1]
    with ThreadPoolExecutor(3) as ex:
        list(ex.map(lambda s: engine.perceive(*_frame(s), K), range(6)))
    assert seen and set(seen) == {"perception"}


def test_batched_depth_matches_frame_by_frame(engine):
    frames = [_frame(s) for s in range(4)]
    single = [engine.perceive(r, s, K).depth for r, s in frames]
    futs = [Future() for _ in frames]
    engine._run_batch([(r, s, K, f, True) for (r, s), f in zip(frames, futs, strict=True)])
    assert engine.batches[4] == 1
    for f, d in zip(futs, single, strict=True):
        np.testing.assert_allclose(f.result().depth, d, rtol=1e-4, atol=1e-3)


def test_bad_frame_in_a_batch_fails_alone(engine):
    good = _frame(1)
    nan = good[1].copy()
    nan[0, 0] = np.nan
    futs = [Future(), Future(), Future()]
    engine._run_batch([(good[0], good[1], K, futs[0], True), (good[0], nan, K, futs[1], True),
                       (good[0], good[1], K, futs[2], True)])
    assert futs[0].result().depth.shape == (H, W)
    assert futs[2].result().depth.shape == (H, W)
    with pytest.raises(ValueError, match="NaN"):
        futs[1].result()


def test_concurrent_frames_of_two_sizes_all_answered(engine):
    small = Intrinsics(fx=40.0, fy=40.0, cx=31.5, cy=23.5, width=64, height=48)

    def go(i):
        if i % 2:
            r, s = _frame(i)
            return engine.perceive(r[:48, :64].copy(), s[:48, :64].copy(), small).depth.shape
        return engine.perceive(*_frame(i), K).depth.shape

    with ThreadPoolExecutor(4) as ex:
        shapes = list(ex.map(go, range(8)))
    assert shapes == [(H, W), (48, 64)] * 4


def test_closed_engine_refuses(tmp_path):
    w = export_weights(build_model("tiny"), tmp_path / "tiny.pt")
    e = PerceptionEngine("network", threads=1, mc_samples=0, weights=w, config="tiny")
    e.close()
    with pytest.raises(RuntimeError, match="closed"):
        e.perceive(*_frame(0), K)


def test_detect_flag_skips_the_detector(engine):
    r, s = _frame(3)
    with_det = engine.perceive(r, s, K)
    no_det = engine.perceive(r, s, K, detect=False)
    np.testing.assert_allclose(no_det.depth, with_det.depth, rtol=1e-5, atol=1e-4)
    assert no_det.boxes == [] and no_det.labels == []
    calls = []
    orig = engine._net.model.detector.forward
    engine._net.model.detector.forward = lambda *a, **k: (calls.append(1), orig(*a, **k))[1]
    engine.perceive(r, s, K, detect=False)
    assert not calls
    engine.perceive(r, s, K, detect=True)
    assert calls
