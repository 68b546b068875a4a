"""Train the SAC next-best-view policy (stable-baselines3 SAC, §4.3.3 networks, Table 4.1) on flightsim scenes.

OUT gets: ``progress.csv`` (SB3's scalars: episode reward/length, actor/critic losses, entropy coefficient),
``ckpt/model.zip`` + ``ckpt/replay.pkl`` (every ``checkpoint_every`` steps; ``resume`` continues from them),
``policy.pt`` (the actor's weights, what the SAC planner loads) and ``policy.json`` (the env configuration the
policy was trained with, the command, the final scalars). Copy both into planner/weights/NAME/ to ship them.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.policy.checkpoint import save_actor, save_checkpoint

REPLAY_MEMORY_BUDGET_BYTES = 1 << 30  # Table 4.1 asks 10⁶ transitions; SB3 preallocates, so cap to 1 GiB


@dataclass
class TrainSpec:
    scenes: Sequence[str] = ("tavern",)
    variants: Sequence[int] = (0,)
    steps: int = 5000
    seed: int = 0
    out: Path = Path("out/policy")
    resume: bool = False
    budget_views: int | None = None  # None: the envelope's budget (initial views included)
    envelope: str = "thesis"  # conventions.envelope name; policy.json records the full definition
    frame_size: int = 32
    render_size: tuple[int, int] = (160, 120)
    action_mode: str = "relative"
    path_weight: float = 0.0
    reward: str = "bov"
    memory: bool = False  # the mission-memory observation (planner.policy.memory)
    termination: str = "pass"  # "pass" (thesis) or "budget"
    samples: int = 2000  # ground-truth surface samples per world (reward "coverage")
    bov: dict = field(default_factory=lambda: {"elevation_bins": 2})
    learning_starts: int = 200
    train_freq: int = 2  # one gradient step per 2 views: Table 4.1 leaves the ratio open, CPU time does not
    checkpoint_every: int = 500
    threads: int = 1
    command: str = ""

    def env_config(self) -> dict:
        from conventions.envelope import envelope

        env = envelope(self.envelope)
        return {"budget_views": env.budget_views if self.budget_views is None else int(self.budget_views),
                "envelope": env.to_dict(), "frame_size": self.frame_size,
                "render_size": list(self.render_size), "action_mode": self.action_mode,
                "path_weight": self.path_weight, "reward": self.reward, "bov": dict(self.bov),
                "memory": self.memory, "termination": self.termination, "samples": self.samples}


def make_env(spec: TrainSpec, world_factory: Callable | None = None):
    from stable_baselines3.common.monitor import Monitor

    from planner.env import ViewPlanningEnv

    env = ViewPlanningEnv(scenes=list(spec.scenes), variants=list(spec.variants), budget_views=spec.budget_views,
                          frame_size=spec.frame_size, render_size=tuple(spec.render_size), bov=dict(spec.bov),
                          action_mode=spec.action_mode, path_weight=spec.path_weight, reward=spec.reward,
                          world_factory=world_factory, envelope=spec.envelope, memory=spec.memory,
                          termination=spec.termination, samples=spec.samples,
                          max_cached_worlds=max(8, len(spec.scenes) * len(spec.variants)))
    return Monitor(env)


def _buffer_size(env, steps: int) -> int:
    obs = env.observation_space
    per = 2 * sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in obs.spaces.values()) + 64
    return int(min(1_000_000, max(steps + 1, 1000), REPLAY_MEMORY_BUDGET_BYTES // per))


def save_policy(model, spec: TrainSpec, out: Path, extra: dict | None = None) -> None:
    meta = {"env": spec.env_config(), "scenes": list(spec.scenes), "variants": list(spec.variants),
            "steps": int(model.num_timesteps), "seed": spec.seed, "command": spec.command,
            "algorithm": "stable-baselines3 SAC", **(extra or {})}
    save_actor(model, out, meta)


def _episode_stats(out: Path) -> dict:
    """Mean episode reward of the first and last tenth of training, from SB3's progress CSVs (resumes too)."""
    rows = []
    for path in sorted(out.glob("progress*.csv"), key=lambda p: p.stat().st_mtime):
        with path.open() as f:
            rows += [r for r in csv.DictReader(f) if r.get("rollout/ep_rew_mean")]
    if not rows:
        return {}
    vals = [float(r["rollout/ep_rew_mean"]) for r in rows]
    k = max(1, len(vals) // 10)
    return {"ep_rew_mean_first": float(np.mean(vals[:k])), "ep_rew_mean_last": float(np.mean(vals[-k:]))}


def train(spec: TrainSpec, progress: bool = True, world_factory: Callable | None = None,
          say: Callable[[str], Any] = print) -> dict:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    from planner.policy.sb3 import TABLE_4_1, ThesisSACPolicy

    torch.set_num_threads(max(1, spec.threads))
    out = Path(spec.out)
    ckpt = out / "ckpt"
    ckpt.mkdir(parents=True, exist_ok=True)
    (out / "spec.json").write_text(json.dumps(asdict(spec), indent=2, default=str) + "\n")
    env = make_env(spec, world_factory)
    hp = dict(TABLE_4_1)
    hp["buffer_size"] = _buffer_size(env, spec.steps)
    if spec.resume and (ckpt / "model.zip").exists():
        model = SAC.load(ckpt / "model.zip", env=env, device="cpu")
        if (ckpt / "replay.pkl").exists():
            model.load_replay_buffer(ckpt / "replay.pkl")
        say(f"resumed at step {model.num_timesteps}")
    else:
        model = SAC(ThesisSACPolicy, env, learning_starts=spec.learning_starts, seed=spec.seed, device="cpu",
                    train_freq=spec.train_freq, gradient_steps=1, verbose=0, **hp)
    prev = out / "progress.csv"
    if prev.exists():  # SB3's CSV writer truncates: keep the earlier run's scalars beside it
        prev.rename(out / f"progress-until-{model.num_timesteps}.csv")
    model.set_logger(configure(str(out), ["csv"]))

    class Callback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.last_ckpt = model.num_timesteps

        def _on_training_start(self) -> None:
            if progress:
                from rich.progress import (
                    BarColumn,
                    MofNCompleteColumn,
                    Progress,
                    TextColumn,
                    TimeRemainingColumn,
                )

                self.bar = Progress(TextColumn("[bold]train policy"), BarColumn(), MofNCompleteColumn(),
                                    TimeRemainingColumn(), TextColumn("{task.fields[info]}"))
                self.bar.start()
                self.task = self.bar.add_task("steps", total=spec.steps, completed=self.num_timesteps, info="")

        def _on_step(self) -> bool:
            if self.bar is not None:
                buf = self.model.ep_info_buffer
                info = f"ep_rew {np.mean([e['r'] for e in buf]):.1f}" if buf else ""
                self.bar.update(self.task, completed=self.num_timesteps, info=info)
            if self.num_timesteps - self.last_ckpt >= spec.checkpoint_every:
                self.last_ckpt = self.num_timesteps
                save_checkpoint(self.model, ckpt)
                save_policy(self.model, spec, out)
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.stop()

    t0 = time.perf_counter()
    remaining = max(0, spec.steps - model.num_timesteps)
    if remaining:
        model.learn(remaining, callback=Callback(), reset_num_timesteps=False, log_interval=1)
    wall = time.perf_counter() - t0
    save_checkpoint(model, ckpt)
    stats = _episode_stats(out)
    result = {"steps": int(model.num_timesteps), "wall_s": round(wall, 1),
              "steps_per_s": round(remaining / wall, 2) if wall > 0 and remaining else None, **stats}
    save_policy(model, spec, out, {"result": result})
    env.close()
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in result.items()}


