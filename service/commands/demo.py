"""`uavscan demo`: the end-to-end simulated mission (service + simulated vehicle + REST client)."""

from __future__ import annotations

from pathlib import Path

import typer


def demo(
    scene: str = typer.Option("tavern", "--scene", help="Built-in scene (tavern, chalet, temple, ruin, bridge, "
                              "tower)."),
    planner: str | None = typer.Option(None, "--planner", help="Planner name (default: the best available)."),
    views: int = typer.Option(15, "--views", min=2, max=200, help="View budget."),
    quick: bool = typer.Option(False, "--quick", help="Smaller flight (8 views, faster sim): under 5 minutes."),
    out: Path = typer.Option(Path("out/demo"), "--out", help="Output directory (report.html and images)."),
    teleport: bool = typer.Option(False, "--teleport", help="No vehicle: the demo acts as the ground station "
                                  "and renders each next view itself."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Fly a whole mission in simulation and write DIR/report.html."""
    import json

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from service.demo import DemoOptions, run_demo

    opts = DemoOptions(scene=scene, planner=planner, views=8 if quick and views == 15 else views, quick=quick,
                       out=out, teleport=teleport, seed=seed, speedup=12.0 if quick else 8.0)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), TextColumn("{task.fields[detail]}")) as bar:
        task = bar.add_task("views", total=opts.views, detail="")

        def progress(done: int, total: int, detail: str = "") -> None:
            bar.update(task, completed=done, total=total, detail=detail[:40])

        summary = run_demo(opts, progress=progress, echo=bar.console.print)
    rec = summary["reconstruction"].get("metrics", {})
    full = summary["full_scan"]
    typer.echo(f"report: {out / 'report.html'}")
    line = {"scene": summary["scene"], "planner": summary["planner"], "state": summary["state"],
            "frames": summary["frames"], "path_m": summary["path_m"], "chamfer_m": rec.get("chamfer_m"),
            "coverage": rec.get("coverage"), "full_chamfer_m": full.get("chamfer_m"),
            "full_coverage": full.get("coverage"), "wall_s": summary["wall_s"], "vehicle": summary["vehicle"]}
    if summary.get("orbit"):  # the orbit beside it: same target and budget, ground-station mode
        o = summary["orbit"]
        line["orbit"] = {"frames": o["frames"], "path_m": o["path_m"],
                         **{k: (o["reconstruction"].get("metrics") or {}).get(k) for k in ("chamfer_m", "coverage")}}
    line["view_coverage"] = {k: v[-1] if v else None for k, v in (summary.get("coverage_curve") or {}).items()}
    typer.echo(json.dumps(line, default=float))
    if summary["state"] != "completed" or summary["reconstruction"]["state"] != "done":
        raise typer.Exit(1)


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("demo", help="Fly a whole simulated mission through the service; write DIR/report.html.")(demo)
