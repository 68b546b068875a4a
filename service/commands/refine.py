"""`uavscan refine DATASET --ranges N --words W --out DIR`: keep the views Bag-of-Views Algorithm 1 accepts."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def refine(
    dataset: Path = typer.Argument(..., help="A uavscan dataset directory."),
    out: Path = typer.Option(..., "--out", help="Directory of the refined dataset (same format)."),
    ranges: int = typer.Option(8, "--ranges", min=1, help="Number of azimuth view ranges N."),
    words: int = typer.Option(50, "--words", min=1, help="Visual words per vocabulary W."),
    extractor: str = typer.Option("sift", "--extractor", help="sift, orb, akaze, brisk or kaze."),
    elevation_bins: int = typer.Option(1, "--elevation-bins", min=1, help="Elevation bins per azimuth range."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Write the refined dataset and refine_summary.json; print the summary's headline as JSON."""
    from rich.progress import Progress

    from conventions.frames import Dataset
    from planner.bov import EXTRACTORS
    from planner.refine import refine_dataset, write_refined

    if extractor not in EXTRACTORS:
        raise typer.BadParameter(f"known extractors: {', '.join(EXTRACTORS)}", param_hint="--extractor")
    try:
        ds = Dataset(dataset)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="DATASET") from e
    if out.resolve() == Path(dataset).resolve():
        raise typer.BadParameter("--out must differ from DATASET", param_hint="--out")
    with Progress(transient=True) as bar:
        task = bar.add_task("Algorithm 1", total=len(ds))
        res = refine_dataset(ds, n_ranges=ranges, words=words, extractor=extractor, elevation_bins=elevation_bins,
                             seed=seed, progress=lambda k: bar.update(task, completed=k))
    write_refined(ds, res, out)
    s = res.summary()
    typer.echo(json.dumps({"views_full": s["views_full"], "views_kept": s["views_kept"],
                           "kept_fraction": round(s["kept_fraction"], 4),
                           "bov_update_ms_median": s["bov_update_ms_median"], "out": str(out)}))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("refine")(refine)
