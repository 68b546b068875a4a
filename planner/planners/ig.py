"""`ig`: volumetric information-gain next-best-view in the manner of Isler et al. (ICRA 2016).

A probabilistic occupancy grid over the target's box is updated from every depth frame (free along each ray,
occupied at its return). Each decision samples candidate views on the shell and scores each by the
occlusion-aware volumetric information of Isler et al.: over rays cast through a low-resolution image of the
candidate camera, sum voxel entropy × the probability that the voxel is visible (product of the free
probabilities of the voxels in front of it). The next view maximises normalised gain minus a travel-cost term.
It is the classical competitor that keeps an online 3D model, which the SAC/BoV planner does not need.

Ray traversal is written with numpy (fixed-step sampling along each ray): Open3D's raycasting works on meshes,
not on a probabilistic voxel grid, and a per-voxel DDA in Python would be far slower.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import TWO_PI, Observation, PlanContext, Planner, travel_m
from planner.planners.random_shell import envelope_radius

L_OCC, L_FREE, L_CLAMP = 0.85, -0.4, 4.0


class OccupancyGrid:
    """Log-odds occupancy voxels over an axis-aligned box (0 = unknown, p = 0.5)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, voxel: float) -> None:
        self.voxel = float(voxel)
        self.lo = np.asarray(lo, dtype=np.float64)
        self.shape = tuple(int(n) for n in np.maximum(1, np.ceil((np.asarray(hi) - self.lo) / self.voxel)))
        self.hi = self.lo + np.array(self.shape) * self.voxel
        self.logodds = np.zeros(self.shape, dtype=np.float32)

    def _segments(self, origins: np.ndarray, dirs: np.ndarray, t_max: np.ndarray, step: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Sample points every ``step`` along each ray inside the box up to ``t_max``: (ray idx, flat voxel),
        ordered by ray, then by distance. Only the samples that exist are generated (a dense rays × longest-ray
        matrix was ~75 % padding and dominated the planner's time)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dirs
            t0 = (self.lo - origins) * inv
            t1 = (self.hi - origins) * inv
        t_near = np.nanmax(np.minimum(t0, t1), axis=1).clip(min=0.0)
        t_far = np.minimum(np.nanmin(np.maximum(t0, t1), axis=1), t_max)
        length = np.where(t_far > t_near, t_far - t_near, 0.0)
        n = np.ceil(length / step).astype(np.int64)
        total = int(n.sum())
        if total == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.int64)
        # float32 / int32 samples: the grid's few hundred voxels per axis lose nothing at that precision
        ray_idx = np.repeat(np.arange(len(n), dtype=np.int32), n)
        starts = np.cumsum(n) - n
        k = np.arange(total, dtype=np.int32) - np.repeat(starts.astype(np.int32), n)
        t = t_near.astype(np.float32)[ray_idx] + np.float32(step) * k.astype(np.float32)
        keep = t < t_far.astype(np.float32)[ray_idx]  # ceil may add one sample at the exit
        if not keep.all():
            ray_idx, t = ray_idx[keep], t[keep]
        # voxel coordinates directly from per-ray terms: (o − lo)/voxel + t·d/voxel
        g0 = ((origins - self.lo) / self.voxel).astype(np.float32)
        gd = (dirs / self.voxel).astype(np.float32)
        flat = np.zeros(len(t), np.int32 if np.prod(self.shape) < 2**31 else np.int64)
        for axis, size in enumerate(self.shape):
            c = np.ascontiguousarray(gd[:, axis])[ray_idx]
            c *= t
            c += np.ascontiguousarray(g0[:, axis])[ray_idx]
            ci = c.astype(flat.dtype)  # truncation = floor here, negatives are clipped to 0 next
            np.clip(ci, 0, size - 1, out=ci)
            flat *= size
            flat += ci
        return ray_idx, flat

    def integrate(self, depth: np.ndarray, pose: np.ndarray, K: np.ndarray, stride: int = 4) -> None:
        h, w = depth.shape
        v, u = np.mgrid[0:h:stride, 0:w:stride]
        u, v = u.ravel(), v.ravel()
        d = depth[v, u].astype(np.float64)
        rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(d)], axis=1)
        dirs = rays_cam @ pose[:3, :3].T
        norm = np.linalg.norm(dirs, axis=1)
        dirs /= norm[:, None]
        hit = np.isfinite(d) & (d > 0)
        rng_m = np.where(hit, d * norm, np.inf)  # z-depth → range along the unit ray
        origins = np.broadcast_to(pose[:3, 3], dirs.shape)
        _, free = self._segments(origins, dirs, rng_m - 0.5 * self.voxel, 0.5 * self.voxel)
        end = origins[hit] + dirs[hit] * rng_m[hit, None]
        inside = np.all((end >= self.lo) & (end < self.hi), axis=1)
        occ = np.ravel_multi_index(np.floor((end[inside] - self.lo) / self.voxel).astype(np.int64).T, self.shape)
        occ = np.unique(occ)
        free = np.setdiff1d(np.unique(free), occ, assume_unique=True)  # each voxel updated once per frame
        flat = self.logodds.reshape(-1)
        flat[free] += L_FREE
        flat[occ] += L_OCC
        np.clip(flat, -L_CLAMP, L_CLAMP, out=flat)

    def occupancy(self) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.logodds))

    def visible_information(self, origins: np.ndarray, dirs: np.ndarray, group: np.ndarray, n_groups: int
                            ) -> np.ndarray:
        """Isler et al.'s occlusion-aware volumetric information, summed per group of rays (one per view)."""
        ray_idx, flat = self._segments(origins, dirs, np.full(len(dirs), np.inf), self.voxel)
        if not len(flat):
            return np.zeros(n_groups)
        # entropy and log(1 − p) once per voxel, then gathered per sample (there are ~30× more samples)
        p = np.clip(self.occupancy().reshape(-1).astype(np.float64), 1e-6, 1 - 1e-6)
        ent_v = -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
        lf_v = np.log1p(-p)
        ent, lf = ent_v[flat], lf_v[flat]
        # visibility of a sample = Π (1 − p) over the samples before it on the same ray: an exclusive
        # cumulative sum of log(1 − p) restarted at each ray (samples are ordered by ray, then by t)
        cs = np.cumsum(lf)
        starts = np.r_[0, np.flatnonzero(np.diff(ray_idx)) + 1]
        base = np.repeat(cs[starts] - lf[starts], np.diff(np.r_[starts, len(ray_idx)]))
        vis = np.exp(cs - lf - base)
        return np.bincount(group[ray_idx], weights=vis * ent, minlength=n_groups)


