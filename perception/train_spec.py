"""What a perception training run is made of (seed, schedule, data, loss weights), without torch: the CLI
reads its defaults from here, so `uavscan --help` does not import the network."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class LossWeights:
    smooth: float = 0.01
    detection: float = 1.0
    lam: float = 1.0  # λ of eq. 3.3


@dataclass
class TrainSpec:
    config: str = "default"
    seed: int = 0
    out: Path = Path("out/perception")
    epochs: int = 6
    frames: int = 1200  # training frames (rounded up to whole variants: 11 scene families × frames_per_variant)
    test_frames: int = 240
    frames_per_variant: int = 20
    single_task: bool = False
    resume: bool = False
    batch: int = 2
    lr: float = 4e-4
    lr_step_epochs: int = 0  # 0: halve at a quarter of the epochs (thesis: every 5 of 20)
    threads: int = 1
    data_root: Path = Path("data/perception")  # where the command caches the rendered variants
    train_dirs: list[Path] | None = None  # dataset directories (flightsim.datasets.training_splits)
    test_dirs: list[Path] | None = None
    log_every: int = 10
    weights: LossWeights = field(default_factory=LossWeights)
    max_steps: int = 0  # stop after this many optimiser steps in total (tests); 0 = no limit
    # bf16 autocast for training steps; None = only where the CPU has native bf16 (AMX / AVX-512-BF16): there it
    # is ≈1.8× faster, on plain AVX-512 it is emulated and 2.4× slower (measured on this project's Xeon)
    amp: bool | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in list(d.items()):
            if isinstance(v, Path):
                d[k] = str(v)
            elif isinstance(v, list):
                d[k] = [str(x) for x in v]
        return d


