"""The `uavscan` command line. Each command lives in its own module under service/commands/ and
registers itself; heavy libraries are imported inside the commands so `--help` stays fast."""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="uavscan",
    help=(
        "uavscan: plan and fly UAV image acquisition for 3D reconstruction.\n\n"
        "Simulate a drone (JSBSim F450 behind a MAVSDK autopilot), complete depth, choose the next best view "
        "with Bag-of-Views, fuse a TSDF mesh, and serve it all over a REST API."
    ),
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)

GROUPS: dict[str, typer.Typer] = {
    "sim": typer.Typer(help="The simulated world: standalone vehicle, survey datasets.", no_args_is_help=True),
    "train": typer.Typer(help="Train the learned models (reproducible from a seed; checkpoint and resume).",
                         no_args_is_help=True),
    "perception": typer.Typer(help="Inspect depth completion and detection.", no_args_is_help=True),
    "keys": typer.Typer(help="Manage the service's API keys.", no_args_is_help=True),
}
for _name, _group in GROUPS.items():
    app.add_typer(_group, name=_name)

# One module per command; a module registers its commands on `app` or on one of GROUPS.
COMMAND_MODULES = [
    "bench", "survey", "vehicle", "reconstruct", "refine", "train_perception", "calibrate_perception",
    "perception_show",
    "train_policy", "train_voxel", "serve", "keys", "demo", "export",
]


def _register_all() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(f"service.commands.{name}").register(app, GROUPS)


@app.callback()
def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log debug messages (other libraries' "
                                       "too).")) -> None:
    # every command logs as `uavscan serve` does (service.logging_setup): UTC timestamps, no colour codes,
    # other libraries at WARNING, MAVSDK's core routed into the log instead of printing to stdout by itself;
    # `serve` configures again with its own --log-level/--log-format
    from service import logging_setup

    logging_setup.configure("debug" if verbose else "info", "text")


_register_all()


def main() -> None:
    from planner.threads import one_blas_thread

    one_blas_thread()
    app()


if __name__ == "__main__":
    main()
