"""`uavscan export DATASET --format … --out DIR`: a dataset on disk for COLMAP, nerfstudio, a GIS or
Google Earth (the same conversions as `GET /v1/missions/{id}/export`, service.exports)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import typer


def _origin(text: str | None):
    from conventions.geo import GeoPoint

    if text is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
        return GeoPoint(lat, lon, alt)
    except ValueError as e:
        raise typer.BadParameter("give LAT,LON,ALT in degrees and metres, e.g. 47.3977,8.5456,488",
                                 param_hint="--origin") from e


def export_cmd(
    dataset: Path = typer.Argument(..., help="A uavscan dataset directory (meta.json + frames.jsonl)."),
    fmt: str = typer.Option(..., "--format", help="colmap, nerfstudio, las, geojson, kml, or all."),
    out: Path = typer.Option(..., "--out", help="Output directory (with --format all: one folder per format)."),
    cloud: Path | None = typer.Option(None, "--cloud", help="Fused cloud or mesh (PLY, ENU) for points3D.txt, "
                                      "sparse_pc.ply and the LAS; default: fuse the dataset's depth."),
    origin: str | None = typer.Option(None, "--origin", help="LAT,LON,ALT of the dataset's ENU origin "
                                      "(default: meta.json's origin, else the simulator's home)."),
) -> None:
    """Write DATASET as a COLMAP model, a nerfstudio dataset, a georeferenced LAS, GeoJSON or KML."""
    from service.exports import FORMATS, ExportUnavailable, export
    from service.exports.sources import dataset_source

    formats = list(FORMATS) if fmt == "all" else [fmt]
    if any(f not in FORMATS for f in formats):
        raise typer.BadParameter(f"{fmt!r}: use one of {', '.join(FORMATS)} or all", param_hint="--format")
    if cloud is not None and not cloud.is_file():
        raise typer.BadParameter(f"no such file: {cloud}", param_hint="--cloud")
    try:
        src = dataset_source(dataset, _origin(origin), cloud, work_dir=out / ".fused")
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="DATASET") from e
    written = {}
    for f in formats:
        try:
            written[f] = str(export(src, f, out / f if fmt == "all" else out))
        except ExportUnavailable as e:
            if fmt != "all":
                raise typer.BadParameter(str(e), param_hint="--format") from e
            written[f] = f"skipped: {e}"
    shutil.rmtree(out / ".fused", ignore_errors=True)  # the fused meshes were copied where they belong
    typer.echo(json.dumps(written))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("export")(export_cmd)
