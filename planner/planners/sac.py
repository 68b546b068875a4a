"""`sac`: the learned appearance-based next-best-view planner (thesis ch. 4) — the service's inference entry.

Given the mission's history (the last 5 frames and their viewpoints), the trained actor proposes the next
viewpoint; it needs no 3D model and no BoV at decision time (the BoV shaped the reward during training).
It flies the BoV initialisation views first (5 views 5° / 2° apart) and stops after one full pass around the
target or at the budget.

Options: ``weights`` ("auto" (default): the first shipped policy trained in the mission's envelope, else
"tavern" (the better thesis-envelope policy on held-out seeds, docs/planner.md), adapted; or "tavern",
"mixed", or a directory holding policy.pt + policy.json),
``deterministic`` (True: the actor's mean action; False samples from the policy, seeded),
``envelope_mismatch`` ("adapt" (default) or "refuse"): what to do when the mission's envelope
(``ctx.envelope``) is not the one the policy was trained in (``policy.json``'s ``env.envelope``; policies
saved before envelopes existed were trained in the thesis envelope). "refuse" raises ValueError naming the
differing fields; "adapt" logs them and lets the policy observe and act in its training frame (elevation band,
radius rule, look-at) over this mission's target, clamping each proposed view into the mission's envelope.

A policy trained in the set-cover env (``uavscan train policy --env setcover``: policy.json's ``env.kind`` is
"setcover") flies on the model-based planner's eyes instead of frames: the planner keeps an ``nbv`` planner's
surface model of the mission's depth (its options pass through: ``range_m``, ``incidence_deg``, ``voxel``,
…; ``range_m`` defaults to the criterion's range at the mission camera, ``depth_stride`` to 2: every other
depth pixel, where ``nbv`` reads every 4th), observes its ``scores()`` as gain
maps (``planner.setcover_env.nbv_grid_scores``) and flies the grid candidate its action selects for the whole
budget, after the first view its training env started from (policy.json's ``env.start``; the ``initial``
option overrides it): "far", one view from the envelope's far radius, or "prior" (``initial`` 0), the
model-based rule's own first pick on the target box's faces. The policy chooses where to fly; where to look
from there is the model's (``aim``, 1): the envelope's own look or one facing a patch of uncovered surface in range, whichever covers
more (``NBVPlanner.aim_from``); ``aim=0`` keeps the envelope's look, as in training. ``nudge_m`` (0: off)
also weighs the views ``nbv`` generates from its model within that distance of the policy's position
(docs/planner.md: 8 m helps where walls face inwards and costs on open structures); a policy trained with
nudged views (``train policy --nudge``: policy.json's ``env.nudge_m``) defaults to its training radius, or its
``flight`` options' (11 m for the inspection policy, trained at 8), and observes each grid cell's gain as the
best of its own and the aimed views within the training radius, as in training. ``snap``
(default: what the policy was trained with, or its ``policy.json`` ``flight`` options — 1 for the inspection
policy; 0: off): the cell flown is the best grid cell (the model's gain + its box prior, as the model-based
rule weighs them) within that many elevation rows and azimuth columns of the one the action selects, never one
chosen before (``planner.setcover_env.snap_cells``): one output of an MLP lands near a good cell of 648 more
often than on it. ``snap_travel`` (0.1 for the inspection policy): of the snap's cells scoring within that share
of the best, the one the shortest leg away.
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from conventions.envelope import Envelope
from planner.base import Observation, PlanContext, Planner, bov_initial_views, travel_m
from planner.policy.observation import N_FRAMES, ObservationBuilder, PassTracker, observation_space

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
SHIPPED = ("tavern", "mixed", "inspection")
AUTO_ORDER = ("tavern", "mixed", "inspection")  # "auto": the first shipped policy trained in the mission's envelope
MISMATCH = ("adapt", "refuse")
log = logging.getLogger(__name__)


def auto_weights(ctx: PlanContext) -> str:
    """The shipped policy trained in the mission's envelope (the budget aside), else ``tavern`` (adapted)."""
    for name in AUTO_ORDER:
        meta = json.loads((WEIGHTS_DIR / name / "policy.json").read_text())
        if not ctx.envelope.differences(Envelope.from_dict(meta["env"].get("envelope"))):
            return name
    return "tavern"


def weights_path(weights: str | Path) -> Path:
    p = WEIGHTS_DIR / str(weights) if str(weights) in SHIPPED else Path(weights)
    if not (p / "policy.pt").is_file() or not (p / "policy.json").is_file():
        raise FileNotFoundError(f"no policy.pt + policy.json in {p} (shipped: {', '.join(SHIPPED)})")
    return p


