"""One benchmark mission: a planner flies a scene (teleported camera), and its frames are fused and measured.

The sensor renders only what a planner needs: the SAC policy observes RGB (and ``depth=completed`` needs RGB
for perception's completion); only ``ig`` reads depth; the fusion gets ground-truth depth from a plain ray cast
(no shading), which is several times cheaper than a render, at the sensor's fusion resolution (the inspection
benchmark fuses 160×120: a quarter of the rays and of the TSDF integration, docs/planner.md).
"""

from __future__ import annotations

import time
import zlib
from typing import TYPE_CHECKING, Any

import numpy as np

from conventions.camera import Intrinsics, Viewpoint
from planner.base import Observation, PlanContext, make_planner, travel_m

if TYPE_CHECKING:
    from perception.gate import CompletionGate

RGB_PLANNERS = ("sac",)
DEPTH_PLANNERS = ("ig", "nbv")  # the planners that read a frame's depth (their occupancy / surface model)


class Sensor:
    """Renders a viewpoint and returns the depth the mission would fuse (dense, or completed from sparse), with
    optional pose noise on the pose handed to fusion (the planner always gets the commanded viewpoint)."""

    def __init__(self, scene: Any, intr: Intrinsics, depth_mode: str, seed: int, coverage: Any,
                 pose_noise_m: float = 0.0, fuse_intr: Intrinsics | None = None, gate: Any = None) -> None:
        from flightsim.render import Renderer

        if depth_mode not in ("dense", "completed"):
            raise ValueError(f"depth must be dense or completed, got {depth_mode!r}")
        self.renderer = Renderer(scene, intr)
        self.intr, self.depth_mode, self.coverage, self.seed = intr, depth_mode, coverage, int(seed)
        # completed depth is the network's output at the camera's resolution: fused as it comes
        self.fuse_intr = intr if fuse_intr is None or depth_mode == "completed" else fuse_intr
        self.gate = None
        if depth_mode == "completed":
            from flightsim.sensors import SparseDepthSensor
            from perception.infer import Perceptor

            self.sparse = SparseDepthSensor(seed=seed)
            # MC dropout (T = 4, as missions run it) for the σ the completion gate reads
            self.perceptor = Perceptor(threads=1, mc_samples=4)
            self.bbox = np.asarray(scene.target_bbox, np.float64)
            from perception.gate import DEFAULT_GATE

            self.gate = DEFAULT_GATE if gate is None else gate  # a perception.gate.CompletionGate
        self.noise = None
        if pose_noise_m > 0:
            from flightsim.sensors import PoseNoise

            self.noise = PoseNoise(pos_sigma_m=pose_noise_m, rot_sigma_deg=pose_noise_m, seed=seed)
        self.cache: dict[tuple, tuple] = {}

    def capture(self, pose: np.ndarray, need_rgb: bool, need_depth: bool = True
                ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
        """(rgb or None, the planner's depth or None, the depth to fuse at ``fuse_intr``, the pose to fuse)."""
        key = (need_rgb, need_depth, *np.round(pose[:3, :].ravel(), 6))
        if key in self.cache:
            return self.cache[key]
        rgb = depth = fused = conf = None
        if need_rgb or self.depth_mode == "completed":
            f = self.renderer.render(pose)
            rgb = f.rgb
            if self.depth_mode == "completed":
                import torch

                from perception.reconstruction import ReconFrame, gate_frame

                # the sensor's returns and the MC-dropout masks (torch's global generator) are drawn from the
                # scene's seed and the pose: a frame completes the same in a rerun and whatever was flown before
                # it, so two planners' figures on completed depth differ only by where they looked
                pose_key = zlib.crc32(np.asarray(key[2:], np.float64).tobytes())
                self.sparse.rng = np.random.default_rng([self.seed, pose_key])
                sparse = self.sparse.sample(f.depth)
                torch.manual_seed(pose_key ^ self.seed)
                pred = self.perceptor.predict(f.rgb, sparse, self.intr)
                depth = pred.depth
                # fused as the service fuses it: only what the network is sure of, weighted (gated here, at
                # capture, so only the gated depth is kept: perception.reconstruction.gate_frame)
                sigma = None if pred.variance is None else np.sqrt(np.maximum(pred.variance, 0.0))
                g = gate_frame(ReconFrame(depth, pose, self.intr, f.rgb, completed=True, sigma=sigma,
                                          sparse=sparse), self.bbox, self.gate)
                fused, conf = g.depth, g.confidence
        if need_depth and depth is None:
            depth = self.coverage.depth(pose, self.intr)
        if fused is None:
            fused = depth if depth is not None and self.fuse_intr == self.intr else self.coverage.depth(
                pose, self.fuse_intr)
        fused_pose = self.noise.apply(pose) if self.noise is not None else pose
        out = (rgb, None if depth is None else depth.astype(np.float32), fused.astype(np.float32), fused_pose, conf)
        if len(self.cache) < 400:
            self.cache[key] = out
        return out


def fly(name: str, ctx: PlanContext, sensor: Sensor, seed: int, options: dict, sense: bool = True) -> dict:
    """Runs one planner to its end; decision time is ``observe`` + ``next_view`` per view (rendering excluded).
    ``sense=False`` flies a fixed pattern without capturing frames (its coverage needs only the poses)."""
    p = make_planner(name, ctx, seed=seed, **options)
    # a planner may say what it reads (sac on the set-cover policy reads depth into its model, not the frames)
    need_rgb = bool(getattr(p, "needs_rgb", name in RGB_PLANNERS))
    need_depth = bool(getattr(p, "needs_depth", name in DEPTH_PLANNERS))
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
        rgb, depth, fused, fused_pose, conf = sensor.capture(pose, need_rgb, need_depth)
        t = time.perf_counter()
        p.observe(Observation(rgb if rgb is not None else _GREY((ctx.intrinsics.height, ctx.intrinsics.width)),
                              depth, pose, vp))
        views.append(vp)
        frames.append((fused, fused_pose, rgb, pose, conf))
        return time.perf_counter() - t

    for vp in init:
        dec_init += take(vp)
    estimates: list[tuple[int, float]] = []  # (views flown, the planner's own coverage estimate then)
    while True:
        t = time.perf_counter()
        vp = p.next_view()
        dt = time.perf_counter() - t
        at = getattr(p, "estimate_views", 0)  # how many views the estimate has seen (a model-based planner's)
        if at and (not estimates or estimates[-1][0] != at):
            estimates.append((at, float(p.coverage_estimate)))
        if vp is None:
            break
        dec.append(dt + take(vp))
    legs = [0.0] + [travel_m(ctx.center, a, b) for a, b in zip(views[:-1], views[1:], strict=True)]
    return {"views": views, "frames": frames, "decision_ms": 1e3 * float(np.mean(dec)) if dec else 0.0,
            "init_ms": 1e3 * dec_init, "legs_m": legs, "path_m": float(sum(legs)), "estimates": estimates}


def _GREY(shape: tuple[int, int]) -> np.ndarray:  # noqa: N802 - a constant image for planners that ignore RGB
    return np.full((*shape, 3), 128, np.uint8)


def fused_metrics(frames: list, bbox: np.ndarray, reference_pts: np.ndarray, intr: Intrinsics,
                  voxel: float, gate: CompletionGate | None = None, photo: bool = True) -> dict:
    """A mission's depth reconstructed and measured against the scene's reference points, by
    perception.reconstruction.Reconstructor as the reconstruction endpoint reconstructs it. A frame is (depth,
    pose, rgb, commanded pose[, confidence]): a gated completion carries its per-pixel confidence (gated at
    capture through ``gate``, default the service's), refined against the other gated views' colour unless
    ``photo`` is False. The fused *mesh* is scored (docs/design.md metrics), as everywhere else."""
    from perception.gate import DEFAULT_GATE
    from perception.photo_refine import DEFAULT_PHOTO_REFINE
    from perception.reconstruction import ReconFrame, Reconstructor

    rec = Reconstructor(bbox, voxel_size=voxel, gate=DEFAULT_GATE if gate is None else gate,
                        photo=DEFAULT_PHOTO_REFINE if photo else None)
    for fr in frames:
        conf = fr[4] if len(fr) > 4 else None
        rec.add(ReconFrame(fr[0], fr[1], intr, fr[2], completed=conf is not None, confidence=conf))
    return rec.metrics(reference_pts=reference_pts, target_bbox=bbox)
