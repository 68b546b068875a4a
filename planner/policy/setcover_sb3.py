"""SAC on the set-cover environment (planner.setcover_env): the gain-map networks, the asymmetric critic, the
vectorised env as a stable-baselines3 VecEnv, training (seeded, checkpointed, resumable) and the in-env
comparison against the model-based rule.

Actor: the gain maps (elevation × azimuth × channels, flattened) with the state vector → FC 128 → FC 128 →
FC 128 → SB3's mean / log-std heads. Critic (twin Q): the same trunk over the maps *and* the privileged
ground-truth maps, the state and the true coverage; with the action → FC 256 → Q. Only
the actor's weights ship (policy.pt); the flown planner gives the critic's inputs as zeros it never reads.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv
from stable_baselines3.sac.policies import MultiInputPolicy
from torch import nn

from planner import setcover_env as sc
from planner.policy.checkpoint import save_actor, save_checkpoint


class GainMapFeatures(BaseFeaturesExtractor):
    """maps (+ truth maps when ``privileged``), flattened, with the state (+ truth state) → FC ``width`` →
    FC 128. (Three 3×3 convs over the 6 × 36 maps cost ~10× the CPU time per update on this machine's one
    torch thread: mkldnn's small-image convolutions; the fully connected trunk sees the whole map at once.)"""

    def __init__(self, observation_space: spaces.Dict, privileged: bool = False, width: int = 128,
                 gain_predictor: bool = False, predictor_hidden: int = 512) -> None:
        # gain_predictor: the frozen GainPredictor's true-gain maps, computed from maps and state, are read too
        ch = sc.N_MAP_CHANNELS + (sc.N_TRUTH_CHANNELS if privileged else 0)
        ch += sc.N_TRUTH_CHANNELS if gain_predictor else 0
        vec = sc.STATE_DIM + (sc.TRUTH_STATE_DIM if privileged else 0)
        super().__init__(observation_space, 128)
        self.privileged = privileged
        self.predictor = None
        if gain_predictor:
            from planner.policy.gain_predictor import GainPredictor

            self.predictor = GainPredictor(predictor_hidden).requires_grad_(False)
        self.fc = nn.Sequential(nn.Linear(ch * sc.GRID_E * sc.GRID_A + vec, width), nn.ReLU(),
                                nn.Linear(width, 128), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [obs["maps"].flatten(1), obs["state"]]
        if self.predictor is not None:
            with torch.no_grad():
                parts.append(self.predictor.predict(obs["maps"], obs["state"]).flatten(1))
        if self.privileged:
            parts += [obs["truth"].flatten(1), obs["truth_state"]]
        return self.fc(torch.cat(parts, dim=1))


class SetCoverSACPolicy(MultiInputPolicy):
    """SB3's SAC policy with the gain-map actor and the privileged (asymmetric) critic; ``privileged_critic=False``
    gives the critic the actor's observation only (the ablation)."""

    def __init__(self, *args: Any, privileged_critic: bool = True, gain_predictor: bool = False,
                 **kwargs: Any) -> None:
        self.privileged_critic = bool(privileged_critic)
        self.gain_predictor = bool(gain_predictor)
        kwargs.setdefault("net_arch", {"pi": [128], "qf": [256]})
        kwargs["share_features_extractor"] = False
        kwargs["features_extractor_class"] = GainMapFeatures
        kwargs["features_extractor_kwargs"] = {**kwargs.get("features_extractor_kwargs", {}),
                                               "gain_predictor": self.gain_predictor}
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None):
        from stable_baselines3.common.policies import ContinuousCritic

        # the privileged critic sees the truth itself; a symmetric one reads the prediction as the actor does
        kw = {**self.features_extractor_kwargs,
              "gain_predictor": self.gain_predictor and not self.privileged_critic}
        fe = GainMapFeatures(self.observation_space, privileged=self.privileged_critic, **kw)
        kw = self._update_features_extractor(self.critic_kwargs, fe)
        return ContinuousCritic(**kw).to(self.device)


def half_observation_space() -> spaces.Dict:
    """The env's observation space with the maps stored as float16 (half the replay memory)."""
    base = sc.observation_space()
    return spaces.Dict({k: spaces.Box(s.low.astype(np.float16) if k in ("maps", "truth") else s.low,
                                      s.high.astype(np.float16) if k in ("maps", "truth") else s.high,
                                      s.shape, np.float16 if k in ("maps", "truth") else s.dtype)
                        for k, s in base.spaces.items()})


REWARDS = ("coverage", "auc")


class SetCoverVecEnv(VecEnv):
    """``n`` set-cover missions as one SB3 VecEnv (auto-reset; ``info["episode"]`` at each end).

    ``reward`` "coverage": the newly covered share minus the path cost (the episode's return: final coverage
    minus path); "auc": the newly covered share weighted by the views it counts in (budget − views flown
    before it) / budget, minus the same path cost — the episode's undiscounted return is then the benchmark's
    AUC over the budget (less the initial view's constant share) minus path."""

    def __init__(self, worlds: Sequence[sc.World], n: int = 32, seed: int = 0, path_weight: float = 0.02,
                 budget: int | None = None, reward_scale: float = 10.0, aim: bool = False,
                 nudge: bool = False, reward: str = "coverage", snap: int = 0,
                 noise: sc.GainNoise | None = None, start: str = "far") -> None:
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        self.batch = sc.SetCoverBatch(worlds, n, seed, path_weight, budget, aim, nudge, snap, noise, start)
        self.reward = reward
        self.reward_scale = float(reward_scale)  # SAC's entropy target is per step: rewards of ~0.02 drown in it
        super().__init__(n, half_observation_space(), spaces.Box(-1.0, 1.0, (3,), np.float32))
        self._actions: np.ndarray | None = None
        self._ret = np.zeros(n)
        self._t0 = time.time()

    def _obs(self) -> dict[str, np.ndarray]:
        o = self.batch.observe()
        return {k: (v.astype(np.float16) if k in ("maps", "truth") else v.copy()) for k, v in o.items()}

    def reset(self):
        for i in range(self.num_envs):
            self.batch.reset(i)
        self._ret[:] = 0.0
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, np.float32)

    def step_wait(self):
        weight = (self.batch.budget - self.batch.t) / self.batch.budget  # views this one counts in, over the budget
        r, gained, leg = self.batch.step(self._actions)
        if self.reward == "auc":
            r = r - (1.0 - weight) * gained
        r = r * self.reward_scale
        self._ret += r
        done = self.batch.done()
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if done.any():
            term = self._obs()
            cov = self.batch.coverage()
            for i in np.flatnonzero(done):
                infos[i] = {"terminal_observation": {k: v[i] for k, v in term.items()},
                            "episode": {"r": float(self._ret[i]), "l": int(self.batch.t[i] - 1),
                                        "t": round(time.time() - self._t0, 3)},
                            "coverage": float(cov[i]), "path_m": float(self.batch.path[i]),
                            "TimeLimit.truncated": False}
                self.batch.reset(i)
                self._ret[i] = 0.0
        return self._obs(), r.astype(np.float32), done.copy(), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list:
        return [getattr(self, attr_name, None)] * len(self._idx(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list:
        return [None] * len(self._idx(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._idx(indices))

    def _idx(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def seed(self, seed: int | None = None) -> list:
        if seed is not None:
            self.batch.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs


class _NoOptimizer:
    """What SB3 builds for a policy that only acts (a torch optimizer's first construction costs seconds)."""

    def __init__(self, params: Any, lr: float = 0.0, **_kw: Any) -> None:
        self.param_groups: list = []


# ---- training ------------------------------------------------------------------------------------------------
@dataclass
class SetCoverSpec:
    families: Sequence[str] | None = None  # None: all 11
    seeds: Sequence[int] = tuple(range(sc.TRAIN_SEED0, sc.TRAIN_SEED0 + 16))
    mode: str = "inspection"
    samples: int = sc.DEFAULT_SAMPLES
    budget_views: int | None = None
    steps: int = 1_000_000
    seed: int = 0
    out: Path = Path("out/policy_setcover")
    resume: bool = False
    n_envs: int = 32
    path_weight: float = 0.02  # reward per half orbit flown, in coverage share (a half orbit = 2 % coverage)
    privileged_critic: bool = True  # the asymmetric critic: it also sees the ground-truth gain maps
    # the actor also reads a GainPredictor's true-gain maps, fitted on the training worlds before SAC starts
    gain_predictor: bool = False
    predictor_epochs: int = 12
    aim: bool = False  # each view's look chosen as the flown sac's aim does (setcover_env.SetCoverBatch)
    nudge: bool = False  # and its position may move to an aimed one within NUDGE_M, as the flown sac's nudge_m
    snap: int = 0  # the step flies the best cell this many rows / columns around the action's (snap_cells)
    gain_noise: dict | None = None  # setcover_env.GainNoise's fields: the actor's maps as the flown model's
    start: str = "far"  # the episode's first view (setcover_env.STARTS): "prior" as the flown nbv's first pick
    # what a view makes known: everything it sees (None) or as a depth frame resolves it (setcover.resolvable)
    discovery_m: float | None = None
    start_elevation_deg: float | None = None  # the far start's elevation (None: the band's lowest)
    reward: str = "coverage"  # REWARDS: "auc" weighs each view's new coverage by the views it counts in
    reward_scale: float = 10.0
    batch_size: int = 128
    learning_rate: float = 3e-4
    gamma: float = 0.95
    tau: float = 0.01
    gradient_steps: int = 1  # per vec step of n_envs transitions: ~30 ms of CPU each, the run's cost
    learning_starts: int = 5000
    buffer_bytes: int = 1 << 30
    checkpoint_every: int = 50_000
    ent_coef: str = "auto_0.02"  # SAC's temperature, learnt from this start (SB3's 1.0 swamps a warm start)
    demo_episodes: int = 30  # greedy (model-based rule) episodes per mission slot: replay demos + actor warm start
    bc_updates: int = 4000  # actor updates fitting the demos' actions before SAC (0: pure SAC from scratch)
    eval_every: int = 50_000  # the deterministic policy on the benchmark's seeds (1000 + family index): the curve
    threads: int = 1
    cache_dir: str = str(sc.CACHE_DIR)
    command: str = ""

    def env_config(self) -> dict:
        from conventions.envelope import envelope

        env = envelope(self.mode)
        return {"kind": "setcover", "envelope": env.to_dict(), "samples": self.samples,
                "budget_views": env.budget_views if self.budget_views is None else int(self.budget_views),
                "path_weight": self.path_weight, "reward": self.reward, "reward_scale": self.reward_scale, "grid": [sc.GRID_E, sc.GRID_A, sc.GRID_R],
                "elevations_deg": list(sc.GRID_ELEVATIONS_DEG), "offsets_m": list(sc.GRID_OFFSETS_M),
                "action_mode": "relative", "termination": "budget", "aim": bool(self.aim),
                "nudge_m": sc.NUDGE_M if self.nudge else 0.0, "snap": int(self.snap),
                "gain_noise": self.noise().to_dict(), "start": self.start,
                **({"gain_predictor": True} if self.gain_predictor else {}),
                **({} if self.discovery_m is None else {"discovery_m": float(self.discovery_m)}),
                **({} if self.start_elevation_deg is None else
                   {"start_elevation_deg": float(self.start_elevation_deg)})}

    def noise(self) -> sc.GainNoise:
        return sc.GainNoise.from_dict(self.gain_noise)


def _per_transition_bytes(space: spaces.Dict) -> int:
    return 2 * sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in space.spaces.values()) + 32


def save_setcover_policy(model: Any, spec: SetCoverSpec, out: Path, extra: dict | None = None) -> None:
    meta = {"env": spec.env_config(), "scenes": list(spec.families or []) or "all", "variants": list(spec.seeds),
            "steps": int(model.num_timesteps), "seed": spec.seed, "command": spec.command,
            "algorithm": "stable-baselines3 SAC (set-cover env, gain-map observation, "
                         + ("asymmetric critic)" if spec.privileged_critic else "critic on the actor's observation)"),
            "privileged_critic": spec.privileged_critic,
            **(extra or {})}
    save_actor(model, out, meta)


def train_setcover(spec: SetCoverSpec, worlds: Sequence[sc.World], say: Callable[[str], Any] = print,
                   eval_worlds: Sequence[sc.World] | None = None) -> dict:
    """Trains; OUT gets progress.csv (SB3's scalars), curve.csv (steps, wall, mean episode return and final
    coverage of the last episodes; every ``spec.eval_every`` steps the deterministic policy's coverage on
    ``eval_worlds``, e.g. ``planner.benchmarks.setcover.eval_worlds``: the benchmark's seeds, never trained on), ckpt/model.zip + ckpt/replay.pkl, policy.pt + policy.json."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(max(1, spec.threads))
    out = Path(spec.out)
    ckpt = out / "ckpt"
    ckpt.mkdir(parents=True, exist_ok=True)
    (out / "spec.json").write_text(json.dumps(asdict(spec), indent=2, default=str) + "\n")
    if not worlds:
        raise ValueError("no training worlds (planner.benchmarks.setcover.training_worlds builds them)")
    eval_every = int(spec.eval_every)
    say(f"{len(worlds)} worlds")
    resumed = spec.resume and (ckpt / "model.zip").exists()
    env = SetCoverVecEnv(worlds, spec.n_envs, spec.seed, spec.path_weight, spec.budget_views, spec.reward_scale,
                         spec.aim, spec.nudge, spec.reward, spec.snap, spec.noise(), spec.start)
    buffer = int(min(spec.steps + spec.n_envs, spec.buffer_bytes // _per_transition_bytes(env.observation_space)))
    if resumed:
        model = SAC.load(ckpt / "model.zip", env=env, device="cpu")
        if model.gamma != spec.gamma:  # a resume runs on this spec: its discount too
            say(f"discount {model.gamma} -> {spec.gamma}")
            model.gamma = spec.gamma
        if model.gradient_steps != spec.gradient_steps:  # and its update rate
            say(f"gradient steps {model.gradient_steps} -> {spec.gradient_steps}")
            model.gradient_steps = spec.gradient_steps
        if (ckpt / "replay.pkl").exists():
            model.load_replay_buffer(ckpt / "replay.pkl")
        env.seed(spec.seed + int(model.num_timesteps))
        say(f"resumed at step {model.num_timesteps}")
    else:
        model = SAC(SetCoverSACPolicy, env, policy_kwargs={"privileged_critic": spec.privileged_critic,
                                                           "gain_predictor": spec.gain_predictor},
                    learning_rate=spec.learning_rate, buffer_size=buffer,
                    learning_starts=spec.learning_starts, batch_size=spec.batch_size, tau=spec.tau,
                    gamma=spec.gamma, train_freq=1, gradient_steps=spec.gradient_steps, ent_coef=spec.ent_coef,
                    seed=spec.seed, device="cpu", verbose=0)
    if not resumed and spec.gain_predictor:
        info = fit_gain_predictor(model, worlds, spec, say)
        (out / "gain_predictor.json").write_text(json.dumps(info, indent=2) + "\n")
    if not resumed and spec.demo_episodes > 0:
        info = warm_start(model, worlds, spec, say)
        (out / "warm_start.json").write_text(json.dumps(info, indent=2) + "\n")
    prev = out / "progress.csv"
    if prev.exists():
        prev.rename(out / f"progress-until-{model.num_timesteps}.csv")
    model.set_logger(configure(str(out), ["csv"]))
    curve_path = out / "curve.csv"
    new_curve = not curve_path.exists()
    curve_f = curve_path.open("a", newline="")
    curve = csv.writer(curve_f)
    if new_curve:
        curve.writerow(["steps", "wall_s", "ep_return", "ep_coverage", "eval_coverage", "eval_path_m"])
    t_start = time.perf_counter()
    wall0 = 0.0
    if (out / "wall.json").exists():
        wall0 = float(json.loads((out / "wall.json").read_text()).get("wall_s", 0.0))

    class Callback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last_ckpt = model.num_timesteps
            self.last_log = model.num_timesteps
            self.last_eval = model.num_timesteps
            self.covs: list[float] = []

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "coverage" in info:
                    self.covs.append(info["coverage"])
            n = self.num_timesteps
            if n - self.last_log >= 10_000:
                self.last_log = n
                buf = self.model.ep_info_buffer
                ret = float(np.mean([e["r"] for e in buf])) if buf else float("nan")
                cov = float(np.mean(self.covs[-200:])) if self.covs else float("nan")
                ev, evp = "", ""
                if eval_every and eval_worlds and n - self.last_eval >= eval_every:
                    self.last_eval = n
                    r = evaluate_policy(self.model.policy, eval_worlds, spec.path_weight, spec.budget_views,
                                        aim=spec.aim, nudge=spec.nudge, snap=spec.snap, noise=spec.noise(),
                                        start=spec.start)
                    ev, evp = round(r["coverage"], 4), round(r["path_m"], 1)
                wall = wall0 + time.perf_counter() - t_start
                curve.writerow([n, round(wall, 1), round(ret, 4), round(cov, 4), ev, evp])
                curve_f.flush()
                (out / "wall.json").write_text(json.dumps({"wall_s": wall}))
                say(f"step {n}: ep_return {ret:.3f} coverage {cov:.3f} {'eval ' + str(ev) if ev != '' else ''}")
            if n - self.last_ckpt >= spec.checkpoint_every:
                self.last_ckpt = n
                save_checkpoint(self.model, ckpt)
                save_setcover_policy(self.model, spec, out)
            return True

    remaining = max(0, spec.steps - model.num_timesteps)
    t0 = time.perf_counter()
    if remaining:
        model.learn(remaining, callback=Callback(), reset_num_timesteps=False, log_interval=10)
    wall = time.perf_counter() - t0
    curve_f.close()
    save_checkpoint(model, ckpt)
    result = {"steps": int(model.num_timesteps), "wall_s": round(wall, 1),
              "steps_per_s": round(remaining / wall, 1) if wall > 0 and remaining else None}
    save_setcover_policy(model, spec, out, {"result": result})
    return result


def actor_predictor(model: Any) -> Any:
    """The frozen GainPredictor inside the actor of an SB3 SAC model or policy (None: the actor reads none)."""
    return getattr(getattr(getattr(model, "actor", None), "features_extractor", None), "predictor", None)


def fit_gain_predictor(model: Any, worlds: Sequence[sc.World], spec: SetCoverSpec,
                       say: Callable[[str], Any]) -> dict:
    """Fits a GainPredictor on greedy and ε-greedy missions over the training worlds (``gain_predictor``) and
    puts its weights into every network of ``model`` that reads one (the actor; a symmetric critic too)."""
    from planner.policy.gain_predictor import fit_predictor, rollout_samples

    t0 = time.perf_counter()
    samples = rollout_samples(worlds, spec.seed, spec.aim, spec.nudge, spec.start, spec.noise())
    say(f"gain predictor: {len(samples['maps'])} decisions from {len(worlds)} worlds")
    net, info = fit_predictor(samples, spec.predictor_epochs, spec.seed, say=say)
    for module in (model.actor, model.critic, model.critic_target):
        fe = getattr(module, "features_extractor", None)
        if getattr(fe, "predictor", None) is not None:
            fe.predictor.load_state_dict(net.state_dict())
    info["wall_s"] = round(time.perf_counter() - t0, 1)
    return info


def warm_start(model: Any, worlds: Sequence[sc.World], spec: SetCoverSpec, say: Callable[[str], Any]) -> dict:
    """Demonstrations of the model-based rule (``greedy_actions``: gain + frontier − travel on the env's maps)
    into the replay buffer, and ``bc_updates`` actor steps fitting their actions (MSE of the squashed mean):
    SAC then starts from the rule instead of from uniform noise (100k steps of SAC from scratch on two shared
    cores had not moved its mean action)."""
    env = SetCoverVecEnv(worlds, spec.n_envs, spec.seed + 7919, spec.path_weight, spec.budget_views,
                         spec.reward_scale, spec.aim, spec.nudge, spec.reward, spec.snap, spec.noise(),
                         spec.start)
    obs = env.reset()
    keep: dict[str, list] = {"maps": [], "state": [], "action": []}
    episodes = 0
    rets = []
    predictor = actor_predictor(model)
    while episodes < spec.demo_episodes * spec.n_envs:
        if predictor is None:
            act = sc.greedy_actions(env.batch)
        else:  # the rule on what the actor reads: its own scores and the predicted true gain
            from planner.policy.gain_predictor import mixed_greedy_actions

            act = mixed_greedy_actions(env.batch, predictor)
        keep["maps"].append(obs["maps"])
        keep["state"].append(obs["state"])
        keep["action"].append(act)
        nxt, r, done, infos = env.step(act)
        real_next = {k: v.copy() for k, v in nxt.items()}
        for i in np.flatnonzero(done):
            for k in real_next:
                real_next[k][i] = infos[i]["terminal_observation"][k]
            rets.append(infos[i]["episode"]["r"])
        model.replay_buffer.add(obs, real_next, act, r, done, infos)
        obs = nxt
        episodes += int(done.sum())
    maps = torch.as_tensor(np.concatenate(keep["maps"]).astype(np.float32))
    state = torch.as_tensor(np.concatenate(keep["state"]))
    target = torch.as_tensor(np.concatenate(keep["action"]))
    n = len(target)
    actor = model.actor
    gen = torch.Generator().manual_seed(spec.seed)
    losses = []
    actor.set_training_mode(True)
    for _ in range(spec.bc_updates):
        idx = torch.randint(0, n, (256,), generator=gen)
        o = {"maps": maps[idx], "state": state[idx], "truth": torch.zeros(len(idx), sc.N_TRUTH_CHANNELS, sc.GRID_E,
             sc.GRID_A), "truth_state": torch.zeros(len(idx), sc.TRUTH_STATE_DIM)}
        mean, log_std, _ = actor.get_action_dist_params(o)
        # the squashed mean onto the demo's action, and the demo's likelihood (which narrows the policy's
        # spread too: a unit log-std after tanh is as good as uniform noise)
        dist = actor.action_dist.proba_distribution(mean, log_std)
        nll = -dist.log_prob(target[idx].clamp(-0.98, 0.98)).mean()
        loss = F.mse_loss(torch.tanh(mean), target[idx]) + 0.01 * nll
        actor.optimizer.zero_grad()
        loss.backward()
        actor.optimizer.step()
        losses.append(float(loss.detach()))
    actor.set_training_mode(False)
    info = {"demo_transitions": int(n), "demo_episodes": episodes, "demo_return": float(np.mean(rets)),
            "bc_updates": spec.bc_updates, "bc_loss_first": float(np.mean(losses[:50])) if losses else None,
            "bc_loss_last": float(np.mean(losses[-50:])) if losses else None}
    say(f"warm start: {info}")
    return info


# ---- evaluation in the env -----------------------------------------------------------------------------------
def actor_observation(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The env's observation as the actor takes it: the privileged keys zeroed (it never reads them)."""
    o = {k: np.asarray(v) for k, v in obs.items()}
    for k in ("truth", "truth_state"):
        o[k] = np.zeros_like(o[k])
    return o


def evaluate_policy(policy: Any | None, worlds: Sequence[sc.World], path_weight: float = 0.02,
                    budget: int | None = None, rule: str = "policy", seed: int = 0, aim: bool = False,
                    nudge: bool = False, snap: int = 0, noise: sc.GainNoise | None = None,
                    start: str = "far", snap_travel: float = 0.0) -> dict:
    """One mission per world and initial azimuth column 0, 12, 24 (deterministic): mean final coverage, AUC
    (mean coverage over the views) and path. ``rule``: policy, greedy (the model-based rule on the env's
    maps) or random; ``aim`` / ``nudge``: each view's look / position as the flown sac's aim / nudge_m choose it;
    ``snap``: the best cell that many rows / columns around the chosen one is flown (``snap_cells``; with
    ``snap_travel``, the nearest of those within that share of the best); ``noise``:
    the actor's and the rule's gain maps as the flown model's (``GainNoise``); ``start``: the first view
    (``SetCoverBatch``)."""
    starts = sc.EVAL_START_COLUMNS
    b = sc.SetCoverBatch(worlds, len(worlds) * len(starts), seed, path_weight, budget, aim, nudge, snap, noise,
                         start, snap_travel)
    for i in range(b.n):
        b.reset(i, world=i // len(starts), init_az=starts[i % len(starts)])
    rng = np.random.default_rng(seed)
    curve = [b.coverage()]
    while not b.done().all():
        if rule == "greedy":
            a = sc.greedy_actions(b)
        elif rule == "random":
            a = rng.uniform(-1, 1, (b.n, 3)).astype(np.float32)
        else:
            o = b.observe()
            o = {k: (v.astype(np.float16) if k in ("maps", "truth") else v) for k, v in o.items()}
            with torch.no_grad():
                a, _ = policy.predict(actor_observation(o), deterministic=True)
        b.step(a)
        curve.append(b.coverage())
    c = np.array(curve)  # (views, missions)
    return {"coverage": float(c[-1].mean()), "auc": float(c.mean()), "path_m": float(b.path.mean()),
            "missions": int(b.n)}


def load_setcover_actor(path: str | Path) -> tuple[Any, dict]:
    """The SetCoverSACPolicy with the actor's weights of ``path`` (policy.pt + policy.json), eval mode."""
    meta = json.loads((Path(path) / "policy.json").read_text())
    policy = SetCoverSACPolicy(half_observation_space(), spaces.Box(-1.0, 1.0, (3,), np.float32),
                               lr_schedule=lambda _: 0.0, optimizer_class=_NoOptimizer,
                               gain_predictor=bool(meta["env"].get("gain_predictor", False)))
    state = torch.load(Path(path) / "policy.pt", map_location="cpu", weights_only=True)
    missing, unexpected = policy.load_state_dict(state, strict=False)
    if unexpected or any(k.startswith("actor.") for k in missing):
        raise ValueError(f"policy.pt in {path} does not fit the set-cover network: missing {missing[:3]}, "
                         f"unexpected {unexpected[:3]}")
    policy.set_training_mode(False)
    return policy, meta

