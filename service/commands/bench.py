"""`uavscan bench NAME`: runs one benchmark; the last printed line is one JSON object (docs/design.md §Benchmarks)."""

from __future__ import annotations

import importlib
import importlib.util
import json
import time
from pathlib import Path

import click
import typer
from typer.core import TyperCommand

from conventions.bench import BenchOptions, OptionError

# name → ("module:function", what it measures, "module:OptionsClass"); a function takes
# (quick, meshes, out_dir, options) and returns the result dict; ``options`` is the run's ``--set`` checked
# against the class (conventions.bench.BenchOptions) and in its canonical spelling.
BENCHMARKS: dict[str, tuple[str, str, str]] = {
    "render": ("flightsim.benchmarks.render:run", "camera rendering speed and SIFT keypoints per scene",
               "flightsim.benchmarks.options:RenderOptions"),
    "flight": ("flightsim.benchmarks.flight:run", "JSBSim F450 hover and 8-waypoint orbit tracking",
               "flightsim.benchmarks.options:FlightOptions"),
    "link": ("flightsim.benchmarks.link:run", "MAVSDK mission upload, pymavlink download, camera frames",
             "flightsim.benchmarks.options:LinkOptions"),
    "perception": ("service.benchmarks.simulated:perception", "depth completion + detection vs baselines",
                   "perception.benchmarks.options:PerceptionOptions"),
    "fusion": ("service.benchmarks.simulated:fusion", "TSDF integration speed and full-scan metrics",
               "perception.benchmarks.options:FusionOptions"),
    "refine": ("planner.benchmarks.refine:run", "Algorithm 1 dataset refinement vs full and random sets",
               "planner.benchmarks.options:RefineOptions"),
    "planner": ("planner.benchmarks.planner:run", "next-best-view planners at a 15-view budget",
                "planner.benchmarks.options:PlannerOptions"),
    "service": ("service.benchmarks.service:run", "concurrent missions through the REST API (replicas=N: also "
                "on N replicas)", "service.benchmarks.options:ServiceOptions"),
    "mission": ("service.benchmarks.mission:run", "missions flown end to end: serve, MAVLink vehicle, perception",
                "service.benchmarks.options:MissionOptions"),
    "voxel": ("planner.benchmarks.voxel:run", "VAE voxel reconstruction from selective vs random views",
              "planner.benchmarks.options:VoxelOptions"),
    "setcover": ("planner.benchmarks.setcover:run", "set-cover training env: steps/s on one core (bar: ≥ 10⁴)",
                 "planner.benchmarks.options:SetcoverOptions"),
    "gain-noise": ("planner.benchmarks.gain_noise:run", "flown model's gain maps vs the set-cover env's: the "
                   "noise `train policy --gain-noise` applies", "planner.benchmarks.options:GainNoiseOptions"),
}


def _available() -> list[str]:
    return [n for n, (t, _, _) in BENCHMARKS.items() if importlib.util.find_spec(t.split(":")[0]) is not None]


def options_class(name: str) -> type[BenchOptions]:
    """The options dataclass of benchmark ``name``."""
    mod_name, cls_name = BENCHMARKS[name][2].split(":")
    return getattr(importlib.import_module(mod_name), cls_name)


def check_options(name: str, raw: dict[str, str]) -> dict[str, str]:
    """``raw`` (the ``--set`` pairs) checked against benchmark ``name``'s options; raises OptionError."""
    cls = options_class(name)
    try:
        out = cls.normalise(raw)
        cls.parse(raw)  # a class's own checks of its values (its __post_init__) refuse before the run too
    except (OptionError, ValueError) as e:
        raise OptionError(f"bench {name}: {e}") from None
    return out


def _loadable(name: str) -> bool:
    return importlib.util.find_spec(BENCHMARKS[name][2].split(":")[0]) is not None


def _epilog(name: str | None) -> str:
    """``bench NAME --help``: NAME's keys, each explained; ``bench --help``: every benchmark's keys. One
    paragraph a line (the help formatter joins the lines of a paragraph)."""
    if name is not None:
        return f"--set KEYs of bench {name}:\n\n" + "\n\n".join(options_class(name).describe() or ["(none)"])
    lines = [f"{n}: {', '.join(options_class(n).valid_keys()) or '(none)'}" for n in BENCHMARKS if _loadable(n)]
    return ("--set KEYs of each benchmark (`uavscan bench NAME --help` or `--list-options` explains them):\n\n"
            + "\n\n".join(lines))


