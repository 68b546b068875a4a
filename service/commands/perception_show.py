"""`uavscan perception show`: a PNG panel of one frame through the perception network."""

from __future__ import annotations

from pathlib import Path

import typer


def perception_show(
    out: Path = typer.Option(..., "--out", help="PNG file to write."),
    dataset: Path | None = typer.Option(None, "--dataset", help="A dataset directory (conventions.frames format)."),
    index: int = typer.Option(0, "--index", help="Frame index in --dataset."),
    scene: str | None = typer.Option(None, "--scene", help="Render a random view of this built-in scene instead."),
    seed: int = typer.Option(0, "--seed", help="Scene variant seed (and view seed) for --scene."),
    weights: Path | None = typer.Option(None, "--weights", help="Weights file (default: the shipped multi-task)."),
    config: str = typer.Option("default", "--config", help="Network configuration of the weights."),
    mc: int = typer.Option(8, "--mc", help="MC-dropout passes for the uncertainty panel (0 = none)."),
) -> None:
    """Write RGB / sparse / completed / ground truth / error / uncertainty / boxes for one frame."""
    import numpy as np

    from perception.baselines import ip_basic
    from perception.infer import Perceptor

    if (dataset is None) == (scene is None):
        raise typer.BadParameter("give exactly one of --dataset DIR or --scene NAME")
    if dataset is not None:
        from conventions.frames import Dataset

        ds = Dataset(dataset)
        if not 0 <= index < len(ds):
            raise typer.BadParameter(f"--index {index} out of range: {dataset} has {len(ds)} frames")
        frame, title = ds[index], f"{dataset} #{index}"
    else:
        from conventions.camera import Intrinsics
        from flightsim.datasets import sample_pose
        from flightsim.render import Renderer
        from flightsim.scenes import SCENE_NAMES, load_scene
        from flightsim.sensors import SparseDepthSensor

        if scene not in SCENE_NAMES:
            raise typer.BadParameter(f"unknown scene {scene!r}; known: {', '.join(SCENE_NAMES)}")
        sc = load_scene(scene, seed)
        rng = np.random.default_rng([seed, 17])
        pose, _ = sample_pose(np.asarray(sc.target_center), sc.shell(), rng)
        frame = Renderer(sc, Intrinsics.from_hfov()).frame(pose, SparseDepthSensor(seed=seed))
        title = f"{scene} seed {seed}"
    if frame.sparse_depth is None:
        raise typer.BadParameter("the frame has no sparse depth to complete")
    p = Perceptor(weights, config=config, mc_samples=mc)
    pred = p.predict(frame.rgb, frame.sparse_depth, frame.intrinsics)
    from perception.show import render_panel

    render_panel(frame, pred, out, title=title, ipbasic=ip_basic(frame.sparse_depth))
    typer.echo(str(out))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["perception"].command("show", help="PNG panel of one frame through the perception network.")(
        perception_show)
