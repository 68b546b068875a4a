"""What the SAC policy observes and how its action becomes a viewpoint (thesis §4.3.1–4.3.2): the moving window
of the last 5 frames and their normalised locations, the action ↔ viewpoint map, and the full-pass count.
One definition for the training environment (planner.env) and the flown planner (planner.planners.sac), so
training and inference see identical observations; it needs neither gymnasium's environment nor the
simulator."""

from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np
from gymnasium import spaces

from conventions.angles import TWO_PI, wrap_angle
from conventions.camera import Viewpoint
from planner.base import PlanContext, travel_m
from planner.policy.memory import MEMORY_DIM, pose_memory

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


def to_frame(rgb: np.ndarray, size: int) -> np.ndarray:
    """Grayscale, area-averaged down to size × size (uint8)."""
    g = rgb if rgb.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_AREA)


class ObservationBuilder:
    """The moving window of the last 5 frames + normalised locations; shared by the env and the SAC planner so
    training and inference see identical observations."""

    def __init__(self, ctx: PlanContext, frame_size: int = 32, action_mode: str = "relative",
                 memory: bool = False) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.ctx, self.frame_size, self.action_mode = ctx, int(frame_size), action_mode
        self.memory = bool(memory)
        self.frames: deque[np.ndarray] = deque(maxlen=N_FRAMES)
        self.views: deque[Viewpoint] = deque(maxlen=N_FRAMES)
        self.history: list[Viewpoint] = []  # every view of the mission, for the memory summary
        self.path_m = 0.0

    def push(self, rgb: np.ndarray, vp: Viewpoint) -> None:
        self.frames.append(to_frame(rgb, self.frame_size))
        self.views.append(vp)
        if self.history:
            self.path_m += travel_m(self.ctx.center, self.history[-1], vp)
        self.history.append(vp)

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
        obs = {"frames": np.stack(frames).astype(np.uint8), "locations": loc}
        if self.memory:
            obs["memory"] = pose_memory(self.ctx, self.history, self.path_m, self.action_mode == "relative")
        return obs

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


def observation_space(frame_size: int, memory: bool = False) -> spaces.Dict:
    d = {"frames": spaces.Box(0, 255, (N_FRAMES, frame_size, frame_size), np.uint8),
         "locations": spaces.Box(-1.0, 1.0, (N_FRAMES, 3), np.float32)}
    if memory:
        d["memory"] = spaces.Box(-1.0, 1.0, (MEMORY_DIM,), np.float32)
    return spaces.Dict(d)