class _BenchCommand(TyperCommand):
    # the epilog lists the benchmarks' keys, which means importing their options modules: done only when the
    # help is shown, so every other `uavscan` command starts as fast as before
    _help_name: str | None = None

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        # --help is eager: it prints before NAME is parsed, so the epilog takes NAME from the raw arguments
        self._help_name = next((a for a in args if a in BENCHMARKS), None)
        return super().parse_args(ctx, args)

    @property
    def epilog(self) -> str:  # type: ignore[override]
        name = self._help_name
        return _epilog(name if name is not None and _loadable(name) else None)

    @epilog.setter
    def epilog(self, _value: str | None) -> None:
        pass


def _list_options(names: list[str]) -> None:
    for n in names:
        cls = options_class(n)
        typer.echo(f"{n}: {BENCHMARKS[n][1]}")
        for line in cls.describe() or ["(no options)"]:
            typer.echo(f"  {line}")


def mesh_files(paths: list[Path]) -> list[Path]:
    """``--mesh`` arguments as mesh files: a file as it is, a folder as the mesh files in it in name order.
    FileNotFoundError names a path that is neither, or a folder with no mesh file."""
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            from flightsim.scenes.loader import MESH_SUFFIXES

            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
            if not found:
                raise FileNotFoundError(f"no mesh file ({', '.join(MESH_SUFFIXES)}) in the folder {p}")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"mesh file not found: {p}")
    return files


def bench(
    name: str | None = typer.Argument(None, metavar="NAME", show_default=False,
                                     help="Benchmark name: " + ", ".join(BENCHMARKS)),
    quick: bool = typer.Option(False, "--quick", help="Small version (tests; under a minute)."),
    out: Path | None = typer.Option(None, "--out", help="Also write the JSON result to this file."),
    mesh: list[Path] = typer.Option([], "--mesh", help="Run on this mesh file instead of the built-in scenes, "
                                    "or on every mesh file in this folder, by name (repeatable; "
                                    "planner/fusion/render benchmarks)."),
    up: str | None = typer.Option(None, "--up", help="Up axis of the --mesh files: z (default) or y (glTF and "
                                  "most OBJ exporters)."),
    artifacts: Path = typer.Option(Path("out/bench"), "--artifacts", help="Directory for plots and meshes."),
    option: list[str] = typer.Option([], "--set", help="Benchmark option KEY=VALUE (repeatable), e.g. --set "
                                     "depth=completed for the planner benchmark; the keys are listed below, "
                                     "an unknown key or a bad value is refused before the run."),
    list_options: bool = typer.Option(False, "--list-options", help="Describe NAME's --set keys (every "
                                      "benchmark's without NAME) and exit."),
) -> None:
    """Run benchmark NAME and print its JSON result as the last line."""
    if name is not None and name not in BENCHMARKS:
        raise typer.BadParameter(f"unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}", param_hint="NAME")
    if list_options:
        _list_options([name] if name is not None else [n for n in BENCHMARKS if _loadable(n)])
        return
    if name is None:
        raise typer.BadParameter(f"give a benchmark: {', '.join(BENCHMARKS)}", param_hint="NAME")
    target = BENCHMARKS[name][0]
    mod_name, fn_name = target.split(":")
    if importlib.util.find_spec(mod_name) is None:
        raise typer.BadParameter(f"benchmark {name!r} is not available in this build; available: "
                                 f"{', '.join(_available())}", param_hint="NAME")
    try:
        mesh = mesh_files(mesh)
    except FileNotFoundError as e:
        raise typer.BadParameter(str(e), param_hint="--mesh") from None
    raw: dict[str, str] = {}
    for kv in option:
        if "=" not in kv:
            raise typer.BadParameter(f"expected KEY=VALUE, got {kv!r}", param_hint="--set")
        k, v = kv.split("=", 1)
        raw[k.strip()] = v.strip()
    if up is not None:
        if up not in ("z", "y"):
            raise typer.BadParameter(f"must be z or y, got {up!r}", param_hint="--up")
        if not mesh:
            raise typer.BadParameter("--up is the up axis of the --mesh files: give --mesh too", param_hint="--up")
        if "up" not in options_class(name).specs():
            raise typer.BadParameter(f"bench {name} takes no up axis (its meshes are read z-up)", param_hint="--up")
        raw["up"] = up
    try:
        options = check_options(name, raw)
    except OptionError as e:
        raise typer.BadParameter(str(e), param_hint="--set") from None
    globals_ = {k: options.pop(k) for k in options_class(name).GLOBALS if k in options}
    fn = getattr(importlib.import_module(mod_name), fn_name)
    out_dir = artifacts / name
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ray_address = globals_.get("ray")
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
    app.command("bench", cls=_BenchCommand, help="Run one benchmark (" + ", ".join(BENCHMARKS) + ").")(bench)
