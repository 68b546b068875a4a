"""Gymnasium environment for appearance-based next-best-view planning (thesis §4.3.1–4.3.2).

The camera is teleported (deterministic transitions, as in the thesis) over the flightsim camera, or over any
``World`` (target box + ``render(pose) -> (rgb, depth)``), and looks where the mission envelope says (the
target centre in the thesis envelope).

- Observation: ``frames`` = the last 5 grayscale frames down-sampled to ``frame_size``² (uint8), ``locations``
  = their (r, azimuth, elevation) normalised to [−1, 1] over the shell.
- Action ∈ [−1, 1]³ → the next viewpoint, rescaled to the shell: radius over [r_min, r_max], elevation over
  [5°, 80°], azimuth over the full circle. ``action_mode="absolute"`` (the thesis's wording) maps a₁ to
  azimuth a₁·π + π; ``"relative"`` maps it to the current azimuth + a₁·π. Both reach every viewpoint; the
  relative form is the same action set in a frame that turns with the camera, so a policy does not depend on
  where the scene's azimuth zero happens to lie (locations are then also given relative to the newest view's
  azimuth). The shipped policies use ``relative`` (docs/planner.md says why).
- Reward: the BoV reward of eq. 4.23 for the new view (``BagOfViews.update``), plus, only when
  ``path_weight`` > 0 (default 0: the thesis reward), −path_weight × travel / half an orbit.
  ``reward="surface"`` replaces the BoV term by the target surface newly seen: 100 × the voxels of the target
  box (64 along its longest side) hit by the view's depth for the first time in the episode, over those the
  5 initial views hit. With SIFT the BoV reward is ≈ +49 for a range's first view and −1 otherwise, so it
  counts ranges visited, which random actions already maximise (docs/planner.md).
  ``reward="coverage"`` (privileged, training only) pays 100 × the share of the target's ground-truth
  surface samples newly covered (planner.policy.coverage: frustum, occlusion by ray casting, incidence and,
  in the inspection envelope, the 5 cm/px range), no BoV or SIFT at all: the policy still observes only
  frames and view locations.
- ``memory=True`` adds ``memory``: a summary of every view flown so far (planner.policy.memory), so the policy
  can know what the first views covered; ``termination="budget"`` lets only the budget end an episode.
- Start: the envelope's initial views (conventions.envelope; the thesis's: 5 views 5° apart in azimuth and
  2° in elevation at a random place; the inspection envelope spreads 4 round the target).
- End: ``terminated`` after one full pass around the target — every one of the BoV's azimuth ranges (8 sectors
  of 45°) has been viewed — ``truncated`` at the view budget (initial views included; the budget is not in the
  observation, so it is a time limit and SAC bootstraps through it). A pass is counted by sectors, not by the
  net azimuth swept: with the swept-angle rule a policy making three 120° jumps "completes a pass" having
  seen three sides, and in our first training runs SAC learnt exactly that (episodes shrank to ~6 views).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from conventions.camera import Intrinsics, Viewpoint, backproject
from conventions.envelope import DEFAULT as DEFAULT_ENVELOPE
from conventions.envelope import Envelope
from conventions.envelope import envelope as envelope_of
from planner.base import PlanContext, bov_initial_views, travel_m, wrap_angle
from planner.policy.coverage import CoverageRule, CoverageTracker, SurfaceSamples, world_meshes
from planner.policy.observation import (
    N_FRAMES,
    PASS_SECTORS,
    ObservationBuilder,
    PassTracker,
    observation_space,
)
from planner.policy.worlds import BoxWorld, box_world_factory, scene_shell  # noqa: F401 - re-exported


class World(Protocol):
    target_bbox: np.ndarray
    target_center: np.ndarray

    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class FlightsimWorld:
    """A flightsim scene behind its renderer (imported lazily: planner code at mission time never needs it)."""

    name: str
    seed: int
    intrinsics: Intrinsics

    def __post_init__(self) -> None:
        from flightsim.render import Renderer
        from flightsim.scenes import load_scene

        self.scene = load_scene(self.name, self.seed)
        self.renderer = Renderer(self.scene, self.intrinsics)
        self.target_bbox = np.asarray(self.scene.target_bbox, dtype=np.float64)
        self.target_center = np.asarray(self.scene.target_center, dtype=np.float64)

    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.renderer.render(pose)
        return f.rgb, f.depth


WorldFactory = Callable[[str, int, Intrinsics], World]


REWARDS = ("bov", "surface", "coverage")
TERMINATIONS = ("pass", "budget")


class SurfaceTracker:
    """Target-box voxels hit by depth so far in an episode (a set of voxel indices: the reward needs only
    "seen before or not", which a TSDF would answer at many times the cost)."""

    def __init__(self, bbox: np.ndarray, intr: Intrinsics, cells: int = 64, n_initial: int = N_FRAMES) -> None:
        self.lo, hi = bbox[0], bbox[1]
        self.size = float(np.max(hi - self.lo)) / cells
        self.dims = np.maximum(1, np.ceil((hi - self.lo) / self.size)).astype(np.int64)
        self.intr = intr
        self.seen: set[int] = set()
        self.initial = 0  # voxels after the initial views: the reward's scale
        self.n_initial = int(n_initial)
        self._views = 0

    def add(self, depth: np.ndarray, pose: np.ndarray) -> int:
        """Marks the voxels this view's depth hits; returns how many were new."""
        pts = backproject(depth, self.intr, pose)
        idx = np.floor((pts - self.lo) / self.size).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.dims), axis=1)
        flat = np.unique(np.ravel_multi_index(idx[inside].T, self.dims)) if inside.any() else np.zeros(0, np.int64)
        before = len(self.seen)
        self.seen.update(flat.tolist())
        self._views += 1
        if self._views <= self.n_initial:
            self.initial = len(self.seen)
        return len(self.seen) - before


