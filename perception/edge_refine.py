"""RGB-guided refinement of a completed depth map at its depth discontinuities (joint bilateral filtering,
Kopf et al. 2007 / Petschnigg et al. 2004, restricted to the discontinuities).

The network predicts depth at stride 2 and is trained on the RMSE, so across a silhouette it predicts a blend
of the two sides spread over a few pixels: two thirds of its squared error lies within 1.5 px of a
discontinuity (docs/perception.md). The RGB image is sharp there. Each pixel of the discontinuity band takes
the mean depth of its neighbours weighted by colour similarity and distance, so it leans to the side whose
colour it shares. Interior pixels are left as they are.

Written here rather than taken from OpenCV: ``cv2.ximgproc.jointBilateralFilter`` is only in the contrib
build (a second, conflicting cv2 package), and filtering the band alone is what keeps it to ≈ 11 ms a frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class EdgeRefine:
    radius: int = 6  # the window: (2 radius + 1)² pixels, thinned by ``step``
    sigma_color: float = 12.0  # RGB distance (0–255 per channel, Euclidean) at which a neighbour's weight is e^-½
    sigma_space: float = 8.0  # px
    band_px: int = 5  # the discontinuity test's window …
    band_rel: float = 0.1  # … and its depth range, as a share of the depth, above which a pixel is refined
    step: int = 2  # beyond the 3 × 3 core, every step-th row and column of the window (57 of 169 pixels)

    def to_dict(self) -> dict:
        return asdict(self)


# chosen on the shipped networks' training frames (every 5th): RMSE 0.962 → 0.824 m there, ≈ 11 ms per frame
DEFAULT_EDGE_REFINE = EdgeRefine()


def discontinuity_band(depth: np.ndarray, window: int, rel: float) -> np.ndarray:
    """Pixels whose ``window``² neighbourhood spans more than ``rel`` × their depth (and that have a depth)."""
    k = np.ones((window, window), np.uint8)
    span = cv2.dilate(depth, k) - cv2.erode(depth, k)
    return (span > rel * depth) & (depth > 0)


def refine_edges(depth: np.ndarray, rgb: np.ndarray, p: EdgeRefine = EdgeRefine()) -> np.ndarray:
    """``depth`` H×W float metres (0 = none), ``rgb`` H×W×3 uint8 → the refined depth (a new array)."""
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth is {depth.shape}, rgb is {rgb.shape[:2]}: they must be the same size")
    depth = np.asarray(depth, np.float32)
    ys, xs = np.nonzero(discontinuity_band(depth, p.band_px, p.band_rel))
    out = depth.copy()
    if len(ys) == 0:
        return out
    h, w = depth.shape
    r = int(p.radius)
    pw = w + 2 * r
    # flat indices into copies padded by r (no clipping per neighbour); one neighbour offset at a time over the
    # band's N pixels keeps every array N long and in cache: ≈ 2× faster than N × K arrays at once
    dpad = cv2.copyMakeBorder(depth, r, r, r, r, cv2.BORDER_CONSTANT, value=0).ravel()
    cpad = cv2.copyMakeBorder(rgb, r, r, r, r, cv2.BORDER_CONSTANT, value=0).astype(np.float32)
    planes = [np.ascontiguousarray(cpad[..., c]).ravel() for c in range(3)]
    centre = (ys + r) * pw + (xs + r)
    own = [pl[centre] for pl in planes]
    num = np.zeros(len(ys), np.float32)
    den = np.zeros(len(ys), np.float32)
    a = np.float32(-0.5 / p.sigma_color ** 2)
    for dy, dx in window_offsets(r, p.step):
        idx = centre + (dy * pw + dx)
        dist2 = (planes[0][idx] - own[0]) ** 2
        dist2 += (planes[1][idx] - own[1]) ** 2
        dist2 += (planes[2][idx] - own[2]) ** 2
        wgt = np.exp(dist2 * a + np.float32(-(dy * dy + dx * dx) / (2.0 * p.sigma_space ** 2)))
        nd = dpad[idx]
        wgt[nd <= 0] = 0.0  # padding and pixels without depth say nothing; the centre (weight 1) always counts
        num += wgt * nd
        den += wgt
    out[ys, xs] = num / den
    return out


def window_offsets(radius: int, step: int) -> list[tuple[int, int]]:
    """The (dy, dx) a pixel is filtered over: the 3 × 3 core in full, beyond it every ``step``-th row and column."""
    return [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)
            if max(abs(dy), abs(dx)) <= 1 or (dy % step == 0 and dx % step == 0)]
