"""`uavscan train policy`: the SAC next-best-view policy (thesis ch. 4) on flightsim scenes, with the BoV reward.

Every option's default is ``planner.train_policy.TrainSpec``'s, read from the dataclass, so the CLI and the
library cannot drift apart."""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import fields
from enum import StrEnum
from pathlib import Path

import typer

from planner.train_policy import TrainSpec

_D = {f.name: f.default for f in fields(TrainSpec)}
_D["bov"] = TrainSpec().bov


def _csv(v) -> str:
    return ",".join(str(x) for x in v)


# The choices of the string options, checked by the CLI before anything runs (tests/test_bench_options.py
# holds them equal to the library's: conventions.envelope.ENVELOPES, planner.env's REWARDS and TERMINATIONS,
# the observation's ACTION_MODES).
class Envelope(StrEnum):
    thesis = "thesis"
    inspection = "inspection"


class ActionMode(StrEnum):
    relative = "relative"
    absolute = "absolute"


class Reward(StrEnum):
    bov = "bov"
    surface = "surface"
    coverage = "coverage"
    auc = "auc"


class Termination(StrEnum):
    pass_ = "pass"
    budget = "budget"


class TrainEnv(StrEnum):
    render = "render"
    setcover = "setcover"


class Start(StrEnum):
    far = "far"
    prior = "prior"


class Critic(StrEnum):
    asymmetric = "asymmetric"
    symmetric = "symmetric"


def _variants(s: str) -> list[int]:
    """'0', '0,1,2' or '0-4' (ranges inclusive) as the seeds; BadParameter names --variants."""
    out_v: list[int] = []
    try:
        for part in s.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                out_v.extend(range(int(a), int(b) + 1))
            elif part.strip():
                out_v.append(int(part))
    except ValueError:
        raise typer.BadParameter(f"expected seeds like 0, 0,1,2 or 0-4, got {s!r}",
                                 param_hint="--variants") from None
    if not out_v:
        raise typer.BadParameter("no seeds given", param_hint="--variants")
    return out_v


