"""`uavscan train perception`: the multi-task depth completion + detection network (thesis ch. 3) or its
single-task twin, on rendered data split by scene variant."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path

import typer

from perception.train_spec import TrainSpec

D = TrainSpec()  # the defaults live in one place


class Config(StrEnum):
    default = "default"
    resnet34 = "resnet34"
    tiny = "tiny"


def train_perception(
    config: Config = typer.Option(Config.default, "--config", help="Network configuration."),
    seed: int = typer.Option(D.seed, "--seed", help="Seed of initialisation, shuffling and augmentation."),
    out: Path = typer.Option(D.out, "--out", help="Checkpoint, metrics.jsonl, final.json, "
                             "model.pt (copy model.pt into perception/weights/ to ship it)."),
    epochs: int = typer.Option(D.epochs, "--epochs", help="Epochs (thesis: 20)."),
    frames: int = typer.Option(D.frames, "--frames", help="Training frames (whole variants of the 11 scene families)."),
    test_frames: int = typer.Option(D.test_frames, "--test-frames", help="Frames of unseen variants for the final evaluation."),
    single_task: bool = typer.Option(False, "--single-task", help="Train the twin without the detection head."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/checkpoint.pt."),
    batch: int = typer.Option(D.batch, "--batch", help="Frames per optimiser step (thesis: 1)."),
    lr: float = typer.Option(D.lr, "--lr", help="Adam learning rate; halved every quarter of the epochs."),
    threads: int = typer.Option(D.threads, "--threads", help="torch CPU threads."),
    data_root: Path = typer.Option(D.data_root, "--data", help="Cache of rendered variants."),
    frames_per_variant: int = typer.Option(D.frames_per_variant, "--frames-per-variant", help="Views rendered per variant."),
    amp: bool | None = typer.Option(None, "--amp/--no-amp", show_default="auto",
                                    help="bf16 autocast for the training steps; default: on only where the CPU has "
                                         "native bf16 (AMX, AVX-512-BF16), where it is faster; emulated it is slower."),
    ray: str | None = typer.Option(None, "--ray", help="Render the data's missing variants as Ray tasks on the "
                                   "cluster at this address (HOST:PORT, ray://HOST:PORT, auto); every node must "
                                   "see --data at the same absolute path. Training stays here."),
) -> None:
    """Train; prints the final evaluation (unseen variants) as one JSON line."""
    from flightsim.datasets import training_splits
    from perception.train import train

    if ray:  # the variants as Ray tasks (flightsim/dataset_pool.py), then the same local build finds them cached
        from flightsim.dataset_pool import training_splits as pooled_splits
        from service.benchmarks.ray_map import RayExecutor, on_ray

        with on_ray(ray) as info:
            train_dirs, test_dirs = pooled_splits(data_root, frames, test_frames, frames_per_variant,
                                                  say=typer.echo, executor=RayExecutor())
        typer.echo(f"data: {info['ray_tasks']} Ray tasks on {ray}")
    else:
        train_dirs, test_dirs = training_splits(data_root, frames, test_frames, frames_per_variant, say=typer.echo)
    spec = TrainSpec(config=config.value, seed=seed, out=out, epochs=epochs, frames=frames,
                     test_frames=test_frames, single_task=single_task, resume=resume, batch=batch, lr=lr,
                     threads=threads, data_root=data_root, frames_per_variant=frames_per_variant, amp=amp,
                     train_dirs=train_dirs, test_dirs=test_dirs)
    result = train(spec, progress=True, say=typer.echo)
    typer.echo(json.dumps(result, default=float))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("perception", help="Train the multi-task depth completion + detection network.")(
        train_perception)
