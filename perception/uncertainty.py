"""Monte-Carlo dropout (Gal & Ghahramani 2016, thesis §3.3.3): predictive mean and variance of the depth over
T stochastic passes with only the dropout modules active (BatchNorm keeps its running statistics).

Dropout lives only in the decoder, so the encoder runs once and the T passes re-run the decoder alone — and
of the decoder only what lies behind a dropout mask: each stage's share over its encoder skip is computed
once (``Decoder.skip_terms``). The passes run one after another, which on two CPU cores beats one batched
pass."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import Tensor, nn

DROPOUT_TYPES = (nn.Dropout, nn.Dropout1d, nn.Dropout2d, nn.Dropout3d, nn.AlphaDropout)


@contextmanager
def dropout_active(model: nn.Module) -> Iterator[int]:
    """Puts only the dropout modules in train mode for the duration; yields how many there are."""
    mods = [m for m in model.modules() if isinstance(m, DROPOUT_TYPES)]
    prev = [m.training for m in mods]
    try:
        for m in mods:
            m.train()
        yield len(mods)
    finally:
        for m, p in zip(mods, prev, strict=True):
            m.train(p)


@torch.no_grad()
def mc_depth(model: nn.Module, feats: list[Tensor], hw: tuple[int, int], prefill: Tensor | None,
             samples: int, generator_seed: int | None = None) -> tuple[Tensor, Tensor | None]:
    """Mean and per-pixel variance of the decoder's depth over ``samples`` dropout passes.
    ``samples`` ≤ 1 gives the deterministic (eval) prediction and no variance."""
    if samples <= 1:
        return model.depth_from(feats, hw, prefill), None
    if generator_seed is not None:
        torch.manual_seed(generator_seed)
    with dropout_active(model.decoder) as n:
        if n == 0:
            raise ValueError("model has no dropout modules: MC dropout needs config dropout > 0")
        mean = None
        m2 = None
        terms = model.decoder.skip_terms(feats)
        for t in range(samples):  # Welford: no T×H×W stack kept in memory
            d = model.depth_from(feats, hw, prefill, terms)
            if mean is None:
                mean, m2 = d.clone(), torch.zeros_like(d)
            else:
                delta = d - mean
                mean += delta / (t + 1)
                m2 += delta * (d - mean)
    return mean, m2 / (samples - 1)