def _render_size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.split(","))
    except ValueError:
        raise typer.BadParameter(f"expected W,H (two integers), got {s!r}",
                                 param_hint="--render-size") from None
    if w <= 0 or h <= 0:
        raise typer.BadParameter(f"expected a positive W,H, got {s!r}", param_hint="--render-size")
    return w, h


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
    envelope: Envelope = typer.Option(Envelope(_D["envelope"]), "--envelope", help="Mission envelope "
                                      "(conventions.envelope); policy.json records it."),
    budget: int | None = typer.Option(_D["budget_views"], "--budget", help="Views per episode, the initial views "
                                      "included (default: the envelope's)."),
    frame_size: int = typer.Option(_D["frame_size"], "--frame-size", help="Side of the down-sampled grayscale "
                                   "frames."),
    action_mode: ActionMode = typer.Option(ActionMode(_D["action_mode"]), "--action-mode", help="relative "
                                           "(azimuth from the current view) or absolute (the thesis's literal "
                                           "wording)."),
    path_weight: float = typer.Option(_D["path_weight"], "--path-weight", help="Optional travel penalty per half "
                                      "orbit (0 = the thesis reward, eq. 4.23)."),
    reward: Reward = typer.Option(Reward(_D["reward"]), "--reward", help="bov (eq. 4.23, the thesis), surface "
                                  "(depth-hit voxels) or coverage (ground-truth surface samples newly covered); "
                                  "setcover: coverage (the default there) or auc (each view's new coverage "
                                  "weighed by the views it counts in: the return is the benchmark's AUC)."),
    memory: bool = typer.Option(_D["memory"], "--memory/--no-memory", help="Observe the mission memory (every "
                                "view so far, planner.policy.memory), not only the last 5 views."),
    termination: Termination = typer.Option(Termination(_D["termination"]), "--termination", help="pass (the "
                                            "thesis: one pass round the target ends an episode) or budget."),
    samples: int = typer.Option(_D["samples"], "--samples", help="Ground-truth surface samples per world "
                                "(reward coverage)."),
    render_size: str = typer.Option(_csv(_D["render_size"]), "--render-size", help="W,H of the training renders "
                                    "(the BoV's SIFT runs on them; the coverage reward needs only the frames)."),
    elevation_bins: int = typer.Option(_D["bov"]["elevation_bins"], "--elevation-bins", help="BoV vocabularies "
                                       "per azimuth range."),
    checkpoint_every: int | None = typer.Option(None, "--checkpoint-every", min=1, help="Steps between "
                                                "checkpoints (default 500 in the rendering env; 50 000 in setcover, "
                                                "where a checkpoint writes a ~1 GB replay buffer)."),
    threads: int = typer.Option(_D["threads"], "--threads", help="torch CPU threads."),
    critic: Critic = typer.Option(Critic.asymmetric, "--critic", help="setcover only: asymmetric (the critic "
                                  "also sees the ground-truth gain maps, the actor never) or symmetric (the "
                                  "critic sees what the actor sees: the ablation)."),
    aim: bool = typer.Option(False, "--aim/--no-aim", help="setcover only: each view looks where the flown sac "
                             "looks (at its position, the level look or one facing a surface patch in range, "
                             "whichever covers the most known surface not yet covered) instead of level."),
    nudge: bool = typer.Option(False, "--nudge/--no-nudge", help="setcover only: a view may also move to one of "
                               "the world's aimed positions (nbv's generator on the surface's patches) within "
                               "8 m of the chosen grid position, the one that covers the most known surface "
                               "not yet covered, as the flown sac's nudge_m; the gain maps show what each grid "
                               "cell's best such view would gain, and the flown policy gets nudge_m 8."),
    snap: int = typer.Option(0, "--snap", min=0, max=3, help="setcover only: a step flies the best grid cell "
                             "(gain + box prior, as the model-based rule weighs them) within this many elevation "
                             "rows and azimuth columns of the one the action selects, never one flown before (0: "
                             "the cell itself); the flown sac snaps the same way."),
    gain_noise: Path | None = typer.Option(None, "--gain-noise", exists=True, dir_okay=False, help="setcover only: "
                                           "a gain_noise.json (uavscan bench gain-noise: how the flown model's "
                                           "gain maps depart from the env's); the actor's and the rule's maps get "
                                           "that noise, the critic's truth stays exact; policy.json records it."),
    start: Start = typer.Option(Start.far, "--start", help="setcover only: the episode's first view: far (from the "
                                "envelope's far radius at the lowest elevation: it sees a whole side and covers "
                                "nothing in detail) or prior (the grid cell whose prior term counts the most of the "
                                "target box's faces in range, as the model-based planner's own first pick: it "
                                "covers); the flown sac starts the same way."),
    start_elevation: float | None = typer.Option(None, "--start-elevation", min=0.0, max=90.0, help="setcover "
                                                 "only, with --start far: the far view's elevation in degrees, "
                                                 "within the envelope's band (default: its lowest); the flown sac "
                                                 "starts at it (its initial_elevation_deg)."),
    discovery_m: float | None = typer.Option(None, "--discovery-m", min=1.0, help="setcover only: a view makes "
                                             "known the surface it sees within this many metres, and beyond "
                                             "it a share (m / range)² — what a thinned depth frame puts into "
                                             "the flight's model (default: all it sees, at any range)."),
    gain_predictor: bool = typer.Option(False, "--gain-predictor", help="setcover only: before SAC starts, fit "
                                        "a network from the actor's maps onto the true gain of every grid cell "
                                        "(greedy and ε-greedy missions on the training worlds; OUT/"
                                        "gain_predictor.json has its held-out R²); the actor reads its prediction "
                                        "beside the maps, and the greedy demonstrations weigh it half."),
    gamma: float | None = typer.Option(None, "--gamma", min=0.0, max=1.0, help="setcover only: SAC's discount "
                                       "(default 0.95; 1 with --reward auc makes the return the AUC)."),
    gradient_steps: int | None = typer.Option(None, "--gradient-steps", min=1, help="setcover only: SAC updates "
                                              "per step of the 32 missions (default 1: one update per 32 "
                                              "transitions; each update costs about as much CPU as the step)."),
    demos: int | None = typer.Option(None, "--demos", min=0, help="setcover only: greedy demonstration episodes per "
                                     "mission slot, put in the replay buffer and fitted by the actor before SAC "
                                     "starts (default 30; 0 = SAC from scratch)."),
    env: TrainEnv = typer.Option(TrainEnv.render, "--env", help="render (planner.env: frames, the thesis "
                                 "observation) or setcover (planner.setcover_env: precomputed worlds, the "
                                 "model-based planner's gain maps as the observation; --scenes/--variants left "
                                 "at their defaults mean all 11 families at seeds 5000-5015; --samples, "
                                 "--frame-size, --render-size, --memory and --action-mode do not "
                                 "apply)."),
) -> None:
    """Train; prints the final scalars as one JSON line."""
    seeds, size = _variants(variants), _render_size(render_size)  # checked before anything runs
    scene_names = [s.strip() for s in scenes.split(",") if s.strip()]
    if not scene_names:
        raise typer.BadParameter("no scenes given", param_hint="--scenes")
    if env == TrainEnv.setcover:
        if reward == Reward.surface:
            raise typer.BadParameter("the setcover env's rewards are coverage and auc", param_hint="--reward")
        if start_elevation is not None:
            from conventions.envelope import envelope as envelope_of

            band = envelope_of(envelope.value)
            if start != Start.far:
                raise typer.BadParameter("--start-elevation sets the far start's elevation: it needs --start far",
                                         param_hint="--start-elevation")
            if not band.el_min_deg <= start_elevation <= band.el_max_deg:
                raise typer.BadParameter(f"{start_elevation}° is outside the {envelope.value} envelope's band "
                                         f"{band.el_min_deg}..{band.el_max_deg}°", param_hint="--start-elevation")
        from planner.benchmarks.setcover import eval_worlds, training_worlds
        from planner.policy.setcover_sb3 import SetCoverSpec, train_setcover

        d = SetCoverSpec()
        sc_spec = SetCoverSpec(
            families=None if scene_names == list(_D["scenes"]) else scene_names,
            seeds=d.seeds if seeds == list(_D["variants"]) else seeds, mode=envelope.value,
            budget_views=budget, steps=steps, seed=seed, out=d.out if out == _D["out"] else out, resume=resume,
            path_weight=path_weight, threads=threads,
            checkpoint_every=d.checkpoint_every if checkpoint_every is None else checkpoint_every,
            privileged_critic=critic == Critic.asymmetric, aim=aim, nudge=nudge,
            demo_episodes=d.demo_episodes if demos is None else demos,
            reward="auc" if reward == Reward.auc else "coverage", snap=snap, gamma=d.gamma if gamma is None else gamma,
            gradient_steps=d.gradient_steps if gradient_steps is None else gradient_steps,
            gain_noise=_gain_noise(gain_noise), start=start.value, discovery_m=discovery_m,
            start_elevation_deg=start_elevation, gain_predictor=gain_predictor,
            command="uavscan " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
        worlds = training_worlds(sc_spec.families, sc_spec.seeds, sc_spec.mode, sc_spec.samples, budget,
                                 sc_spec.cache_dir, discovery_m=discovery_m, start_elevation_deg=start_elevation)
        held_out = eval_worlds(sc_spec.families, sc_spec.mode, sc_spec.samples, budget, sc_spec.cache_dir,
                               discovery_m, start_elevation)
        typer.echo(json.dumps(train_setcover(sc_spec, worlds, say=typer.echo, eval_worlds=held_out), default=float))
        return
    if discovery_m is not None:
        raise typer.BadParameter("--discovery-m applies to --env setcover only", param_hint="--discovery-m")
    if start_elevation is not None:
        raise typer.BadParameter("--start-elevation applies to --env setcover only", param_hint="--start-elevation")
    if gain_predictor:
        raise typer.BadParameter("--gain-predictor applies to --env setcover only", param_hint="--gain-predictor")
    if gradient_steps is not None:
        raise typer.BadParameter("--gradient-steps applies to --env setcover only", param_hint="--gradient-steps")
    if reward == Reward.auc or gamma is not None or snap or gain_noise is not None or start != Start.far:
        raise typer.BadParameter("--reward auc, --gamma, --snap, --gain-noise and --start apply to --env setcover "
                                 "only", param_hint="--reward" if reward == Reward.auc else "--gamma"
                                 if gamma is not None else "--snap" if snap else "--gain-noise"
                                 if gain_noise is not None else "--start")
    from planner.train_policy import train

    spec = TrainSpec(scenes=scene_names, variants=seeds, steps=steps, seed=seed, out=out, resume=resume,
                     envelope=envelope.value, budget_views=budget, frame_size=frame_size, memory=memory,
                     termination=termination.value, samples=samples, render_size=size,
                     action_mode=action_mode.value, path_weight=path_weight, reward=reward.value,
                     bov={**_D["bov"], "elevation_bins": elevation_bins},
                     checkpoint_every=_D["checkpoint_every"] if checkpoint_every is None else checkpoint_every,
                     threads=threads, command="uavscan " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    result = train(spec, progress=True, say=typer.echo)
    typer.echo(json.dumps(result, default=float))


def _gain_noise(path: Path | None) -> dict | None:
    """The GainNoise fields of a gain_noise.json, checked before training starts."""
    if path is None:
        return None
    from planner.setcover_env import GainNoise

    try:
        return GainNoise.load(path).to_dict()
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--gain-noise") from e


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["train"].command("policy", help="Train the SAC next-best-view policy (BoV reward).")(train_policy)
