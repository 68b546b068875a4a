"""`uavscan train voxel`: the view-utility SAE and the multi-view VAE of thesis §2.3.1–2.3.2."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path

import typer


class Which(StrEnum):
    sae = "sae"
    vae = "vae"
    both = "both"


def train_voxel(
    model: Which = typer.Option(Which.both, "--model", help="Which network to train."),
    seed: int = typer.Option(0, "--seed", help="Seed of the data and the training run."),
    out: Path = typer.Option(Path("out/voxel"), "--out", help="Checkpoints, metrics log and exported weights."),
    epochs: int | None = typer.Option(None, "--epochs", help="Epochs (default: those of the committed weights)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the checkpoint in --out."),
    quick: bool = typer.Option(False, "--quick", help="Tiny data and 2 epochs (tests; under a minute)."),
    cache: Path | None = typer.Option(None, "--cache", help="Data cache directory (default data/voxel)."),
) -> None:
    """Train the SAE and/or VAE; writes OUT/<model>.pt (copy into planner/voxel/weights/ to ship them)."""
    from planner.voxel.train import run

    models = ["sae", "vae"] if model is Which.both else [model.value]
    results = run(models, seed, out, epochs=epochs, resume=resume, quick=quick, cache_dir=cache)
    typer.echo(json.dumps(results, default=float))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("voxel", help="Train the voxel view-utility SAE and multi-view VAE.")(train_voxel)
