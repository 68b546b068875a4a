"""Sensor models on top of the rendered ground truth: a sparse, noisy depth sensor (LiDAR-like) and GPS/IMU
pose noise. Both are seeded and keep their random stream across calls (frame i differs from frame j)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


class SparseDepthSensor:
    """Samples a uniform random ``fraction`` of the valid depth pixels (0 < d ≤ max_range), adds Gaussian noise
    with σ = noise_abs + noise_rel·d, and drops each sample with probability ``dropout``; 0 = no sample."""

    def __init__(self, fraction: float = 0.007, noise_rel: float = 0.01, noise_abs: float = 0.02,
                 dropout: float = 0.0, max_range: float = 65.0, seed: int = 0):
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"fraction must be in (0, 1], got {fraction}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        if noise_rel < 0 or noise_abs < 0 or max_range <= 0:
            raise ValueError("noise must be non-negative and max_range positive")
        self.fraction, self.noise_rel, self.noise_abs = float(fraction), float(noise_rel), float(noise_abs)
        self.dropout, self.max_range = float(dropout), float(max_range)
        self.rng = np.random.default_rng(seed)

    def sample(self, depth: np.ndarray) -> np.ndarray:
        d = np.asarray(depth, np.float32)
        flat = d.reshape(-1)
        valid = np.flatnonzero(np.isfinite(flat) & (flat > 0) & (flat <= self.max_range))
        k = int(round(self.fraction * len(valid)))
        out = np.zeros(flat.shape, np.float32)
        if k == 0:
            return out.reshape(d.shape)
        pick = self.rng.choice(valid, size=k, replace=False)
        if self.dropout > 0:
            pick = pick[self.rng.random(k) >= self.dropout]
        z = flat[pick].astype(np.float64)
        noisy = z + self.rng.standard_normal(len(z)) * (self.noise_abs + self.noise_rel * z)
        out[pick] = np.maximum(noisy, 1e-3)  # a return is never at or behind the sensor
        return out.reshape(d.shape)


class PoseNoise:
    """GPS/IMU-like error on a world_from_camera pose: N(0, pos_sigma_m²) per position axis and a rotation by a
    random rotation vector with N(0, rot_sigma²) per axis (applied in the world frame)."""

    def __init__(self, pos_sigma_m: float = 0.5, rot_sigma_deg: float = 0.5, seed: int = 0):
        if pos_sigma_m < 0 or rot_sigma_deg < 0:
            raise ValueError("pose noise sigmas must be non-negative")
        self.pos_sigma_m = float(pos_sigma_m)
        self.rot_sigma = float(np.radians(rot_sigma_deg))
        self.rng = np.random.default_rng(seed)

    def apply(self, pose: np.ndarray) -> np.ndarray:
        T = np.array(pose, np.float64, copy=True)
        T[:3, 3] += self.rng.normal(0.0, self.pos_sigma_m, 3)
        R = Rotation.from_rotvec(self.rng.normal(0.0, self.rot_sigma, 3)).as_matrix()
        T[:3, :3] = R @ T[:3, :3]
        return T
