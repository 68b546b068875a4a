"""The service's perception engine: one network thread, frames that queue up are batched, a batch gives the
same depth as frame-by-frame inference, and one frame's bad input fails only that frame."""

import threading
import time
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
def engine(tmp_path, monkeypatch):
    # the engine's threading and batching, on the torch runtime: a spy on the detector's forward needs it
    # (the ONNX runtime's own tests are tests/perception/test_onnx_runtime.py)
    monkeypatch.setenv("UAVSCAN_PERCEPTION_RUNTIME", "torch")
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


class _Gate:
    """Holds the network's first call until the frames submitted behind it are waiting in the engine's queue,
    so what the queue does with them is observed, not raced: the frames enter through ``perceive`` only."""

    def __init__(self, engine: PerceptionEngine, waiting: int):
        self.engine, self.waiting, self.sizes = engine, waiting, []
        self.release = threading.Event()
        orig = engine._net.predict_batch

        def predict_batch(items, **kw):
            self.sizes.append(len(items))
            if len(self.sizes) == 1:
                assert self.release.wait(60), "the queued frames never arrived"
            return orig(items, **kw)

        engine._net.predict_batch = predict_batch

    def submit(self, frames: list, ex: ThreadPoolExecutor) -> list[Future]:
        first = ex.submit(self.engine.perceive, *frames[0], K)
        while not self.sizes:  # the network thread holds frame 0
            time.sleep(0.01)
        rest = [ex.submit(self.engine.perceive, *f, K) for f in frames[1:]]
        end = time.monotonic() + 60
        while self.engine._queue.qsize() < self.waiting and time.monotonic() < end:  # read only, to wait
            time.sleep(0.01)
        self.release.set()
        return [first, *rest]


def test_queued_frames_coalesce_into_one_batch_with_the_same_depth(engine):
    frames = [_frame(s) for s in range(5)]
    single = [engine.perceive(r, s, K).depth for r, s in frames]
    engine.batches.clear()
    gate = _Gate(engine, waiting=4)
    with ThreadPoolExecutor(5) as ex:
        futs = gate.submit(frames, ex)
        got = [f.result(timeout=120).depth for f in futs]
    # frame 0 alone, then the four that queued up behind it in one network call
    assert gate.sizes == [1, 4] and engine.batches == {1: 1, 4: 1}
    for d, ref in zip(got, single, strict=True):
        np.testing.assert_allclose(d, ref, rtol=1e-4, atol=1e-3)


def test_bad_frame_in_a_batch_fails_alone(engine):
    good = _frame(1)
    nan = good[1].copy()
    nan[0, 0] = np.nan
    gate = _Gate(engine, waiting=3)
    with ThreadPoolExecutor(4) as ex:
        futs = gate.submit([good, good, (good[0], nan), good], ex)
        assert futs[1].result(timeout=120).depth.shape == (H, W)
        assert futs[3].result(timeout=120).depth.shape == (H, W)
        with pytest.raises(ValueError, match="NaN"):
            futs[2].result(timeout=120)
    # the batch of three failed as a whole and was re-run frame by frame
    assert gate.sizes == [1, 3, 1, 1, 1]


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
