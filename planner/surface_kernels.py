"""The surface model's line-of-sight march and space carving, compiled (numba).

numpy marches every sample of every ray (a few million lookups a decision) before it can ask whether one hit;
one loop per ray stops at its first surface voxel. Carving projects the frustum's unknown voxels in one pass
instead of through a chain of temporaries. Both compute with the same float32 / float64 steps as the numpy
expressions kept beside them as their reference (``tests/planner/test_surface_kernels.py``), so a flight is
bit-identical to one run with numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def march_blocked(pad: np.ndarray, s1: int, s2: int, top: np.ndarray, g0: np.ndarray, d: np.ndarray,
                  start: np.ndarray, steps: np.ndarray, gstep: np.float32, chunk: int) -> np.ndarray:
    """For each ray (start ``g0`` (N, 3) float32 and unit direction ``d`` (N, 3) float32, in padded-grid voxel
    units): whether one of its ``steps`` samples, the i-th at ``start`` + (i + ½)·``gstep`` voxels, lands in a
    True voxel of the flat padded mask ``pad`` (shape (·, s1, s2), indices clipped to ``top``). Rays are
    counted in blocks of ``chunk`` as the numpy march numbers its samples."""
    n = len(steps)
    blocked = np.zeros(n, np.bool_)
    g64 = np.float64(gstep)
    for s0 in range(0, n, chunk):
        first = 0  # the ray's first sample's index in its block: numpy's cumsum(k) - k
        for r in range(s0, min(s0 + chunk, n)):
            k = steps[r]
            base = np.float64(start[r]) - g64 * (np.float64(first) - 0.5)
            for j in range(first, first + k):
                t = base + np.float64(gstep * np.float32(j))
                i0 = int(np.float64(g0[r, 0]) + np.float64(d[r, 0]) * t)
                i1 = int(np.float64(g0[r, 1]) + np.float64(d[r, 1]) * t)
                i2 = int(np.float64(g0[r, 2]) + np.float64(d[r, 2]) * t)
                i0 = min(max(i0, 0), top[0])
                i1 = min(max(i1, 0), top[1])
                i2 = min(max(i2, 0), top[2])
                if pad[(i0 * s1 + i1) * s2 + i2]:
                    blocked[r] = True
                    break
            first += k
    return blocked


@njit(cache=True, nogil=True)
def carve_block(state: np.ndarray, examined: np.ndarray, s1: int, s2: int, i0: np.ndarray, i1: np.ndarray,
                lo: np.ndarray, voxel: float, R: np.ndarray, t: np.ndarray, fx: float, fy: float, cx: float,
                cy: float, depth: np.ndarray, z_min: np.float32, z_max: np.float32) -> None:
    """Space carving over the voxel block ``i0`` … ``i1`` of the flat grids ``state`` / ``examined`` (shape
    (·, s1, s2)): each unknown, unexamined voxel whose centre projects into ``depth`` (camera rotation ``R``
    and position ``t``, float32; pinhole fx, fy, cx, cy) between ``z_min`` and ``z_max`` becomes free when it
    lies more than a voxel in front of the return at its pixel, examined when at or just behind it or when the
    pixel has no return. One pass over the block, in place, with the numpy expression's float32 / float64
    steps."""
    h, w = depth.shape
    for a in range(i0[0], i1[0]):
        qa = np.float32(lo[0] + (a + 0.5) * voxel) - t[0]
        for b in range(i0[1], i1[1]):
            qb = np.float32(lo[1] + (b + 0.5) * voxel) - t[1]
            row = (a * s1 + b) * s2
            for c in range(i0[2], i1[2]):
                f = row + c
                if state[f] != 0 or examined[f]:
                    continue
                qc = np.float32(lo[2] + (c + 0.5) * voxel) - t[2]
                z = qa * R[0, 2] + qb * R[1, 2] + qc * R[2, 2]
                if not (z > z_min and z < z_max):
                    continue
                x = qa * R[0, 0] + qb * R[1, 0] + qc * R[2, 0]
                y = qa * R[0, 1] + qb * R[1, 1] + qc * R[2, 1]
                u = np.floor(fx * np.float64(x) / np.float64(z) + cx)
                v = np.floor(fy * np.float64(y) / np.float64(z) + cy)
                if not (u >= 0 and u < w and v >= 0 and v < h):
                    continue
                d = np.float64(depth[int(v), int(u)])
                if not np.isfinite(d):
                    d = 0.0
                zz = np.float64(z)
                if d > 0 and zz < d - voxel:
                    state[f] = 1  # surface_model.FREE
                elif d <= 0 or zz <= d + 3.0 * voxel:
                    examined[f] = True