class _NoOptimizer:
    """What SB3 builds for the actor and critic of a policy that only acts. A torch optimizer's first
    construction imports torch._dynamo (~6 s of CPU on this machine, per process) for nothing here."""

    def __init__(self, params: Any, lr: float = 0.0, **_kw: Any) -> None:
        self.param_groups: list = []


@lru_cache(maxsize=4)
def load_policy(path: str) -> tuple[Any, dict]:
    """The SB3 policy (actor weights loaded, eval mode) and its training metadata; cached. It leaves torch's
    process-wide thread count alone: the service's perception network shares that setting."""
    import torch
    from gymnasium import spaces

    from planner.policy.sb3 import ThesisSACPolicy

    meta = json.loads((Path(path) / "policy.json").read_text())
    env_cfg = meta["env"]
    if env_cfg.get("kind") == "setcover":  # the gain-map actor (planner.policy.setcover_sb3)
        from planner.policy.setcover_sb3 import load_setcover_actor

        return load_setcover_actor(path)
    policy = ThesisSACPolicy(observation_space(int(env_cfg["frame_size"]), bool(env_cfg.get("memory", False))),
                             spaces.Box(-1.0, 1.0, (3,), np.float32), lr_schedule=lambda _: 0.0,
                             optimizer_class=_NoOptimizer)
    state = torch.load(Path(path) / "policy.pt", map_location="cpu", weights_only=True)
    missing, unexpected = policy.load_state_dict(state, strict=False)
    if unexpected or any(k.startswith("actor.") for k in missing):
        raise ValueError(f"policy.pt in {path} does not fit the network: missing {missing[:3]}, "
                         f"unexpected {unexpected[:3]}")
    policy.set_training_mode(False)
    return policy, meta