class ViewPlanningEnv(gym.Env):
    """Options: ``scenes`` (names of flightsim scenes or mesh paths), ``variants`` (scene seeds drawn from, per
    episode), ``envelope`` (conventions.envelope; default the service's), ``budget_views`` (default the
    envelope's, initial views included), ``frame_size`` (32), ``render_size`` ((160, 120): the BoV's SIFT runs
    on these; the coverage reward needs only the 32² frames, so (48, 36) suffices there), ``bov`` (BagOfViews
    kwargs), ``action_mode``, ``path_weight``, ``reward`` ("bov": eq. 4.23; "surface": depth-hit voxels;
    "coverage": ground-truth surface samples newly covered, planner.policy.coverage), ``memory`` (add the
    mission-memory vector to the observation), ``termination`` ("pass": the thesis's one pass round the target;
    "budget": only the budget ends an episode, and with ``memory`` it is observable, so it is a true end),
    ``samples`` (surface samples per world), ``world_factory`` (name, seed, intrinsics) → World."""

    metadata = {"render_modes": []}

    def __init__(self, scenes: Sequence[str | Path] = ("tavern",), variants: Sequence[int] = (0,),
                 budget_views: int | None = None, frame_size: int = 32, render_size: tuple[int, int] = (160, 120),
                 hfov_deg: float = 70.0, bov: dict | None = None, action_mode: str = "relative",
                 path_weight: float = 0.0, world_factory: WorldFactory | None = None,
                 max_cached_worlds: int = 8, reward: str = "bov",
                 envelope: Envelope | str | dict | None = None, memory: bool = False,
                 termination: str = "pass", samples: int = 2000) -> None:
        super().__init__()
        if not scenes:
            raise ValueError("need at least one scene")
        self.envelope = DEFAULT_ENVELOPE if envelope is None else envelope_of(envelope)
        budget_views = self.envelope.budget_views if budget_views is None else int(budget_views)
        if budget_views <= self.envelope.n_initial:
            raise ValueError(f"budget_views must exceed the envelope's {self.envelope.n_initial} initial views")
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; choose one of {', '.join(REWARDS)}")
        if termination not in TERMINATIONS:
            raise ValueError(f"unknown termination {termination!r}; choose one of {', '.join(TERMINATIONS)}")
        self.scenes = [str(s) for s in scenes]
        self.variants = [int(v) for v in variants]
        self.budget_views = int(budget_views)
        self.frame_size = int(frame_size)
        self.intrinsics = Intrinsics.from_hfov(int(render_size[0]), int(render_size[1]), hfov_deg)
        self.bov_kwargs = {"n_ranges": 8, "words": 50, "extractor": "sift", "max_descriptors_per_range": 1000,
                           **(bov or {})}
        self.action_mode = action_mode
        self.path_weight = float(path_weight)
        self.reward_kind = reward
        self.memory, self.termination, self.n_samples = bool(memory), termination, int(samples)
        self.rule = CoverageRule.for_envelope(self.envelope)
        self.world_factory = world_factory or FlightsimWorld
        self.max_cached_worlds = int(max_cached_worlds)
        self._worlds: dict[tuple[str, int], World] = {}
        self._samples: dict[tuple[str, int], SurfaceSamples] = {}
        self.observation_space = observation_space(self.frame_size, self.memory)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.world: World | None = None
        self.ctx: PlanContext | None = None
        self.builder: ObservationBuilder | None = None

    # ---- world ---------------------------------------------------------------------------------------------
    def _world(self, name: str, variant: int) -> World:
        key = (name, variant)
        if key not in self._worlds:
            if len(self._worlds) >= self.max_cached_worlds:
                old = next(iter(self._worlds))
                self._worlds.pop(old)
                self._samples.pop(old, None)
            self._worlds[key] = self.world_factory(name, variant, self.intrinsics)
        return self._worlds[key]

    def surface_samples(self, name: str, variant: int) -> SurfaceSamples:
        """The world's ground-truth surface samples (built once per world: the reward's precomputed part)."""
        key = (name, variant)
        if key not in self._samples:
            target, scene = world_meshes(self._world(name, variant))
            self._samples[key] = SurfaceSamples(target, scene, self.n_samples, seed=variant, rule=self.rule)
        return self._samples[key]

    def _capture(self, vp: Viewpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose = self.ctx.pose(vp)
        rgb, depth = self.world.render(pose)
        return rgb, depth, pose

    # ---- gym API -------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict]:
        super().reset(seed=seed)
        options = options or {}
        name = str(options.get("scene", self.scenes[int(self.np_random.integers(len(self.scenes)))]))
        variant = int(options.get("variant", self.variants[int(self.np_random.integers(len(self.variants)))]))
        self.world = self._world(name, variant)
        self.scene_name, self.variant = name, variant
        self.ctx = scene_shell(self.world, self.intrinsics, self.budget_views, self.envelope)
        self.bov = None
        if self.reward_kind == "bov":
            from planner.bov import BagOfViews  # sklearn/cv2 heavy; paid only when the BoV shapes the reward

            self.bov = BagOfViews(seed=int(self.np_random.integers(2**31 - 1)), **self.bov_kwargs)
        self.builder = ObservationBuilder(self.ctx, self.frame_size, self.action_mode, self.memory)
        self.views: list[Viewpoint] = []
        self.rewards: list[float] = []
        self.swept = 0.0
        self.path_m = 0.0
        self.passes = PassTracker(int(self.bov_kwargs.get("n_ranges", PASS_SECTORS)))
        self.surface = SurfaceTracker(np.asarray(self.world.target_bbox, dtype=np.float64), self.intrinsics,
                                      n_initial=self.envelope.n_initial) if self.reward_kind == "surface" else None
        self.coverage = CoverageTracker(self.surface_samples(name, variant), self.intrinsics, self.rule)
        for vp in bov_initial_views(self.ctx, self.np_random):
            self.passes.add(vp)
            rgb, depth, pose = self._capture(vp)
            if self.surface is not None:
                self.surface.add(depth, pose)
            if self.bov is not None:
                self.bov.update(rgb, vp, force=True)
            self.coverage.add(pose)
            self.builder.push(rgb, vp)
            self.views.append(vp)
        return self.builder.observation(), {"scene": name, "variant": variant, "coverage": self.coverage.coverage,
                                            "views": np.array([v.as_array() for v in self.views])}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        if self.builder is None:
            raise RuntimeError("call reset() before step()")
        vp = self.builder.action_to_viewpoint(action)
        prev = self.views[-1]
        rgb, depth, pose = self._capture(vp)
        upd = self.bov.update(rgb, vp) if self.bov is not None else None
        new_voxels = self.surface.add(depth, pose) if self.surface is not None else 0
        new_cov = self.coverage.add(pose)
        leg = travel_m(self.ctx.center, prev, vp)
        self.path_m += leg
        if self.reward_kind == "bov":
            reward = upd.reward
        elif self.reward_kind == "surface":
            reward = 100.0 * new_voxels / max(1, self.surface.initial)
        else:
            reward = 100.0 * new_cov
        if self.path_weight > 0:
            reward -= self.path_weight * leg / (math.pi * 0.5 * (self.ctx.r_min + self.ctx.r_max))
        self.swept += wrap_angle(vp.azimuth - prev.azimuth)
        self.passes.add(vp)
        self.builder.push(rgb, vp)
        self.views.append(vp)
        self.rewards.append(float(reward))
        at_budget = len(self.views) >= self.budget_views
        if self.termination == "pass":
            terminated = self.passes.complete
            truncated = not terminated and at_budget
        else:  # the budget is the mission's end; observable through the memory's budget share
            terminated, truncated = (at_budget, False) if self.memory else (False, at_budget)
        # plain values only (no timings) so equal seeds give equal infos, as check_env demands
        info = {"viewpoint": vp.as_array(), "bov_reward": upd.reward if upd else 0.0,
                "bov_accepted": upd.accepted if upd else False, "range_id": upd.range_id if upd else -1,
                "n_features": upd.n_features if upd else 0, "path_m": self.path_m,
                "swept": self.swept, "sectors_seen": len(self.passes.seen), "new_surface_voxels": new_voxels,
                "coverage": self.coverage.coverage, "new_coverage": new_cov,
                "depth": depth, "pose": pose, "rgb": rgb}
        return self.builder.observation(), float(reward), bool(terminated), bool(truncated), info
