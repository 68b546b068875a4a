"""The perception speed bar times what the service runs: MC dropout with the service's T, no
detector on mission frames."""

from types import SimpleNamespace

import numpy as np
import torch

import perception.infer as infer
import perception.uncertainty as unc
from conventions.camera import Intrinsics
from perception.benchmarks.perception import SERVICE_MC_SAMPLES, service_frame_ms
from perception.models import build_model
from service.config import Settings


def test_bench_uses_the_services_mc_samples():
    assert Settings.model_fields["perception_mc_samples"].default == SERVICE_MC_SAMPLES == 4


def test_service_timing_runs_mc_dropout_without_the_detector(monkeypatch):
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    calls, forwards = [], []
    real_mc = unc.mc_depth

    def spy_mc(m, feats, hw, prefill, samples, generator_seed=None):
        calls.append(samples)
        return real_mc(m, feats, hw, prefill, samples, generator_seed)

    monkeypatch.setattr(infer, "mc_depth", spy_mc)
    real_fwd = model.forward
    monkeypatch.setattr(model, "forward", lambda *a, **k: forwards.append(k) or real_fwd(*a, **k))
    rng = np.random.default_rng(0)
    sp = np.where(rng.random((64, 96)) < 0.02, rng.uniform(10, 20, (64, 96)), 0).astype(np.float32)
    frame = SimpleNamespace(rgb=rng.integers(0, 255, (64, 96, 3), dtype=np.uint8), sparse_depth=sp,
                            intrinsics=Intrinsics.from_hfov(96, 64))
    ms = service_frame_ms(model, frame, threads=1, n=2)
    assert ms > 0
    assert calls and all(c == SERVICE_MC_SAMPLES for c in calls)  # every timed pass sampled T = 4
    assert forwards and not any(k.get("with_detections") for k in forwards)