class SACPlanner(Planner):
    name = "sac"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        self.weights = str(options.get("weights", "auto"))
        if self.weights == "auto":
            self.weights = auto_weights(ctx)
        self.policy, self.meta = load_policy(str(weights_path(self.weights)))
        # the policy's own flight options (policy.json's "flight": what its figures were flown with) under the
        # mission's
        options = {**self.meta.get("flight", {}), **options}
        self.deterministic = bool(options.get("deterministic", True))
        self.aim = bool(int(options.get("aim", 1)))  # where to look at the policy's position: from nbv's model
        # and the model's own views this close to it: by default what the policy was trained with
        self.trained_nudge_m = float(self.meta["env"].get("nudge_m", 0.0))
        self.nudge_m = float(options.get("nudge_m", self.trained_nudge_m))
        # the best cell this many rows / columns around the one the action selects (setcover_env.snap_cells):
        # by default what the policy was trained with
        self.snap = int(options.get("snap", self.meta["env"].get("snap", 0)))
        if self.snap < 0:
            raise ValueError(f"snap must be 0 (off) or a number of grid rows, got {self.snap}")
        # the snap's score: this share of the policy's own gain predictor (its true-gain maps), the rest the
        # rule's gain + prior (0: the rule's alone, as the env's snap weighs)
        self.snap_mix = float(options.get("snap_mix", 0.0))
        if not 0.0 <= self.snap_mix <= 1.0:
            raise ValueError(f"snap_mix must be a share in [0, 1], got {self.snap_mix}")
        # among the snap's cells scoring within this share of its best, the one the shortest leg away (0: off)
        self.snap_travel = float(options.get("snap_travel", 0.0))
        if not 0.0 <= self.snap_travel < 1.0:
            raise ValueError(f"snap_travel must be a share in [0, 1), got {self.snap_travel}")
        # never fly a look again while the aim has another (NBVPlanner.aim_from's avoid; 0: the model may repeat one)
        self.avoid_repeats = bool(int(options.get("avoid_repeats", 1)))
        self.predictor = None  # the policy's own gain predictor, what snap_mix weighs
        if self.snap_mix > 0:
            from planner.policy.setcover_sb3 import actor_predictor

            self.predictor = actor_predictor(self.policy)
            if self.predictor is None:
                raise ValueError(f"snap_mix needs a policy trained with a gain predictor (--gain-predictor); "
                                 f"{self.weights!r} has none")
        self.cells: list[int] = []  # the grid cells chosen so far (a snap never picks one again)
        self.last_scores = None  # the set-cover policy's last decision's GridScores
        env_cfg = self.meta["env"]
        self.setcover = None
        if env_cfg.get("kind") == "setcover":
            self._init_setcover(options)
            return
        self.trained_envelope = Envelope.from_dict(env_cfg.get("envelope"))
        self.envelope_note = self._check_envelope(str(options.get("envelope_mismatch", "adapt")))
        self.memory = bool(env_cfg.get("memory", False))
        self.pass_termination = env_cfg.get("termination", "pass") == "pass"
        self.builder = ObservationBuilder(self.policy_ctx, int(env_cfg["frame_size"]), str(env_cfg["action_mode"]),
                                          self.memory)
        self.passes = PassTracker(int(self.meta["env"].get("bov", {}).get("n_ranges", 8)))
        self.last_action: np.ndarray | None = None

    @property
    def needs_rgb(self) -> bool:
        """The thesis policy reads the frames; the set-cover one reads only the model its depth builds."""
        return self.setcover is None

    @property
    def needs_depth(self) -> bool:
        return self.setcover is not None

    def _init_setcover(self, options: dict) -> None:
        from planner.inspection import CoverageCriterion
        from planner.planners.nbv import NBVPlanner
        from planner.setcover_env import FlightGrid

        nbv_opts = {k: v for k, v in options.items() if k not in ("weights", "deterministic", "envelope_mismatch",
                                                                   "aim", "nudge_m", "snap_mix", "snap_travel",
                                                                   "avoid_repeats")}
        # the training env's episode start (setcover_env.STARTS): one view from the far radius, or none before
        # the first decision, which is then the model-based rule's own pick on the box prior
        nbv_opts.setdefault("initial", 0 if self.meta["env"].get("start", "far") == "prior" else 1)
        if "start_elevation_deg" in self.meta["env"]:  # a far start trained at another elevation than the lowest
            nbv_opts.setdefault("initial_elevation_deg", float(self.meta["env"]["start_elevation_deg"]))
        # the maps are each over their own maximum: 200 samples a term draw them as well as 1 500 (flown AUC on
        # the 11 families' first seeds: 0.721× the oracle at 400, 0.718× at 150), at a seventh of the line of sight
        nbv_opts.setdefault("max_samples", 200)
        nbv_opts.setdefault("max_frontier", 200)
        # the env's maps count every reference sample a view has seen; a model built from every 4th depth pixel
        # leaves gaps between a far view's returns that the maps then show as nothing to see (flown AUC on the
        # validation worlds, bases 3000 / 3300: 0.467 / 0.476 at stride 2 against 0.454 / 0.452 at nbv's 4;
        # nbv itself gains little: 0.453 / 0.473 against 0.455 / 0.467, and decides slower)
        nbv_opts.setdefault("depth_stride", 2)
        # a policy trained with nudged views met up to NUDGE_VIEWS aimed positions a world: 192 from the model
        # rather than nbv's 48 (flown on the 33 benchmark scenes, 10⁶ steps: 0.422 against 0.413 AUC)
        if self.trained_nudge_m > 0:
            nbv_opts.setdefault("aimed_views", 192)
        if self.ctx.envelope.mode != "thesis" and not nbv_opts.get("range_m"):
            nbv_opts["range_m"] = CoverageCriterion(self.ctx.envelope.mode).max_range_m
        self.setcover = NBVPlanner(self.ctx, self.seed, **nbv_opts)
        self.grid = FlightGrid(self.ctx, self.setcover.candidates)
        self.trained_envelope = Envelope.from_dict(self.meta["env"].get("envelope"))
        self.envelope_note = None
        diff = self.ctx.envelope.differences(self.trained_envelope)
        if diff:  # the maps and the grid are the mission's own: only the policy's habits come from elsewhere
            why = f"policy {self.weights!r} was trained in another envelope: {'; '.join(diff)}"
            if str(options.get("envelope_mismatch", "adapt")) == "refuse":
                raise ValueError(why)
            self.envelope_note = why + "; flying it on this mission's candidate grid"
            log.warning(self.envelope_note)
        self.last_action = None

    def _check_envelope(self, mode: str) -> str | None:
        """Sets ``policy_ctx``, the frame the policy observes and acts in; returns the logged reason, if any."""
        if mode not in MISMATCH:
            raise ValueError(f"envelope_mismatch must be one of {MISMATCH}, got {mode!r}")
        self.policy_ctx = self.ctx
        diff = self.ctx.envelope.differences(self.trained_envelope)
        c = self.ctx
        if not diff and (abs(c.el_min - c.envelope.el_min) > 1e-9 or abs(c.el_max - c.envelope.el_max) > 1e-9):
            diff = [f"mission elevation band overridden to {c.el_min:.4f}..{c.el_max:.4f} rad"]
        if not diff:
            return None
        why = f"policy {self.weights!r} was trained in another envelope: {'; '.join(diff)}"
        if mode == "refuse":
            raise ValueError(why)
        te = self.trained_envelope
        r_min, r_max = te.radii(c.target_bbox, c.intrinsics, c.center)
        self.policy_ctx = replace(c, r_min=r_min, r_max=r_max, el_min=te.el_min, el_max=te.el_max, envelope=te)
        note = f"{why}; adapting: the policy acts in its training envelope, views clamped to the mission's"
        log.warning(note)
        return note

    def _initial_views(self) -> list[Viewpoint]:
        if self.setcover is not None:
            return self.setcover._initial_views()
        return bov_initial_views(self.ctx, self.rng)

    def _observe(self, obs: Observation) -> None:
        if self.setcover is not None:
            self.setcover.observe(obs)
            return
        self.builder.push(obs.rgb, obs.viewpoint)

    def _propose_setcover(self) -> Viewpoint | None:
        import torch

        from planner.setcover_env import nbv_grid_scores

        if not self.issued:
            if int(self.setcover.options.get("initial", 1)) == 0:
                # no far view first: the model-based rule's own first pick on the box prior, which covers
                first = self.setcover._propose()
                return first if first is not None else Viewpoint(self.ctx.r_max, 0.0, self.ctx.el_min)
            raise RuntimeError("the SAC planner needs the initial view flown before it can propose")
        scores = nbv_grid_scores(self.setcover, self.grid, self.trained_nudge_m)
        self.last_scores = scores  # what this decision saw (planner.benchmarks.gain_noise compares it)
        obs = self.grid.grid_observation(scores, self.issued, self.path_m, self.budget)
        if not self.deterministic:
            torch.manual_seed(int(self.rng.integers(2**31 - 1)))
        action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        self.last_action = np.asarray(action, dtype=np.float32).reshape(3)
        cell = self.grid.cell(self.last_action, self.issued[-1])
        if self.snap:
            score = None
            if self.snap_mix > 0:
                from planner.policy.gain_predictor import flight_snap_score
                from planner.setcover_env import direction_cell

                _, caz = direction_cell(np.array([self.issued[-1].azimuth]), np.array([self.issued[-1].elevation]))
                score = flight_snap_score(self.predictor, obs, scores, int(caz[0]), self.snap_mix)
            cell = self.grid.snap(cell, scores, self.snap, self.cells, score, self.issued[-1], self.snap_travel)
        self.cells.append(cell)
        vp = self.grid.grid[cell]
        if not self.aim:
            return vp
        return self.setcover.aim_from(vp, self.nudge_m, self.issued if self.avoid_repeats else ())

    def _propose(self) -> Viewpoint | None:
        import torch

        if self.setcover is not None:
            return self._propose_setcover()
        self.passes.seen.clear()  # recount from the issued views: stays right across load_state
        for v in self.issued:
            self.passes.add(v)
        if self.pass_termination and self.passes.complete:
            return None  # one full pass around the target (every azimuth sector seen): the thesis's termination
        if not self.builder.frames:
            raise RuntimeError("the SAC planner needs the initial views observed before it can propose")
        if not self.deterministic:
            torch.manual_seed(int(self.rng.integers(2**31 - 1)))
        action, _ = self.policy.predict(self.builder.observation(), deterministic=self.deterministic)
        self.last_action = np.asarray(action, dtype=np.float32).reshape(3)
        return self.ctx.clamp(self.builder.action_to_viewpoint(self.last_action))

    def _extra_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        if self.setcover is not None:
            meta, arrays = self.setcover._extra_state()
            return {**meta, "sac_cells": list(self.cells)}, arrays
        frames = np.stack(list(self.builder.frames)) if self.builder.frames else np.zeros((0, 1, 1), np.uint8)
        views = np.array([v.as_array() for v in self.builder.views]).reshape(-1, 3)
        history = np.array([v.as_array() for v in self.builder.history]).reshape(-1, 3)
        return {}, {"frames": frames, "views": views, "history": history}

    def _load_extra_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if self.setcover is not None:
            self.setcover._load_extra_state(meta, arrays)
            self.cells = [int(c) for c in meta.get("sac_cells", [])]
            return
        self._check_envelope(str(self.options.get("envelope_mismatch", "adapt")))
        self.builder = ObservationBuilder(self.policy_ctx, self.builder.frame_size, self.builder.action_mode,
                                          self.memory)
        for f, v in zip(arrays["frames"][-N_FRAMES:], arrays["views"][-N_FRAMES:], strict=True):
            self.builder.frames.append(f.astype(np.uint8))
            self.builder.views.append(Viewpoint(*map(float, v)))
        history = [Viewpoint(*map(float, v)) for v in arrays.get("history", arrays["views"])]
        self.builder.history = history
        self.builder.path_m = sum(travel_m(self.policy_ctx.center, a, b)
                                  for a, b in zip(history[:-1], history[1:], strict=True))