def evaluate(weights: str | Path | None, scenes: Sequence[str], variants: Sequence[int], episodes: int = 4,
             seed: int = 0, world_factory: Callable | None = None) -> dict:
    """Mean episode return (BoV reward) of a trained policy's deterministic actions on the given scenes
    and variants, or of uniform random actions when ``weights`` is None (the reference every policy must beat)."""
    from planner.env import ViewPlanningEnv

    policy, env_cfg = None, TrainSpec().env_config()
    if weights is not None:
        from planner.planners.sac import load_policy, weights_path

        policy, meta = load_policy(str(weights_path(weights)))
        env_cfg = meta["env"]
    env = ViewPlanningEnv(scenes=list(scenes), variants=list(variants), budget_views=env_cfg["budget_views"],
                          frame_size=env_cfg["frame_size"], render_size=tuple(env_cfg["render_size"]),
                          bov=dict(env_cfg["bov"]), action_mode=env_cfg["action_mode"],
                          world_factory=world_factory, envelope=env_cfg.get("envelope"),
                          memory=bool(env_cfg.get("memory", False)), termination=env_cfg.get("termination", "pass"))
    env.action_space.seed(seed)
    returns, lengths = [], []
    for ep in range(episodes * len(scenes) * len(variants)):
        scene = scenes[ep % len(scenes)]
        variant = variants[(ep // len(scenes)) % len(variants)]
        obs, _ = env.reset(seed=seed + ep, options={"scene": scene, "variant": variant})
        total, n, done = 0.0, 0, False
        while not done:
            a = env.action_space.sample() if policy is None else policy.predict(obs, deterministic=True)[0]
            obs, r, term, trunc, _ = env.step(a)
            total, n, done = total + r, n + 1, term or trunc
        returns.append(total)
        lengths.append(n)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "steps_mean": float(np.mean(lengths)), "episodes": len(returns)}
