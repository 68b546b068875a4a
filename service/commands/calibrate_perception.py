"""`uavscan train depth-calibration`: fit a perception weights file's depth calibration (perception.calibration)
on the training split and write it into the file. `uavscan train perception` does this at the end of a run;
this command calibrates weights trained before it existed, or again on other data."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from perception.train_spec import TrainSpec

D = TrainSpec()


def calibrate_perception(
    weights: Path = typer.Option(..., "--weights", exists=True, dir_okay=False,
                                 help="Weights file (e.g. perception/weights/multitask_default.pt)."),
    out: Path | None = typer.Option(None, "--out", help="Write the calibrated file here (default: in place)."),
    frames: int | None = typer.Option(None, "--frames", show_default="the weights' own train_frames",
                                      help="Training frames the weights were trained on."),
    frames_per_variant: int = typer.Option(D.frames_per_variant, "--frames-per-variant",
                                           help="Views rendered per variant."),
    data_root: Path = typer.Option(D.data_root, "--data", help="Cache of rendered variants."),
    threads: int = typer.Option(2, "--threads", help="torch CPU threads."),
) -> None:
    """Fit on every 4th frame of the training split; prints the offsets (metres, per predicted depth) as JSON."""
    import torch

    from flightsim.datasets import build_split, variants_for
    from perception.train import calibrate_weights

    if frames is None:  # the split the weights were trained on, as their meta records it
        try:
            meta = torch.load(weights, map_location="cpu", weights_only=True).get("meta", {})
        except Exception as e:  # noqa: BLE001 - any unreadable file is the user's wrong --weights
            raise typer.BadParameter(f"{weights} is not a perception weights file ({e})", param_hint="--weights") from None
        frames = int(meta.get("train_frames", D.frames))
    per_scene = variants_for(frames, frames_per_variant)  # the training split only, rounded as training rounds it
    typer.echo(f"data: {per_scene} train variants per scene under {data_root}")
    train_dirs = build_split(data_root, "train", per_scene, frames_per_variant, progress=lambda n: typer.echo(f"  {n}"))
    try:
        cal = calibrate_weights(weights, train_dirs, out, threads)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--weights") from None
    typer.echo(json.dumps({"weights": str(out or weights), **{k: c.to_dict() for k, c in cal.items()}}))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("depth-calibration",
                            help="Fit the depth calibration of a perception weights file on the training split.")(
        calibrate_perception)
