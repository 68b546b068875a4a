"""One benchmark mission: a planner flies a scene (teleported camera), and its frames are fused and measured.

The sensor renders only what a planner needs: the SAC policy observes RGB (and ``depth=completed`` needs RGB
for perception's completion); every other planner, and the fusion, gets ground-truth depth from a plain ray
cast (no shading), which is several times cheaper than a render.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from conventions.camera import Intrinsics, Viewpoint
from planner.base import Observation, PlanContext, make_planner, travel_m

RGB_PLANNERS = ("sac",)


class Sensor:
    """Renders a viewpoint and returns the depth the mission would fuse (dense, or completed from sparse), with
    optional pose noise on the pose handed to fusion (the planner always gets the commanded viewpoint)."""

    def __init__(self, scene: Any, intr: Intrinsics, depth_mode: str, seed: int, coverage: Any,
                 pose_noise_m: float = 0.0) -> None:
        from flightsim.render import Renderer

        if depth_mode not in ("dense", "completed"):
            raise ValueError(f"depth must be dense or completed, got {depth_mode!r}")
        self.renderer = Renderer(scene, intr)
        self.intr, self.depth_mode, self.coverage = intr, depth_mode, coverage
        if depth_mode == "completed":
            from flightsim.sensors import SparseDepthSensor
            from perception.infer import Perceptor

            self.sparse = SparseDepthSensor(seed=seed)
            self.perceptor = Perceptor(threads=1)
        self.noise = None
        if pose_noise_m > 0:
            from flightsim.sensors import PoseNoise

            self.noise = PoseNoise(pos_sigma_m=pose_noise_m, rot_sigma_deg=pose_noise_m, seed=seed)
        self.cache: dict[tuple, tuple] = {}

    def capture(self, pose: np.ndarray, need_rgb: bool) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        key = (need_rgb, *np.round(pose[:3, :].ravel(), 6))
        if key in self.cache:
            return self.cache[key]
        rgb = None
        if need_rgb or self.depth_mode == "completed":
            f = self.renderer.render(pose)
            rgb, depth = f.rgb, f.depth
            if self.depth_mode == "completed":
                depth = self.perceptor.predict(f.rgb, self.sparse.sample(f.depth), self.intr).depth
        else:
            depth = self.coverage.depth(pose, self.intr)
        fused_pose = self.noise.apply(pose) if self.noise is not None else pose
        out = (rgb, depth.astype(np.float32), fused_pose)
        if len(self.cache) < 400:
            self.cache[key] = out
        return out


def fly(name: str, ctx: PlanContext, sensor: Sensor, seed: int, options: dict, sense: bool = True) -> dict:
    """Runs one planner to its end; decision time is ``observe`` + ``next_view`` per view (rendering excluded).
    ``sense=False`` flies a fixed pattern without capturing frames (its coverage needs only the poses)."""
    p = make_planner(name, ctx, seed=seed, **options)
    need_rgb = name in RGB_PLANNERS
    views: list[Viewpoint] = []
    frames, dec = [], []
    t0 = time.perf_counter()
    init = p.initial_views()
    dec_init = time.perf_counter() - t0

    def take(vp: Viewpoint) -> float:
        pose = ctx.pose(vp)
        if not sense:
            views.append(vp)
            frames.append((None, pose, None, pose))
            return 0.0
        rgb, depth, fused_pose = sensor.capture(pose, need_rgb)
        t = time.perf_counter()
        p.observe(Observation(rgb if rgb is not None else _GREY(depth.shape), depth, pose, vp))
        views.append(vp)
        frames.append((depth, fused_pose, rgb, pose))
        return time.perf_counter() - t

    for vp in init:
        dec_init += take(vp)
    while True:
        t = time.perf_counter()
        vp = p.next_view()
        dt = time.perf_counter() - t
        if vp is None:
            break
        dec.append(dt + take(vp))
    legs = [0.0] + [travel_m(ctx.center, a, b) for a, b in zip(views[:-1], views[1:], strict=True)]
    return {"views": views, "frames": frames, "decision_ms": 1e3 * float(np.mean(dec)) if dec else 0.0,
            "init_ms": 1e3 * dec_init, "legs_m": legs, "path_m": float(sum(legs))}


def _GREY(shape: tuple[int, int]) -> np.ndarray:  # noqa: N802 - a constant image for planners that ignore RGB
    return np.full((*shape, 3), 128, np.uint8)


def fused_metrics(frames: list, bbox: np.ndarray, reference_pts: np.ndarray, intr: Intrinsics,
                  voxel: float) -> dict:
    """TSDF-fuses a mission's depth and measures it against the scene's reference points."""
    from perception.metrics import reconstruction_metrics
    from perception.tsdf import TSDFFusion

    fusion = TSDFFusion(bbox, voxel_size=voxel)
    for depth, pose, rgb, _ in frames:
        fusion.integrate(depth, pose, intr, rgb)
    return reconstruction_metrics(fusion.point_cloud(), None, voxel, n_points=len(reference_pts),
                                  target_bbox=bbox, reference_pts=reference_pts)
