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
    envelope: str = typer.Option("inspection", "--envelope", help="Mission envelope: inspection (close, level "
                                 "at the wall, coverage at the GSD) or thesis (the thesis's shell)."),
    baseline: str = typer.Option("structure_scan", "--baseline", help="Planner flown beside the mission "
                                 "(ground-station mode) for the coverage comparison; '' for none."),
) -> None:
    """Fly a whole mission in simulation and write DIR/report.html. Prints a line per view (where it was
    taken, the coverage so far and the planner's own estimate of it), the baseline flown beside it and the
    summary; the service's log is DIR/service.log, the vehicle's and MAVSDK's DIR/vehicle.log."""
    import json

    from service.demo import DemoOptions, run_demo
    from service.records import JobState, MissionState

    if envelope not in ("inspection", "thesis"):
        raise typer.BadParameter("inspection or thesis", param_hint="--envelope")
    opts = DemoOptions(scene=scene, planner=planner, views=8 if quick and views == 15 else views, quick=quick,
                       out=out, teleport=teleport, seed=seed, speedup=12.0 if quick else 8.0, envelope=envelope,
                       baseline=baseline)
    summary = run_demo(opts, echo=typer.echo)
    rec = summary["reconstruction"].get("metrics", {})
    full = summary["full_scan"]
    curves = summary.get("coverage_curve") or {}
    curve = curves.get(summary["planner"]) or [None]
    est = [e for e in summary.get("coverage_estimate") or [] if e is not None]
    typer.echo(f"{summary['planner']} on {summary['scene']}: mission {summary['state']}, "
               f"{summary['frames']} frames, path {summary['path_m']:.0f} m, view coverage {_fmt(curve[-1], 2)}"
               + (f" (planner's estimate {est[-1]:.2f})" if est else "") + "; reconstruction "
               f"{summary['reconstruction']['state']}: coverage {_fmt(rec.get('coverage'))}, Chamfer "
               f"{_fmt(rec.get('chamfer_m'))} m (full scan {_fmt(full.get('coverage'))} / "
               f"{_fmt(full.get('chamfer_m'))} m); {summary['wall_s']:.0f} s")
    b = summary.get("baseline")
    if b:
        bm = b["reconstruction"].get("metrics") or {}
        bc = curves.get(b["planner"]) or [None]
        typer.echo(f"{b['planner']} beside it: {b['frames']} frames, path {b['path_m']:.0f} m, view coverage "
                   f"{_fmt(bc[-1], 2)}; reconstruction coverage {_fmt(bm.get('coverage'))}, Chamfer "
                   f"{_fmt(bm.get('chamfer_m'))} m")
    for name, ys in curves.items():  # both coverage curves, view by view, under the envelope's rule
        typer.echo(f"coverage curve {name}: " + " ".join(f"{y:.2f}" for y in ys))
    if summary.get("coverage_rule"):
        typer.echo(f"coverage rule: {summary['coverage_rule']}")
    typer.echo(f"report: {out / 'report.html'}")
    line = {"scene": summary["scene"], "planner": summary["planner"], "state": summary["state"],
            "frames": summary["frames"], "path_m": summary["path_m"], "chamfer_m": rec.get("chamfer_m"),
            "coverage": rec.get("coverage"), "full_chamfer_m": full.get("chamfer_m"),
            "full_coverage": full.get("coverage"), "wall_s": summary["wall_s"], "vehicle": summary["vehicle"],
            "envelope": summary.get("envelope")}
    if b:  # the baseline beside it: same target, envelope and budget, ground-station mode
        line["baseline"] = {"planner": b["planner"], "frames": b["frames"], "path_m": b["path_m"],
                            **{k: (b["reconstruction"].get("metrics") or {}).get(k)
                               for k in ("chamfer_m", "coverage")}}
    line["view_coverage"] = {k: v[-1] if v else None for k, v in curves.items()}
    line["coverage_estimate"] = est[-1] if est else None
    typer.echo(json.dumps(line, default=float))
    if summary["state"] != MissionState.COMPLETED or summary["reconstruction"]["state"] != JobState.COMPLETED:
        raise typer.Exit(1)


def _fmt(x, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("demo", help="Fly a whole simulated mission through the service; write DIR/report.html.")(demo)
