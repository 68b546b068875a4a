"""Classical depth completion baselines: nearest-neighbour fill and IP-Basic (Ku et al. 2018).

IP-Basic is written from the paper "In Defense of Classical Image Processing: Fast Depth Completion on the
CPU" (CRV 2018): invert, dilate with a 5×5 diamond, close, fill small holes, extend upwards, fill large holes,
median + masked blur, invert back. All morphology is OpenCV's. Inputs are H×W float32 metres, 0 = no sample;
an all-empty map completes to all zeros (nothing to propagate).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

# Kernels exactly as the paper specifies them.
DIAMOND_5 = np.array(
    [[0, 0, 1, 0, 0],
     [0, 1, 1, 1, 0],
     [1, 1, 1, 1, 1],
     [0, 1, 1, 1, 0],
     [0, 0, 1, 0, 0]], dtype=np.uint8)
FULL_5 = np.ones((5, 5), np.uint8)
FULL_7 = np.ones((7, 7), np.uint8)
FULL_31 = np.ones((31, 31), np.uint8)


def _check(sparse: np.ndarray) -> np.ndarray:
    s = np.asarray(sparse)
    if s.ndim != 2:
        raise ValueError(f"sparse depth must be H×W, got shape {s.shape}")
    s = np.nan_to_num(s.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    s[s < 0] = 0.0
    return s


def nearest_fill(sparse: np.ndarray) -> np.ndarray:
    """Every pixel takes the depth of its nearest valid sample (Euclidean, via scipy's distance transform)."""
    s = _check(sparse)
    valid = s > 0
    if not valid.any():
        return np.zeros_like(s)
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return s[iy, ix]


def ip_basic(sparse: np.ndarray, max_depth: float = 100.0, extrapolate: bool = True,
             blur: str = "gaussian") -> np.ndarray:
    """IP-Basic depth completion; ``max_depth`` is the inversion constant (paper: 100 m), depths beyond it
    are clipped to it."""
    d = _check(sparse)
    if not (d > 0).any():
        return np.zeros_like(d)
    d = np.minimum(d, max_depth - 0.1)
    # 1. invert so that dilation (a max filter) prefers the nearer surface at depth discontinuities
    valid = d > 0.1
    d[valid] = max_depth - d[valid]
    # 2. dilate with the diamond, 3. close small gaps between the dilated samples
    d = cv2.dilate(d, DIAMOND_5)
    d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, FULL_5)
    # 4. small holes: 7×7 dilation copied into still-empty pixels only
    empty = d < 0.1
    dil = cv2.dilate(d, FULL_7)
    d[empty] = dil[empty]
    # 5. extend the top-most valid value of each column upwards (the sensor sees nothing above it)
    if extrapolate:
        h = d.shape[0]
        has = (d > 0.1).any(axis=0)
        top = np.argmax(d > 0.1, axis=0)
        cols = np.nonzero(has)[0]
        top_vals = d[top[cols], cols]
        rows = np.arange(h)[:, None]
        mask = (rows < top[None, cols])
        sub = d[:, cols]
        sub[mask] = np.broadcast_to(top_vals[None, :], sub.shape)[mask]
        d[:, cols] = sub
    # 6. large holes: 31×31 dilation into empty pixels only
    empty = d < 0.1
    dil = cv2.dilate(d, FULL_31)
    d[empty] = dil[empty]
    # 7. median blur of the filled pixels removes dilation outliers
    valid = d > 0.1
    med = cv2.medianBlur(d, 5)
    d[valid] = med[valid]
    # 8. masked blur smooths planar surfaces while leaving empty pixels empty
    valid = d > 0.1
    if blur == "bilateral":
        sm = cv2.bilateralFilter(d, 5, 1.5, 2.0)
    else:
        sm = cv2.GaussianBlur(d, (5, 5), 0)
    d[valid] = sm[valid]
    # 9. invert back
    valid = d > 0.1
    d[valid] = max_depth - d[valid]
    d[~valid] = 0.0
    return d.astype(np.float32)


def complete(sparse: np.ndarray, method: str = "ipbasic") -> np.ndarray:
    if method == "ipbasic":
        return ip_basic(sparse)
    if method == "nearest":
        return nearest_fill(sparse)
    raise ValueError(f"unknown classical completion method {method!r}; use 'ipbasic' or 'nearest'")
