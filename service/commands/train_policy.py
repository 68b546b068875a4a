"""`uavscan train policy`: the SAC next-best-view policy (thesis ch. 4) on flightsim scenes, with the BoV reward.

Every option's default is ``planner.train_policy.TrainSpec``'s, read from the dataclass, so the CLI and the
library cannot drift apart (issue 12)."""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import fields
from pathlib import Path

import typer

from planner.train_policy import TrainSpec

_D = {f.name: f.default for f in fields(TrainSpec)}
_D["bov"] = TrainSpec().bov


def _csv(v) -> str:
    return ",".join(str(x) for x in v)


def train_policy(
    scenes: str = typer.Option(_csv(_D["scenes"]), "--scenes", help="Comma-separated scene names or mesh paths."),
    variants: str = typer.Option(_csv(_D["variants"]), "--variants", help="Scene seeds drawn per episode: '0', "
                                 "'0,1,2' or '0-4' (evaluate on unseen seeds, e.g. 1000+)."),
    steps: int = typer.Option(_D["steps"], "--steps", help="Environment steps (one view each)."),
    seed: int = typer.Option(_D["seed"], "--seed", help="Seed of the networks, the replay sampling and the episodes."),
    out: Path = typer.Option(_D["out"], "--out", help="progress.csv, ckpt/, policy.pt + policy.json "
                             "(copy those two into planner/weights/NAME/ to ship)."),
    resume: bool = typer.Option(_D["resume"], "--resume", help="Continue from OUT/ckpt/model.zip and its replay "
                                "buffer."),
    envelope: str = typer.Option(_D["envelope"], "--envelope", help="Mission envelope (conventions.envelope): "
                                 "thesis or inspection; policy.json records it."),
    budget: int | None = typer.Option(_D["budget_views"], "--budget", help="Views per episode, the initial views "
                                      "included (default: the envelope's)."),
    frame_size: int = typer.Option(_D["frame_size"], "--frame-size", help="Side of the down-sampled grayscale "
                                   "frames."),
    action_mode: str = typer.Option(_D["action_mode"], "--action-mode", help="relative (azimuth from the current "
                                    "view) or absolute (the thesis's literal wording)."),
    path_weight: float = typer.Option(_D["path_weight"], "--path-weight", help="Optional travel penalty per half "
                                      "orbit (0 = the thesis reward, eq. 4.23)."),
    reward: str = typer.Option(_D["reward"], "--reward", help="bov (eq. 4.23, the thesis), surface (depth-hit "
                               "voxels) or coverage (ground-truth surface samples newly covered)."),
    memory: bool = typer.Option(_D["memory"], "--memory/--no-memory", help="Observe the mission memory (every "
                                "view so far, planner.policy.memory), not only the last 5 views."),
    termination: str = typer.Option(_D["termination"], "--termination", help="pass (the thesis: one pass round "
                                    "the target ends an episode) or budget."),
    samples: int = typer.Option(_D["samples"], "--samples", help="Ground-truth surface samples per world "
                                "(reward coverage)."),
    render_size: str = typer.Option(_csv(_D["render_size"]), "--render-size", help="W,H of the training renders "
                                    "(the BoV's SIFT runs on them; the coverage reward needs only the frames)."),
    elevation_bins: int = typer.Option(_D["bov"]["elevation_bins"], "--elevation-bins", help="BoV vocabularies "
                                       "per azimuth range."),
    checkpoint_every: int = typer.Option(_D["checkpoint_every"], "--checkpoint-every", help="Steps between "
                                         "checkpoints."),
    threads: int = typer.Option(_D["threads"], "--threads", help="torch CPU threads."),
) -> None:
    """Train; prints the final scalars as one JSON line."""
    from planner.train_policy import train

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
                     steps=steps, seed=seed, out=out, resume=resume, envelope=envelope, budget_views=budget,
                     frame_size=frame_size, memory=memory, termination=termination, samples=samples,
                     render_size=tuple(int(x) for x in render_size.split(",")), action_mode=action_mode, path_weight=path_weight, reward=reward,
                     bov={**_D["bov"], "elevation_bins": elevation_bins},
                     checkpoint_every=checkpoint_every, threads=threads,
                     command="uavscan " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    result = train(spec, progress=True, say=typer.echo)
    typer.echo(json.dumps(result, default=float))


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("policy", help="Train the SAC next-best-view policy (BoV reward).")(train_policy)