class IGPlanner(Planner):
    """Options: ``candidates`` (views sampled per decision, 48), ``rays`` ((w, h) of the scoring image,
    (32, 24): a tenth of the sensor's resolution per axis), ``voxels`` (cells along the box's longest side,
    64), ``travel_weight`` (cost per half-orbit of travel, in units of the best candidate's gain, 0.2),
    ``depth_stride`` (pixel stride of the depth rays integrated, 4)."""

    name = "ig"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        self.n_candidates = int(options.get("candidates", 48))
        rays = options.get("rays", (32, 24))
        self.rays_w, self.rays_h = int(rays[0]), int(rays[1])
        self.travel_weight = float(options.get("travel_weight", 0.2))
        self.depth_stride = int(options.get("depth_stride", 4))
        lo, hi = ctx.target_bbox
        margin = 0.1 * float(np.linalg.norm(hi - lo))
        n_vox = int(options.get("voxels", 64))
        voxel = float(np.max(hi - lo + 2 * margin)) / n_vox
        self.grid = OccupancyGrid(lo - margin, hi + margin, voxel)
        self.last_scores: np.ndarray | None = None

    def _initial_views(self) -> list[Viewpoint]:
        # Isler et al. start from a single view; pick it the way the BoV planner picks its first
        c = self.ctx
        az = (c.viewpoint_of(c.start_position).azimuth if c.start_position is not None
              else float(self.rng.uniform(0, TWO_PI)))
        return [Viewpoint(0.5 * (c.r_min + c.r_max), az, 0.5 * (c.el_min + c.el_max))]

    def _observe(self, obs: Observation) -> None:
        if obs.depth is not None:
            self.grid.integrate(obs.depth, obs.pose, self.ctx.intrinsics.K, self.depth_stride)

    def _candidate_rays(self, cands: list[Viewpoint]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        intr = self.ctx.intrinsics
        us = (np.arange(self.rays_w) + 0.5) * intr.width / self.rays_w
        vs = (np.arange(self.rays_h) + 0.5) * intr.height / self.rays_h
        u, v = np.meshgrid(us, vs)
        cam = np.stack([(u.ravel() - intr.cx) / intr.fx, (v.ravel() - intr.cy) / intr.fy,
                        np.ones(u.size)], axis=1)
        cam /= np.linalg.norm(cam, axis=1, keepdims=True)
        origins, dirs = [], []
        for vp in cands:
            T = self.ctx.pose(vp)
            dirs.append(cam @ T[:3, :3].T)
            origins.append(np.broadcast_to(T[:3, 3], cam.shape))
        group = np.repeat(np.arange(len(cands)), len(cam))
        return np.concatenate(origins), np.concatenate(dirs), group

    def _propose(self) -> Viewpoint | None:
        c = self.ctx
        s = self.rng.uniform(math.sin(c.el_min), math.sin(c.el_max), self.n_candidates)
        cands = [c.clamp(Viewpoint(envelope_radius(c, float(r), float(a), math.asin(e)), float(a), math.asin(e)))
                 for r, a, e in zip(self.rng.uniform(c.r_min, c.r_max, self.n_candidates),
                                    self.rng.uniform(0, TWO_PI, self.n_candidates), s, strict=True)]
        origins, dirs, group = self._candidate_rays(cands)
        gain = self.grid.visible_information(origins, dirs, group, len(cands))
        gain = gain / max(float(gain.max()), 1e-9)
        last = self.issued[-1] if self.issued else None
        half_orbit = math.pi * 0.5 * (c.r_min + c.r_max)
        cost = np.array([travel_m(c.center, last, v) / half_orbit if last else 0.0 for v in cands])
        score = gain - self.travel_weight * cost
        self.last_scores = score
        return cands[int(np.argmax(score))]

    def _extra_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {}, {"logodds": self.grid.logodds}

    def _load_extra_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if arrays["logodds"].shape != self.grid.shape:
            raise ValueError("saved occupancy grid does not match this context's grid")
        self.grid.logodds = arrays["logodds"].astype(np.float32).copy()
