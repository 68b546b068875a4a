"""Gymnasium environment for appearance-based next-best-view planning (thesis §4.3.1–4.3.2).

The camera is teleported (deterministic transitions, as in the thesis) over the flightsim camera, or over any
``World`` (target box + ``render(pose) -> (rgb, depth)``), and always looks at the target centre.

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
- Start: the BoV is initialised from 5 views 5° apart in azimuth and 2° in elevation at a random place.
- End: ``terminated`` after one full pass around the target — every one of the BoV's azimuth ranges (8 sectors
  of 45°) has been viewed — ``truncated`` at the view budget (initial views included; the budget is not in the
  observation, so it is a time limit and SAC bootstraps through it). A pass is counted by sectors, not by the
  net azimuth swept: with the swept-angle rule a policy making three 120° jumps "completes a pass" having
  seen three sides, and in our first training runs SAC learnt exactly that (episodes shrank to ~6 views).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from conventions.camera import Intrinsics, Viewpoint, backproject
from conventions.envelope import DEFAULT as DEFAULT_ENVELOPE
from conventions.envelope import Envelope
from conventions.envelope import envelope as envelope_of
from planner.base import TWO_PI, PlanContext, bov_initial_views, travel_m, wrap_angle

N_FRAMES = 5
ACTION_MODES = ("relative", "absolute")
PASS_SECTORS = 8


class PassTracker:
    """One full pass around the target = every azimuth sector (the BoV's ranges) has been viewed."""

    def __init__(self, sectors: int = PASS_SECTORS) -> None:
        self.sectors = int(sectors)
        self.seen: set[int] = set()

    def add(self, vp: Viewpoint) -> None:
        self.seen.add(min(int((vp.azimuth % TWO_PI) // (TWO_PI / self.sectors)), self.sectors - 1))

    @property
    def complete(self) -> bool:
        return len(self.seen) >= self.sectors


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


def scene_shell(world: Any, intrinsics: Intrinsics, budget_views: int | None = None,
                envelope: Envelope | str | dict | None = None) -> PlanContext:
    """The planning context of a world or flightsim Scene in a mission envelope (default: the service's):
    the envelope's radii rule about the target box, centred on the target centre."""
    return PlanContext.from_bbox(world.target_bbox, intrinsics, center=world.target_center,
                                 envelope=envelope, budget_views=budget_views)


def to_frame(rgb: np.ndarray, size: int) -> np.ndarray:
    """Grayscale, area-averaged down to size × size (uint8)."""
    g = rgb if rgb.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_AREA)


class ObservationBuilder:
    """The moving window of the last 5 frames + normalised locations; shared by the env and the SAC planner so
    training and inference see identical observations."""

    def __init__(self, ctx: PlanContext, frame_size: int = 32, action_mode: str = "relative") -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.ctx, self.frame_size, self.action_mode = ctx, int(frame_size), action_mode
        self.frames: deque[np.ndarray] = deque(maxlen=N_FRAMES)
        self.views: deque[Viewpoint] = deque(maxlen=N_FRAMES)

    def push(self, rgb: np.ndarray, vp: Viewpoint) -> None:
        self.frames.append(to_frame(rgb, self.frame_size))
        self.views.append(vp)

    def _norm(self, vp: Viewpoint, az_ref: float) -> list[float]:
        c = self.ctx
        r_lo = c.r_inner(vp.azimuth, vp.elevation)
        r = 2.0 * (vp.r - r_lo) / max(c.r_max - r_lo, 1e-9) - 1.0
        el = 2.0 * (vp.elevation - c.el_min) / max(c.el_max - c.el_min, 1e-9) - 1.0
        if self.action_mode == "relative":
            az = wrap_angle(vp.azimuth - az_ref) / math.pi
        else:
            az = (vp.azimuth % TWO_PI) / math.pi - 1.0
        return [r, az, el]

    def observation(self) -> dict[str, np.ndarray]:
        if not self.frames:
            raise RuntimeError("no frame observed yet")
        frames = list(self.frames)
        views = list(self.views)
        while len(frames) < N_FRAMES:  # pad at the front with the oldest frame until the window is full
            frames.insert(0, frames[0])
            views.insert(0, views[0])
        az_ref = views[-1].azimuth
        loc = np.clip(np.array([self._norm(v, az_ref) for v in views], dtype=np.float32), -1.0, 1.0)
        return {"frames": np.stack(frames).astype(np.uint8), "locations": loc}

    def action_to_viewpoint(self, action: np.ndarray) -> Viewpoint:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        c = self.ctx
        el = c.el_min + 0.5 * (a[2] + 1.0) * (c.el_max - c.el_min)
        if self.action_mode == "relative":
            if not self.views:
                raise RuntimeError("a relative action needs a current view")
            az = self.views[-1].azimuth + a[1] * math.pi
        else:
            az = a[1] * math.pi + math.pi
        r_lo = c.r_inner(az, el)  # a₀ = −1 is as close as the envelope allows in that direction
        r = r_lo + 0.5 * (a[0] + 1.0) * (c.r_max - r_lo)
        return c.clamp(Viewpoint(float(r), float(az), float(el)))

    def viewpoint_to_action(self, vp: Viewpoint) -> np.ndarray:
        """Inverse of ``action_to_viewpoint`` (for tests and for seeding demonstrations)."""
        c = self.ctx
        r_lo = c.r_inner(vp.azimuth, vp.elevation)
        a0 = 2.0 * (vp.r - r_lo) / max(c.r_max - r_lo, 1e-9) - 1.0
        a2 = 2.0 * (vp.elevation - c.el_min) / max(c.el_max - c.el_min, 1e-9) - 1.0
        if self.action_mode == "relative":
            a1 = wrap_angle(vp.azimuth - self.views[-1].azimuth) / math.pi
        else:
            a1 = (vp.azimuth % TWO_PI) / math.pi - 1.0
        return np.clip(np.array([a0, a1, a2], dtype=np.float32), -1.0, 1.0)


def observation_space(frame_size: int) -> spaces.Dict:
    return spaces.Dict({
        "frames": spaces.Box(0, 255, (N_FRAMES, frame_size, frame_size), np.uint8),
        "locations": spaces.Box(-1.0, 1.0, (N_FRAMES, 3), np.float32),
    })


WorldFactory = Callable[[str, int, Intrinsics], World]


REWARDS = ("bov", "surface")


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
    episode), ``budget_views`` (15, initial views included), ``frame_size`` (32), ``render_size`` ((160, 120):
    the BoV's SIFT runs on these, a quarter of the mission camera's pixels, to keep training fast),
    ``bov`` (BagOfViews kwargs; training default words=50 and a 1000-descriptor reservoir per range),
    ``action_mode``, ``path_weight``, ``reward`` ("bov": eq. 4.23; "surface": newly seen target surface),
    ``world_factory`` (name, seed, intrinsics) → World."""

    metadata = {"render_modes": []}

    def __init__(self, scenes: Sequence[str | Path] = ("tavern",), variants: Sequence[int] = (0,),
                 budget_views: int | None = None, frame_size: int = 32, render_size: tuple[int, int] = (160, 120),
                 hfov_deg: float = 70.0, bov: dict | None = None, action_mode: str = "relative",
                 path_weight: float = 0.0, world_factory: WorldFactory | None = None,
                 max_cached_worlds: int = 8, reward: str = "bov",
                 envelope: Envelope | str | dict | None = None) -> None:
        super().__init__()
        if not scenes:
            raise ValueError("need at least one scene")
        self.envelope = DEFAULT_ENVELOPE if envelope is None else envelope_of(envelope)
        budget_views = self.envelope.budget_views if budget_views is None else int(budget_views)
        if budget_views <= self.envelope.n_initial:
            raise ValueError(f"budget_views must exceed the envelope's {self.envelope.n_initial} initial views")
        self.scenes = [str(s) for s in scenes]
        self.variants = [int(v) for v in variants]
        self.budget_views = int(budget_views)
        self.frame_size = int(frame_size)
        self.intrinsics = Intrinsics.from_hfov(int(render_size[0]), int(render_size[1]), hfov_deg)
        self.bov_kwargs = {"n_ranges": 8, "words": 50, "extractor": "sift", "max_descriptors_per_range": 1000,
                           **(bov or {})}
        self.action_mode = action_mode
        self.path_weight = float(path_weight)
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; choose one of {', '.join(REWARDS)}")
        self.reward_kind = reward
        self.world_factory = world_factory or FlightsimWorld
        self.max_cached_worlds = int(max_cached_worlds)
        self._worlds: dict[tuple[str, int], World] = {}
        self.observation_space = observation_space(self.frame_size)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.world: World | None = None
        self.ctx: PlanContext | None = None
        self.builder: ObservationBuilder | None = None

    # ---- world ---------------------------------------------------------------------------------------------
    def _world(self, name: str, variant: int) -> World:
        key = (name, variant)
        if key not in self._worlds:
            if len(self._worlds) >= self.max_cached_worlds:
                self._worlds.pop(next(iter(self._worlds)))
            self._worlds[key] = self.world_factory(name, variant, self.intrinsics)
        return self._worlds[key]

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
        from planner.bov import BagOfViews  # sklearn/cv2 heavy; paid only when an episode starts

        self.bov = BagOfViews(seed=int(self.np_random.integers(2**31 - 1)), **self.bov_kwargs)
        self.builder = ObservationBuilder(self.ctx, self.frame_size, self.action_mode)
        self.views: list[Viewpoint] = []
        self.rewards: list[float] = []
        self.swept = 0.0
        self.path_m = 0.0
        self.passes = PassTracker(int(self.bov_kwargs.get("n_ranges", PASS_SECTORS)))
        self.surface = SurfaceTracker(np.asarray(self.world.target_bbox, dtype=np.float64), self.intrinsics,
                                      n_initial=self.envelope.n_initial)
        for vp in bov_initial_views(self.ctx, self.np_random):
            self.passes.add(vp)
            rgb, depth, pose = self._capture(vp)
            self.surface.add(depth, pose)
            self.bov.update(rgb, vp, force=True)
            self.builder.push(rgb, vp)
            self.views.append(vp)
        return self.builder.observation(), {"scene": name, "variant": variant,
                                            "views": np.array([v.as_array() for v in self.views])}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        if self.builder is None:
            raise RuntimeError("call reset() before step()")
        vp = self.builder.action_to_viewpoint(action)
        prev = self.views[-1]
        rgb, depth, pose = self._capture(vp)
        upd = self.bov.update(rgb, vp)
        new_voxels = self.surface.add(depth, pose)
        leg = travel_m(self.ctx.center, prev, vp)
        self.path_m += leg
        reward = upd.reward if self.reward_kind == "bov" else 100.0 * new_voxels / max(1, self.surface.initial)
        if self.path_weight > 0:
            reward -= self.path_weight * leg / (math.pi * 0.5 * (self.ctx.r_min + self.ctx.r_max))
        self.swept += wrap_angle(vp.azimuth - prev.azimuth)
        self.passes.add(vp)
        self.builder.push(rgb, vp)
        self.views.append(vp)
        self.rewards.append(float(reward))
        terminated = self.passes.complete
        truncated = not terminated and len(self.views) >= self.budget_views
        # plain values only (no timings) so equal seeds give equal infos, as check_env demands
        info = {"viewpoint": vp.as_array(), "bov_reward": upd.reward, "bov_accepted": upd.accepted,
                "range_id": upd.range_id, "n_features": upd.n_features, "path_m": self.path_m,
                "swept": self.swept, "sectors_seen": len(self.passes.seen), "new_surface_voxels": new_voxels,
                "depth": depth, "pose": pose,
                "rgb": rgb}
        return self.builder.observation(), float(reward), bool(terminated), bool(truncated), info


class BoxWorld:
    """A textured box on a ground plane, ray-cast with Open3D: a stand-in world for tests and smoke runs that
    need no flightsim scene (the checker texture gives SIFT something to find)."""

    def __init__(self, size: tuple[float, float, float] = (10.0, 8.0, 8.0), intrinsics: Intrinsics | None = None,
                 seed: int = 0) -> None:
        import open3d as o3d

        self.intrinsics = intrinsics or Intrinsics.from_hfov()
        sx, sy, sz = size
        self.target_bbox = np.array([[-sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, sz]])
        self.target_center = self.target_bbox.mean(axis=0)
        box = o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, 0.0))
        ground = o3d.geometry.TriangleMesh.create_box(400.0, 400.0, 0.1).translate((-200.0, -200.0, -0.1))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ground))
        self._phase = np.random.default_rng(seed).uniform(0, 6.28, 3)

    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import open3d as o3d

        i = self.intrinsics
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(i.K), o3d.core.Tensor(np.linalg.inv(pose)), i.width, i.height)
        ans = self._scene.cast_rays(rays)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        r = rays.numpy()
        p = r[..., :3] + r[..., 3:] * np.where(hit, t, 0)[..., None]
        n = np.abs(ans["primitive_normals"].numpy())
        # face-aligned checker of varying scale + shading by normal: distinct, SIFT-friendly appearance
        c = (np.floor(p[..., 0] * 1.3 + self._phase[0]) + np.floor(p[..., 1] * 0.9 + self._phase[1])
             + np.floor(p[..., 2] * 1.7 + self._phase[2])) % 2
        g = (60 + 120 * c + 60 * np.sin(p[..., 0] * 0.7 + p[..., 2] * 1.1)) * (0.5 + 0.5 * n.max(axis=-1))
        g = np.where(hit, g, 200.0)
        rgb = np.stack([g, 0.9 * g + 20 * n[..., 0], 0.8 * g + 30 * n[..., 2]], axis=-1)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        return np.clip(rgb, 0, 255).astype(np.uint8), depth


def box_world_factory(name: str, seed: int, intrinsics: Intrinsics) -> World:
    """``world_factory`` for ViewPlanningEnv building BoxWorlds (``name`` "box" or "box:SX,SY,SZ")."""
    size = (10.0, 8.0, 8.0)
    if ":" in name:
        size = tuple(float(x) for x in name.split(":", 1)[1].split(","))
    return BoxWorld(size, intrinsics, seed)
