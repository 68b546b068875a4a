"""`uavscan sim survey`: render (teleport) or fly a survey pattern around a scene into a dataset."""

from __future__ import annotations

import math
from pathlib import Path

import typer


def survey(
    scene: str = typer.Option("tavern", "--scene", help="Built-in scene: tavern, chalet, temple, ruin, bridge, tower."),
    mesh: Path | None = typer.Option(None, "--mesh", help="Survey this mesh file (OBJ/PLY/STL/GLB) instead."),
    up: str = typer.Option("z", "--up", help="Up axis of the mesh file: z or y."),
    seed: int = typer.Option(0, "--seed", help="Scene variant and sensor noise seed."),
    pattern: str = typer.Option("hemisphere", "--pattern", help="hemisphere (full coverage) or orbit."),
    views: int = typer.Option(288, "--views", help="Number of views (at least 1)."),
    out: Path = typer.Option(..., "--out", help="Output dataset directory (must not exist or be empty)."),
    teleport: bool = typer.Option(True, "--teleport/--fly", help="Place the camera at each view, or fly the "
                                  "JSBSim F450 there and render at its true position."),
    radius: float | None = typer.Option(None, "--radius", help="Viewpoint radius in m (default: from target size "
                                        "and FOV)."),
    elevation_deg: float = typer.Option(20.0, "--elevation-deg", help="Orbit elevation in degrees."),
    pose_noise: float = typer.Option(0.0, "--pose-noise", help="GPS-like position noise sigma in m (0 = exact "
                                     "poses)."),
    rot_noise_deg: float | None = typer.Option(None, "--rot-noise-deg", help="Attitude noise sigma in degrees "
                                               "(default: the --pose-noise value, e.g. 0.5 m → 0.5°)."),
    sparse_fraction: float = typer.Option(0.007, "--sparse-fraction", help="Fraction of pixels the sparse depth "
                                          "sensor returns."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output directory."),
) -> None:
    """Write a survey dataset: frames (rgb, depth, sparse depth, labels), poses, intrinsics, reference mesh,
    contact sheet and trajectory plot."""
    from flightsim.scenes import SCENE_NAMES

    if views < 1:
        raise typer.BadParameter(f"must be at least 1, got {views}", param_hint="--views")
    if pattern not in ("hemisphere", "orbit"):
        raise typer.BadParameter(f"unknown pattern {pattern!r}; choose hemisphere or orbit", param_hint="--pattern")
    if up not in ("z", "y"):
        raise typer.BadParameter(f"must be z or y, got {up!r}", param_hint="--up")
    if mesh is None and scene not in SCENE_NAMES:
        raise typer.BadParameter(f"unknown scene {scene!r}; known scenes: {', '.join(SCENE_NAMES)}",
                                 param_hint="--scene")
    if mesh is not None and not mesh.is_file():
        raise typer.BadParameter(f"mesh file not found: {mesh}", param_hint="--mesh")
    if not 0.0 < sparse_fraction <= 1.0:
        raise typer.BadParameter(f"must be in (0, 1], got {sparse_fraction}", param_hint="--sparse-fraction")
    if pose_noise < 0:
        raise typer.BadParameter(f"must be non-negative, got {pose_noise}", param_hint="--pose-noise")
    if rot_noise_deg is not None and rot_noise_deg < 0:
        raise typer.BadParameter(f"must be non-negative, got {rot_noise_deg}", param_hint="--rot-noise-deg")
    if radius is not None and radius <= 0:
        raise typer.BadParameter(f"must be positive, got {radius}", param_hint="--radius")
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise typer.BadParameter(f"{out} exists and is not empty (use --overwrite)", param_hint="--out")

    from flightsim.scenes import load_scene
    from flightsim.sensors import PoseNoise, SparseDepthSensor
    from flightsim.survey import hemisphere_viewpoints, orbit_viewpoints, run_survey

    try:
        sc = load_scene(mesh if mesh is not None else scene, seed=seed, up=up)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="--mesh" if mesh is not None else "--scene") from e
    if pattern == "hemisphere":
        vps = hemisphere_viewpoints(sc, views, radius=radius, seed=seed)
    else:
        vps = orbit_viewpoints(sc, views, radius=radius, elevation=math.radians(elevation_deg))
    rot = pose_noise if rot_noise_deg is None else rot_noise_deg
    noise = PoseNoise(pose_noise, rot, seed=seed + 1) if pose_noise > 0 or rot > 0 else None
    path = run_survey(sc, vps, out, sensor=SparseDepthSensor(fraction=sparse_fraction, seed=seed),
                      pose_noise=noise, teleport=teleport, overwrite=overwrite)
    typer.echo(f"wrote {len(vps)} frames of {sc.name} (seed {seed}) to {path}")


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["sim"].command("survey")(survey)
