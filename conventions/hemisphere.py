"""The full-coverage hemisphere pattern and the reference scan the metrics are defined by (docs/design.md
§Metrics): 288 views on rings at one radius about the target, between 5° and 80° elevation. The simulator
flies it as its full survey (flightsim.survey); perception.metrics uses its poses to decide which reference
surface "could be seen" — one reference set per target, whatever views a mission took.
"""

from __future__ import annotations

import math

import numpy as np

from conventions.camera import Intrinsics, Viewpoint, radius_for_fill, viewpoint_pose

SCAN_VIEWS = 288
SCAN_EL_DEG = (5.0, 80.0)
SCAN_FILL = 0.75  # the target fills 75 % of the frame: the scenes' default radius (inside the 0.9 … 0.4 shell)


def ring_counts(n_views: int, elevations: np.ndarray) -> np.ndarray:
    """Views per ring ∝ cos(elevation): a ring's circumference, and the azimuth step one image footprint covers
    (hfov / cos el) — so every ring gets the same overlap. Largest remainders make the total exactly n_views."""
    w = np.cos(elevations)
    raw = n_views * w / w.sum()
    counts = np.maximum(np.floor(raw).astype(int), 1)
    while counts.sum() > n_views:
        counts[np.argmax(counts)] -= 1
    rem = raw - counts
    for i in np.argsort(-rem)[: n_views - counts.sum()]:
        counts[i] += 1
    return counts


def hemisphere_rings(n_views: int, min_el: float, max_el: float) -> np.ndarray:
    """Ring elevations: as many rings as make the elevation step equal the azimuth step (square cells)."""
    if n_views < 1:
        raise ValueError(f"n_views must be at least 1, got {n_views}")
    if n_views == 1 or max_el <= min_el:
        return np.array([(min_el + max_el) / 2])
    best, best_err = None, math.inf
    for k in range(1, n_views + 1):
        els = np.linspace(min_el, max_el, k) if k > 1 else np.array([(min_el + max_el) / 2])
        d_el = (max_el - min_el) / (k - 1) if k > 1 else max_el - min_el
        d_az = 2 * math.pi * np.cos(els).sum() / n_views  # arc step, equal on every ring
        err = abs(math.log(d_el / d_az))
        if err < best_err:
            best, best_err = els, err
    return best


def hemisphere_pattern(radius: float, n_views: int, min_el_deg: float = SCAN_EL_DEG[0],
                       max_el_deg: float = SCAN_EL_DEG[1], seed: int = 0) -> list[Viewpoint]:
    """Rings at one radius between the elevation limits, views per ring ∝ cos el, exactly ``n_views`` in all;
    each ring starts at a seeded azimuth so neighbouring rings interleave, and alternate rings run backwards
    (a serpentine: the flown path has no long jumps)."""
    if n_views < 1:
        raise ValueError(f"n_views must be at least 1, got {n_views}")
    els = hemisphere_rings(n_views, math.radians(min_el_deg), math.radians(max_el_deg))
    counts = ring_counts(n_views, els)
    rng = np.random.default_rng(seed)
    out = []
    for i, (el, c) in enumerate(zip(els, counts, strict=True)):
        start = rng.uniform(0, 2 * math.pi / c)
        az = start + np.arange(c) * 2 * math.pi / c
        if i % 2:
            az = az[::-1]
        out += [Viewpoint(float(radius), float(a % (2 * math.pi)), float(el)) for a in az]
    return out


def scan_radius(bbox: np.ndarray, intrinsics: Intrinsics | None = None, center: np.ndarray | None = None) -> float:
    return radius_for_fill(np.asarray(bbox, np.float64), SCAN_FILL, intrinsics, center)


def reference_scan_poses(bbox: np.ndarray, intrinsics: Intrinsics | None = None, center: np.ndarray | None = None,
                         n_views: int = SCAN_VIEWS) -> list[np.ndarray]:
    """world_from_camera of the reference scan of a target box (centre: the box's, unless given)."""
    b = np.asarray(bbox, np.float64).reshape(2, 3)
    c = b.mean(axis=0) if center is None else np.asarray(center, np.float64)
    r = scan_radius(b, intrinsics, c)
    return [viewpoint_pose(c, vp) for vp in hemisphere_pattern(r, n_views)]
