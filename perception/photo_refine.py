"""Multi-view photometric refinement of completed depth: a local plane sweep along each pixel's ray, around the
network's depth, scored by the colour agreement of the neighbouring views (normalised cross-correlation).

Why: the completion's error on a structure is spatially correlated (a wall a few decimetres off, a roof edge
misplaced) and averaging views in the TSDF does not remove it; a sharper depth has to come from the images.
A mission's views are posed and overlap, so each pixel's depth can be tested against what its neighbours
saw: project the pixel at a few depths around the completion into each neighbouring view and keep the depth
whose 7 × 7 patch matches best (the classic plane-sweep cost of multi-view stereo, Collins 1996, restricted to a
band of ± ``steps`` × ``step_rel`` of the completed depth). A pixel keeps the network's depth unless a depth
inside the band matches better and well enough (``max_cost``), and the best depth is not at the band's edge.

Written here rather than taken from a library: OpenCV has no multi-view plane sweep, and an MVS package
(COLMAP, OpenMVS) would re-estimate what the mission already knows (poses, a depth prior) at minutes a scan.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from conventions.camera import Intrinsics
from perception.baselines import nearest_fill


@dataclass(frozen=True)
class PhotoRefine:
    neighbours: int = 4  # views compared with, nearest camera centres first; a pixel takes its best view's cost
    steps: int = 8  # hypotheses on each side of the completed depth …
    step_rel: float = 0.004  # … this share of the depth apart (± 3.2 % in all)
    window: int = 7  # NCC patch, px
    max_cost: float = 0.9  # 1 − NCC a refined pixel must reach (NCC ≥ 0.1) …
    min_gain: float = 0.0  # … and by how much it must beat the completed depth's own cost

    def to_dict(self) -> dict:
        return asdict(self)


# tried on the tavern and chalet, then checked on all six thesis families (docs/reconstruction.md)
DEFAULT_PHOTO_REFINE = PhotoRefine()


def grey(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32)


def _box(x: np.ndarray, w: int) -> np.ndarray:
    return cv2.blur(x, (w, w), borderType=cv2.BORDER_REFLECT)


def refine_view(depth: np.ndarray, image: np.ndarray, pose: np.ndarray, intrinsics: Intrinsics,
                others: Sequence[tuple[np.ndarray, np.ndarray, Intrinsics]],
                p: PhotoRefine = DEFAULT_PHOTO_REFINE) -> tuple[np.ndarray, np.ndarray]:
    """(refined depth, mask of the pixels the sweep re-estimated). ``depth`` H×W metres (0 = none, left
    alone), ``image`` its grey image (float32, :func:`grey`), ``pose`` world_from_camera, ``others`` the
    neighbouring views as (grey image, pose, intrinsics)."""
    d0 = np.asarray(depth, np.float32)
    if d0.shape != image.shape[:2]:
        raise ValueError(f"depth is {d0.shape}, the image {image.shape[:2]}: they must be the same size")
    valid = d0 > 0
    if not others or not valid.any():
        return d0.copy(), np.zeros(d0.shape, bool)
    h, w = d0.shape
    k = intrinsics
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    rays = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones_like(uu)], axis=-1)  # camera frame, z = 1
    wi = p.window
    mu_i = _box(image, wi)
    var_i = np.maximum(_box(image * image, wi) - mu_i ** 2, 0.0)
    pose = np.asarray(pose, np.float64)
    # per neighbour: the ray directions and the camera offset in its frame, so a hypothesis is one multiply-add
    geo = []
    for img_j, pose_j, k_j in others:
        j_from_i = np.linalg.inv(np.asarray(pose_j, np.float64)) @ pose
        geo.append((img_j, k_j, rays @ j_from_i[:3, :3].T.astype(np.float32), j_from_i[:3, 3].astype(np.float32)))
    # the gate leaves holes; a patch reaching into one warps it at the nearest kept depth, not at the camera
    fill = nearest_fill(d0).astype(np.float32)
    n = 2 * p.steps + 1
    cost = np.empty((n, h, w), np.float32)
    for s in range(n):
        dk = fill * np.float32(1.0 + (s - p.steps) * p.step_rel)
        best = np.full((h, w), 2.0, np.float32)
        for img_j, k_j, dirs, t in geo:
            q = dirs * dk[..., None] + t
            z = q[..., 2]
            zs = np.where(z > 1e-3, z, np.float32(1e-3))
            u = k_j.fx * q[..., 0] / zs + k_j.cx
            v = k_j.fy * q[..., 1] / zs + k_j.cy
            hj, wj = img_j.shape[:2]
            inside = (z > 1e-3) & (u >= 0) & (u <= wj - 1) & (v >= 0) & (v <= hj - 1)
            warped = cv2.remap(img_j, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
            mu_j = _box(warped, wi)
            var_j = np.maximum(_box(warped * warped, wi) - mu_j ** 2, 0.0)
            cov = _box(image * warped, wi) - mu_i * mu_j
            c = 1.0 - cov / np.sqrt(np.maximum(var_i * var_j, 1e-6))
            c = np.where(inside, c, 2.0)  # a pixel that falls outside the neighbour's image says nothing
            np.minimum(best, c, out=best)  # the best-matching neighbour: any one may be occluded
        cost[s] = best
    kb = np.argmin(cost, axis=0)
    cb = np.take_along_axis(cost, kb[None], 0)[0]
    km = np.clip(kb, 1, n - 2)
    c_l, c_c, c_r = (np.take_along_axis(cost, (km + o)[None], 0)[0] for o in (-1, 0, 1))
    curv = c_l - 2.0 * c_c + c_r
    off = np.where(curv > 1e-6, 0.5 * (c_l - c_r) / np.maximum(curv, 1e-6), 0.0)  # parabola through the minimum
    refined = valid & (kb > 0) & (kb < n - 1) & (cb <= p.max_cost) & (cost[p.steps] - cb >= p.min_gain)
    step = (km + np.clip(off, -0.5, 0.5) - p.steps) * p.step_rel
    out = np.where(refined, d0 * (1.0 + step), d0).astype(np.float32)
    return out, refined


def neighbours_of(positions: np.ndarray, i: int, count: int) -> list[int]:
    """The ``count`` views whose camera centres are nearest view ``i``'s."""
    d = np.linalg.norm(positions - positions[i], axis=1)
    d[i] = np.inf
    return [int(j) for j in np.argsort(d)[:count] if np.isfinite(d[j])]


