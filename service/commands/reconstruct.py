"""`uavscan reconstruct DATASET --out DIR`: a dataset's depth through the reconstruction pipeline
(perception.reconstruction) into a mesh, with metrics
(perception.metrics.target_metrics: ``coverage`` / ``chamfer_m`` against what the 288-view hemisphere scan sees,
``coverage_all`` / ``chamfer_all_m`` against all the reference) and a distance-coloured picture when a reference
surface is known."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def reconstruct(
    dataset: Path = typer.Argument(..., help="A uavscan dataset directory (meta.json + frames.jsonl)."),
    out: Path = typer.Option(..., "--out", help="Output directory."),
    reference: Path | None = typer.Option(None, "--reference", help="Reference mesh (default: the dataset's "
                                          "reference.ply, if any)."),
    voxel: float | None = typer.Option(None, "--voxel", help="TSDF voxel size in metres (default: target "
                                       "bbox diagonal / 200)."),
    use: str = typer.Option("depth", "--use", help="Which depth to fuse: depth (dense) or sparse."),
) -> None:
    """Fuse DATASET into mesh.ply / mesh.glb / pointcloud.ply, and metrics.json + mesh_distance.png."""
    import open3d as o3d
    from rich.progress import Progress

    from conventions.frames import Dataset
    from perception.meshio import export_mesh, save_distance_png
    from perception.reconstruction import reconstruct_dataset
    from perception.tsdf import target_bbox_of

    try:
        ds = Dataset(dataset)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="DATASET") from e
    if use not in ("depth", "sparse"):
        raise typer.BadParameter("use 'depth' or 'sparse'", param_hint="--use")
    ref_path = reference or ds.reference_path
    if ref_path is not None and not Path(ref_path).is_file():
        raise typer.BadParameter(f"reference mesh not found: {ref_path}", param_hint="--reference")
    bbox = target_bbox_of(ds)
    with Progress(transient=True) as bar:
        task = bar.add_task("fusing", total=len(ds))
        rec = reconstruct_dataset(ds, use=use, voxel_size=voxel, target_bbox=bbox,
                                  progress=lambda k: bar.update(task, completed=k))
    out.mkdir(parents=True, exist_ok=True)
    mesh = rec.mesh()
    export_mesh(mesh, out / "mesh.ply")
    export_mesh(mesh, out / "mesh.glb")
    o3d.io.write_point_cloud(str(out / "pointcloud.ply"), rec.point_cloud())
    fusion = rec.fusion
    result: dict = {"dataset": str(dataset), "frames": len(ds), "frames_integrated": fusion.frames_integrated,
                    "frames_skipped": fusion.frames_skipped, "voxel_m": fusion.voxel_size,
                    "trunc_m": fusion.trunc, "triangles": len(mesh.triangles), "use": use}
    if ref_path is not None:
        ref = o3d.io.read_triangle_mesh(str(ref_path))
        # docs/design.md metrics: the surface the 288-view hemisphere scan of the target's shell sees (not what
        # this dataset's own views saw: a sparse dataset would score itself against only what it covered)
        result["metrics"] = rec.metrics(ref, target_bbox=bbox)
        result["reference"] = str(ref_path)
        if len(mesh.triangles):
            result["png"] = save_distance_png(mesh, ref, out / "mesh_distance.png",
                                              title=f"{Path(dataset).name}: distance to reference")
    (out / "metrics.json").write_text(json.dumps(result, indent=1))
    typer.echo(json.dumps(result.get("metrics", result)))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("reconstruct")(reconstruct)
