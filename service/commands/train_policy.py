"""`uavscan train policy`: the SAC next-best-view policy (thesis ch. 4) on flightsim scenes, with the BoV reward."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import typer


def train_policy(
    scenes: str = typer.Option("tavern", "--scenes", help="Comma-separated scene names or mesh paths."),
    variants: str = typer.Option("0", "--variants", help="Scene seeds drawn per episode: '0', '0,1,2' or '0-4' "
                                 "(evaluate on unseen seeds, e.g. 1000+)."),
    steps: int = typer.Option(5000, "--steps", help="Environment steps (one view each)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the networks, the replay sampling and the episodes."),
    out: Path = typer.Option(Path("out/policy"), "--out", help="progress.csv, ckpt/, policy.pt + policy.json "
                             "(copy those two into planner/weights/NAME/ to ship)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/ckpt/model.zip and its replay buffer."),
    budget: int = typer.Option(15, "--budget", help="Views per episode, the 5 BoV initialisation views included."),
    frame_size: int = typer.Option(32, "--frame-size", help="Side of the down-sampled grayscale frames."),
    action_mode: str = typer.Option("relative", "--action-mode", help="relative (azimuth from the current view) "
                                    "or absolute (the thesis's literal wording)."),
    path_weight: float = typer.Option(0.0, "--path-weight", help="Optional travel penalty per half orbit "
                                      "(0 = the thesis reward, eq. 4.23)."),
    reward: str = typer.Option("bov", "--reward", help="bov (eq. 4.23, the thesis) or surface (target surface "
                               "newly seen by the view's depth)."),
    elevation_bins: int = typer.Option(2, "--elevation-bins", help="BoV vocabularies per azimuth range."),
    checkpoint_every: int = typer.Option(500, "--checkpoint-every", help="Steps between checkpoints."),
    threads: int = typer.Option(1, "--threads", help="torch CPU threads."),
) -> None:
    """Train; prints the final scalars as one JSON line."""
    from planner.train_policy import TrainSpec, train

    def _variants(s: str) -> list[int]:
        out_v: list[int] = []
        for part in s.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                out_v.extend(range(int(a), int(b) + 1))
            elif part.strip():
                out_v.append(int(part))
        return out_v

    spec = TrainSpec(scenes=[s.strip() for s in scenes.split(",") if s.strip()], variants=_variants(variants),
                     steps=steps, seed=seed, out=out, resume=resume, budget_views=budget, frame_size=frame_size,
                     action_mode=action_mode, path_weight=path_weight, reward=reward, bov={"elevation_bins": elevation_bins},
                     checkpoint_every=checkpoint_every, threads=threads,
                     command="uavscan " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    result = train(spec, progress=True, say=typer.echo)
    typer.echo(json.dumps(result, default=float))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("policy", help="Train the SAC next-best-view policy (BoV reward).")(train_policy)