def refine_views(depths: Sequence[np.ndarray | None], rgbs: Sequence[np.ndarray | None], poses: Sequence[np.ndarray],
                 intrinsics: Intrinsics | Sequence[Intrinsics], p: PhotoRefine = DEFAULT_PHOTO_REFINE,
                 progress=None, workers: int | None = None) -> tuple[list[np.ndarray | None], float]:
    """Refines every view's depth against its neighbours among the same views (a mission's own frames).
    ``intrinsics``: one for all views, or one per view. Views without depth or colour pass through and are
    nobody's neighbour. Returns (depths, share of the depth pixels the sweep re-estimated). ``progress``:
    optional callable taking the number of views done. ``workers``: threads (default: one per CPU this process
    may run on — a benchmark worker pinned to one core gets one); the result does not depend on it."""
    n_views = len(depths)
    intr = list(intrinsics) if isinstance(intrinsics, Sequence) else [intrinsics] * n_views
    if len(rgbs) != n_views or len(poses) != n_views or len(intr) != n_views:
        raise ValueError("depths, rgbs, poses and intrinsics must have one entry per view")
    ok = [i for i in range(n_views) if depths[i] is not None and rgbs[i] is not None
          and np.asarray(rgbs[i]).shape[:2] == np.asarray(depths[i]).shape]
    out = list(depths)
    if len(ok) < 2:
        return out, 0.0
    greys = {i: grey(rgbs[i]) for i in ok}
    centres = np.array([np.asarray(poses[i], np.float64)[:3, 3] for i in ok])

    def one(n: int) -> tuple[np.ndarray, np.ndarray]:
        nb = [ok[b] for b in neighbours_of(centres, n, p.neighbours)]
        a = ok[n]
        return refine_view(depths[a], greys[a], poses[a], intr[a], [(greys[b], poses[b], intr[b]) for b in nb], p)

    moved = total = 0
    # the views are independent (each sweeps its own depth against the others' grey images), and numpy and
    # OpenCV release the GIL in their loops: threads share the cores without copying the images (1.6× on 2)
    with ThreadPoolExecutor(max_workers=max(1, workers or _usable_cpus())) as pool:
        for n, (d, changed) in enumerate(pool.map(one, range(len(ok)))):
            a = ok[n]
            out[a] = d
            moved += int(changed.sum())
            total += int((np.asarray(depths[a]) > 0).sum())
            if progress is not None:
                progress(n + 1)
    return out, (moved / total if total else 0.0)


def _usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
