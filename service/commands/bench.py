"""`uavscan bench NAME`: runs one benchmark; the last printed line is one JSON object (docs/design.md §Benchmarks)."""

from __future__ import annotations

import importlib
import json
import time
from pathlib import Path

import typer

# name → "module:function"; a function takes (quick, meshes, out_dir, options) and returns the result dict.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "render": ("flightsim.benchmarks.render:run", "camera rendering speed and SIFT keypoints per scene"),
    "flight": ("flightsim.benchmarks.flight:run", "JSBSim F450 hover and 8-waypoint orbit tracking"),
    "link": ("flightsim.benchmarks.link:run", "MAVSDK mission upload, pymavlink download, camera frames"),
    "perception": ("service.benchmarks.simulated:perception", "depth completion + detection vs baselines"),
    "fusion": ("service.benchmarks.simulated:fusion", "TSDF integration speed and full-scan metrics"),
    "refine": ("planner.benchmarks.refine:run", "Algorithm 1 dataset refinement vs full and random sets"),
    "planner": ("planner.benchmarks.planner:run", "next-best-view planners at a 15-view budget"),
    "service": ("service.benchmarks.service:run", "concurrent missions through the REST API"),
    "mission": ("service.benchmarks.mission:run", "missions flown end to end: serve, MAVLink vehicle, perception"),
    "voxel": ("planner.benchmarks.voxel:run", "VAE voxel reconstruction from selective vs random views"),
}


def _available() -> list[str]:
    import importlib.util

    return [n for n, (t, _) in BENCHMARKS.items() if importlib.util.find_spec(t.split(":")[0]) is not None]


def bench(
    name: str = typer.Argument(..., help="Benchmark name: " + ", ".join(BENCHMARKS)),
    quick: bool = typer.Option(False, "--quick", help="Small version (tests; under a minute)."),
    out: Path | None = typer.Option(None, "--out", help="Also write the JSON result to this file."),
    mesh: list[Path] = typer.Option([], "--mesh", help="Run on this mesh file instead of the built-in scenes "
                                    "(repeatable; planner/fusion/render benchmarks)."),
    up: str | None = typer.Option(None, "--up", help="Up axis of the --mesh files: z (default) or y (glTF and "
                                  "most OBJ exporters)."),
    artifacts: Path = typer.Option(Path("out/bench"), "--artifacts", help="Directory for plots and meshes."),
    option: list[str] = typer.Option([], "--set", help="Benchmark-specific option KEY=VALUE (repeatable), "
                                     "e.g. --set depth=completed for the planner benchmark."),
) -> None:
    """Run benchmark NAME and print its JSON result as the last line."""
    if name not in BENCHMARKS:
        raise typer.BadParameter(f"unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}", param_hint="NAME")
    target, _ = BENCHMARKS[name]
    mod_name, fn_name = target.split(":")
    if importlib.util.find_spec(mod_name) is None:
        raise typer.BadParameter(f"benchmark {name!r} is not available in this build; available: "
                                 f"{', '.join(_available())}", param_hint="NAME")
    for m in mesh:
        if not m.is_file():
            raise typer.BadParameter(f"mesh file not found: {m}", param_hint="--mesh")
    options: dict[str, str] = {}
    for kv in option:
        if "=" not in kv:
            raise typer.BadParameter(f"expected KEY=VALUE, got {kv!r}", param_hint="--set")
        k, v = kv.split("=", 1)
        options[k.strip()] = v.strip()
    if up is not None:
        if up not in ("z", "y"):
            raise typer.BadParameter(f"must be z or y, got {up!r}", param_hint="--up")
        if not mesh:
            raise typer.BadParameter("--up is the up axis of the --mesh files: give --mesh too", param_hint="--up")
        options["up"] = up
    if name == "service" and "replicas" in options:  # one process beside N replicas on PostgreSQL (and Ray)
        mod_name, fn_name = "service.benchmarks.service_scale", "run"
    fn = getattr(importlib.import_module(mod_name), fn_name)
    out_dir = artifacts / name
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ray_address = options.pop("ray", None) if name != "service" else None  # bench service: its perception
    if ray_address:  # the benchmark's process pool runs as Ray tasks (service/benchmarks/ray_map.py)
        from service.benchmarks.ray_map import on_ray

        with on_ray(ray_address) as info:
            result = fn(quick=quick, meshes=list(mesh), out_dir=out_dir, options=options)
        result.update(ray=ray_address, **info)
    else:
        result = fn(quick=quick, meshes=list(mesh), out_dir=out_dir, options=options)
    result.setdefault("bench", name)
    result.setdefault("quick", quick)
    result.setdefault("wall_s", round(time.perf_counter() - t0, 2))
    line = json.dumps(result, default=float)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(line + "\n")
    typer.echo(line)


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("bench", help="Run one benchmark (" + ", ".join(BENCHMARKS) + ").")(bench)
